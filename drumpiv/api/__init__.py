"""The Python API: one function per command, returning results a notebook can use at once.

======================  ========================================================================
:func:`analyze`         videos of one condition -> :class:`Analysis` (``.profile``, ``.surface``,
                        ``.fit``, ``.run``, ``.to_xarray()``, ``.write(out)``, ``.plot(ax)``)
:func:`fit`             a profile (DataFrame or CSV) -> :class:`FitRun` (``.fit``, ``.plot``)
:func:`calibrate`       a video -> :class:`CalibrationResult` (``.calibration``, ``.toml``)
:func:`batch`           a manifest -> :class:`BatchRun` (``.results``, ``.failed``, ``.global_fit``)
:func:`simulate`        a DEM run -> :class:`Simulation` (``.summary``, ``.profiles``,
                        ``.states()``)
:func:`render`          a DEM run's film -> :class:`Rendering` (``.video``, ``.truth``)
:class:`DrumpivWarning`  the warnings of a run, with their codes (``glare``, ``level_unknown``)
======================  ========================================================================

The options are the command line's long names with underscores, in its units (m, rpm,
degrees) and with its defaults; bad input raises :class:`drumpiv.InputError`, never
``SystemExit``; nothing is written unless ``out`` (or ``.write``) asks for it. The same names
are at the top of the package: ``drumpiv.analyze(...)``, ``drumpiv.fit(...)`` ... The
commands whose work is a folder (``simulate``, ``render``, ``batch``) use a temporary one
without ``out``, removed with the result; ``.write(out)`` keeps it.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "_analyze": ["analyze", "Analysis", "ANALYZE_DEFAULTS", "analyze_settings"],
        "_fit": ["fit", "FitRun", "read_profile"],
        "_calibrate": ["calibrate", "CalibrationResult"],
        "_folders": ["simulate", "render", "batch", "Simulation", "Rendering", "BatchRun"],
        "_warn": ["DrumpivWarning"],
    },
)
