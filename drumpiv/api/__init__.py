"""The Python API: one function per command, returning results a notebook can use at once.

======================  ========================================================================
:func:`analyze`         videos of one condition -> :class:`Analysis` (``.profile``, ``.surface``,
                        ``.fit``, ``.run``, ``.to_xarray()``, ``.write(out)``, ``.plot(ax)``)
:func:`fit`             a profile (DataFrame or CSV) -> :class:`FitRun` (``.fit``, ``.plot``)
:class:`DrumpivWarning`  the warnings of a run, with their codes (``glare``, ``level_unknown``)
======================  ========================================================================

The options are the command line's long names with underscores, in its units (m, rpm,
degrees) and with its defaults; bad input raises :class:`drumpiv.InputError`, never
``SystemExit``; nothing is written unless ``out`` (or ``.write``) asks for it. The same names
are at the top of the package: ``drumpiv.analyze(...)``, ``drumpiv.fit(...)``.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "_analyze": ["analyze", "Analysis", "ANALYZE_DEFAULTS", "analyze_settings"],
        "_fit": ["fit", "FitRun", "read_profile"],
        "_warn": ["DrumpivWarning"],
    },
)
