"""Analysis of DEM drum states: theta(t), and phi(z), stress and v_x(z) in the slice Sigma.

This is the analysis half of the paper's Section III (and Appendices B-D), applied to the
states that :mod:`drumpiv.dem.solver` saves in ``dem.nc``:

1. The free surface of every saved state: the upper boundary of the grains (exact for
   crosses) sampled every half radius, fitted by a line with outlier rejection on the
   central part of the chord. This gives theta(t), c(t) and H(t) = R - c(t)
   (:func:`fit_surface_line`, :func:`surface_series`), and the steady-state check of
   Fig. Macro_mean_num_theta(a).
2. In Sigma (width ``slice_width_r`` r, layers of ``layer_r`` r; the paper uses 40 r and 1.5 r),
   with each state's own surface frame (:func:`drumpiv.camera.drum_frame.surface_coordinates`):

   * phi(z) = sum V^p / sum V_v^p (Eq_compacity_z), V_v^p the Voronoi cell of grain p clipped
     to the drum and the free surface (:mod:`drumpiv.dem.voronoi`);
   * sigma(z) = sum M^p / sum V_v^p (Eq_sigma_z), M^p the contact moment tensor, turned into
     the surface frame;
   * v_x(z), the mean grain velocity along e_x (downhill positive).

   Sums run over every grain of every averaged state whose centre is in the layer, as the
   paper's definition of q(z).
3. z_s, phi_s, phi_c, z_c from a piecewise-linear fit of phi(z), and phi_bar, the mean phi
   between z_s and z_c.
4. The model check: sigma_zz and sigma_xz against eq:Pressure2 and Eq_tau2 with the measured
   phi(z) and <theta> (and Appendix C's Eq:tau2_plus with the measured sigma_xx), as RMS
   relative errors; the DEM-mode velocity fit (z_s from phi, xi and lambda from the velocity
   and the fluidity) when :func:`drumpiv.model.fit.fit_dem_mode` is available.

Sign and unit conventions (see ``docs/dem_analysis.md``)
--------------------------------------------------------
* ``M_ij = sum_c F_i r_j`` with F the force *on* the grain and r the contact point from the
  grain centre, so ``sum M / V`` is the stress with tension positive. The profiles report the
  normal stresses **compressive positive**: ``sigma_zz = -(sum M_zz)/V``,
  ``sigma_xx = -(sum M_xx)/V``; and the shear stress as the downhill (+e_x) traction that the
  material above a layer exerts on it: ``sigma_xz = +(sum M_xz^sym)/V``. In a steady heap flow
  both sigma_zz and sigma_xz are then positive, as eq:Pressure2 and Eq_tau2 (and the paper's
  figures) have them.
* 2D: masses are kg, areas m^2, the grain density kg/m^2 and forces N, so stresses are N/m
  (force per unit length). The model's rho_0 phi g z with rho_0 in kg/m^2 is in N/m too. The
  columns are named for it, ``sigma_zz_N_m``...: the value in Pa of a slab of unit thickness
  (1 m). ``DemAnalysis.units`` and the netCDF attrs say ``N m-1``. Tables with the old names
  (``sigma_*_Pa``, drumpiv 0.1) are still read (:func:`normalize_profile_columns`).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import xarray as xr

from drumpiv.camera.drum_frame import (
    ROTATIONS,
    SURFACE_CHORD_FRACTION,
    surface_basis,
    surface_coordinates,
    velocity_to_surface,
)
from drumpiv.dem.voronoi import clipped_voronoi_areas
from drumpiv.errors import InputError
from drumpiv.model import equations as model
from drumpiv.units import rad_s_to_rpm

__all__ = [
    "DemAnalysis",
    "fit_quality_problems",
    "SurfaceLine",
    "analyze_states",
    "grain_tops",
    "grain_areas",
    "fit_surface_line",
    "upper_envelope",
    "surface_series",
    "state_revolutions",
    "averaging_mask",
    "fit_phi_piecewise",
    "stress_model",
    "stress_model_check",
    "fit_velocity_dem_mode",
    "gather_sweep",
    "dem_run_data",
    "fit_sweep_k",
    "normalize_profile_columns",
    "read_profiles_csv",
    "LEGACY_COLUMNS",
]

STATE_VARS = ("x_m", "y_m", "vx_m_s", "vy_m_s", "M_xx", "M_xy", "M_yx", "M_yy")

# In drumpiv 0.1 the 2D stresses were named ``*_Pa`` although they hold N/m (force per unit
# length): tables with the old names are still read, renamed on the way in.
LEGACY_COLUMNS = {
    f"sigma_{part}_Pa": f"sigma_{part}_N_m"
    for part in ("zz", "xz", "xx", "kin_zz", "kin_xx", "kin_xz", "zz_model", "xz_model",
                 "xz_plus_model")
}


def normalize_profile_columns(profiles: pd.DataFrame) -> pd.DataFrame:
    """The profiles table with the current column names (old ``sigma_*_Pa`` -> ``sigma_*_N_m``).

    A table holding both names keeps the new column. Returns a new frame when anything is
    renamed, the same one otherwise.
    """
    rename = {old: new for old, new in LEGACY_COLUMNS.items()
              if old in profiles.columns and new not in profiles.columns}
    return profiles.rename(columns=rename) if rename else profiles


def read_profiles_csv(path) -> pd.DataFrame:
    """Read a DEM ``profiles.csv`` (``drumpiv simulate``), old column names included."""
    return normalize_profile_columns(pd.read_csv(path))


PROFILE_UNITS = {
    "z_m": "m",
    "phi": "1",
    "vx_m_s": "m s-1",
    "sigma_zz_N_m": "N m-1",
    "sigma_xz_N_m": "N m-1",
    "sigma_xx_N_m": "N m-1",
    "vx_std_m_s": "m s-1",
    "vx_sem_m_s": "m s-1",
    "n": "1",
    "n_states": "1",
    "coordination": "1",
    "sigma_kin_zz_N_m": "N m-1",
    "sigma_kin_xx_N_m": "N m-1",
    "sigma_kin_xz_N_m": "N m-1",
    "vx_drum_m_s": "m s-1",
    "sigma_zz_model_N_m": "N m-1",
    "sigma_xz_model_N_m": "N m-1",
    "sigma_xz_plus_model_N_m": "N m-1",
    "vx_model_m_s": "m s-1",
    "f_model": "1",
    "F_phi": "1",
}


# --------------------------------------------------------------------------------------------
# Free surface
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SurfaceLine:
    """The free-surface line ``Y = slope X + intercept`` of one state, in the drum frame.

    Attributes
    ----------
    theta_rad : float
        Inclination, positive when the surface rises on the side the drum carries up
        (given ``rotation``); a state tilted the other way has theta < 0.
    rotation : str
        ``"cw"`` or ``"ccw"`` (see :mod:`drumpiv.camera.drum_frame`).
    c_m : float
        Signed distance from the drum centre to the line (> 0 below half full).
    H_m : float
        Bed height on Sigma, ``R - c``.
    slope, intercept_m : float
        The line in the drum frame.
    n_samples : int
        Envelope samples used by the final fit.
    """

    theta_rad: float
    rotation: str
    c_m: float
    H_m: float
    slope: float
    intercept_m: float
    n_samples: int

    @property
    def theta_deg(self) -> float:
        return math.degrees(self.theta_rad)

    @property
    def normal(self) -> np.ndarray:
        """Unit normal ``e_z`` of the line, out of the bed; the bed is ``normal . p <= -c``."""
        return surface_basis(self.theta_rad, self.rotation)[1]


def grain_tops(y_m, angle_rad, radius_m, r0_m):
    """Height of the highest point of each grain (drum frame, Y up).

    Parameters
    ----------
    y_m, angle_rad : array_like
        Grain centre height and orientation.
    radius_m, r0_m : array_like
        Circumscribed radius r and arm half-thickness r0 of the crosses
        (Eq_concavity_parameter: eta = (r - r0)/r; a disk has r0 = r).

    Returns
    -------
    array
        ``y + (r - r0) max(|sin a|, |cos a|) + r0``: exact for a cross of two perpendicular
        capsules (arms along a and a + pi/2) and for a disk.
    """
    a = np.asarray(angle_rad, dtype=float)
    arm = np.asarray(radius_m, dtype=float) - np.asarray(r0_m, dtype=float)
    return (
        np.asarray(y_m, dtype=float)
        + arm * np.maximum(np.abs(np.sin(a)), np.abs(np.cos(a)))
        + np.asarray(r0_m, dtype=float)
    )


def _line_to_surface(slope, intercept_m, R_m, rotation, n_samples=0) -> SurfaceLine:
    # The normal out of the bed is (-slope, 1)/sqrt(1 + slope^2) whatever the sense, so
    # n . p = intercept cos(atan slope) on the line, i.e. c = -intercept cos(theta).
    theta = math.atan(slope) if rotation == "ccw" else math.atan(-slope)
    c = -intercept_m / math.sqrt(1.0 + slope * slope)
    return SurfaceLine(
        theta_rad=theta,
        rotation=rotation,
        c_m=c,
        H_m=R_m - c,
        slope=float(slope),
        intercept_m=float(intercept_m),
        n_samples=int(n_samples),
    )


def _robust_line(x, y, scale, n_iter=4):
    """Least-squares line with iterative rejection of points beyond 3 MAD (at least ``scale``)."""
    keep = np.ones(len(x), dtype=bool)
    a, b = 0.0, float(np.median(y))
    for _ in range(n_iter):
        if keep.sum() < 3:
            break
        a, b = np.polyfit(x[keep], y[keep], 1)
        res = y - (a * x + b)
        mad = 1.4826 * np.median(np.abs(res[keep]))
        new = np.abs(res) <= max(3.0 * mad, scale)
        if np.array_equal(new, keep):
            break
        keep = new
    return float(a), float(b), int(keep.sum())


def upper_envelope(x_m, y_m, radius_m, r0_m, angle_rad, grid_x_m) -> np.ndarray:
    """Height of the upper boundary of the union of the grains at the abscissae ``grid_x_m``.

    Parameters
    ----------
    x_m, y_m, angle_rad : array_like
        Grain centres and orientations (drum frame, Y up).
    radius_m, r0_m : array_like
        Circumscribed radius r and arm half-thickness r0 (a disk: r0 = r).
    grid_x_m : array_like
        Sorted, evenly spaced abscissae.

    Returns
    -------
    array
        The highest grain point above each abscissa; -inf where no grain is.

    Notes
    -----
    Exact for crosses of two capsules (segments of half-length r - r0 along a and a + pi/2,
    radius r0) and disks: the top of an arm is its segment lifted by r0 / |cos beta|
    (beta its inclination) over the span of its upper edge; the end caps are disks of
    radius r0.
    """
    gx = np.asarray(grid_x_m, dtype=float)
    s = float(gx[1] - gx[0])
    x0 = float(gx[0])
    env = np.full(len(gx), -np.inf)
    x = np.asarray(x_m, dtype=float)
    y = np.asarray(y_m, dtype=float)
    r = np.broadcast_to(np.asarray(radius_m, dtype=float), x.shape)
    r0 = np.broadcast_to(np.asarray(r0_m, dtype=float), x.shape)
    a = np.broadcast_to(np.asarray(angle_rad, dtype=float), x.shape)
    L = np.maximum(r - r0, 0.0)
    if len(x) == 0:
        return env

    def put(idx, h):
        ok = (idx >= 0) & (idx < len(gx)) & np.isfinite(h)
        np.maximum.at(env, idx[ok], h[ok])

    # end caps (for a disk, the four caps are the disk itself)
    caps_x, caps_y, caps_r = [], [], []
    for phi in (0.0, 0.5 * np.pi):
        ux, uy = np.cos(a + phi), np.sin(a + phi)
        for sgn in (1.0, -1.0):
            caps_x.append(x + sgn * L * ux)
            caps_y.append(y + sgn * L * uy)
            caps_r.append(r0)
    cx, cy, cr = (np.concatenate(v) for v in (caps_x, caps_y, caps_r))
    K = int(np.ceil(cr.max() / s)) + 1
    base = np.round((cx - x0) / s).astype(int)
    for k in range(-K, K + 1):
        idx = base + k
        dx = x0 + idx * s - cx
        with np.errstate(invalid="ignore"):
            h = cy + np.sqrt(cr * cr - dx * dx)
        put(idx, np.where(np.abs(dx) <= cr, h, -np.inf))
    # straight flanks of the arms
    if L.max() > 0:
        K = int(np.ceil(2.0 * L.max() / s)) + 1
        for phi in (0.0, 0.5 * np.pi):
            ux, uy = np.cos(a + phi), np.sin(a + phi)
            # the straight top edge is the arm shifted by r0 along its upward normal
            shift = -np.sign(ux) * uy * r0
            xa, xb = x - L * np.abs(ux) + shift, x + L * np.abs(ux) + shift
            slope_ok = np.abs(ux) > 1e-9
            lift = np.where(slope_ok, r0 / np.where(slope_ok, np.abs(ux), 1.0), 0.0)
            first = np.ceil((xa - x0) / s).astype(int)
            for k in range(K + 1):
                idx = first + k
                gxk = x0 + idx * s
                inside = slope_ok & (gxk >= xa) & (gxk <= xb)
                h = y + (gxk - x) * np.where(slope_ok, uy / np.where(slope_ok, ux, 1.0), 0.0)
                put(idx, np.where(inside, h + lift, -np.inf))
    return env


def fit_surface_line(
    x_m,
    y_m,
    R_m: float,
    *,
    radius_m,
    r0_m=None,
    angle_rad=0.0,
    sample_spacing_m: float,
    chord_fraction: float = SURFACE_CHORD_FRACTION,
    rotation: str | None = None,
) -> SurfaceLine:
    """Fit the free-surface line of one state to the upper boundary of the grains.

    Parameters
    ----------
    x_m, y_m : array_like
        Grain centres (drum frame, Y up).
    R_m : float
        Drum radius.
    radius_m, r0_m, angle_rad : array_like or float
        Grain shapes (:func:`upper_envelope`); ``r0_m`` defaults to ``radius_m`` (disks).
    sample_spacing_m : float
        Spacing of the abscissae where the envelope is sampled (about half a radius).
    chord_fraction : float
        The final fit uses the samples whose foot on the line lies within this fraction of
        the half-chord from Sigma's axis (the ends of the surface curve near the wall).
    rotation : {"cw", "ccw"}, optional
        Sense of rotation; read from the tilt (:func:`drumpiv.camera.drum_frame.rotation_from_rise`)
        when None.

    Returns
    -------
    SurfaceLine

    Notes
    -----
    A first robust fit on the samples with ``|X| < R/2`` gives the chord; the second on the
    central ``chord_fraction`` of it. Outliers (grains in flight, holes between surface
    grains) are dropped beyond 3 MAD of the residuals (at least a quarter of the mean radius).
    """
    x = np.asarray(x_m, dtype=float)
    y = np.asarray(y_m, dtype=float)
    rad = np.broadcast_to(np.asarray(radius_m, dtype=float), x.shape)
    r0 = rad if r0_m is None else np.broadcast_to(np.asarray(r0_m, dtype=float), x.shape)
    ang = np.broadcast_to(np.asarray(angle_rad, dtype=float), x.shape)
    good = np.isfinite(x) & np.isfinite(y) & np.isfinite(ang)
    x, y, rad, r0, ang = x[good], y[good], rad[good], r0[good], ang[good]
    s = float(sample_spacing_m)
    if not (s > 0):
        raise InputError("sample_spacing_m must be > 0")
    if len(x) < 3:
        raise InputError("too few grains to find the free surface of a state")
    gx = np.arange(-R_m, R_m + 0.5 * s, s)
    env = upper_envelope(x, y, rad, r0, ang, gx)
    filled = np.isfinite(env)
    tol = 0.25 * float(np.mean(rad))
    first = filled & (np.abs(gx) < 0.5 * R_m)
    if first.sum() < 3:
        raise InputError("too few grains near the drum axis to find the free surface")
    a, b, _ = _robust_line(gx[first], env[first], tol)
    line = _line_to_surface(a, b, R_m, rotation or ("ccw" if a > 0 else "cw"))
    half_chord = math.sqrt(max(R_m**2 - line.c_m**2, 0.0))
    e_x = surface_basis(line.theta_rad, line.rotation)[0]
    xs = gx * e_x[0] + (a * gx + b) * e_x[1]
    sel = filled & (np.abs(xs) <= chord_fraction * half_chord)
    n = int(first.sum())
    if sel.sum() >= 3:
        a, b, n = _robust_line(gx[sel], env[sel], tol)
    return _line_to_surface(a, b, R_m, rotation or ("ccw" if a > 0 else "cw"), n)


def state_revolutions(ds: xr.Dataset) -> np.ndarray:
    """Drum revolutions at each saved state.

    From the ``drum_angle_rad`` coordinate, taken as 0 when the rotation starts:
    ``|drum angle| / 2 pi``; without it, ``omega t / 2 pi`` with t = 0 at the start.
    """
    if "drum_angle_rad" in ds.coords or "drum_angle_rad" in ds:
        return np.abs(np.asarray(ds["drum_angle_rad"].values, dtype=float)) / (2.0 * np.pi)
    omega = float(ds.attrs.get("omega_rad_s", 0.0))
    t = np.asarray(ds["time_s"].values, dtype=float)
    return np.maximum(omega * t, 0.0) / (2.0 * np.pi)


def _r_mean(ds: xr.Dataset) -> float:
    if "r_mean_m" in ds.attrs:
        return float(ds.attrs["r_mean_m"])
    return float(np.mean(ds["radius_m"].values))


def _radii(ds):
    r = np.asarray(ds["radius_m"].values, dtype=float)
    r0 = np.asarray(ds["r0_m"].values, dtype=float) if "r0_m" in ds else r
    return r, r0


def _iter_states(ds, indices, names, max_values=4_000_000):
    """Yield ``(i, {name: array})`` for the states ``indices``, read in blocks.

    A file opened lazily is read a block of states at a time (one read per variable and
    block, not per state: h5netcdf is slow per call), with at most ``max_values`` numbers in
    memory, so the memory stays bounded whatever the run length.
    """
    names = [k for k in names if k in ds]
    indices = np.asarray(indices, dtype=int)
    per_state = max(1, ds.sizes.get("grain", 1) * len(names))
    block = max(1, int(max_values // per_state))
    for start in range(0, len(indices), block):
        idx = indices[start:start + block]
        lo, hi = int(idx.min()), int(idx.max()) + 1
        data = {k: np.asarray(ds[k].isel(time=slice(lo, hi)).values, dtype=float)
                for k in names}
        for i in idx:
            yield int(i), {k: v[i - lo] for k, v in data.items()}


def _rotation_of(ds, rotation):
    rot = rotation if rotation is not None else ds.attrs.get("rotation")
    if rotation is None and rot in ("", "none", "auto"):  # an attribute saying "unknown"
        rot = None
    if rot is not None and rot not in ROTATIONS:
        raise InputError(f"rotation must be one of {ROTATIONS}, got {rot!r}")
    return rot


def surface_series(
    ds: xr.Dataset,
    *,
    rotation: str | None = None,
    sample_spacing_r: float = 0.5,
    chord_fraction: float = SURFACE_CHORD_FRACTION,
) -> pd.DataFrame:
    """theta(t), c(t) and H(t) of every saved state (Fig. Macro_mean_num_theta(a)).

    Parameters
    ----------
    ds : xarray.Dataset
        DEM states (the ``dem.nc`` format).
    rotation : {"cw", "ccw"}, optional
        Sense of rotation; default the states' ``rotation`` attribute, else the sign of the
        tilt in most of the states after the first revolution.
    sample_spacing_r : float
        Spacing of the envelope samples in mean grain radii.
    chord_fraction : float
        See :func:`fit_surface_line`.

    Returns
    -------
    pandas.DataFrame
        Columns ``time_s, revolutions, theta_deg, H_m, c_m, slope, intercept_m, rotation``.
    """
    _check_states(ds)
    R = float(ds.attrs["R_m"])
    spacing = sample_spacing_r * _r_mean(ds)
    r, r0 = _radii(ds)
    rows = []
    for _, st in _iter_states(ds, np.arange(ds.sizes["time"]), ("x_m", "y_m", "angle_rad")):
        ang = st.get("angle_rad", np.zeros_like(st["y_m"]))
        rows.append(_surface_row(st["x_m"], st["y_m"], ang, R_m=R, radius_m=r, r0_m=r0,
                                 sample_spacing_m=spacing, chord_fraction=chord_fraction))
    rev = state_revolutions(ds)
    slope = np.array([s for s, _, _ in rows])
    rot = _rotation_of(ds, rotation)
    if rot is None:
        late = rev >= min(1.0, rev.max())
        rot = "ccw" if np.mean(slope[late] > 0) >= 0.5 else "cw"
    return _series_table(np.asarray(ds["time_s"].values, dtype=float), rev, rows, R, rot)


def _surface_row(x_m, y_m, angle_rad, *, R_m, radius_m, r0_m, sample_spacing_m,
                 chord_fraction):
    """``(slope, intercept_m, n_samples)`` of one state's surface line, fitted as "ccw".

    The sense is applied afterwards (:func:`_series_table`): it may be read from the tilt of
    all the states, so the per-state fit must not depend on it. Shared by
    :func:`surface_series` and the run's own analysis (:mod:`drumpiv.dem.online`), which
    must give the same numbers.
    """
    line = fit_surface_line(x_m, y_m, R_m, radius_m=radius_m, r0_m=r0_m, angle_rad=angle_rad,
                            sample_spacing_m=sample_spacing_m, chord_fraction=chord_fraction,
                            rotation="ccw")
    return line.slope, line.intercept_m, line.n_samples


def _series_table(time_s, revolutions, rows, R_m, rotation) -> pd.DataFrame:
    """The :func:`surface_series` table of the per-state ``(slope, intercept_m, n_samples)``."""
    lines = [_line_to_surface(s, b, R_m, rotation, n) for s, b, n in rows]
    return pd.DataFrame(
        {
            "time_s": np.asarray(time_s, dtype=float),
            "revolutions": np.asarray(revolutions, dtype=float),
            "theta_deg": [ln.theta_deg for ln in lines],
            "H_m": [ln.H_m for ln in lines],
            "c_m": [ln.c_m for ln in lines],
            "slope": np.array([s for s, _, _ in rows], dtype=float),
            "intercept_m": [ln.intercept_m for ln in lines],
            "rotation": rotation,
        }
    )


# "From one revolution on" must hold at least this fraction of the rotating states; a shorter
# window (a run of one revolution and a few states) falls back to the second half of the rotation.
_MIN_WINDOW_FRACTION = 0.1


def averaging_mask(revolutions, time_s, t_start_s: float | None = None):
    """Which states enter the time averages, and the rule used.

    Parameters
    ----------
    revolutions, time_s : array_like
        Per state.
    t_start_s : float, optional
        Average the states with ``time_s >= t_start_s``. Default: the states from one
        revolution on (the paper averages from revolution 1); a run too short for that window
        to hold a tenth of its rotating states (shorter than about 1.1 revolutions) falls
        back, with a warning, to the second half of its rotating states, and a drum that never
        turned to all its states.

    Returns
    -------
    mask : bool array
    rule : str
    """
    rev = np.asarray(revolutions, dtype=float)
    t = np.asarray(time_s, dtype=float)
    if t_start_s is not None:
        mask = t >= t_start_s
        rule = f"time_s >= {t_start_s:g}"
    elif np.sum(rev >= 1.0) >= _MIN_WINDOW_FRACTION * np.sum(rev > 0):
        mask = rev >= 1.0
        rule = "from one revolution on"
    elif np.any(rev > 0):
        # A run of (about) one revolution would average its last state or two: the second
        # half of the rotation is the steadiest window it has.
        turning = rev > 0
        t_half = 0.5 * (t[turning].min() + t[turning].max())
        mask = turning & (t >= t_half)
        rule = "second half of the rotation (run too short to average from one revolution on)"
        warnings.warn(
            "the run is too short to average from one revolution on: averaging over the second "
            "half of its rotating states, which may not be steady (run more --revolutions)",
            stacklevel=2,
        )
    else:
        mask = np.ones(len(t), dtype=bool)
        rule = "all states (the drum did not turn)"
    if not mask.any():
        raise InputError(f"no saved state to average ({rule})")
    return mask, rule


# --------------------------------------------------------------------------------------------
# Profiles in Sigma
# --------------------------------------------------------------------------------------------


def grain_areas(ds: xr.Dataset) -> np.ndarray:
    """Area V^p of each grain (m^2): mass / density, or pi r^2 for disks without a density."""
    if "density_kg_m2" in ds.attrs and "mass_kg" in ds:
        return np.asarray(ds["mass_kg"].values, dtype=float) / float(ds.attrs["density_kg_m2"])
    r, r0 = _radii(ds)
    if np.allclose(r, r0):
        return np.pi * r**2
    raise InputError("the states need mass_kg and the density_kg_m2 attribute for cross areas")


def _check_states(ds):
    missing = [k for k in ("x_m", "y_m", "radius_m", "time_s") if k not in ds]
    if "R_m" not in ds.attrs:
        missing.append("attrs['R_m']")
    if missing:
        raise InputError(f"not a DEM states dataset: missing {', '.join(missing)}")
    if ds.sizes.get("time", 0) == 0:
        raise InputError("the states dataset holds no saved state")


def fit_phi_piecewise(z_m, phi, *, z_min_m=None, z_max_m=None, weights=None) -> dict:
    """z_s, phi_s, z_c, phi_c of phi(z) by the paper's three zones, as a dict.

    The fit is :func:`drumpiv.model.fit.fit_packing_fraction` (Fig. fig_3, eq:phi_generic):
    phi = phi_s below z_s, a linear decline from z_s to z_c, the divergence above z_c (a
    steeper line as far as it fits, then layers left out), and the wall's layers left out at
    the bottom.

    Parameters
    ----------
    z_m, phi : array_like
        The profile (NaN layers are skipped).
    z_min_m, z_max_m : float, optional
        Range fitted (exclude the wall layers and above the surface).
    weights : array_like, optional
        Per-layer weights (e.g. the number of grains).

    Returns
    -------
    dict
        ``z_s_m, phi_s, z_c_m, phi_c, phi_bar, rms`` (phi_bar: weighted mean of the measured
        phi between z_s and z_c) and ``packing`` (the :class:`~drumpiv.model.fit.PackingFit`);
        NaN (and ``packing`` None) when fewer than 6 layers are usable or no declining zone
        is found.
    """
    from drumpiv.model.fit import fit_packing_fraction  # noqa: PLC0415  (scipy: lazy)

    z = np.asarray(z_m, dtype=float)
    p = np.asarray(phi, dtype=float)
    w = np.ones_like(z) if weights is None else np.asarray(weights, dtype=float)
    ok = np.isfinite(z) & np.isfinite(p) & np.isfinite(w) & (w > 0)
    nan = {"z_s_m": np.nan, "phi_s": np.nan, "z_c_m": np.nan, "phi_c": np.nan,
           "phi_bar": np.nan, "rms": np.nan, "packing": None}
    try:
        pf = fit_packing_fraction(z[ok], p[ok], z_min_m=z_min_m, z_max_m=z_max_m,
                                  weights=w[ok])
    except InputError:
        return nan
    liquid = ok & (z >= pf.z_s_m) & (z <= pf.z_c_m)
    return {
        "z_s_m": pf.z_s_m,
        "phi_s": pf.phi_s,
        "z_c_m": pf.z_c_m,
        "phi_c": pf.phi_c,
        "phi_bar": float(np.average(p[liquid], weights=w[liquid])) if liquid.any() else np.nan,
        "rms": pf.rmse,
        "packing": pf,
    }


#: the per-layer sums of :func:`_accumulate` (see :func:`_accumulate_state`)
ACCUMULATOR_KEYS = ("V", "Vv", "Mxx", "Mzz", "Mxz", "v", "v2", "n", "n_cell", "nc", "n_nc",
                    "m", "mvx", "mvz", "mvxx", "mvzz", "mvxz")


def _new_accumulator(n_layers):
    return {k: np.zeros(n_layers) for k in ACCUMULATOR_KEYS}


def _accumulate(ds, mask, lines, *, R, half_width, dz, n_layers, areas, radius, mass,
                clip_margin_m, n_circle):
    names = STATE_VARS + ("n_contacts",)
    acc = _new_accumulator(n_layers)
    per_state = []
    for i, st in _iter_states(ds, np.flatnonzero(mask), names):
        per_state.append(_accumulate_state(
            acc, st, lines[i], R=R, half_width=half_width, dz=dz, n_layers=n_layers,
            areas=areas, radius=radius, mass=mass, clip_margin_m=clip_margin_m,
            n_circle=n_circle))
    return acc, np.array(per_state).reshape(-1, n_layers)


def _accumulate_state(acc, st, line, *, R, half_width, dz, n_layers, areas, radius, mass,
                      clip_margin_m, n_circle):
    """Add one averaged state to the per-layer sums ``acc`` (in place) in Sigma.

    ``st`` holds the state's arrays (:data:`STATE_VARS` and ``n_contacts``, float64 of the
    values as saved), ``line`` its :class:`SurfaceLine`. Returns the state's mean v_x per
    layer (NaN where it has no grain), for the standard error. The states are added in
    time order, by :func:`analyze_states` from ``dem.nc`` as by the run itself
    (:mod:`drumpiv.dem.online`): the same sums in the same order, so the same bits.
    """
    band_margin = 8.0 * float(np.max(radius))
    X, Y = st["x_m"], st["y_m"]
    xs, z = surface_coordinates(X, Y, line.theta_rad, line.rotation, R)
    lay = np.floor(z / dz).astype(int)
    in_sigma = np.isfinite(xs) & (np.abs(xs) <= half_width) & (lay >= 0) & (lay < n_layers)
    idx = np.flatnonzero(in_sigma)
    if len(idx) == 0:
        return np.full(n_layers, np.nan)
    lay_i = lay[idx]
    vx, vz = velocity_to_surface(st["vx_m_s"][idx], st["vy_m_s"][idx], line.theta_rad,
                                 line.rotation)
    n_s = np.bincount(lay_i, minlength=n_layers)
    v_s = np.bincount(lay_i, weights=vx, minlength=n_layers)
    acc["v"] += v_s
    acc["v2"] += np.bincount(lay_i, weights=vx * vx, minlength=n_layers)
    acc["n"] += n_s
    with np.errstate(invalid="ignore", divide="ignore"):
        row = np.where(n_s > 0, v_s / n_s, np.nan)
    if "n_contacts" in st:
        acc["nc"] += np.bincount(lay_i, weights=st["n_contacts"][idx], minlength=n_layers)
        acc["n_nc"] += n_s
    # A grain's cell depends on its neighbours only: tessellate a band a few grains wider
    # than Sigma, not the whole drum (Qhull dominates the cost).
    finite = np.isfinite(X) & np.isfinite(Y) & (np.abs(xs) <= half_width + band_margin)
    pts = np.column_stack([X[finite], Y[finite]])
    sub = np.cumsum(finite) - 1
    normal = line.normal
    # The clip line is the surface lifted by the margin, or the tangent above a grain
    # that sticks out of it, so that no cell is cut inside its own grain.
    offsets = np.maximum(-line.c_m + clip_margin_m, pts @ normal + radius[finite])
    cells = clipped_voronoi_areas(
        pts, R, surface_normal=normal, surface_offset_m=offsets,
        indices=sub[idx], n_circle=n_circle,
    )[sub[idx]]
    has = np.isfinite(cells)
    if not has.any():
        return row
    e_x, e_z = surface_basis(line.theta_rad, line.rotation)
    Q = np.array([e_x, e_z])
    if all(k in st for k in ("M_xx", "M_xy", "M_yx", "M_yy")):
        M = np.stack([[st["M_xx"][idx], st["M_xy"][idx]],
                      [st["M_yx"][idx], st["M_yy"][idx]]])  # (2, 2, n)
        Ms = np.einsum("ai,ijn,bj->abn", Q, M, Q)
    else:
        Ms = np.zeros((2, 2, len(idx)))
    lh = lay_i[has]
    acc["V"] += np.bincount(lh, weights=areas[idx][has], minlength=n_layers)
    acc["Vv"] += np.bincount(lh, weights=cells[has], minlength=n_layers)
    acc["n_cell"] += np.bincount(lh, minlength=n_layers)
    acc["Mxx"] += np.bincount(lh, weights=Ms[0, 0][has], minlength=n_layers)
    acc["Mzz"] += np.bincount(lh, weights=Ms[1, 1][has], minlength=n_layers)
    acc["Mxz"] += np.bincount(lh, weights=0.5 * (Ms[0, 1] + Ms[1, 0])[has],
                              minlength=n_layers)
    # momentum sums for the kinetic stress (velocity fluctuations about the layer mean)
    m = mass[idx][has]
    ux, uz = vx[has], vz[has]
    for key, w in (("m", m), ("mvx", m * ux), ("mvz", m * uz), ("mvxx", m * ux * ux),
                   ("mvzz", m * uz * uz), ("mvxz", m * ux * uz)):
        acc[key] += np.bincount(lh, weights=w, minlength=n_layers)
    return row


def _profiles_table(acc, per_state, dz, n_layers):
    z = (np.arange(n_layers) + 0.5) * dz
    n = acc["n"]
    with np.errstate(invalid="ignore", divide="ignore"):
        Vv = np.where(acc["Vv"] > 0, acc["Vv"], np.nan)
        vx = acc["v"] / n
        var = np.maximum(acc["v2"] / n - vx**2, 0.0) * n / np.maximum(n - 1, 1)
        ns = np.sum(np.isfinite(per_state), axis=0)
        # Grains of one layer in one state move together, so the spread of the per-state
        # layer means, not of single grains, sets the standard error.
        sd_state = np.array([np.nanstd(per_state[:, k], ddof=1) if ns[k] > 1 else np.nan
                             for k in range(n_layers)])
        sem = sd_state / np.sqrt(ns)
        table = pd.DataFrame(
            {
                "z_m": z,
                "phi": acc["V"] / Vv,
                "vx_m_s": vx,
                "sigma_zz_N_m": -acc["Mzz"] / Vv,
                "sigma_xz_N_m": acc["Mxz"] / Vv,
                "sigma_xx_N_m": -acc["Mxx"] / Vv,
                "vx_std_m_s": np.sqrt(var),
                "vx_sem_m_s": sem,
                "n": n.astype(int),
                "n_states": ns.astype(int),
                "coordination": np.where(acc["n_nc"] > 0, acc["nc"] / acc["n_nc"], np.nan),
            }
        )
        # kinetic stress sum m v'v' / V (v' about the pooled layer mean): compressive positive
        # for the normal part, and the traction convention (-m v'_x v'_z / V) for the shear
        msum = np.where(acc["m"] > 0, acc["m"], np.nan)
        table["sigma_kin_zz_N_m"] = (acc["mvzz"] - acc["mvz"] ** 2 / msum) / Vv
        table["sigma_kin_xx_N_m"] = (acc["mvxx"] - acc["mvx"] ** 2 / msum) / Vv
        table["sigma_kin_xz_N_m"] = -(acc["mvxz"] - acc["mvx"] * acc["mvz"] / msum) / Vv
    return table[table["n"] > 0].reset_index(drop=True)


# --------------------------------------------------------------------------------------------
# Model check
# --------------------------------------------------------------------------------------------


def stress_model(z_m, phi, *, theta_rad, H_m, rho0_kg_m2, g_m_s2=9.81, d_m=None,
                 sigma_xx=None, sigma_zz=None):
    """Model stresses of Section II with a measured phi(z): eq:Pressure2, Eq_tau2, Eq:tau2_plus.

    Parameters
    ----------
    z_m, phi : array_like
        Heights above the wall and the measured packing fraction there.
    theta_rad, H_m : float
        Mean surface angle <theta> and bed height H.
    rho0_kg_m2 : float
        Grain material density (kg/m^2 in 2D, kg/m^3 in 3D).
    g_m_s2 : float
        Gravity.
    d_m : float, optional
        Grain diameter; needed with ``sigma_xx`` and ``sigma_zz`` for Eq:tau2_plus.
    sigma_xx, sigma_zz : array_like, optional
        Measured normal stresses for Appendix C's correction.

    Returns
    -------
    dict of arrays
        From :mod:`drumpiv.model.equations` with rho = rho0 phi(z):
        ``sigma_zz`` = rho0 phi g (H - z) cos<theta> (eq:Pressure2),
        ``sigma_xz`` = rho0 phi g (H^2 - z^2)/(2H) sin<theta> (Eq_tau2) and, when the measured
        stresses are given, ``sigma_xz_plus`` = Eq_tau2 + rho0 g d sqrt|sigma_xx^2 -
        sigma_zz^2| / sigma_zz (Eq:tau2_plus, whose added term is dimensionless in the
        normalised form tau/(rho0 g d), hence the factor rho0 g d here).
    """
    z = np.asarray(z_m, dtype=float)
    rho = rho0_kg_m2 * np.asarray(phi, dtype=float)
    out = {
        "sigma_zz": model.pressure(z, theta_rad=theta_rad, H_m=H_m, rho_kg_m3=rho,
                                   g_m_s2=g_m_s2),
        "sigma_xz": model.shear_stress(z, theta_rad=theta_rad, H_m=H_m, rho_kg_m3=rho,
                                       g_m_s2=g_m_s2),
    }
    if sigma_xx is not None and sigma_zz is not None and d_m is not None:
        out["sigma_xz_plus"] = rho0_kg_m2 * g_m_s2 * d_m * model.corrected_shear_stress_normalised(
            z, theta_rad=theta_rad, H_m=H_m, d_m=d_m, phi=np.asarray(phi, dtype=float),
            sigma_xx_Pa=sigma_xx, sigma_zz_Pa=sigma_zz)
    return out


def _rms_rel(meas, model, sel):
    m, p = np.asarray(meas)[sel], np.asarray(model)[sel]
    ok = np.isfinite(m) & np.isfinite(p)
    if ok.sum() == 0:
        return np.nan
    scale = np.max(np.abs(m[ok]))
    return float(np.sqrt(np.mean((m[ok] - p[ok]) ** 2)) / scale) if scale > 0 else np.nan


def stress_model_check(profiles: pd.DataFrame, *, theta_rad, H_m, rho0_kg_m2, d_m,
                       g_m_s2=9.81, z_range=(0.05, 0.92)):
    """Compare the measured sigma_zz, sigma_xz with eq:Pressure2, Eq_tau2 and Eq:tau2_plus.

    Parameters
    ----------
    profiles : pandas.DataFrame
        With ``z_m, phi, sigma_zz_N_m, sigma_xz_N_m, sigma_xx_N_m``.
    theta_rad, H_m, rho0_kg_m2, d_m, g_m_s2 : float
        See :func:`stress_model`.
    z_range : (float, float)
        The errors are taken over ``z_range[0] H <= z <= z_range[1] H`` (off the wall layers
        and the dilute top, the same band as the design's velocity bar).

    Returns
    -------
    model : pandas.DataFrame
        ``sigma_zz_model_N_m, sigma_xz_model_N_m, sigma_xz_plus_model_N_m`` per layer (NaN above
        H, where the model has no bed).
    errors : dict
        ``sigma_zz_rms_rel, sigma_xz_rms_rel, sigma_xz_plus_rms_rel``: RMS of (measured - model)
        over the band, divided by the largest |measured| value in it.
    """
    p = normalize_profile_columns(profiles)
    mod = stress_model(p["z_m"], p["phi"], theta_rad=theta_rad, H_m=H_m,
                       rho0_kg_m2=rho0_kg_m2, g_m_s2=g_m_s2, d_m=d_m,
                       sigma_xx=p["sigma_xx_N_m"], sigma_zz=p["sigma_zz_N_m"])
    z = p["z_m"].to_numpy()
    sel = (z >= z_range[0] * H_m) & (z <= z_range[1] * H_m)
    above = z > H_m  # the model has no bed there
    table = pd.DataFrame({
        "sigma_zz_model_N_m": np.where(above, np.nan, mod["sigma_zz"]),
        "sigma_xz_model_N_m": np.where(above, np.nan, mod["sigma_xz"]),
        "sigma_xz_plus_model_N_m": np.where(above, np.nan, mod["sigma_xz_plus"]),
    })
    errors = {
        "sigma_zz_rms_rel": _rms_rel(p["sigma_zz_N_m"], mod["sigma_zz"], sel),
        "sigma_xz_rms_rel": _rms_rel(p["sigma_xz_N_m"], mod["sigma_xz"], sel),
        "sigma_xz_plus_rms_rel": _rms_rel(p["sigma_xz_N_m"], mod["sigma_xz_plus"], sel),
    }
    return table, errors


# --------------------------------------------------------------------------------------------
# The whole analysis
# --------------------------------------------------------------------------------------------


@dataclass
class DemAnalysis:
    """Result of :func:`analyze_states`.

    Attributes
    ----------
    profiles : pandas.DataFrame
        One row per layer of Sigma: ``z_m, phi, vx_m_s, sigma_zz_N_m, sigma_xz_N_m`` first, then
        ``sigma_xx_N_m, vx_std_m_s, vx_sem_m_s, n, n_states, coordination``, the kinetic
        stresses ``sigma_kin_zz_N_m, sigma_kin_xx_N_m, sigma_kin_xz_N_m`` (left out of the
        stress, as the paper; here to check that they are small), ``vx_drum_m_s`` and the
        model columns. Stresses in N/m (2D; see the module notes).
    theta_series : pandas.DataFrame
        ``time_s, revolutions, theta_deg, H_m, c_m, averaged`` per saved state.
    summary : dict
        Scalars: ``theta_deg, theta_std_deg, phi_s, phi_bar, phi_c, z_s_m, z_c_m, H_m, R_m, d_m,
        omega_rad_s, eta, rotation, n_states_averaged``, ``theta_drift_deg_per_rev`` and
        ``theta_steady`` (the drift over the averaged revolutions is below the spread of
        theta, or 0.5 deg), ``kinetic_over_contact_zz``, the stress-model errors, the velocity
        fit, the settings.
    units : dict
        Units of the profile columns.
    """

    profiles: pd.DataFrame
    theta_series: pd.DataFrame
    summary: dict
    units: dict = field(default_factory=lambda: dict(PROFILE_UNITS))

    def to_xarray(self) -> xr.Dataset:
        """The profiles (dim ``z``) and theta(t) (dim ``time``) with units and the summary."""
        p = self.profiles.set_index("z_m")
        ds = xr.Dataset({k: ("z", p[k].to_numpy()) for k in p.columns},
                        coords={"z": ("z", p.index.to_numpy(), {"units": "m"})})
        for k in ds.data_vars:
            ds[k].attrs["units"] = self.units.get(k, "")
        ts = self.theta_series
        for k in ts.columns:
            if k == "time_s":
                continue
            col = ts[k].to_numpy()
            if col.dtype == bool:
                col = col.astype("int8")
            ds[f"series_{k}"] = ("time", col)
        ds = ds.assign_coords(time=("time", ts["time_s"].to_numpy(), {"units": "s"}))
        series_units = {"revolutions": "1", "theta_deg": "degree", "H_m": "m", "c_m": "m",
                        "averaged": "1"}
        for k, u in series_units.items():
            if f"series_{k}" in ds:
                ds[f"series_{k}"].attrs["units"] = u
        for k, v in self.summary.items():
            if isinstance(v, bool | np.bool_):
                ds.attrs[k] = int(v)
            elif isinstance(v, int | float | str | np.integer | np.floating):
                ds.attrs[k] = v
        ds.attrs["stress_units"] = "N m-1 (2D: force per unit length; Pa for a 1 m thick slab)"
        ds.attrs["stress_sign"] = ("sigma_zz, sigma_xx compressive positive; sigma_xz the "
                                   "downhill traction of the material above a layer")
        from drumpiv import cf

        ds["z"].attrs["long_name"] = "height above the drum wall along e_z in Sigma"
        ds["time"].attrs["long_name"] = "time since the drum started turning"
        for name in ds.data_vars:  # CF: every variable named in words (the column's own name)
            ds[name].attrs.setdefault("long_name", name.replace("_", " "))
        return cf.finish(ds, title="drumpiv DEM analysis: profiles in Sigma and theta(t)")


#: A DEM-mode fit is "ok" only if it explains the profile: R^2 at least this ...
FIT_MIN_R2 = 0.98
#: ... its RMSE at most this fraction of max|v_x| (the design's profile bar) ...
FIT_MAX_RMSE_FRAC = 0.05
#: ... no run of FIT_MAX_RUN_LAYERS consecutive layers or more where the model line leaves the
#: data by more than FIT_RUN_DEV_FRAC of max|v_x| (a good R^2 can hide a model that misses
#: the flowing layer's shape) ...
FIT_RUN_DEV_FRAC = 0.1
FIT_MAX_RUN_LAYERS = 3
# ... and no parameter at a bound of its search (a bound is where the optimiser stopped, not
# where the data put it).


def _longest_run(flags):
    """(length, start, stop) of the longest run of True in ``flags`` (stop inclusive)."""
    best, start = (0, -1, -1), None
    for i, f in enumerate(list(flags) + [False]):
        if f and start is None:
            start = i
        elif not f and start is not None:
            if i - start > best[0]:
                best = (i - start, start, i - 1)
            start = None
    return best


def fit_quality_problems(*, r2, rmse_m_s, vmax_m_s, at_bound, residuals_m_s=None, z_m=None,
                         H_m=None) -> list[str]:
    """Why a fit does not explain its profile, in words (empty when it does).

    Parameters
    ----------
    r2 : float
        Coefficient of determination of the velocity fit.
    rmse_m_s, vmax_m_s : float
        RMS residual and the largest measured |v_x| over the fitted range, m/s.
    at_bound : list of str
        Parameters that ended at a bound of the search.
    residuals_m_s, z_m : array_like, optional
        model - data on the fitted layers (sorted by z) and their heights: a run of at least
        ``FIT_MAX_RUN_LAYERS`` consecutive layers with |model - data| > ``FIT_RUN_DEV_FRAC``
        max|v_x| is a model line that leaves the data.
    H_m : float, optional
        Bed height, to say where (z/H) the line leaves the data.
    """
    out = []
    if r2 is None or not np.isfinite(r2) or r2 < FIT_MIN_R2:
        out.append(f"R^2 = {r2:.3g} < {FIT_MIN_R2:g}" if r2 is not None and np.isfinite(r2)
                   else "R^2 undefined")
    if rmse_m_s is not None and vmax_m_s > 0 and rmse_m_s > FIT_MAX_RMSE_FRAC * vmax_m_s:
        out.append(f"RMSE {100 * rmse_m_s / vmax_m_s:.1f} % of max|v_x| "
                   f"> {100 * FIT_MAX_RMSE_FRAC:g} %")
    if residuals_m_s is not None and vmax_m_s > 0:
        res = np.asarray(residuals_m_s, dtype=float)
        n_run, i0, i1 = _longest_run(np.abs(res) > FIT_RUN_DEV_FRAC * vmax_m_s)
        if n_run >= FIT_MAX_RUN_LAYERS:
            where = ""
            if z_m is not None:
                z = np.asarray(z_m, dtype=float)
                scale, unit = (H_m, " H") if H_m else (1.0, " m")
                where = f" (z = {z[i0] / scale:.3g}-{z[i1] / scale:.3g}{unit})"
            out.append(f"the model leaves the data over {n_run} consecutive layers{where} by "
                       f"more than {100 * FIT_RUN_DEV_FRAC:g} % of max|v_x|")
    if at_bound:
        out.append(f"at a bound of the search: {', '.join(at_bound)}")
    return out


def fit_velocity_dem_mode(profiles: pd.DataFrame, *, z_s_m, theta_rad, H_m, R_m, d_m,
                          omega_rad_s, k=None, xi=None, g_m_s2=9.81, packing=None):
    """The DEM-mode fit of Section III on a DEM profile, through drumpiv.model.fit.fit_dem_mode.

    z_s is fixed (from phi(z)); xi and lambda are fitted together on v_x(z) (eq:shear_rate)
    and on the fluidity, F(phi(z)) ~ f(z) (eq:Fphi against eq:orig_f), the latter on the
    liquid zone z_s <= z <= z_c of the three-zone phi fit only (fit_dem_mode's default).

    Parameters
    ----------
    profiles : pandas.DataFrame
        ``z_m, vx_m_s, phi`` and optionally ``vx_sem_m_s`` (used as weights); layers with
        ``z <= H`` are fitted.
    z_s_m, theta_rad, H_m, R_m, d_m, omega_rad_s, g_m_s2 : float
        z_s from phi(z), the mean angle, geometry and drum speed.
    k : float, optional
        The model's k. None fits it too (one run pins k only loosely; the paper fits k = 10
        over all its simulations at once: pass that k here, e.g. from
        :func:`drumpiv.model.fit.fit_global_k_dem`).
    xi : float, optional
        Fix xi (the paper's xi = 2); None fits it with lambda.
    packing : drumpiv.model.fit.PackingFit, optional
        The piecewise fit of phi(z) that gave z_s (phi_s and phi_0 are read from it).

    Returns
    -------
    summary : dict
        ``vx_fit_status`` ("ok"; "poor: ..." naming each test of :func:`fit_quality_problems`
        that failed: R^2, RMSE, a run of layers where the model leaves the data, a parameter
        at a bound; or why no fit was made) and the fit's ``vx_fit_*`` values (k, xi,
        lambda_m, z0_m, l_m, lambda_over_H, z0_over_H, rmse_m_s, rmse_fluidity, ...).
    columns : dict of arrays
        ``vx_model_m_s`` (eq:shear_rate integrated, NaN above H), ``f_model`` (eq:orig_f) and
        ``F_phi`` (eq:Fphi with the measured phi) on every layer.
    """
    try:
        from drumpiv.model.fit import fit_dem_mode  # noqa: PLC0415  (issue 2, may land later)
    except ImportError:
        return {"vx_fit_status": "drumpiv.model.fit.fit_dem_mode not available"}, {}
    p = profiles
    z_all = p["z_m"].to_numpy()
    sel = (z_all <= H_m) & np.isfinite(p["vx_m_s"].to_numpy()) & np.isfinite(p["phi"].to_numpy())
    sem = p["vx_sem_m_s"].to_numpy() if "vx_sem_m_s" in p else None
    if sem is not None:
        sel &= np.isfinite(sem) & (sem > 0)
    if not np.isfinite(z_s_m):
        return {"vx_fit_status": "no z_s from phi(z)"}, {}
    args = dict(z_s_m=z_s_m, theta_rad=theta_rad, H_m=H_m, R_m=R_m, d_m=d_m,
                omega_rad_s=omega_rad_s, g_m_s2=g_m_s2,
                sem_m_s=None if sem is None else sem[sel])
    z, v, ph = z_all[sel], p["vx_m_s"].to_numpy()[sel], p["phi"].to_numpy()[sel]
    try:
        best = fit_dem_mode(z, v, ph, k=None if k is None else float(k),
                            xi=None if xi is None else float(xi), packing=packing, **args)
    except Exception as exc:  # a failed fit must not lose the measured profiles
        return {"vx_fit_status": f"failed: {exc}"}, {}
    d = best.to_dict()
    vmax = float(np.max(np.abs(v))) if len(v) else float("nan")
    order = np.argsort(z)
    vfit = model.velocity_profile(
        z[order], theta_rad=theta_rad, H_m=H_m, R_m=R_m, d_m=d_m, omega_rad_s=omega_rad_s,
        k=best.k, xi=best.xi, z_s_m=best.z_s_m, lambda_m=best.lambda_m, g_m_s2=g_m_s2)
    problems = fit_quality_problems(r2=d.get("r2"), rmse_m_s=d.get("rmse_m_s"), vmax_m_s=vmax,
                                    at_bound=d.get("at_bound_params") or [],
                                    residuals_m_s=vfit - v[order], z_m=z[order], H_m=H_m)
    out = {"vx_fit_status": "ok" if not problems else "poor: " + "; ".join(problems),
           "vx_fit_k_source": "given" if k is not None else "fitted",
           "vx_fit_rmse_over_vmax": d.get("rmse_m_s", np.nan) / vmax if vmax > 0 else np.nan,
           "vx_fit_at_bound": list(d.get("at_bound_params") or [])}
    for key in ("k", "xi", "z_s_m", "lambda_m", "z0_m", "l_m", "lambda_over_H", "z0_over_H",
                "rmse_m_s", "rmse_fluidity", "r2", "xi_err", "lambda_err_m", "phi_0"):
        if key in d:
            out[f"vx_fit_{key}"] = d[key]
    inside = (z_all >= 0) & (z_all <= H_m)
    vmod = np.full(len(z_all), np.nan)
    vmod[inside] = model.velocity_profile(
        z_all[inside], theta_rad=theta_rad, H_m=H_m, R_m=R_m, d_m=d_m,
        omega_rad_s=omega_rad_s, k=best.k, xi=best.xi, z_s_m=best.z_s_m,
        lambda_m=best.lambda_m, g_m_s2=g_m_s2)
    fl = best.fluidity_check(z_all, p["phi"].to_numpy())
    cols = {"vx_model_m_s": vmod, "f_model": fl["f"].to_numpy(),
            "F_phi": fl["F_phi"].to_numpy()}
    return out, cols


def analyze_states(
    ds: xr.Dataset,
    *,
    slice_width_r: float = 40.0,
    layer_r: float = 1.5,
    t_start_s: float | None = None,
    rotation: str | None = None,
    k: float | None = None,
    sample_spacing_r: float = 0.5,
    chord_fraction: float = SURFACE_CHORD_FRACTION,
    clip_margin_r: float = 1.0,
    wall_exclusion_d: float = 2.0,
    stress_z_range: tuple[float, float] = (0.05, 0.92),
    fit_velocity: bool = True,
    n_circle: int = 720,
) -> DemAnalysis:
    """Analyse DEM drum states as the paper's Section III.

    Parameters
    ----------
    ds : xarray.Dataset
        States in the ``dem.nc`` format (dims ``time, grain``; drum frame, Y up).
    slice_width_r : float
        Width of Sigma in mean grain radii r (the paper: 40 r).
    layer_r : float
        Layer thickness in r (the paper: 1.5 r).
    t_start_s : float, optional
        Average the states from this time on; default from one revolution on
        (:func:`averaging_mask`).
    rotation : {"cw", "ccw"}, optional
        Force the sense; default the states' attribute, else the tilt.
    k : float, optional
        The model's k for the DEM-mode velocity fit; None lets
        :func:`drumpiv.model.fit.fit_dem_mode`
        fit it (the paper finds k = 10 over its whole set of simulations).
    sample_spacing_r, chord_fraction : float
        Free-surface detection (:func:`fit_surface_line`).
    clip_margin_r : float
        Voronoi cells are clipped to the surface line (the envelope of the grain tops) lifted
        by this many r (or by the tangent above a grain's top where it sticks out more):
        a surface grain keeps some room above its top, as in the bulk, and no cell is cut
        inside its own grain.
    wall_exclusion_d : float
        The phi(z) fit ignores the layers within this many diameters of the wall, where phi
        "diverges" (paper, Fig. packing_fraction), counted from the highest point of the wall
        across Sigma, ``R - sqrt(R^2 - w^2/4)`` (and at most 0.3 H).
    stress_z_range : (float, float)
        Band of z/H for the stress-model errors.
    fit_velocity : bool
        Run the DEM-mode velocity fit.
    n_circle : int
        Sides of the polygon standing for the drum circle in the Voronoi clip.

    Returns
    -------
    DemAnalysis
    """
    _check_states(ds)
    if slice_width_r <= 0 or layer_r <= 0:
        raise InputError("slice_width_r and layer_r must be > 0")
    R = float(ds.attrs["R_m"])
    r_mean = _r_mean(ds)
    series = surface_series(ds, rotation=rotation, sample_spacing_r=sample_spacing_r,
                            chord_fraction=chord_fraction)
    rot = str(series["rotation"].iloc[0])
    mask, rule = averaging_mask(series["revolutions"], series["time_s"], t_start_s)
    lines = [_line_to_surface(s, b, R, rot) for s, b in
             zip(series["slope"], series["intercept_m"], strict=True)]
    dz = layer_r * r_mean
    n_layers = _n_layers(R, dz)
    areas = grain_areas(ds)
    acc, per_state = _accumulate(
        ds, mask, lines, R=R, half_width=0.5 * slice_width_r * r_mean, dz=dz,
        n_layers=n_layers, areas=areas, radius=_radii(ds)[0], mass=_masses(ds, areas),
        clip_margin_m=clip_margin_r * r_mean,
        n_circle=n_circle,
    )
    return _analysis_of_sums(
        series, mask, rule, acc, per_state, R_m=R, r_mean_m=r_mean,
        g_m_s2=float(ds.attrs.get("g_m_s2", 9.81)),
        omega_rad_s=float(ds.attrs.get("omega_rad_s", np.nan)),
        eta=float(ds.attrs.get("eta", np.nan)), n_grains=int(ds.sizes.get("grain", 0)),
        n_states=int(ds.sizes["time"]), rho0_kg_m2=_grain_density(ds, areas),
        slice_width_r=slice_width_r, layer_r=layer_r, k=k, wall_exclusion_d=wall_exclusion_d,
        stress_z_range=stress_z_range, fit_velocity=fit_velocity)


def _n_layers(R_m, dz_m):
    """Layers of Sigma: from the wall up through the whole drum (a few above the bed)."""
    return int(np.ceil(2.0 * R_m / dz_m)) + 1


def _analysis_of_sums(series, mask, rule, acc, per_state, *, R_m, r_mean_m, g_m_s2,
                      omega_rad_s, eta, n_grains, n_states, rho0_kg_m2, slice_width_r,
                      layer_r, k, wall_exclusion_d, stress_z_range, fit_velocity):
    """The :class:`DemAnalysis` of the per-state surface ``series`` and the per-layer sums.

    Everything :func:`analyze_states` does after its pass over the states: the profiles, the
    phi fit, the stress model, the summary, the velocity fit. ``series`` is the
    :func:`surface_series` table, ``mask`` and ``rule`` its :func:`averaging_mask`, ``acc``
    and ``per_state`` the sums of :func:`_accumulate` over the masked states. The run's own
    analysis (:mod:`drumpiv.dem.online`) ends here too, from sums it kept as it went.
    """
    R, r_mean, g, omega, rho0 = R_m, r_mean_m, g_m_s2, omega_rad_s, rho0_kg_m2
    d = 2.0 * r_mean
    rot = str(series["rotation"].iloc[0])
    dz = layer_r * r_mean
    n_layers = _n_layers(R, dz)
    prof = _profiles_table(acc, per_state, dz, n_layers)
    th = series["theta_deg"].to_numpy()[mask]
    theta_rad = math.radians(float(np.mean(th)))
    H = float(series["H_m"].to_numpy()[mask].mean())
    prof["vx_drum_m_s"] = model.drum_velocity(prof["z_m"].to_numpy(), omega, R)

    # The wall rises across Sigma to R - sqrt(R^2 - w^2/4) at its edges (5.4 r in a drum of
    # 40 r): the wall-affected layers reach that much higher.
    half_w = min(0.5 * slice_width_r * r_mean, R)
    wall_rise = R - math.sqrt(R * R - half_w * half_w)
    # (never more than 0.3 H: in a drum narrower than Sigma the whole wall is in it)
    z_min = min(wall_rise + wall_exclusion_d * d, 0.3 * H)
    phi_fit = _phi_fit(prof, z_min_m=z_min, z_max_m=H)
    model_cols, errors = stress_model_check(prof, theta_rad=theta_rad, H_m=H,
                                            rho0_kg_m2=rho0, d_m=d, g_m_s2=g,
                                            z_range=stress_z_range)
    prof = pd.concat([prof, model_cols], axis=1)

    rev = series["revolutions"].to_numpy()[mask]
    drift = float(np.polyfit(rev, th, 1)[0]) if np.ptp(rev) > 0 and len(th) > 2 else np.nan
    summary = {
        "theta_deg": float(np.mean(th)),
        "theta_std_deg": float(np.std(th, ddof=1)) if len(th) > 1 else 0.0,
        "theta_drift_deg_per_rev": drift,
        "phi_s": phi_fit["phi_s"],
        "phi_bar": phi_fit["phi_bar"],
        "phi_c": phi_fit["phi_c"],
        "z_s_m": phi_fit["z_s_m"],
        "z_c_m": phi_fit["z_c_m"],
        "phi_fit_source": phi_fit["source"],
        # the layers the phi fit left to the wall and to the divergence (not modelled)
        "phi_fit_z_top_m": _packing_attr(phi_fit, "z_top_m"),
        "phi_fit_n_top_excluded": _packing_attr(phi_fit, "n_top_excluded"),
        "phi_fit_n_wall_excluded": _packing_attr(phi_fit, "n_wall_excluded"),
        "H_m": H,
        "H_std_m": float(np.std(series["H_m"].to_numpy()[mask])),
        "R_m": R,
        "d_m": d,
        "r_mean_m": r_mean,
        "omega_rad_s": omega,
        "eta": eta,
        "rotation": rot,
        "n_grains": n_grains,
        "n_states": n_states,
        "n_states_averaged": int(mask.sum()),
        "averaging": rule,
        "t_start_s": float(series["time_s"].to_numpy()[mask].min()),
        "revolutions_averaged": float(np.ptp(rev)) if len(rev) else 0.0,
        "rho0_kg_m2": rho0,
        "g_m_s2": g,
        "slice_width_r": slice_width_r,
        "layer_r": layer_r,
        "stress_units": "N m-1",
        "theta_steady": bool(np.isfinite(drift) and abs(drift) * float(np.ptp(rev))
                             <= max(float(np.std(th)), 0.5)),
        "kinetic_over_contact_zz": _kinetic_ratio(prof, H, stress_z_range),
        **errors,
    }
    if fit_velocity:
        vfit, cols = fit_velocity_dem_mode(
            prof, z_s_m=phi_fit["z_s_m"], theta_rad=theta_rad, H_m=H, R_m=R, d_m=d,
            omega_rad_s=omega, k=k, g_m_s2=g, packing=phi_fit.get("packing"))
        summary.update(vfit)
        for name, col in cols.items():
            prof[name] = col
    series = series.drop(columns=["slope", "intercept_m", "rotation"]).assign(averaged=mask)
    return DemAnalysis(profiles=prof, theta_series=series, summary=summary)


def _kinetic_ratio(prof, H, z_range):
    """Largest kinetic sigma_zz over the largest contact sigma_zz in the band of the check."""
    z = prof["z_m"].to_numpy()
    band = (z >= z_range[0] * H) & (z <= z_range[1] * H)
    kin = np.abs(prof["sigma_kin_zz_N_m"].to_numpy()[band])
    con = np.abs(prof["sigma_zz_N_m"].to_numpy()[band])
    if not (np.isfinite(kin).any() and np.isfinite(con).any()) or np.nanmax(con) == 0:
        return np.nan
    return float(np.nanmax(kin) / np.nanmax(con))


def _masses(ds, areas):
    if "mass_kg" in ds:
        return np.asarray(ds["mass_kg"].values, dtype=float)
    return areas * float(ds.attrs.get("density_kg_m2", np.nan))


def _grain_density(ds, areas):
    if "density_kg_m2" in ds.attrs:
        return float(ds.attrs["density_kg_m2"])
    if "mass_kg" in ds:
        return float(np.sum(ds["mass_kg"].values) / np.sum(areas))
    raise InputError("the states need density_kg_m2 or mass_kg for the stress model")


def _packing_attr(phi_fit, name):
    pf = phi_fit.get("packing")
    return getattr(pf, name) if pf is not None else np.nan


def _phi_fit(prof, *, z_min_m, z_max_m):
    """z_s, phi_s, ... of the profile by the three-zone fit, weighted by the grains per layer.

    The weights matter: the top layers hold few grains (their phi is noisy), and unweighted
    they weighed as much as the deep ones.
    """
    out = fit_phi_piecewise(prof["z_m"], prof["phi"], z_min_m=z_min_m, z_max_m=z_max_m,
                            weights=prof["n"])
    out["source"] = "drumpiv.model.fit.fit_packing_fraction (three zones, weighted by n)"
    return out


def gather_sweep(analyses) -> pd.DataFrame:
    """One row per run of a sweep: the scalar summary of each :class:`DemAnalysis`.

    Parameters
    ----------
    analyses : iterable of DemAnalysis or dict
        Results (or their ``summary`` dicts, e.g. read back from ``summary.json``).

    Returns
    -------
    pandas.DataFrame
        Sorted by ``eta`` then ``omega_rad_s``, with ``omega_rpm`` added.
    """
    rows = []
    for a in analyses:
        s = a.summary if isinstance(a, DemAnalysis) else dict(a)
        rows.append({k: v for k, v in s.items() if np.isscalar(v) or v is None})
    if not rows:
        return pd.DataFrame(columns=["eta", "omega_rpm", "theta_deg", "phi_s"])
    df = pd.DataFrame(rows)
    if "omega_rad_s" in df:
        df.insert(1 if "eta" in df else 0, "omega_rpm", rad_s_to_rpm(df["omega_rad_s"]))
    keys = [k for k in ("eta", "omega_rad_s") if k in df]
    return df.sort_values(keys).reset_index(drop=True) if keys else df


def dem_run_data(summary: dict, profiles: pd.DataFrame, *, label: str = "",
                 wall_exclusion_d: float = 2.0):
    """One run's :class:`drumpiv.model.fit.DemRunData` from its ``summary.json`` and profiles.

    The three-zone phi fit is made again from the profiles (weighted by the grains per layer,
    over the range :func:`analyze_states` uses: above the wall's highest point across Sigma
    plus ``wall_exclusion_d`` d, up to H), so a summary written before the PackingFit was kept
    still gives z_s, z_c and the fluidity layers. Needs ``H_m, R_m, d_m, omega_rad_s,
    theta_deg`` in the summary (``r_mean_m, slice_width_r`` for the wall cut, else d/2 and
    40) and ``z_m, vx_m_s, phi, n`` (``vx_sem_m_s`` if there) in the profiles.
    """
    from drumpiv.model.fit import DemRunData  # noqa: PLC0415  (scipy: lazy)

    s = summary
    H, R, d = float(s["H_m"]), float(s["R_m"]), float(s["d_m"])
    p = normalize_profile_columns(profiles)
    z = p["z_m"].to_numpy(float)
    sel = (z > 0) & (z <= H) & np.isfinite(p["vx_m_s"].to_numpy(float)) \
        & np.isfinite(p["phi"].to_numpy(float))
    sem = p["vx_sem_m_s"].to_numpy(float) if "vx_sem_m_s" in p else None
    if sem is not None and not np.all(np.isfinite(sem[sel]) & (sem[sel] > 0)):
        sem = None  # one layer without a standard error: equal weights for all (as the fit)
    half_w = min(0.5 * float(s.get("slice_width_r", 40.0)) * float(s.get("r_mean_m", d / 2)), R)
    z_min = min(R - math.sqrt(R * R - half_w * half_w) + wall_exclusion_d * d, 0.3 * H)
    w = p["n"].to_numpy(float) if "n" in p else None
    ph = fit_phi_piecewise(z, p["phi"].to_numpy(float), z_min_m=z_min, z_max_m=H, weights=w)
    if ph["packing"] is None:
        raise InputError(f"run {label or '?'}: no three-zone phi(z) (no z_s)")
    return DemRunData(
        z_m=z[sel], vx_m_s=p["vx_m_s"].to_numpy(float)[sel], phi=p["phi"].to_numpy(float)[sel],
        z_s_m=float(ph["z_s_m"]), theta_rad=math.radians(float(s["theta_deg"])), H_m=H, R_m=R,
        d_m=d, omega_rad_s=float(s["omega_rad_s"]),
        sem_m_s=None if sem is None else sem[sel], packing=ph["packing"], label=label)


def fit_sweep_k(runs, *, xi_fixed: float = 2.0, k_grid=None, confidence: float = 0.95):
    """One k for all the runs of a sweep, the paper's Section III: k first, then xi and lambda.

    Parameters
    ----------
    runs : iterable of DemAnalysis or (label, summary, profiles)
        The runs (a :class:`DemAnalysis`, or a summary dict with its profiles table as read
        back from ``summary.json`` and ``profiles.csv``).
    xi_fixed : float
        The xi of the paper's procedure (2); k is also fitted with xi free per run, to check
        that the runs give xi near it.
    k_grid, confidence
        As in :func:`drumpiv.model.fit.fit_global_k_dem`.

    Returns
    -------
    table : pandas.DataFrame
        One row per run: ``run, k, k_lo, k_hi`` (one k over all runs, xi = ``xi_fixed``),
        ``lambda_over_H, z0_over_H, z_s_over_H, rmse_m_s, rmse_fluidity, n_fluidity`` at
        that k and xi, then ``k_xi_free, xi, xi_err, lambda_over_H_xi_free,
        z0_over_H_xi_free`` from the fit with xi free per run.
    fits : dict
        ``{"xi_fixed": DemGlobalKFit, "xi_free": DemGlobalKFit}``.

    Notes
    -----
    Through :func:`drumpiv.model.fit.fit_global_k_dem` with its defaults: eq:shear_rate on
    v_x(z) and eq:Fphi against eq:orig_f on z_s <= z <= z_c of each run's phi(z), z_s fixed
    from phi(z) (:func:`dem_run_data`).
    """
    from drumpiv.model.fit import fit_global_k_dem  # noqa: PLC0415  (scipy: lazy)

    data = []
    for r in runs:
        if isinstance(r, DemAnalysis):
            s = r.summary
            label = str(s.get("run", f"eta{s.get('eta')}_rpm{rad_s_to_rpm(s['omega_rad_s']):g}"))
            data.append(dem_run_data(s, r.profiles, label=label))
        else:
            label, s, prof = r
            data.append(dem_run_data(s, prof, label=label))
    if not data:
        raise InputError("fit_sweep_k needs at least one run")
    kw = dict(k_grid=k_grid, confidence=confidence)
    fixed = fit_global_k_dem(data, xi=xi_fixed, **kw)
    free = fit_global_k_dem(data, xi=None, **kw)
    rows = []
    for dr, f, g in zip(data, fixed.fits, free.fits, strict=True):
        rows.append({
            "run": dr.label, "k": fixed.k, "k_lo": fixed.k_ci[0], "k_hi": fixed.k_ci[1],
            "xi_fixed": xi_fixed, "lambda_over_H": f.lambda_over_H, "z0_over_H": f.z0_over_H,
            "z_s_over_H": f.z_s_m / dr.H_m, "rmse_m_s": f.rmse_m_s,
            "rmse_fluidity": f.rmse_fluidity, "n_fluidity": f.n_fluidity,
            "k_xi_free": free.k, "k_lo_xi_free": free.k_ci[0], "k_hi_xi_free": free.k_ci[1],
            "xi": g.xi, "xi_err": g.xi_err, "lambda_over_H_xi_free": g.lambda_over_H,
            "z0_over_H_xi_free": g.z0_over_H,
        })
    return pd.DataFrame(rows), {"xi_fixed": fixed, "xi_free": free}
