"""Built-in 2D DEM of the rotating drum: disks to concave crosses (the paper's Section III).

* :mod:`drumpiv.dem.shapes` — cross geometry, exact area and inertia.
* :mod:`drumpiv.dem.kernels` — numba contact detection, forces, integration.
* :mod:`drumpiv.dem.solver` — :class:`DemConfig`, :class:`DemSystem`, filling, :func:`run_drum`.
* :mod:`drumpiv.dem.states` — the ``dem.nc`` state file and checkpoints.
* :mod:`drumpiv.dem.analysis` — theta(t), phi(z), stress and v_x(z) in Sigma.
"""
