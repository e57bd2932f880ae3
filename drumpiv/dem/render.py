"""DEM states drawn as a camera sees them, with the truth of the rendered frames.

:func:`render_video` turns the saved states of a DEM run (``dem.nc``, see
:mod:`drumpiv.dem.states`) into a lab-like grey video -- dark drum interior, a rim ring, the
grains as their real shapes (disks, or crosses of two capsules at their orientation), lit and
shaded, with per-grain reflectance, uneven lighting, optical blur, sensor noise and real mp4
compression -- and writes ``truth.json`` beside it: the free-surface angle and bed height of the
rendered frames and the true v_x(z) in the slice Sigma, from the grains' own velocities, binned
exactly as :func:`drumpiv.pipeline.run.analyze` bins its PIV vectors.

One streaming pass: each frame's state is read from the netCDF file (lazily, one time step, or
the two that bracket it), drawn, finished, handed to the video writer and added to the truth
accumulator; nothing holds more than two states and one frame.

Time
----
:func:`render_run` (what ``drumpiv render`` runs) films by default the part of the run the DEM
analysis averages, after the spin-up (:func:`film_start`: ``t_start_s`` of the run's
``summary.json``, else the analysis' own rule); ``start_s = 0`` films everything.
Frame ``k`` shows the run at ``t_k = t_start + k / fps``. When ``t_k`` falls on saved states
(the video's fps equals the save rate, or divides it) the saved states are drawn as they are
(``frame_source = "saved states"``); otherwise positions, orientations and velocities are
interpolated linearly between the two saved states around ``t_k``
(``frame_source = "linear interpolation"``). Either way consecutive frames are the run at
``1/fps`` apart, so the displacements between frames are the DEM's.

Truth
-----
Per rendered frame, the free surface is the DEM analysis' line through the grains' upper
envelope (:func:`drumpiv.dem.analysis.fit_surface_line`, exact tops of crosses), fitted over
the central part of the chord that ``analyze``'s surface detection fits (80 %); that frame's
surface frame (:func:`drumpiv.camera.drum_frame.surface_coordinates`) places every grain centre at
``(x_s, z)``; grains with ``|x_s| <= w/2`` (``w`` = ``slice_width_d`` d, d = 2 r_mean) add their
``v_x`` (:func:`drumpiv.camera.drum_frame.velocity_to_surface`) to the bin ``floor(z / (bin_d
d))``, the
bins of ``analyze`` (edges from the wall, ``0, b, 2b, ...``). The standard error of a bin is that
of its per-frame means by batch means over contiguous blocks of frames (consecutive frames are
strongly correlated, so the spread of single frames would understate it).

Beside the video
----------------
``truth.json`` (the truth of the filmed frames only), ``<video stem>.toml`` (the camera's exact
calibration, :func:`drumpiv.synthetic.drawing.write_exact_calibration`) and, in ``truth.json``,
``analyze_command``: the ``drumpiv analyze`` line that measures the video against this truth
(the calibration, d = 2 r_mean, Omega), so no number is copied by hand.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import numba
import numpy as np
import xarray as xr

from drumpiv.camera.drum_frame import (
    ROTATIONS,
    SURFACE_CHORD_FRACTION,
    DrumFrame,
    surface_coordinates,
    velocity_to_surface,
)
from drumpiv.errors import InputError
from drumpiv.synthetic.drawing import HALF_VECTOR, LIGHT, VIDEO_SUFFIXES, shade
from drumpiv.units import rad_s_to_rpm

__all__ = [
    "RenderSettings",
    "FramePlan",
    "REQUIRED_VARIABLES",
    "open_run",
    "check_states",
    "plan_frames",
    "state_at",
    "camera_for",
    "draw_grains",
    "grain_looks",
    "SliceTruth",
    "iter_rendered_frames",
    "render_video",
    "FilmStart",
    "film_start",
    "render_run",
    "film_message",
]

#: Variables a ``dem.nc`` must hold to be rendered.
REQUIRED_VARIABLES = ("x_m", "y_m", "angle_rad", "vx_m_s", "vy_m_s", "radius_m", "r0_m")
#: Attributes it must carry.
REQUIRED_ATTRS = ("R_m", "omega_rad_s", "rotation")

# Light from the upper left and slightly in front (the same light as drumpiv.synthetic.synth), in
# the
# drum frame (Y up) with z towards the camera.
_LIGHT = LIGHT
_HALF = HALF_VECTOR
_MARK_DEPTH = 0.25  # the darker spot each grain carries, so that a disk's rotation shows


@dataclass(frozen=True)
class RenderSettings:
    """How a DEM run is filmed.

    Parameters
    ----------
    width, height : int
        Image size, px.
    fps : float, optional
        Frame rate of the video; default the save rate of the states.
    px_per_m : float, optional
        Scale; default the drum's inner diameter fills 88 % of the smaller image side.
    center_px : (float, float), optional
        Drum centre in the image ``(x, y)``; default the image centre.
    noise : float
        Sensor noise sigma, fraction of full scale.
    blur_px : float
        Optical blur, Gaussian sigma in px.
    lighting : float
        Relative brightness drop across the image from the lamp side (0: even light).
    rim : {"lit", "dark"}
        A bright rim ring on a dark housing, or a dark ring on a lighter one.
    seed : int
        Seed of the grains' looks and of the noise (the video is reproducible).
    start_s, duration_s : float, optional
        Time range of the run filmed (``time_s`` of the states); default all of it.
    slice_width_d : float
        Width of Sigma for the truth profile, in grain diameters d = 2 r_mean (as ``analyze``).
    bin_d : float
        Height of the truth profile's z bins, in d (as ``analyze``).
    surface_chord_fraction : float
        Central fraction of the surface chord the truth's line is fitted on; default
        :data:`drumpiv.camera.drum_frame.SURFACE_CHORD_FRACTION`, the one definition that
        ``analyze``
        (:func:`drumpiv.surface.detect.detect_surface`) and the DEM analysis use too.
    codec : str, optional
        FourCC of the video; default 'mp4v' for .mp4 (see
        :func:`drumpiv.synthetic.drawing.write_frames`).
    """

    width: int = 640
    height: int = 480
    fps: float | None = None
    px_per_m: float | None = None
    center_px: tuple[float, float] | None = None
    noise: float = 0.02
    blur_px: float = 0.7
    lighting: float = 0.12
    rim: str = "lit"
    seed: int = 0
    start_s: float | None = None
    duration_s: float | None = None
    slice_width_d: float = 6.0
    bin_d: float = 0.5
    surface_chord_fraction: float = SURFACE_CHORD_FRACTION
    codec: str | None = None

    def __post_init__(self):
        problems = []
        if not (int(self.width) >= 32 and int(self.height) >= 32):
            problems.append(f"image size must be at least 32x32 px, got {self.width}x{self.height}")
        if self.fps is not None and not (math.isfinite(self.fps) and self.fps > 0):
            problems.append(f"fps must be > 0, got {self.fps}")
        if self.px_per_m is not None and not (math.isfinite(self.px_per_m) and self.px_per_m > 0):
            problems.append(f"pixel scale must be > 0 px/m, got {self.px_per_m}")
        if not (self.noise >= 0 and self.blur_px >= 0 and 0 <= self.lighting < 1):
            problems.append("noise and blur must be >= 0 and lighting in [0, 1)")
        if self.rim not in ("lit", "dark"):
            problems.append(f"rim must be lit or dark, got {self.rim!r}")
        if self.duration_s is not None and not self.duration_s > 0:
            problems.append(f"duration must be > 0 s, got {self.duration_s}")
        if not 0.1 <= self.surface_chord_fraction <= 1.0:
            problems.append("the surface chord fraction must be in [0.1, 1]")
        if not (self.slice_width_d > 0 and self.bin_d > 0):
            problems.append("slice width and bin height must be > 0 grain diameters")
        if problems:
            raise InputError("; ".join(problems))


# --------------------------------------------------------------------------------------------
# Reading the run
# --------------------------------------------------------------------------------------------


def check_states(ds: xr.Dataset, source: str = "the states") -> None:
    """Refuse a dataset that is not a DEM run in the ``dem.nc`` format (InputError, says why)."""
    missing = [v for v in REQUIRED_VARIABLES if v not in ds.variables]
    if "time_s" not in ds.variables:
        missing.append("time_s")
    missing += [f"attrs['{a}']" for a in REQUIRED_ATTRS if a not in ds.attrs]
    if missing:
        raise InputError(f"{source} is not a DEM run: missing {', '.join(missing)}")
    for v in ("x_m", "y_m", "angle_rad", "vx_m_s", "vy_m_s"):
        if ds[v].dims != ("time", "grain"):
            raise InputError(f"{source}: {v} has dims {ds[v].dims}, expected ('time', 'grain')")
    if ds.sizes.get("time", 0) < 1 or ds.sizes.get("grain", 0) < 1:
        raise InputError(f"{source} holds no saved state or no grain")
    if ds.attrs["rotation"] not in ROTATIONS:
        raise InputError(
            f"{source}: rotation must be one of {ROTATIONS}, got {ds.attrs['rotation']!r}"
        )
    t = np.asarray(ds["time_s"].values, dtype=float)
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise InputError(f"{source}: time_s must increase strictly")


def open_run(run_dir: str | os.PathLike) -> xr.Dataset:
    """Open the states of a DEM run lazily (``RUN_DIR/dem.nc``, or a ``.nc`` file).

    Returns
    -------
    xarray.Dataset
        Checked by :func:`check_states`; data are read from disk only when indexed. The caller
        closes it.

    Raises
    ------
    InputError
        No such directory, no ``dem.nc``, an unreadable file, or not the DEM format.
    """
    p = Path(run_dir)
    if not p.exists():
        raise InputError(f"{p}: no such run directory")
    path = p / "dem.nc" if p.is_dir() else p
    if not path.is_file():
        raise InputError(
            f"{p} is not a DEM run: it holds no dem.nc (make one with drumpiv simulate)"
        )
    try:
        ds = xr.open_dataset(path, engine="h5netcdf")
    except Exception as exc:  # any reader failure is a bad input file
        raise InputError(f"{path} cannot be read as a netCDF DEM state file ({exc})") from None
    ds = ds.set_coords([c for c in ("time_s", "drum_angle_rad") if c in ds.variables])
    try:
        check_states(ds, str(path))
    except InputError:
        ds.close()
        raise
    return ds


# --------------------------------------------------------------------------------------------
# Time: which states make which frame
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FramePlan:
    """For every frame ``k``: the states ``i0[k], i1[k]`` and the weight ``w[k]`` of ``i1``."""

    time_s: np.ndarray
    i0: np.ndarray
    i1: np.ndarray
    w: np.ndarray
    fps: float
    source: str  # "saved states" or "linear interpolation"

    def __len__(self) -> int:
        return len(self.time_s)


def plan_frames(
    time_s,
    fps: float | None = None,
    start_s: float | None = None,
    duration_s: float | None = None,
    rtol: float = 1e-6,
) -> FramePlan:
    """Frame times of a video and the saved states each frame is drawn from.

    Parameters
    ----------
    time_s : array_like
        Times of the saved states (increasing).
    fps : float, optional
        Frame rate; default the save rate (median spacing of ``time_s``).
    start_s, duration_s : float, optional
        Time range filmed; default from the first to the last state.
    rtol : float
        A frame time within ``rtol`` of a save interval of a state is that state.

    Returns
    -------
    FramePlan
        ``source`` is "saved states" when every frame falls on a saved state, else
        "linear interpolation".
    """
    t = np.asarray(time_s, dtype=float)
    if t.size < 2:
        raise InputError("a run needs at least two saved states to be filmed (nothing moves)")
    step = float(np.median(np.diff(t)))
    # the save rate, freed of the float noise of the saved times (1/60 s -> 60, not 60.00000001)
    fps = float(np.round(1.0 / step, 6)) if fps is None else float(fps)
    t0 = t[0] if start_s is None else float(start_s)
    t_end = t[-1] if duration_s is None else min(t[-1], t0 + float(duration_s))
    if not (t[0] - rtol * step <= t0 <= t[-1]):
        raise InputError(
            f"start {t0:g} s is outside the run's saved states ({t[0]:g} .. {t[-1]:g} s)"
        )
    n = int(math.floor((t_end - t0) * fps * (1 + 1e-12) + rtol)) + 1
    if duration_s is not None:
        n = min(n, int(round(float(duration_s) * fps)))
    if n < 2:
        raise InputError(
            f"the time range {t0:g} .. {t_end:g} s gives fewer than two frames at {fps:g} fps"
        )
    tk = t0 + np.arange(n) / fps
    tk = np.minimum(tk, t[-1])
    i1 = np.clip(np.searchsorted(t, tk, side="left"), 0, len(t) - 1)
    i0 = np.clip(i1 - 1, 0, len(t) - 1)
    span = t[i1] - t[i0]
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(span > 0, (tk - t[i0]) / span, 1.0)
    w = np.clip(w, 0.0, 1.0)
    tol = rtol * step
    # frames that fall on a state use it alone
    on1 = np.abs(tk - t[i1]) <= tol
    on0 = np.abs(tk - t[i0]) <= tol
    exact = on0 | on1
    on = np.where(on1, i1, i0)
    i0 = np.where(exact, on, i0)
    i1 = np.where(exact, on, i1)
    w = np.where(exact, 0.0, w)
    source = "saved states" if bool(np.all(exact)) else "linear interpolation"
    return FramePlan(tk, i0.astype(int), i1.astype(int), w, fps, source)


@dataclass(frozen=True)
class FilmStart:
    """Where a film of a DEM run starts, and why.

    Attributes
    ----------
    t_start_s : float
        First state time filmed, s.
    rule : str
        Why, in words (printed by ``drumpiv render`` and kept in ``truth.json``).
    analysis_t_start_s : float or None
        Where the DEM analysis starts its averages (None when a start was asked for).
    """

    t_start_s: float
    rule: str
    analysis_t_start_s: float | None = None


def _summary_start(run_dir) -> tuple[float, str] | None:
    """``t_start_s`` and ``averaging`` of the ``summary.json`` beside the run's ``dem.nc``."""
    import json

    if run_dir is None:
        return None
    p = Path(run_dir)
    path = (p if p.is_dir() else p.parent) / "summary.json"
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
        t = float(summary["t_start_s"])
    except (OSError, ValueError, KeyError, TypeError):
        return None  # no analysis ran (--no-analysis) or it failed: recompute its rule
    if not math.isfinite(t):
        return None
    return t, str(summary.get("averaging", "summary.json"))


def film_start(
    ds: xr.Dataset,
    run_dir: str | os.PathLike | None = None,
    start_s: float | None = None,
) -> FilmStart:
    """The start of the film: by default, the steady part the DEM analysis averages.

    Filming from the first saved state shows the bed at rest and the spin-up (theta climbing
    from 0): ``analyze`` then rightly finds the video unsteady. The default is where the DEM
    analysis starts its time averages (:func:`drumpiv.dem.analysis.averaging_mask`), so the
    film, its truth and ``summary.json`` describe the same steady flow.

    Parameters
    ----------
    ds : xarray.Dataset
        The states (:func:`open_run`).
    run_dir : path, optional
        The run's directory or ``dem.nc``: its ``summary.json`` gives ``t_start_s``, the start
        the analysis used. Without one, the analysis' rule is applied to the states (from one
        revolution on; the second half of the rotation for a run too short for that).
    start_s : float, optional
        A start asked for: returned as is; at or before the first saved state (``0``) it is
        that state: everything is filmed, the spin-up too.
    Returns
    -------
    FilmStart
    """
    from drumpiv.dem.analysis import averaging_mask, state_revolutions

    t = np.asarray(ds["time_s"].values, dtype=float)
    if start_s is not None:
        asked = float(start_s)
        if asked <= t[0]:
            # the first saved state is one save interval after the rotation starts: a start
            # at (or before) it is "everything"
            return FilmStart(float(t[0]), "the whole run, spin-up included", None)
        return FilmStart(asked, f"from --start-s {asked:g}", None)
    rev = state_revolutions(ds)
    found = _summary_start(run_dir)
    if found is not None:
        t_a, why = found
        where = "t_start_s of summary.json"
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the short-run warning: said in the rule instead
            mask, why = averaging_mask(rev, t)
        t_a = float(t[mask].min())
        where = "the DEM analysis' rule applied to the states"
    t_a = max(float(t_a), float(t[0]))  # a summary of a longer run must not start before it
    return FilmStart(
        float(t_a), f"the steady part the DEM analysis averages ({why}; {where})", float(t_a)
    )


_STATE_FIELDS = ("x_m", "y_m", "angle_rad", "vx_m_s", "vy_m_s")


def _read_states(ds: xr.Dataset, start: int, stop: int) -> dict:
    """States ``start..stop-1`` read from disk at once, as ``index -> state`` (a few states at a
    time: one read per variable and block instead of one per variable and state)."""
    blk = ds.isel(time=slice(int(start), int(stop)))
    arrays = {k: np.asarray(blk[k].values, dtype=float) for k in _STATE_FIELDS}
    return {start + j: {k: a[j] for k, a in arrays.items()} for j in range(stop - start)}


def state_at(
    ds: xr.Dataset, i0: int, i1: int, w: float, cache: dict | None = None, block: int = 16
) -> dict:
    """The grains at a frame: state ``i0`` (``w = 0``), ``i1`` (``w = 1``) or linearly between.

    Orientations are interpolated along the shorter turn (the difference wrapped to
    ``(-pi, pi]``): between saved states a grain turns by far less than half a turn.

    Parameters
    ----------
    ds : xarray.Dataset
        The states (lazily opened).
    i0, i1 : int
        Saved states around the frame.
    w : float
        Weight of ``i1`` in ``[0, 1]``.
    cache : dict, optional
        Index -> state of the states already read; states are then read ``block`` at a time
        and those before the frame dropped, so memory stays bounded by one block.
    block : int
        States read at once into ``cache``.

    Returns
    -------
    dict
        ``x_m, y_m, angle_rad, vx_m_s, vy_m_s`` arrays over the grains.
    """

    def get(i):
        if cache is None:
            return _read_states(ds, i, i + 1)[i]
        if i not in cache:
            for k in [k for k in cache if k < min(i0, i1)]:
                del cache[k]
            cache.update(_read_states(ds, i, min(i + block, ds.sizes["time"])))
        return cache[i]

    if w <= 0.0 or i0 == i1:
        return dict(get(i0 if w <= 0.0 else i1))
    if w >= 1.0:
        return dict(get(i1))
    a, b = get(i0), get(i1)
    out = {k: (1.0 - w) * a[k] + w * b[k] for k in ("x_m", "y_m", "vx_m_s", "vy_m_s")}
    turn = np.angle(np.exp(1j * (b["angle_rad"] - a["angle_rad"])))
    out["angle_rad"] = a["angle_rad"] + w * turn
    return out


# --------------------------------------------------------------------------------------------
# Drawing
# --------------------------------------------------------------------------------------------


def camera_for(R_m: float, settings: RenderSettings) -> DrumFrame:
    """Where the drum sits in the image: centre, inner rim radius (px) and scale.

    Default scale: the inner diameter fills 88 % of the smaller image side (the rim ring and
    a margin fit around it).
    """
    w, h = int(settings.width), int(settings.height)
    px_per_m = settings.px_per_m or 0.44 * min(w, h) / R_m
    cx, cy = settings.center_px or ((w - 1) / 2.0, (h - 1) / 2.0)
    radius_px = R_m * px_per_m
    rim_px = max(3.0, 0.035 * radius_px)
    outer = radius_px + rim_px
    if cx - outer < 0 or cy - outer < 0 or cx + outer > w - 1 or cy + outer > h - 1:
        raise InputError(
            f"the drum (radius {radius_px:.1f} px at {px_per_m:.4g} px/m, centre {cx:.1f},{cy:.1f}"
            f" px) and its rim do not fit in a {w}x{h} image: lower --px-per-m or enlarge it"
        )
    return DrumFrame(
        center_px=(float(cx), float(cy)), radius_px=float(radius_px), m_per_px=1.0 / float(px_per_m)
    )


@numba.njit(cache=True)
def _draw_crosses(img, gx, gy, ga, gl, gr0, gb, gm, lx, ly, lz, hx, hy, hz):  # pragma: no cover
    h, w = img.shape
    for k in range(gx.shape[0]):
        L = gl[k]
        r0 = gr0[k]
        ext = L + r0 + 1.0
        x0 = max(int(math.floor(gx[k] - ext)), 0)
        x1 = min(int(math.ceil(gx[k] + ext)), w - 1)
        y0 = max(int(math.floor(gy[k] - ext)), 0)
        y1 = min(int(math.ceil(gy[k] + ext)), h - 1)
        c = math.cos(ga[k])
        s = math.sin(ga[k])
        inv = 1.0 / r0
        # the mark: on arm 1, half-way out (at half the radius for a disk)
        mu = 0.5 * (L + r0)
        for i in range(y0, y1 + 1):
            Y = -(i - gy[k])  # drum-frame orientation: Y up
            for j in range(x0, x1 + 1):
                X = j - gx[k]
                u = c * X + s * Y  # body frame: arm 1 along u, arm 2 along v
                v = -s * X + c * Y
                # nearest point of arm 1's core segment, then of arm 2's
                cu = min(max(u, -L), L)
                du1 = u - cu
                dv1 = v
                cv = min(max(v, -L), L)
                du2 = u
                dv2 = v - cv
                d1 = du1 * du1 + dv1 * dv1
                d2 = du2 * du2 + dv2 * dv2
                if d2 < d1:
                    du1 = du2
                    dv1 = dv2
                    d1 = d2
                dist = math.sqrt(d1)
                a = r0 - dist + 0.5
                if a <= 0.0:
                    continue
                if a > 1.0:
                    a = 1.0
                # surface normal of the capsule (a tube with round caps), body -> drum frame
                nu = du1 * inv
                nv = dv1 * inv
                rho2 = nu * nu + nv * nv
                if rho2 > 1.0:
                    rho2 = 1.0
                nz = math.sqrt(1.0 - rho2)
                nX = c * nu - s * nv
                nY = s * nu + c * nv
                val = shade(nX, nY, nz, gb[k], lx, ly, lz, hx, hy, hz)
                if gm[k] > 0.0:
                    mdu = u - mu
                    val *= 1.0 - gm[k] * math.exp(-(mdu * mdu + v * v) * 9.0 * inv * inv)
                img[i, j] = img[i, j] * (1.0 - a) + a * val


def draw_grains(
    img: np.ndarray,
    x_px,
    y_px,
    angle_rad,
    half_length_px,
    r0_px,
    brightness,
    *,
    mark: float = _MARK_DEPTH,
) -> np.ndarray:
    """Draw shaded grains (disks or crosses) onto a float32 image, in place, in array order.

    A grain is the union of two perpendicular capsules through its centre: core segments of
    half-length ``half_length_px`` along ``angle_rad`` and ``angle_rad + pi/2``, swept by a disk
    of radius ``r0_px`` (a disk when ``half_length_px = 0``). Each pixel's coverage is the
    distance to the shape's edge ramped over one pixel, so the image is a continuous function
    of the grain's position and orientation (a 0.1 px move is drawn as such). The shading is
    that of a tube with round caps lit from the upper left (Lambert plus a soft highlight); for
    a disk it is drumpiv.synthetic.synth's lit sphere. Later grains cover earlier ones.

    Parameters
    ----------
    img : (h, w) float32 array, modified in place
        Grey levels in 0..1.
    x_px, y_px : array_like
        Grain centres in image coordinates (pixel centres at integers, y down).
    angle_rad : array_like
        Orientation of arm 1, counter-clockwise in the drum frame (Y up).
    half_length_px, r0_px : array_like
        Arm core half-length ``r - r0`` and half-thickness ``r0`` (Eq_concavity_parameter:
        ``eta = (r - r0)/r``).
    brightness : array_like
        Reflectance of each grain (about 0.6..1).
    mark : float
        Depth of a darker spot on arm 1 that turns with the grain (0: none).

    Returns
    -------
    img
    """
    n = len(np.atleast_1d(x_px))

    def arr(a):
        return np.broadcast_to(np.asarray(a, dtype=np.float64), (n,))

    cols = [arr(a) for a in (x_px, y_px, angle_rad, half_length_px, r0_px, brightness, mark)]
    # a grain without a finite position or size (a lost grain) is not drawn
    ok = np.logical_and.reduce([np.isfinite(c) for c in cols]) & (cols[4] > 0)
    cols = [np.ascontiguousarray(c[ok]) for c in cols]
    _draw_crosses(img, *cols, _LIGHT[0], _LIGHT[1], _LIGHT[2], _HALF[0], _HALF[1], _HALF[2])
    return img


def grain_looks(n_grains: int, seed: int) -> np.ndarray:
    """Per-grain reflectance, fixed over the video (a grain keeps its look as it moves)."""
    return np.random.default_rng([int(seed), 1]).uniform(0.62, 0.95, int(n_grains))


def _lighting_field(shape, drum: DrumFrame, strength: float) -> np.ndarray:
    """Smooth illumination: brightest towards the lamp (upper left), dimmer across the drum."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    X = (xx - drum.center_px[0]) / drum.radius_px
    Y = -(yy - drum.center_px[1]) / drum.radius_px
    along = (X * _LIGHT[0] + Y * _LIGHT[1]) / math.hypot(_LIGHT[0], _LIGHT[1])
    return (1.0 - 0.5 * strength * (1.0 - np.clip(along, -1.5, 1.5) / 1.5)).astype(np.float32)


# --------------------------------------------------------------------------------------------
# Truth: v_x(z) in Sigma from the grains
# --------------------------------------------------------------------------------------------


class SliceTruth:
    """Streaming v_x(z) in Sigma from grain velocities, binned as ``analyze`` bins PIV.

    Memory is fixed: per-bin sums, and per-bin sums of each of ``n_blocks`` contiguous blocks
    of frames (for the standard error), whatever the number of frames.

    Parameters
    ----------
    R_m : float
        Drum radius.
    d_m : float
        Grain diameter d (2 r_mean), the unit of the slice width and of the bins.
    slice_width_d, bin_d : float
        Sigma's width and the bin height, in d.
    n_frames : int, optional
        Frames that will be added, to cut them into ``n_blocks`` blocks; default (None) one
        block per frame, up to ``n_blocks`` frames (then the last block takes the rest).
    n_blocks : int
        Blocks of the batch-means standard error.
    """

    def __init__(
        self,
        R_m: float,
        d_m: float,
        slice_width_d: float = 6.0,
        bin_d: float = 0.5,
        *,
        n_frames: int | None = None,
        n_blocks: int = 10,
    ):
        self.R_m = float(R_m)
        self.half_width_m = 0.5 * slice_width_d * d_m
        self.bin_m = bin_d * d_m
        # the pipeline's bins: edges 0, b, 2b, ... up to 2R
        self.z_edges_m = np.arange(0.0, 2 * self.R_m + self.bin_m, self.bin_m)
        nz = len(self.z_edges_m) - 1
        self.n_frames = n_frames
        self.n_blocks = int(n_blocks) if n_frames is None else max(1, min(n_blocks, n_frames))
        self.n = np.zeros(nz)
        self.s = np.zeros(nz)
        self.s2 = np.zeros(nz)
        self.block_n = np.zeros((self.n_blocks, nz))
        self.block_s = np.zeros((self.n_blocks, nz))
        self.frames_added = 0
        self.theta_rad: list[float] = []
        self.H_m: list[float] = []
        self.c_m: list[float] = []

    def _block(self, k: int) -> int:
        if self.n_frames is None:
            return min(k, self.n_blocks - 1)
        return min(k * self.n_blocks // max(self.n_frames, 1), self.n_blocks - 1)

    def add(self, X_m, Y_m, vX_m_s, vY_m_s, theta_rad: float, rotation: str, c_m: float) -> None:
        """Add one frame: grain centres and velocities (drum frame) and its surface line."""
        xs, z = surface_coordinates(X_m, Y_m, theta_rad, rotation, self.R_m)
        vx, _ = velocity_to_surface(vX_m_s, vY_m_s, theta_rad, rotation)
        nz = len(self.n)
        b = np.floor(z / self.bin_m).astype(int)
        sel = np.isfinite(xs) & np.isfinite(vx) & (np.abs(xs) <= self.half_width_m)
        sel &= (b >= 0) & (b < nz)
        b, v = b[sel], vx[sel]
        n = np.bincount(b, minlength=nz)
        s = np.bincount(b, weights=v, minlength=nz)
        self.n += n
        self.s += s
        self.s2 += np.bincount(b, weights=v * v, minlength=nz)
        blk = self._block(self.frames_added)
        self.block_n[blk] += n
        self.block_s[blk] += s
        self.frames_added += 1
        self.theta_rad.append(float(theta_rad))
        self.H_m.append(float(self.R_m - c_m))
        self.c_m.append(float(c_m))

    def profile(self) -> dict:
        """``profile_z_m, profile_vx_m_s, profile_vx_std_m_s, profile_vx_sem_m_s, profile_n``
        over the bins that saw grains.

        The standard error is by batch means: the spread of the bin's means over the blocks
        of frames, over sqrt(number of blocks where the bin saw grains). Consecutive frames
        are strongly correlated, so the spread of single grains or frames would understate it.
        """
        z = 0.5 * (self.z_edges_m[:-1] + self.z_edges_m[1:])
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = self.s / self.n
            var = np.maximum(self.s2 / self.n - mean**2, 0.0) * self.n / np.maximum(self.n - 1, 1)
            used = self.block_n[: min(self.n_blocks, max(self.frames_added, 1))]
            bm = np.where(used > 0, self.block_s[: len(used)] / used, np.nan)
        nbk = np.sum(np.isfinite(bm), axis=0)
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # bins seen in one block only
            sem = np.where(nbk > 1, np.nanstd(bm, axis=0, ddof=1) / np.sqrt(nbk), np.nan)
        keep = self.n > 0
        return {
            "profile_z_m": z[keep],
            "profile_vx_m_s": mean[keep],
            "profile_vx_std_m_s": np.sqrt(var[keep]),
            "profile_vx_sem_m_s": sem[keep],
            "profile_n": self.n[keep].astype(int),
        }


# --------------------------------------------------------------------------------------------
# The streaming pass
# --------------------------------------------------------------------------------------------


def _run_scalars(ds: xr.Dataset) -> dict:
    R = float(ds.attrs["R_m"])
    r = np.asarray(ds["radius_m"].values, dtype=float)
    r0 = np.asarray(ds["r0_m"].values, dtype=float)
    r_mean = float(ds.attrs.get("r_mean_m", np.mean(r)))
    return {
        "R_m": R,
        "radius_m": r,
        "r0_m": r0,
        "r_mean_m": r_mean,
        "d_m": 2.0 * r_mean,
        "omega_rad_s": float(ds.attrs["omega_rad_s"]),
        "rotation": str(ds.attrs["rotation"]),
        "eta": float(ds.attrs.get("eta", np.nan)),
    }


def _surface_line(st: dict, run: dict, chord_fraction: float | None = None):
    """The state's free surface as the DEM analysis finds it (upper boundary of the grains),
    over the central ``chord_fraction`` of the chord (None: the analysis' default)."""
    from drumpiv.dem.analysis import fit_surface_line

    ok = np.isfinite(st["x_m"]) & np.isfinite(st["y_m"])
    kw = {} if chord_fraction is None else {"chord_fraction": chord_fraction}
    return fit_surface_line(
        st["x_m"][ok],
        st["y_m"][ok],
        run["R_m"],
        radius_m=run["radius_m"][ok],
        r0_m=run["r0_m"][ok],
        angle_rad=st["angle_rad"][ok],
        sample_spacing_m=0.5 * run["r_mean_m"],
        rotation=run["rotation"],
        **kw,
    )


def iter_rendered_frames(
    ds: xr.Dataset, settings: RenderSettings, truth: SliceTruth | None = None
) -> Iterator[np.ndarray]:
    """Yield the video's frames (uint8, ``(height, width)``) one at a time, drawn as a camera
    would see the states; each frame's grains are added to ``truth`` as it is drawn.

    Parameters
    ----------
    ds : xarray.Dataset
        States (checked by :func:`check_states`), lazily opened.
    settings : RenderSettings
    truth : SliceTruth, optional
        Receives every rendered frame's grains and surface line.
    """
    from drumpiv.synthetic.drawing import finish_frame, render_background

    check_states(ds)
    run = _run_scalars(ds)
    drum = camera_for(run["R_m"], settings)
    s = drum.px_per_m
    half_px = (run["radius_m"] - run["r0_m"]) * s
    r0_px = run["r0_m"] * s
    if 2 * float(np.min(r0_px)) < 1.0 or 2 * run["r_mean_m"] * s < 2.0:
        raise InputError(
            f"grains of {2 * run['r_mean_m'] * 1e3:.3g} mm are {2 * run['r_mean_m'] * s:.2f} px at "
            f"{s:.4g} px/m: too small to draw (raise --px-per-m or the image size)"
        )
    plan = plan_frames(ds["time_s"].values, settings.fps, settings.start_s, settings.duration_s)
    shape = (int(settings.height), int(settings.width))
    background = render_background(shape, drum.center_px, drum.radius_px, rim=settings.rim)
    light = _lighting_field(shape, drum, settings.lighting)
    looks = grain_looks(ds.sizes["grain"], settings.seed)
    rng = np.random.default_rng([int(settings.seed), 2])
    cache: dict = {}
    for k in range(len(plan)):
        st = state_at(ds, int(plan.i0[k]), int(plan.i1[k]), float(plan.w[k]), cache)
        img = background.copy()
        x_px, y_px = drum.to_image(st["x_m"], st["y_m"])
        draw_grains(img, x_px, y_px, st["angle_rad"], half_px, r0_px, looks)
        img *= light
        frame = finish_frame(img, rng, blur_px=settings.blur_px, noise=settings.noise)
        if truth is not None:
            line = _surface_line(st, run, settings.surface_chord_fraction)
            truth.add(
                st["x_m"],
                st["y_m"],
                st["vx_m_s"],
                st["vy_m_s"],
                line.theta_rad,
                run["rotation"],
                line.c_m,
            )
        yield frame


def _reporting(frames, total, progress):
    """Pass the frames through, calling ``progress(done, total)`` after each one."""
    for i, frame in enumerate(frames, 1):
        yield frame
        progress(i, total)


def render_video(
    ds: xr.Dataset,
    out_path: str | os.PathLike,
    settings: RenderSettings,
    *,
    source: str = "",
    film: FilmStart | None = None,
    progress=None,
) -> dict:
    """Film a DEM run: write the video at ``out_path``, its calibration and ``truth.json``.

    Parameters
    ----------
    ds : xarray.Dataset
        The states (:func:`open_run`).
    out_path : path
        The video (``.mp4``, ``.avi``...; a name without suffix writes a folder of PNG images).
    settings : RenderSettings
    source : str
        Where the states came from (recorded in the truth).
    film : FilmStart, optional
        Why the film starts where it does (:func:`film_start`; recorded in the truth). The
        start itself is ``settings.start_s`` (None: the first saved state).
    progress : callable, optional
        ``progress(done, total)`` after each frame written.

    Returns
    -------
    dict
        The truth, as written to ``truth.json``: ``theta_deg, theta_std_deg, H_m, c_m, R_m,
        omega_rad_s, omega_rpm, rotation, eta, d_m, px_per_m, m_per_px, center_px, radius_px,
        fps, n_frames, frame_source, t_start_s, t_end_s, film_rule, slice_width_m, bin_m,
        profile_z_m, profile_vx_m_s, profile_vx_std_m_s, profile_vx_sem_m_s, profile_n``, the
        per-frame ``frames_time_s, frames_theta_deg, frames_H_m``, ``calibration`` (the exact
        calibration TOML written beside the video, ``<video stem>.toml``) and
        ``analyze_command`` (:func:`drumpiv.synthetic.drawing.analyze_command`: ``drumpiv analyze``
        with
        that calibration, ``--grain-diameter`` d = 2 r_mean -- the d of the truth's Sigma and
        bins -- and ``--omega-rpm``). Everything describes the filmed frames only.

    Notes
    -----
    The video, its calibration and then ``truth.json`` each appear only when complete
    (temporary names, then renamed); stale ones are removed first, so a failed render leaves
    no truth.
    """
    from drumpiv.io import write_json
    from drumpiv.synthetic.drawing import (
        analyze_command,
        calibration_path_for,
        write_exact_calibration,
        write_frames,
    )

    check_states(ds)
    run = _run_scalars(ds)
    drum = camera_for(run["R_m"], settings)
    plan = plan_frames(ds["time_s"].values, settings.fps, settings.start_s, settings.duration_s)
    truth = SliceTruth(
        run["R_m"], run["d_m"], settings.slice_width_d, settings.bin_d, n_frames=len(plan)
    )
    out_path = Path(out_path)
    truth_path = out_path.parent / "truth.json"
    for stale in (truth_path, calibration_path_for(out_path)):
        if stale.is_file():
            stale.unlink()  # a stale truth must not sit beside a new video
    frames = iter_rendered_frames(ds, settings, truth)
    if progress is not None:
        frames = _reporting(frames, len(plan), progress)
    path, n = write_frames(out_path, frames, fps=plan.fps, codec=settings.codec)
    th = np.degrees(np.array(truth.theta_rad))
    H = np.array(truth.H_m)
    cal_path = write_exact_calibration(
        path,
        center_px=drum.center_px,
        radius_px=drum.radius_px,
        m_per_px=drum.m_per_px,
        fps=plan.fps,
        image_size=(int(settings.width), int(settings.height)),
        rotation=run["rotation"],
        theta_deg=float(np.mean(th)),
        written_by="drumpiv render",
    )
    extra = [] if path.suffix.lower() in VIDEO_SUFFIXES else ["--fps", f"{plan.fps:.12g}"]
    command = analyze_command(path, cal_path, grain_diameter_m=run["d_m"],
                              omega_rad_s=run["omega_rad_s"], extra_args=extra)
    result = {
        "kind": "dem-render",
        "video": path.name,
        "source": source,
        "theta_deg": float(np.mean(th)),
        "theta_std_deg": float(np.std(th, ddof=1)) if len(th) > 1 else 0.0,
        "H_m": float(np.mean(H)),
        "H_std_m": float(np.std(H, ddof=1)) if len(H) > 1 else 0.0,
        "c_m": float(np.mean(truth.c_m)),
        "R_m": run["R_m"],
        "omega_rad_s": run["omega_rad_s"],
        "omega_rpm": rad_s_to_rpm(run["omega_rad_s"]),
        "rotation": run["rotation"],
        "eta": run["eta"],
        "d_m": run["d_m"],
        "r_mean_m": run["r_mean_m"],
        "n_grains": int(ds.sizes["grain"]),
        "px_per_m": drum.px_per_m,
        "m_per_px": drum.m_per_px,
        "center_px": list(drum.center_px),
        "radius_px": drum.radius_px,
        "image_shape": [int(settings.height), int(settings.width)],
        "fps": plan.fps,
        "n_frames": int(n),
        "frame_source": plan.source,
        "t_start_s": float(plan.time_s[0]),
        "t_end_s": float(plan.time_s[-1]),
        "film_rule": film.rule if film is not None else (
            "from the first saved state" if settings.start_s is None
            else f"from start_s = {settings.start_s:g}"),
        "dem_analysis_t_start_s": film.analysis_t_start_s if film is not None else None,
        "run_first_state_s": float(ds["time_s"].values[0]),
        "surface_method": "line through the grains' upper boundary "
        "(drumpiv.dem.analysis.fit_surface_line) over the central "
        f"{settings.surface_chord_fraction:g} of the chord, per rendered frame",
        "surface_chord_fraction": settings.surface_chord_fraction,
        "slice_width_d": settings.slice_width_d,
        "bin_d": settings.bin_d,
        "slice_width_m": 2.0 * truth.half_width_m,
        "bin_m": truth.bin_m,
        "profile_method": "mean v_x of the grain centres in Sigma per z bin over the rendered "
        "frames; sem by batch means over blocks of frames",
        **truth.profile(),
        "frames_time_s": plan.time_s,
        "frames_theta_deg": th,
        "frames_H_m": H,
        "settings": asdict(settings),
        "calibration": str(cal_path),
        "analyze_command": command,
    }
    write_json(truth_path, result)
    return result


def render_run(
    run_dir: str | os.PathLike, out_path: str | os.PathLike, settings: RenderSettings, *,
    progress=None,
) -> dict:
    """Film a DEM run directory as ``drumpiv render`` does (:func:`render_video`).

    ``settings.start_s = None`` films from :func:`film_start` (the steady part the DEM
    analysis averages); a number films from there (``0``: everything, the spin-up too).
    ``progress(done, total)`` is called after each frame written.

    Returns
    -------
    dict
        The truth written to ``truth.json`` (see :func:`render_video`).
    """
    from dataclasses import replace

    ds = open_run(run_dir)
    try:
        film = film_start(ds, run_dir, settings.start_s)
        truth = render_video(ds, out_path, replace(settings, start_s=film.t_start_s),
                             source=str(run_dir), film=film, progress=progress)
    finally:
        ds.close()
    return truth


def film_message(truth: dict) -> str:
    """What was filmed, in one sentence (``drumpiv render`` prints it)."""
    text = (f"filming t = {truth['t_start_s']:.4g} s to {truth['t_end_s']:.4g} s, "
            f"{truth['film_rule']}")
    if truth["t_start_s"] > truth["run_first_state_s"]:
        text += "; --start-s 0 films the spin-up too"
    return text
