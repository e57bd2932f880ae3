"""Every figure drumpiv draws, in one place; imports run one way.

* :mod:`drumpiv.figures.base` -- backend-free ``Figure`` objects, saving, colour maps (no
  ``matplotlib.use`` anywhere: importing drumpiv never changes a notebook's backend).
* :mod:`drumpiv.figures.analysis` -- ``analyze``: the profile with the model, the Sigma sample,
  the fit figure of ``drumpiv fit`` (which figures a run gets, and with what data, is planned
  by :mod:`drumpiv.pipeline.figure_plan`: the plan needs no matplotlib).
* :mod:`drumpiv.figures.surface` -- theta(t), the surface and the calibration overlay.
* :mod:`drumpiv.figures.field` -- the whole-bed field (``--full-field``) and mask drawing.
* :mod:`drumpiv.figures.batch` -- the campaign figures (the paper's).
* :mod:`drumpiv.figures.dem` -- the DEM run and sweep figures.

Each function takes plain data (arrays, tables, the science stages' small dataclasses) and a
path. Each module imports :mod:`~drumpiv.figures.base` and the science modules it draws
(camera, surface, model, dem); none imports a module that stands above it (pipeline, campaign,
cli).
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__, submodules=["analysis", "base", "batch", "dem", "field", "surface"]
)
