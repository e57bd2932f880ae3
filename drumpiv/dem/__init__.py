"""Built-in 2D DEM of the rotating drum: disks to concave crosses (the paper's Section III).

* :mod:`drumpiv.dem.shapes` — cross geometry, exact area and inertia.
* :mod:`drumpiv.dem.kernels` — numba contact detection, forces, integration.
* :mod:`drumpiv.dem.solver` — :class:`DemConfig`, :class:`DemSystem`, filling, :func:`run_drum`.
* :mod:`drumpiv.dem.states` — the ``dem.nc`` state file and checkpoints.
* :mod:`drumpiv.dem.analysis` — theta(t), phi(z), stress and v_x(z) in Sigma.
* :mod:`drumpiv.dem.voronoi` — Voronoi cells clipped to the drum (the local packing fraction).
* :mod:`drumpiv.dem.render` — a run as a camera would see it (the drawing of
  :mod:`drumpiv.synthetic.drawing`), with the truth in Sigma.

Runs into folders (``drumpiv simulate``) and sweeps are :mod:`drumpiv.campaign.simulate`.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__, submodules=["analysis", "kernels", "render", "shapes", "solver", "states", "voronoi"]
)
