"""Warnings with their codes, for Python callers (the command line prints them instead)."""

from __future__ import annotations

import warnings

__all__ = ["DrumpivWarning", "emit"]


class DrumpivWarning(UserWarning):
    """A warning of a drumpiv run: ``code`` names the cause (``glare``, ``omega_mismatch``,
    ``level_unknown`` ...), as in ``run.json``'s warnings; ``str(w)`` is ``"code: message"``.

    Filter them as any warning, e.g. ``warnings.simplefilter("error", DrumpivWarning)`` to make
    every warning of a lab script fatal.
    """

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


def emit(records, *, stacklevel: int = 3) -> None:
    """``warnings.warn`` each ``{"code", "message"}`` record as a :class:`DrumpivWarning`."""
    for w in records:
        warnings.warn(DrumpivWarning(str(w.get("code", "")), str(w.get("message", ""))),
                      stacklevel=stacklevel)
