"""The DEM state file ``dem.nc`` and the solver checkpoint.

``dem.nc`` (netCDF4/HDF5 written with h5netcdf, readable by xarray) holds the saved states
of a run, appended one block at a time so a run never sits in memory:

dims ``(time, grain)``
    ``x_m, y_m`` (drum frame: origin at the drum centre, Y up), ``angle_rad`` (arm 1 from
    +X, ccw), ``vx_m_s, vy_m_s, omega_rad_s`` (grain spin, ccw > 0), the contact moment
    tensor ``M_xx, M_xy, M_yx, M_yy`` (N·m) = Σ_c F_i r_j (F the force on the grain at
    contact c, r the contact point from the grain centre, wall contacts included; the
    paper's Eq_sigma_z), ``n_contacts``.
dims ``(grain,)``
    ``radius_m`` (circumscribed), ``r0_m`` (arm half-thickness), ``mass_kg``, ``inertia_kg_m2``.
dims ``(time,)``
    coords ``time_s`` (0 when the drum starts turning), ``drum_angle_rad`` (signed, ccw > 0);
    ``wall_fx_N, wall_fy_N, wall_torque_N_m`` (force of the grains on the wall and its torque
    about the centre), ``kinetic_energy_J``.
attrs
    ``eta, omega_rad_s, rotation, R_m, g_m_s2, mu_gg, mu_gw, restitution, kn_N_m, dt_s,
    density_kg_m2, seed, fill, r_mean_m`` and more; every variable has ``attrs["units"]``.

The checkpoint (``checkpoint.npz``) holds the complete solver state and the number of
states already in ``dem.nc``, so a resumed run continues bit-for-bit; with the run's own
analysis (:mod:`drumpiv.dem.online`) it also holds that analysis's sums, so the run goes on
from the checkpoint alone.
"""

from __future__ import annotations

import os
from pathlib import Path

import h5netcdf
import numpy as np
import xarray as xr

from drumpiv.io import atomic_path

__all__ = [
    "StateWriter",
    "as_saved",
    "read_states",
    "write_checkpoint",
    "read_checkpoint",
    "STATE_UNITS",
]

STATE_UNITS = {
    "x_m": "m", "y_m": "m", "angle_rad": "rad", "vx_m_s": "m s-1", "vy_m_s": "m s-1",
    "omega_rad_s": "rad s-1", "M_xx": "N m", "M_xy": "N m", "M_yx": "N m", "M_yy": "N m",
    "n_contacts": "1", "radius_m": "m", "r0_m": "m", "mass_kg": "kg",
    "inertia_kg_m2": "kg m2", "time_s": "s", "drum_angle_rad": "rad", "wall_fx_N": "N",
    "wall_fy_N": "N", "wall_torque_N_m": "N m", "kinetic_energy_J": "J", "grain": "1",
}
# CF long names (CF has no standard names for a DEM drum's quantities)
STATE_LONG_NAMES = {
    "x_m": "grain centre X in the drum frame (origin at the drum centre, X right)",
    "y_m": "grain centre Y in the drum frame (Y up)",
    "angle_rad": "orientation of arm 1 from +X, ccw",
    "vx_m_s": "grain velocity along X",
    "vy_m_s": "grain velocity along Y",
    "omega_rad_s": "grain angular velocity, ccw positive",
    "M_xx": "contact moment tensor sum_c F_x r_x",
    "M_xy": "contact moment tensor sum_c F_x r_y",
    "M_yx": "contact moment tensor sum_c F_y r_x",
    "M_yy": "contact moment tensor sum_c F_y r_y",
    "n_contacts": "number of contacts of the grain",
    "radius_m": "circumscribed radius of the grain",
    "r0_m": "half-thickness of the grain's arms",
    "mass_kg": "grain mass (per unit length of the 2D drum)",
    "inertia_kg_m2": "grain moment of inertia (per unit length)",
    "time_s": "time since the drum started turning",
    "drum_angle_rad": "drum rotation angle, ccw positive",
    "wall_fx_N": "force of the grains on the wall along X",
    "wall_fy_N": "force of the grains on the wall along Y",
    "wall_torque_N_m": "torque of the grains on the wall about the drum centre",
    "kinetic_energy_J": "kinetic energy of the grains",
    "grain": "grain index",
}
# Saved states in float32: 7 significant digits are 1e-8 m on a 0.1 m drum and far below the
# noise of every average taken from them. The solver restarts from checkpoint.npz (float64),
# never from dem.nc, so a resumed run is still exact. Times and the drum angle stay float64
# (coordinates: frames are placed by time).
_STATE_DTYPE = "f4"
_COMPRESSION = {"compression": "gzip", "compression_opts": 4, "shuffle": True}

_GRAIN_TIME = ("x_m", "y_m", "angle_rad", "vx_m_s", "vy_m_s", "omega_rad_s",
               "M_xx", "M_xy", "M_yx", "M_yy")
_TIME = ("drum_angle_rad", "wall_fx_N", "wall_fy_N", "wall_torque_N_m", "kinetic_energy_J")
_ATTR_UNITS = {"omega_rad_s": "rad s-1", "R_m": "m", "g_m_s2": "m s-2", "kn_N_m": "N m-1",
               "dt_s": "s", "density_kg_m2": "kg m-2", "r_mean_m": "m"}


def as_saved(grains: dict) -> dict:
    """The per-grain arrays of a state at the precision ``dem.nc`` stores them.

    ``float32`` for the positions, velocities and moment tensors (:data:`_STATE_DTYPE`),
    ``int32`` for ``n_contacts``. The writer stores exactly these arrays, and the run's own
    analysis (:mod:`drumpiv.dem.online`) reads them as float64, as the analysis of ``dem.nc``
    does: one rounding for both, so both give the same numbers.
    """
    out = {name: np.asarray(grains[name], dtype=_STATE_DTYPE) for name in _GRAIN_TIME
           if name in grains}
    if "n_contacts" in grains:
        out["n_contacts"] = np.asarray(grains["n_contacts"], dtype=np.int32)
    return out


def _attr_value(v):
    if isinstance(v, bool | np.bool_):
        return int(v)
    if v is None:
        return "none"
    return v


class StateWriter:
    """Append states to ``dem.nc`` one at a time (the file is valid after every append).

    Parameters
    ----------
    path : path
        The netCDF file. Created (replacing any old file) unless ``resume_at`` is given.
    static : dict
        Per-grain arrays ``radius_m, r0_m, mass_kg, inertia_kg_m2``.
    attrs : dict
        Run attributes (scalars/strings).
    resume_at : int, optional
        Open an existing file and cut it back to its first ``resume_at`` states.
    """

    def __init__(self, path, static: dict, attrs: dict, resume_at: int | None = None):
        self.path = Path(path)
        n = int(np.asarray(static["radius_m"]).size)
        if resume_at is not None:
            self._f = h5netcdf.File(self.path, "a")
            self._f.resize_dimension("time", int(resume_at))
            self.n_saved = int(resume_at)
            return
        if self.path.exists():
            os.remove(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        f = h5netcdf.File(self.path, "w")
        f.dimensions = {"time": None, "grain": n}
        chunk = (1, n)
        f.create_variable("time_s", ("time",), "f8", chunks=(256,), **_COMPRESSION)
        v = f.create_variable("grain", ("grain",), "i4")
        v[:] = np.arange(n, dtype=np.int32)
        for name in _TIME:
            f.create_variable(name, ("time",), "f8", chunks=(256,), **_COMPRESSION)
        for name in _GRAIN_TIME:
            f.create_variable(name, ("time", "grain"), _STATE_DTYPE, chunks=chunk, **_COMPRESSION)
        f.create_variable("n_contacts", ("time", "grain"), "i4", chunks=chunk, **_COMPRESSION)
        for name in ("radius_m", "r0_m", "mass_kg", "inertia_kg_m2"):
            v = f.create_variable(name, ("grain",), "f8")
            v[:] = np.asarray(static[name], dtype=float)
        for name, var in f.variables.items():
            var.attrs["units"] = STATE_UNITS[name]
            var.attrs["long_name"] = STATE_LONG_NAMES[name]
        for k, val in attrs.items():
            f.attrs[k] = _attr_value(val)
        for k, u in _ATTR_UNITS.items():
            f.attrs[f"{k}_units"] = u
        from drumpiv import __version__
        from drumpiv.cf import CONVENTIONS, REFERENCE

        f.attrs["Conventions"] = CONVENTIONS
        f.attrs["title"] = "drumpiv simulate: saved states of a 2D DEM rotating drum"
        f.attrs["source"] = f"drumpiv {__version__} (built-in 2D DEM solver)"
        f.attrs["references"] = REFERENCE
        f.attrs["comment"] = ("drum frame: origin at the drum centre, X right, Y up (camera "
                              "view); time_s and drum_angle_rad are coordinates of dim time")
        f.attrs["frame"] = "drum frame: origin at the drum centre, X right, Y up (camera view)"
        f.flush()
        self._f = f
        self.n_saved = 0

    def append(self, time_s: float, drum_angle_rad: float, grains: dict, extra: dict) -> None:
        """Add one state: ``grains`` holds the (grain,) arrays, ``extra`` the (time,) scalars."""
        f = self._f
        k = self.n_saved
        saved = as_saved(grains)  # rounded here, by numpy, not by HDF5: see as_saved
        f.resize_dimension("time", k + 1)
        f.variables["time_s"][k] = time_s
        f.variables["drum_angle_rad"][k] = drum_angle_rad
        for name in _GRAIN_TIME:
            f.variables[name][k, :] = saved[name]
        f.variables["n_contacts"][k, :] = saved["n_contacts"]
        for name in _TIME[1:]:
            f.variables[name][k] = extra.get(name, np.nan)
        self.n_saved = k + 1

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


def read_states(path) -> xr.Dataset:
    """Open ``dem.nc`` lazily as an xarray Dataset with ``time_s`` and ``drum_angle_rad`` as
    coordinates of ``time`` (the caller closes it, or uses it in a ``with`` block)."""
    ds = xr.open_dataset(path, engine="h5netcdf")
    out = ds.set_coords([c for c in ("time_s", "drum_angle_rad") if c in ds.variables])
    # set_coords returns a new Dataset without the file's closer: without this, `with
    # read_states(...)` would leave the file open (and a later write to it in the same process
    # fails)
    out.set_close(ds.close)
    return out


def write_checkpoint(path, arrays: dict, meta: dict) -> Path:
    """Write the solver state atomically, compressed; ``meta`` values become 0-d arrays.

    Compressed (``np.savez_compressed``, lossless: the resume is still bit for bit) because
    a checkpoint is meant to be committed with the run's results (a run goes on from it on
    another machine, ``docs/dem.md``): most of it is the pair list's tangential history,
    zero but for the pairs in contact. :func:`read_checkpoint` reads both forms.
    """
    path = Path(path)
    data = dict(arrays)
    for k, v in meta.items():
        data[f"meta_{k}"] = np.asarray(v)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **data)
    return path


def read_checkpoint(path) -> tuple[dict, dict]:
    """``(arrays, meta)`` of a checkpoint written by :func:`write_checkpoint`."""
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    meta = {k[5:]: data.pop(k).item() for k in list(data) if k.startswith("meta_")}
    return data, meta
