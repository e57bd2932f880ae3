"""drumpiv: rheology of rotating-drum granular flows from video.

The package is laid out by stage, in the order the data flows (``docs/architecture.md``):

camera -> surface -> piv -> model, run by pipeline (``analyze``) and campaign (``batch``,
``simulate``); dem (the 2D DEM), synthetic (videos with known truth) and figures beside; cli
on top. SI units inside the library (m, s, rad, Pa); the CLI converts rpm and degrees at once.
Subpackages load when first used, so ``import drumpiv`` stays cheap.

From Python (``docs/api.md``)::

    import drumpiv
    a = drumpiv.analyze("run.mp4", calibration="cal.toml", grain_diameter=0.012, omega_rpm=4)
    a.profile, a.fit["z0_over_H"], a.plot()
"""

import lazy_loader as _lazy

__version__ = "0.1.0"

__getattr__, __dir__, _names = _lazy.attach(
    __name__,
    submodules=["api", "camera", "campaign", "cli", "dem", "figures", "model", "pipeline",
                "piv", "surface", "synthetic"],
    submod_attrs={
        "api": ["analyze", "fit", "calibrate", "batch", "simulate", "render", "Analysis",
                "FitRun", "CalibrationResult", "BatchRun", "Simulation", "Rendering",
                "DrumpivWarning"],
        "errors": ["InputError", "DrumpivError"],
    },
)

__all__ = ["__version__", "analyze", "fit", "calibrate", "batch", "simulate", "render",
           "Analysis", "FitRun", "CalibrationResult", "BatchRun", "Simulation", "Rendering",
           "DrumpivWarning", "InputError", "DrumpivError"]
