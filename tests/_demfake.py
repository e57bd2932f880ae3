"""Small synthetic DEM state files (``dem.nc`` format) whose motion is known exactly.

Grains are packed in a bed below a surface line of known angle and offset; each grain then
slides parallel to the surface at a prescribed speed ``v_x(z)`` (surface frame, downhill
positive), keeping its height ``z``, and wraps around at the drum wall at that height. The
surface line never moves, so theta, H and the true v_x(z) in Sigma are known in closed form.
This is not physics (no mass balance through the wall); it is a known field for the renderer.
"""

from __future__ import annotations

import math

import numpy as np
import xarray as xr

from drumpiv.camera.drum_frame import drum_coordinates, surface_basis, surface_coordinates
from drumpiv.synthetic.synth import pack_bed


def linear_profile(omega_rad_s: float, R_m: float, shear_s: float):
    """v_x(z) = -Omega R + shear z: the wall moves uphill at Omega R (the design's v_d(0))."""
    return lambda z: -omega_rad_s * R_m + shear_s * z


def make_states(
    *,
    eta: float = 0.0,
    R_m: float = 0.04,
    r_mean_m: float = 1.0e-3,
    theta_deg: float = 30.0,
    rotation: str = "ccw",
    h_over_r: float = 1.0,
    omega_rad_s: float = 0.5,
    vx_of_z=None,
    n_states: int = 20,
    save_dt_s: float = 1.0 / 60.0,
    spin_rad_s: float = 3.0,
    seed: int = 0,
) -> xr.Dataset:
    """A dataset in the ``dem.nc`` format with the prescribed sliding motion."""
    rng = np.random.default_rng(seed)
    theta = math.radians(theta_deg)
    c = R_m * (1.0 - h_over_r)
    d = 2.0 * r_mean_m
    xy = pack_bed(rng, radius_px=R_m, c_px=c, theta_rad=theta, rotation=rotation,
                  grain_diameter_px=d, min_gap=1.0)
    xs0, z = surface_coordinates(xy[:, 0], xy[:, 1], theta, rotation, R_m)
    n = len(z)
    if vx_of_z is None:
        vx_of_z = linear_profile(omega_rad_s, R_m, 2.0 * omega_rad_s)
    v = vx_of_z(z)
    half_chord = np.sqrt(np.maximum(2 * R_m * z - z * z, 1e-12)) - r_mean_m
    t = np.arange(n_states) * save_dt_s
    xs = xs0[None, :] + v[None, :] * t[:, None]
    xs = (xs + half_chord) % (2 * half_chord) - half_chord
    X, Y = drum_coordinates(xs, np.broadcast_to(z, xs.shape), theta, rotation, R_m)
    e_x, _ = surface_basis(theta, rotation)
    vX = np.broadcast_to(v * e_x[0], xs.shape)
    vY = np.broadcast_to(v * e_x[1], xs.shape)
    a0 = rng.uniform(0, 2 * np.pi, n)
    angle = (a0[None, :] + spin_rad_s * t[:, None] + np.pi) % (2 * np.pi) - np.pi
    radius = np.full(n, r_mean_m)
    r0 = (1.0 - eta) * radius
    zeros = np.zeros_like(X)
    dims = ("time", "grain")
    ds = xr.Dataset(
        {
            "x_m": (dims, X), "y_m": (dims, Y), "angle_rad": (dims, angle),
            "vx_m_s": (dims, np.array(vX)), "vy_m_s": (dims, np.array(vY)),
            "omega_rad_s": (dims, zeros + spin_rad_s),
            "M_xx": (dims, zeros), "M_xy": (dims, zeros), "M_yx": (dims, zeros),
            "M_yy": (dims, zeros), "n_contacts": (dims, np.zeros(X.shape, np.int32)),
            "radius_m": ("grain", radius), "r0_m": ("grain", r0),
            "mass_kg": ("grain", np.full(n, 1e-3)), "inertia_kg_m2": ("grain", np.full(n, 1e-9)),
        },
        coords={"time_s": ("time", t), "drum_angle_rad": ("time", omega_rad_s * t)},
        attrs={"eta": eta, "omega_rad_s": omega_rad_s, "rotation": rotation, "R_m": R_m,
               "g_m_s2": 9.81, "r_mean_m": r_mean_m, "fill": 0.5, "density_kg_m2": 1.0},
    )
    return ds


def write_run(run_dir, **kw):
    """Write ``run_dir/dem.nc``; returns ``(path, dataset)``."""
    run_dir.mkdir(parents=True, exist_ok=True)
    ds = make_states(**kw)
    path = run_dir / "dem.nc"
    ds.to_netcdf(path, engine="h5netcdf")
    return path, ds
