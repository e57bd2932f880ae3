"""Option values as the command line or Python gives them."""

from __future__ import annotations

import math

from drumpiv.errors import InputError

__all__ = ["numbers"]


def numbers(value, n: int, option: str):
    """``n`` finite floats from a sequence or the command line's ``"1.5,2"``; None stays None."""
    if value is None:
        return None
    parts = value.split(",") if isinstance(value, str) else list(value)
    try:
        out = tuple(float(p) for p in parts)
    except (TypeError, ValueError):
        out = ()
    if len(out) != n or not all(map(math.isfinite, out)):
        raise InputError(f"{option} takes {n} numbers, got {value!r}")
    return out
