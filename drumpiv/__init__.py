"""drumpiv: rheology of rotating-drum granular flows from video.

The package is laid out by stage, in the order the data flows (``docs/architecture.md``):

camera -> surface -> piv -> model, run by pipeline (``analyze``) and campaign (``batch``,
``simulate``); dem (the 2D DEM), synthetic (videos with known truth) and figures beside; cli
on top. SI units inside the library (m, s, rad, Pa); the CLI converts rpm and degrees at once.
Subpackages load when first used, so ``import drumpiv`` stays cheap.
"""

import lazy_loader as _lazy

__version__ = "0.1.0"

__getattr__, __dir__, _submodules = _lazy.attach(
    __name__,
    submodules=["camera", "campaign", "cli", "dem", "figures", "model", "pipeline", "piv",
                "surface", "synthetic"],
)

__all__ = ["__version__"]
