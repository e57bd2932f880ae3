"""Synthetic drum frames and videos whose truth is exact (no DEM).

Two levels, one renderer:

* **Static lab-like frames** (for the rim and free-surface detection):
  :func:`drum_frame` returns a grey frame -- dark drum interior, a visible rim (lit or dark),
  a dark outside, and a dense bed of lit, shaded grains below a line of known angle -- and a
  :class:`FrameTruth` (centre, radius, theta, c, H in pixels).
* **Moving grains with an exact, prescribed flow**: :class:`SynthParams` (the whole video,
  validated at construction), :class:`GrainFlow` (grains advected by solid-body rotation plus
  a shear parallel to the surface whose profile on Sigma is exactly
  :func:`drumpiv.model.velocity_profile`), :func:`iter_synth_frames` (a generator of frames,
  optionally with each frame's :class:`GrainSnapshot`), :func:`synth_truth` (the truth dict:
  the model's continuum profile and, from the grains of the frames drawn,
  :class:`GrainTruth`'s centre and texture truths) and :func:`write_synth_video` (video or
  image folder + ``truth.json`` beside it).

The drawing shared with the DEM renderer (background, shading, writers, the exact
calibration beside a video) is :mod:`drumpiv.synthetic.drawing`. Writers stream frame by
frame: :func:`~drumpiv.synthetic.drawing.write_frames` writes an iterable of frames to a video
(``.mp4`` with 'mp4v', ``.avi`` with 'MJPG', ...) or to a folder of images (png/tif, 8 or 16 bit).

Conventions (those of :mod:`drumpiv.geometry`)
----------------------------------------------
* Pixel ``(row i, column j)`` has its centre at image coordinates ``(x=j, y=i)`` (OpenCV's
  convention); ``center_px`` is ``(x, y)`` in that frame.
* The drum frame has ``X`` right, ``Y`` up; the surface frame ``(e_x, e_z)`` is
  :func:`drumpiv.geometry.surface_basis`: ``e_x`` downhill, ``e_z`` out of the bed.
  ``"ccw"`` rotation: the surface rises on the right.
* ``c`` is the signed distance from the drum centre to the surface line (``c > 0`` below half
  full), ``H = R - c`` (``H/R < 1`` below half, ``> 1`` above half).
* The bed is the set of grains whose **disks** lie inside the drum and below the surface line:
  grain tops touch the line ``z = H``, so the bright bed ends on the line (centres at
  ``z <= H - d/2``).

The prescribed flow (see :class:`GrainFlow`)
-------------------------------------------
``u(P) = Omega-rotation(P) + v_r(z(P)) e_x`` with ``v_r = v_model - v_d``,
``v_d(z) = -Omega (R - z)``: along ``e_x`` it is exactly ``v_model(z)`` (eq:shear_rate
integrated) on Sigma, and it is divergence-free. Grains fill a reservoir disk a little larger
than the drum (also above the surface line, invisible); only grains whose disk lies in the bed
are drawn, so material entering the bed comes from a packing of the same density and no hole
opens; new grains are seeded only in the reservoir's invisible edge ring. The grains do not
interact: the shear turns the packing of the flowing layer into a random one with some
overlaps and gaps (the bed's image stays ~0.65-0.75 grain), unlike a real bed.

Public API
----------
Static: ``drum_frame(shape, *, center_px, radius_px, theta_deg, rotation, h_over_r, c_px,
grain_diameter_px, seed, noise, blur_px, bit_depth, rim, rim_width_px,
measure_area_fraction) -> (frame, FrameTruth)``; building blocks ``pack_bed``,
``render_background``, ``render_grains``, ``finish_frame``; ``write_frames(path, frames, *,
fps, codec, quality, image_format) -> (path, n)``.
Moving: ``SynthParams(...)``, ``GrainFlow(params)``, ``iter_synth_frames(params, *,
grains=False)``, ``synth_truth(params)``, ``write_synth_video(path, params, *, truth_path,
progress) -> dict``; the grain truth (what the grains do in Sigma: their centres and the
texture of their image) ``GrainTruth(params)``, ``grain_truth(params) -> dict``.

Examples
--------
>>> frame, truth = drum_frame((480, 640), theta_deg=30.0, rotation="ccw", h_over_r=0.9,
...                           grain_diameter_px=16.0, seed=1)
>>> frame.dtype, frame.shape, round(truth.theta_deg, 1)
(dtype('uint8'), (480, 640), 30.0)
>>> params = SynthParams(width_px=480, height_px=360, fps=60, duration_s=1.0, rotation="cw")
>>> truth = write_synth_video("run/video.mp4", params)  # doctest: +SKIP
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numba
import numpy as np

from drumpiv.camera.drum_frame import ROTATIONS, surface_basis
from drumpiv.errors import InputError
from drumpiv.synthetic.drawing import (
    _LIGHT,
    HALF_VECTOR,
    IMAGE_FORMATS,
    RIMS,
    VIDEO_SUFFIXES,
    _default_rim_width,
    _to_8bit,
    analyze_command,
    calibration_path_for,
    finish_frame,
    render_background,
    shade,
    write_exact_calibration,
    write_frames,
)
from drumpiv.units import RAD_S_PER_RPM

__all__ = [
    "SynthParams",
    "GrainFlow",
    "GrainSnapshot",
    "iter_synth_frames",
    "synth_truth",
    "GrainTruth",
    "grain_truth",
    "grain_top_height",
    "write_synth_video",
    "RPM",
    "FrameTruth",
    "drum_frame",
    "pack_bed",
    "render_grains",
]

# Light from the upper left, slightly in front: grains get a lit side and a highlight.
GRAIN_MARK = 0.25  # depth of the dark spot each grain carries (shows its rotation)


@dataclass(frozen=True)
class FrameTruth:
    """Exact geometry of a synthetic frame, in pixels (image ``x`` right, ``y`` down).

    Attributes
    ----------
    shape : (int, int)
        Image ``(height, width)``.
    center_px : (float, float)
        Drum centre ``(x, y)``.
    radius_px : float
        Inner radius of the rim.
    theta_deg : float
        Surface inclination (magnitude).
    rotation : str
        ``"cw"`` or ``"ccw"`` (``"ccw"``: the surface rises on the right).
    c_px : float
        Signed distance centre -> surface line (``> 0`` below half full).
    H_px : float
        Bed height on Sigma, ``R - c``.
    grain_diameter_px : float
        Mean grain diameter.
    n_grains : int
        Number of grains drawn.
    area_fraction : float
        Fraction of the bed's image covered by grain.
    bit_depth : int
        8 or 16.
    """

    shape: tuple[int, int]
    center_px: tuple[float, float]
    radius_px: float
    theta_deg: float
    rotation: str
    c_px: float
    H_px: float
    grain_diameter_px: float
    n_grains: int
    area_fraction: float
    bit_depth: int

    @property
    def h_over_r(self) -> float:
        return self.H_px / self.radius_px

    def surface_y_px(self, x_px):
        """Image row ``y`` of the surface line at image column(s) ``x_px``."""
        _, e_z = surface_basis(math.radians(self.theta_deg), self.rotation)
        X = np.asarray(x_px, dtype=float) - self.center_px[0]
        # e_z . (X, Y) = -c  in the drum frame (Y up)
        Y = (-self.c_px - e_z[0] * X) / e_z[1]
        return self.center_px[1] - Y

    def to_dict(self) -> dict:
        d = asdict(self)
        d["h_over_r"] = self.h_over_r
        return d


# validation


def _check_geometry(shape, center_px, radius_px, theta_deg, rotation, c_px, d_px, rim_px):
    h, w = shape
    if h < 16 or w < 16:
        raise InputError(f"image size {w}x{h} px is too small (at least 16x16)")
    if not (radius_px > 0):
        raise InputError(f"drum radius must be > 0 px, got {radius_px}")
    cx, cy = center_px
    outer = radius_px + rim_px
    if cx - outer < 0 or cy - outer < 0 or cx + outer > w - 1 or cy + outer > h - 1:
        raise InputError(
            f"the drum (centre {cx:.1f},{cy:.1f} px, radius {radius_px:.1f} px plus rim) does not "
            f"fit in a {w}x{h} image"
        )
    if not (0.0 < theta_deg < 90.0):
        raise InputError(f"theta must be in (0, 90) degrees, got {theta_deg}")
    if rotation not in ROTATIONS:
        raise InputError(f"rotation must be one of {ROTATIONS}, got {rotation!r}")
    if not (d_px >= 2.0):
        raise InputError(f"grain diameter must be at least 2 px, got {d_px:.3g} px")
    H_px = radius_px - c_px
    if not (-radius_px < c_px < radius_px):
        raise InputError(
            f"the surface line (c = {c_px:.1f} px) lies outside the drum of radius "
            f"{radius_px:.1f} px: fill H/R must be in (0, 2)"
        )
    if H_px < 3.0 * d_px or (2 * radius_px - H_px) < 0.5 * d_px:
        raise InputError(
            f"grains of {d_px:.1f} px do not fit a bed of height {H_px:.1f} px in a drum of "
            f"radius {radius_px:.1f} px (need H >= 3 d and an empty gap above the bed)"
        )


# packing: random sequential addition on a cell grid (numba)


@numba.njit(cache=True)
def _lens_area(a, rho, Rd):  # pragma: no cover - numba
    """Area of a circle of radius a, centred at distance rho from the origin, inside the
    disk of radius Rd about the origin."""
    if rho + a <= Rd:
        return math.pi * a * a
    if rho >= a + Rd:
        return 0.0
    if rho + Rd <= a:
        return math.pi * Rd * Rd
    c1 = (rho * rho + a * a - Rd * Rd) / (2.0 * rho * a)
    c2 = (rho * rho + Rd * Rd - a * a) / (2.0 * rho * Rd)
    c1 = min(max(c1, -1.0), 1.0)
    c2 = min(max(c2, -1.0), 1.0)
    k = (-rho + a + Rd) * (rho + a - Rd) * (rho - a + Rd) * (rho + a + Rd)
    return a * a * math.acos(c1) + Rd * Rd * math.acos(c2) - 0.5 * math.sqrt(max(k, 0.0))


@numba.njit(cache=True)
def _dart_throw(
    ex, ey, cx, cy, s_min, x0, y0, nx, ny, count_r, max_density, dom_r, slack
):  # pragma: no cover - numba
    """Accept candidates (cx, cy) in order if no grain (existing or accepted) is within s_min
    and, when ``count_r > 0``, if fewer grains than ``max_density`` times the area of the
    counting circle (clipped to the disk of radius ``dom_r``) lie within ``count_r``."""
    n_e = ex.shape[0]
    n_c = cx.shape[0]
    head = np.full(nx * ny, -1, np.int64)
    nxt = np.empty(n_e + n_c, np.int64)
    px = np.empty(n_e + n_c)
    py = np.empty(n_e + n_c)
    n = 0
    for k in range(n_e):
        ix = min(max(int((ex[k] - x0) / s_min), 0), nx - 1)
        iy = min(max(int((ey[k] - y0) / s_min), 0), ny - 1)
        px[n] = ex[k]
        py[n] = ey[k]
        nxt[n] = head[iy * nx + ix]
        head[iy * nx + ix] = n
        n += 1
    accepted = np.zeros(n_c, np.bool_)
    s2 = s_min * s_min
    reach = 1
    if count_r > 0.0:
        reach = max(1, int(math.ceil(count_r / s_min)))
    c2 = count_r * count_r
    for k in range(n_c):
        ix = min(max(int((cx[k] - x0) / s_min), 0), nx - 1)
        iy = min(max(int((cy[k] - y0) / s_min), 0), ny - 1)
        ok = True
        count = 0
        for jy in range(max(iy - reach, 0), min(iy + reach + 1, ny)):
            for jx in range(max(ix - reach, 0), min(ix + reach + 1, nx)):
                m = head[jy * nx + jx]
                while m >= 0:
                    ddx = px[m] - cx[k]
                    ddy = py[m] - cy[k]
                    dd = ddx * ddx + ddy * ddy
                    if dd < s2:
                        ok = False
                        break
                    if dd < c2:
                        count += 1
                    m = nxt[m]
                if not ok:
                    break
            if not ok:
                break
        if ok and count_r > 0.0:
            area = _lens_area(count_r, math.sqrt(cx[k] * cx[k] + cy[k] * cy[k]), dom_r)
            # the dart itself would add one: accept while the count stays at the target
            ok = count + 1.0 <= max_density * area - slack
        if ok:
            accepted[k] = True
            px[n] = cx[k]
            py[n] = cy[k]
            nxt[n] = head[iy * nx + ix]
            head[iy * nx + ix] = n
            n += 1
    return accepted


def _in_bed(X, Y, *, R, c, e_z, r_grain, margin=0.0):
    """Grain centres (drum frame, px, Y up) whose disk lies in the drum and below the line."""
    inside = X * X + Y * Y <= (R - r_grain - margin) ** 2
    below = X * e_z[0] + Y * e_z[1] <= -c - r_grain
    return inside & below


def pack_bed(
    rng: np.random.Generator,
    *,
    radius_px: float,
    c_px: float,
    theta_rad: float,
    rotation: str,
    grain_diameter_px: float,
    min_gap: float = 0.76,
    existing_xy: np.ndarray | None = None,
    allowed=None,
    n_darts: int | None = None,
    max_density: float | None = None,
    count_radius: float | None = None,
    density_slack: float = 0.0,
) -> np.ndarray:
    """Random dense packing of grain centres in the bed (drum frame, px, ``Y`` up).

    Random sequential addition: darts thrown uniformly in the bed are kept when no other grain
    centre lies within ``min_gap * d``. Saturated RSA covers 0.547 of the plane with disks of
    diameter ``min_gap * d``; drawn at diameter ``d`` the grains cover about 0.7 of the bed's
    image, with the slight overlaps a lab bed shows (grains partly hidden by their neighbours).

    Parameters
    ----------
    rng : numpy.random.Generator
    radius_px, c_px, theta_rad, rotation
        Drum radius, surface offset, inclination and rotation sense.
    grain_diameter_px : float
        Mean grain diameter ``d``.
    min_gap : float
        Minimum centre distance in units of ``d``.
    existing_xy : (n, 2) array, optional
        Grains already in place (new ones avoid them); only the new ones are returned.
    allowed : callable ``(X, Y) -> bool array``, optional
        Extra restriction of where new grains may go (e.g. away from the slice Sigma).
    n_darts : int, optional
        Number of darts; default 36 per grain of a saturated bed.
    max_density : float, optional
        Number of grain centres per unit area not to exceed around a new grain (counted
        within ``count_radius``, default ``2.5 d``, of it, the count circle clipped to the
        disk of radius ``radius_px``): holes are refilled to the bed's density, not beyond.

    Returns
    -------
    (m, 2) float array
        New grain centres ``(X, Y)`` in px, drum frame.
    """
    R = float(radius_px)
    d = float(grain_diameter_px)
    _, e_z = surface_basis(theta_rad, rotation)
    r_g = 0.5 * d
    s_min = min_gap * d
    if n_darts is None:
        bed_area = _segment_area(R - r_g, c_px + r_g)
        n_darts = int(60 * bed_area / (0.25 * math.pi * s_min**2) * 0.6) + 16
    X = rng.uniform(-R, R, n_darts)
    Y = rng.uniform(-R, R, n_darts)
    keep = _in_bed(X, Y, R=R, c=c_px, e_z=e_z, r_grain=r_g)
    if allowed is not None:
        keep &= allowed(X, Y)
    X, Y = X[keep], Y[keep]
    if existing_xy is None:
        existing_xy = np.empty((0, 2))
    n_cells = max(int(math.ceil(2 * R / s_min)), 1)
    acc = _dart_throw(
        np.ascontiguousarray(existing_xy[:, 0], dtype=float),
        np.ascontiguousarray(existing_xy[:, 1], dtype=float),
        X,
        Y,
        s_min,
        -R,
        -R,
        n_cells,
        n_cells,
        0.0 if max_density is None else float(count_radius or 2.5 * d),
        0.0 if max_density is None else float(max_density),
        R,
        float(density_slack),
    )
    return np.column_stack([X[acc], Y[acc]])


def _segment_area(R: float, c: float) -> float:
    """Area of the part of a disk of radius R below a chord at signed distance c from the centre."""
    c = min(max(c, -R), R)
    return R * R * math.acos(c / R) - c * math.sqrt(max(R * R - c * c, 0.0))


@numba.njit(cache=True)
def _render_grains(img, gx, gy, gr, gb, gmx, gmy, gmd, lx, ly, lz, hx, hy, hz):  # pragma: no cover
    h, w = img.shape
    for k in range(gx.shape[0]):
        r = gr[k]
        x0 = max(int(math.floor(gx[k] - r - 1.0)), 0)
        x1 = min(int(math.ceil(gx[k] + r + 1.0)), w - 1)
        y0 = max(int(math.floor(gy[k] - r - 1.0)), 0)
        y1 = min(int(math.ceil(gy[k] + r + 1.0)), h - 1)
        inv_r = 1.0 / r
        for i in range(y0, y1 + 1):
            dy = i - gy[k]
            for j in range(x0, x1 + 1):
                dx = j - gx[k]
                d2 = dx * dx + dy * dy
                dist = math.sqrt(d2)
                a = r - dist + 0.5
                if a <= 0.0:
                    continue
                if a > 1.0:
                    a = 1.0
                rho2 = d2 * inv_r * inv_r
                if rho2 > 1.0:
                    rho2 = 1.0
                nx = dx * inv_r
                ny = -dy * inv_r
                nz = math.sqrt(1.0 - rho2)
                val = shade(nx, ny, nz, gb[k], lx, ly, lz, hx, hy, hz)
                if gmd[k] > 0.0:
                    # a darker mark on the grain that turns with it (grains roll in a lab drum)
                    mx = dx - gmx[k]
                    my = dy - gmy[k]
                    val *= 1.0 - gmd[k] * math.exp(-(mx * mx + my * my) * 9.0 * inv_r * inv_r)
                img[i, j] = img[i, j] * (1.0 - a) + a * val


def render_grains(
    img: np.ndarray,
    x_px: np.ndarray,
    y_px: np.ndarray,
    radius_px: np.ndarray,
    brightness: np.ndarray,
    *,
    angle_rad: np.ndarray | None = None,
    mark: float = 0.0,
) -> np.ndarray:
    """Draw shaded grains onto a float32 image in place, at sub-pixel centres, in array order.

    Each grain is a lit sphere (Lambert shading from the upper left plus a highlight) with an
    anti-aliased edge; later grains cover earlier ones. The image is a continuous function of
    the centres, so a shift of 0.1 px is rendered as such.

    Parameters
    ----------
    img : (h, w) float32 array, modified in place
    x_px, y_px : arrays
        Grain centres in image coordinates (pixel centres at integers).
    radius_px, brightness : arrays
        Per-grain radius (px) and brightness (about 0.6-1).
    angle_rad : array, optional
        Per-grain orientation (drum frame, counter-clockwise) of a darker mark drawn at half
        the radius, so that the grains' rotation shows; no mark when None.
    mark : float
        Depth of the mark (0: none, 0.3: a visible spot).
    """
    n = len(x_px)
    if angle_rad is None or mark <= 0:
        mdx = mdy = np.zeros(n)
        depth = np.zeros(n)
    else:
        # the image's y axis points down: a counter-clockwise angle goes up in the image
        mdx = 0.5 * np.asarray(radius_px) * np.cos(angle_rad)
        mdy = -0.5 * np.asarray(radius_px) * np.sin(angle_rad)
        depth = np.full(n, float(mark))
    half = HALF_VECTOR
    _render_grains(
        img,
        np.ascontiguousarray(x_px, dtype=np.float64),
        np.ascontiguousarray(y_px, dtype=np.float64),
        np.ascontiguousarray(radius_px, dtype=np.float64),
        np.ascontiguousarray(brightness, dtype=np.float64),
        np.ascontiguousarray(mdx, dtype=np.float64),
        np.ascontiguousarray(mdy, dtype=np.float64),
        np.ascontiguousarray(depth, dtype=np.float64),
        _LIGHT[0],
        _LIGHT[1],
        _LIGHT[2],
        half[0],
        half[1],
        half[2],
    )
    return img


def _grain_looks(rng: np.random.Generator, n: int, d_px: float):
    """Per-grain radius (3 % spread), brightness (lit grains, varying reflectance) and the
    orientation of the mark each carries."""
    radius = 0.5 * d_px * np.clip(1.0 + 0.03 * rng.standard_normal(n), 0.9, 1.1)
    bright = rng.uniform(0.62, 0.95, n)
    angle = rng.uniform(0.0, 2.0 * math.pi, n)
    return radius, bright, angle


def _coverage_fraction(X, Y, radius, *, R, c, e_z, step=1.0):
    """Fraction of the bed region (z <= H, inside R) covered by grains (sampled on a grid)."""
    g = np.arange(-R, R, step)
    GX, GY = np.meshgrid(g, g)
    bed = (GX**2 + GY**2 <= R * R) & (GX * e_z[0] + GY * e_z[1] <= -c)
    gx, gy = GX[bed], GY[bed]
    if gx.size == 0:
        return 0.0
    covered = np.zeros(gx.size, bool)
    from scipy.spatial import cKDTree

    tree = cKDTree(np.column_stack([X, Y]))
    rmax = float(np.max(radius)) if len(radius) else 0.0
    for i, nb in enumerate(tree.query_ball_point(np.column_stack([gx, gy]), rmax)):
        if nb:
            dd = np.hypot(X[nb] - gx[i], Y[nb] - gy[i])
            covered[i] = np.any(dd <= radius[nb])
    return float(covered.mean())


# static frames


def drum_frame(
    shape: tuple[int, int] = (480, 640),
    *,
    center_px: tuple[float, float] | None = None,
    radius_px: float | None = None,
    theta_deg: float = 30.0,
    rotation: str = "ccw",
    h_over_r: float = 1.0,
    c_px: float | None = None,
    grain_diameter_px: float = 16.0,
    seed: int | None = 0,
    noise: float = 0.02,
    blur_px: float = 0.7,
    bit_depth: int = 8,
    rim: str = "lit",
    rim_width_px: float | None = None,
    measure_area_fraction: bool = False,
) -> tuple[np.ndarray, FrameTruth]:
    """One lab-like grey frame of a rotating drum and its exact geometry.

    Parameters
    ----------
    shape : (int, int)
        Image ``(height, width)`` in px.
    center_px : (float, float), optional
        Drum centre ``(x, y)``; default the image centre (may be fractional).
    radius_px : float, optional
        Inner rim radius; default ``0.44 * min(height, width)``.
    theta_deg : float
        Surface inclination, in (0, 90) degrees.
    rotation : {"ccw", "cw"}
        ``"ccw"``: the surface rises on the right.
    h_over_r : float
        Fill as ``H/R`` in (0, 2): 1 is half full, < 1 below half, > 1 above half.
    c_px : float, optional
        Signed offset of the surface line from the centre, overrides ``h_over_r``.
    grain_diameter_px : float
        Mean grain diameter (3 % spread).
    seed : int or None
        Random seed (packing, grain looks, noise).
    noise : float
        Sensor noise sigma as a fraction of full scale.
    blur_px : float
        Optical blur, Gaussian sigma in px (0: none).
    bit_depth : {8, 16}
    rim : {"lit", "dark"}
        A bright rim ring on a dark housing, or a black ring on a lighter housing.
    rim_width_px : float, optional
        Width of the rim ring; default ``max(3, 0.035 R)``.
    measure_area_fraction : bool
        Fill :attr:`FrameTruth.area_fraction` (costs a little); NaN otherwise.

    Returns
    -------
    frame : (h, w) uint8 or uint16 array
    truth : FrameTruth

    Raises
    ------
    InputError
        Impossible geometry: drum outside the image, surface outside the drum, grains too big.
    """
    h, w = int(shape[0]), int(shape[1])
    if center_px is None:
        center_px = ((w - 1) / 2.0, (h - 1) / 2.0)
    if radius_px is None:
        radius_px = 0.44 * min(h, w)
    if rim_width_px is None:
        rim_width_px = _default_rim_width(radius_px)
    if c_px is None:
        if not (0.0 < h_over_r < 2.0):
            raise InputError(f"fill H/R must be in (0, 2), got {h_over_r}")
        c_px = radius_px * (1.0 - h_over_r)
    center_px = (float(center_px[0]), float(center_px[1]))
    _check_geometry(
        (h, w), center_px, radius_px, theta_deg, rotation, c_px, grain_diameter_px, rim_width_px
    )
    if bit_depth not in (8, 16):
        raise InputError(f"bit depth must be 8 or 16, got {bit_depth}")
    rng = np.random.default_rng(seed)
    theta_rad = math.radians(theta_deg)
    xy = pack_bed(
        rng,
        radius_px=radius_px,
        c_px=c_px,
        theta_rad=theta_rad,
        rotation=rotation,
        grain_diameter_px=grain_diameter_px,
    )
    radius, bright, angle = _grain_looks(rng, len(xy), grain_diameter_px)
    img = render_background((h, w), center_px, radius_px, rim=rim, rim_width_px=rim_width_px)
    render_grains(
        img,
        center_px[0] + xy[:, 0],
        center_px[1] - xy[:, 1],
        radius,
        bright,
        angle_rad=angle,
        mark=GRAIN_MARK,
    )
    frame = finish_frame(img, rng, blur_px=blur_px, noise=noise, bit_depth=bit_depth)
    area = float("nan")
    if measure_area_fraction:
        _, e_z = surface_basis(theta_rad, rotation)
        area = _coverage_fraction(xy[:, 0], xy[:, 1], radius, R=radius_px, c=c_px, e_z=e_z)
    truth = FrameTruth(
        shape=(h, w),
        center_px=center_px,
        radius_px=float(radius_px),
        theta_deg=float(theta_deg),
        rotation=rotation,
        c_px=float(c_px),
        H_px=float(radius_px - c_px),
        grain_diameter_px=float(grain_diameter_px),
        n_grains=len(xy),
        area_fraction=area,
        bit_depth=int(bit_depth),
    )
    return frame, truth


# moving grains: a prescribed, divergence-free flow with an exact profile on Sigma

RPM = RAD_S_PER_RPM  # rad/s per rpm (drumpiv.units)
DENSITY_SLACK = 0.0
INIT_DARTS = 60
RESEED_DARTS = 30.0  # darts per grain area of the edge ring, per frame
COUNT_RADIUS_D = 2.5
RESEED_RING_D = 1.5


@dataclass(frozen=True)
class SynthParams:
    """Everything that defines a synthetic drum video (SI inside; pixels where named ``_px``).

    Construction validates the parameters and raises :class:`~drumpiv.errors.InputError` with
    the reason for impossible ones (surface outside the drum, grains bigger than the bed, no
    flowing layer, fps or size nonsense).

    Attributes
    ----------
    width_px, height_px : int
        Image size.
    fps : float
        Frame rate.
    duration_s : float
        Video length; ``n_frames = round(duration_s * fps)`` unless ``n_frames`` is given.
    n_frames : int, optional
        Number of frames (overrides ``duration_s``).
    drum_diameter_m : float
        Inner drum diameter (the paper's drum: 0.28 m).
    drum_diameter_px : float, optional
        Its size in the image; default ``0.88 * min(width, height)``. Sets the scale.
    center_px : (float, float), optional
        Drum centre ``(x, y)``; default the image centre.
    d_m : float
        Grain diameter (the paper's grains: 12 mm).
    theta_deg : float
        Mean free-surface angle.
    rotation : {"ccw", "cw"}
        Rotation sense as the camera sees it (``"ccw"``: surface rises on the right).
    h_over_r : float
        Fill, ``H/R`` in (0, 2) (1: half full).
    omega_rad_s : float
        Drum speed magnitude (the CLI takes rpm).
    k, xi : float
        Model constants (eq:shear_rate).
    zs_over_h, lambda_over_h : float
        ``z_s/H`` and ``lambda/H`` of the model (``z0 = z_s + lambda``).
    noise : float
        Sensor noise sigma, fraction of full scale.
    blur_px : float
        Optical blur, Gaussian sigma in px.
    bit_depth : {8, 16}
        Frames' depth (videos are written 8 bit; image folders keep 16).
    jpeg_quality : int, optional
        Pass every frame through JPEG at this quality (compression artefacts of any codec).
    codec : str, optional
        Video FourCC (default 'mp4v' for .mp4, 'MJPG' for .avi).
    quality : int, optional
        Encoder quality where the backend honours it (MJPG).
    image_format : {"png", "tif"}
        Format of image-folder output.
    theta_jitter_deg : float
        Standard deviation of a slow random walk of the surface angle about ``theta_deg``
        (an Ornstein-Uhlenbeck process of correlation time ``theta_jitter_time_s``).
    theta_jitter_time_s : float
    rim : {"lit", "dark"}
    grain_mark : float
        Depth of the dark spot that shows each grain's rotation (0: none).
    substeps : int
        RK4 steps per frame interval.
    seed : int
        Random seed; the same parameters give the same video.
    """

    width_px: int = 1280
    height_px: int = 720
    fps: float = 60.0
    duration_s: float = 2.0
    n_frames: int | None = None
    drum_diameter_m: float = 0.28
    drum_diameter_px: float | None = None
    center_px: tuple[float, float] | None = None
    d_m: float = 0.012
    theta_deg: float = 30.0
    rotation: str = "ccw"
    h_over_r: float = 1.0
    omega_rad_s: float = 4.0 * RPM
    k: float = 1.0
    xi: float = 2.0
    zs_over_h: float = 0.6
    lambda_over_h: float = 0.3
    noise: float = 0.02
    blur_px: float = 0.7
    bit_depth: int = 8
    jpeg_quality: int | None = None
    codec: str | None = None
    quality: int | None = None
    image_format: str = "png"
    theta_jitter_deg: float = 0.0
    theta_jitter_time_s: float = 0.5
    rim: str = "lit"
    grain_mark: float = GRAIN_MARK
    substeps: int = 2
    seed: int = 0

    def __post_init__(self):
        _validate_params(self)

    # derived quantities, SI
    @property
    def frames(self) -> int:
        """Number of frames of the video."""
        if self.n_frames is not None:
            return int(self.n_frames)
        return int(round(self.duration_s * self.fps))

    @property
    def dt_s(self) -> float:
        return 1.0 / self.fps

    @property
    def R_m(self) -> float:
        return 0.5 * self.drum_diameter_m

    @property
    def H_m(self) -> float:
        return self.h_over_r * self.R_m

    @property
    def c_m(self) -> float:
        return self.R_m - self.H_m

    @property
    def z_s_m(self) -> float:
        return self.zs_over_h * self.H_m

    @property
    def lambda_m(self) -> float:
        return self.lambda_over_h * self.H_m

    @property
    def theta_rad(self) -> float:
        return math.radians(self.theta_deg)

    @property
    def radius_px(self) -> float:
        dpx = self.drum_diameter_px
        if dpx is None:
            dpx = 0.88 * min(self.width_px, self.height_px)
        return 0.5 * float(dpx)

    @property
    def px_per_m(self) -> float:
        return self.radius_px / self.R_m

    @property
    def d_px(self) -> float:
        return self.d_m * self.px_per_m

    @property
    def center(self) -> tuple[float, float]:
        if self.center_px is not None:
            return (float(self.center_px[0]), float(self.center_px[1]))
        return ((self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0)

    def model_kwargs(self) -> dict:
        """Keyword arguments of :func:`drumpiv.model.equations.velocity_profile` for this drum."""
        return {
            "theta_rad": self.theta_rad,
            "H_m": self.H_m,
            "R_m": self.R_m,
            "d_m": self.d_m,
            "omega_rad_s": self.omega_rad_s,
            "k": self.k,
            "xi": self.xi,
            "z_s_m": self.z_s_m,
            "lambda_m": self.lambda_m,
        }

    def to_dict(self) -> dict:
        return asdict(self)


def _validate_params(p: SynthParams) -> None:
    def need(cond, msg):
        if not cond:
            raise InputError(msg)

    def finite(*names):
        for n in names:
            v = getattr(p, n)
            need(
                isinstance(v, int | float) and math.isfinite(v),
                f"{n} must be a finite number, got {v!r}",
            )

    finite(
        "fps",
        "duration_s",
        "drum_diameter_m",
        "d_m",
        "theta_deg",
        "h_over_r",
        "omega_rad_s",
        "k",
        "xi",
        "zs_over_h",
        "lambda_over_h",
        "noise",
        "blur_px",
        "theta_jitter_deg",
        "theta_jitter_time_s",
        "grain_mark",
    )
    need(
        32 <= p.width_px <= 8192 and 32 <= p.height_px <= 8192,
        f"image size must be 32..8192 px a side, got {p.width_px}x{p.height_px}",
    )
    need(0.1 <= p.fps <= 10000, f"fps must be in [0.1, 10000], got {p.fps}")
    need(
        p.n_frames is None or p.n_frames >= 2,
        f"a video needs at least 2 frames, got n_frames={p.n_frames}",
    )
    need(p.n_frames is not None or p.duration_s > 0, f"duration must be > 0 s, got {p.duration_s}")
    need(
        2 <= p.frames <= 1_000_000,
        f"a video needs 2 to 1e6 frames; duration {p.duration_s} s at {p.fps} fps gives {p.frames}",
    )
    need(p.drum_diameter_m > 0, f"drum diameter must be > 0 m, got {p.drum_diameter_m}")
    need(p.d_m > 0, f"grain diameter must be > 0 m, got {p.d_m}")
    need(p.rotation in ROTATIONS, f"rotation must be one of {ROTATIONS}, got {p.rotation!r}")
    need(0.0 < p.theta_deg < 90.0, f"theta must be in (0, 90) degrees, got {p.theta_deg}")
    need(
        0.0 < p.h_over_r < 2.0,
        f"fill H/R = {p.h_over_r} puts the free surface outside the drum: use 0 < H/R < 2",
    )
    need(p.omega_rad_s >= 0, f"drum speed is a magnitude (>= 0), got {p.omega_rad_s} rad/s")
    need(p.k > 0 and p.xi > 0, f"k and xi must be > 0, got k={p.k}, xi={p.xi}")
    need(p.lambda_over_h > 0, f"lambda/H must be > 0, got {p.lambda_over_h}")
    need(-2.0 <= p.zs_over_h <= 2.0, f"z_s/H must be within [-2, 2], got {p.zs_over_h}")
    need(0 <= p.noise <= 0.5, f"noise must be in [0, 0.5] of full scale, got {p.noise}")
    need(0 <= p.blur_px <= 20, f"blur must be in [0, 20] px, got {p.blur_px}")
    need(p.bit_depth in (8, 16), f"bit depth must be 8 or 16, got {p.bit_depth}")
    need(
        p.jpeg_quality is None or 1 <= p.jpeg_quality <= 100,
        f"JPEG quality must be 1..100, got {p.jpeg_quality}",
    )
    need(p.quality is None or 0 <= p.quality <= 100, f"quality must be 0..100, got {p.quality}")
    need(
        p.codec is None or (isinstance(p.codec, str) and len(p.codec) == 4),
        f"codec must be a four-character code such as 'mp4v', got {p.codec!r}",
    )
    need(
        p.image_format in IMAGE_FORMATS,
        f"image format must be one of {IMAGE_FORMATS}, got {p.image_format!r}",
    )
    need(
        0 <= p.theta_jitter_deg <= 5,
        f"theta jitter must be in [0, 5] deg, got {p.theta_jitter_deg}",
    )
    need(p.theta_jitter_time_s > 0, "theta jitter time must be > 0 s")
    need(p.rim in RIMS, f"rim must be one of {RIMS}, got {p.rim!r}")
    need(0 <= p.grain_mark <= 1, f"grain mark must be in [0, 1], got {p.grain_mark}")
    need(isinstance(p.substeps, int) and 1 <= p.substeps <= 100, "substeps must be 1..100")
    if p.drum_diameter_px is not None:
        need(p.drum_diameter_px > 0, f"drum diameter in px must be > 0, got {p.drum_diameter_px}")
    R_px = p.radius_px
    _check_geometry(
        (p.height_px, p.width_px),
        p.center,
        R_px,
        p.theta_deg,
        p.rotation,
        p.c_m * p.px_per_m,
        p.d_px,
        _default_rim_width(R_px),
    )
    # the flow: a flowing layer must exist, and move less than a quarter drum per frame
    from drumpiv.model.equations import drum_velocity, velocity_profile

    v_top = float(velocity_profile(np.array([p.H_m]), **p.model_kwargs())[0])
    vr_top = v_top - float(drum_velocity(np.array([p.H_m]), p.omega_rad_s, p.R_m)[0])
    vr_top_px = vr_top * p.px_per_m / p.fps
    need(
        v_top > 0 and vr_top_px >= 0.05,
        f"no flowing layer: with z_s/H = {p.zs_over_h}, lambda/H = {p.lambda_over_h}, "
        f"k = {p.k} the surface moves at {v_top:.3g} m/s (relative to the drum "
        f"{vr_top_px:.3g} px/frame); the surface must flow downhill",
    )
    need(
        max(abs(v_top), p.omega_rad_s * p.R_m) * p.px_per_m / p.fps <= 0.25 * R_px,
        f"the grains move more than a quarter of the drum radius per frame "
        f"({v_top * p.px_per_m / p.fps:.1f} px at {p.fps} fps): raise the fps",
    )


def _theta_series(p: SynthParams, rng: np.random.Generator) -> np.ndarray:
    """Surface angle per frame (rad): constant, or an Ornstein-Uhlenbeck walk about the mean
    whose stationary standard deviation is ``theta_jitter_deg``."""
    n = p.frames
    if p.theta_jitter_deg <= 0:
        return np.full(n, p.theta_rad)
    a = math.exp(-p.dt_s / p.theta_jitter_time_s)
    sig = math.radians(p.theta_jitter_deg)
    x = np.empty(n)
    x[0] = sig * rng.standard_normal()
    kicks = sig * math.sqrt(1 - a * a) * rng.standard_normal(n)
    for i in range(1, n):
        x[i] = a * x[i - 1] + kicks[i]
    x -= x.mean()  # the truth's mean angle is exactly theta_deg
    return p.theta_rad + x


@dataclass
class GrainSnapshot:
    """Grain state at one frame (drum frame, metres; image pixels for drawing).

    ``ids`` are stable over the video; ``visible`` marks the grains drawn (their disk lies in
    the bed). ``theta_rad`` and ``c_m`` give that frame's surface line. ``radius_m`` and
    ``angle_rad`` (the orientation of each grain's mark, counter-clockwise) are what the
    grain truth (:class:`GrainTruth`) needs of the drawing; ``None`` when not given. Grains
    are drawn in array order (later ones cover earlier ones).
    """

    frame: int
    time_s: float
    ids: np.ndarray
    X_m: np.ndarray
    Y_m: np.ndarray
    visible: np.ndarray
    theta_rad: float
    c_m: float
    radius_m: np.ndarray | None = None
    angle_rad: np.ndarray | None = None


class GrainFlow:
    """Grains advected by solid-body rotation plus a shear flow parallel to the surface.

    The field (drum frame) is ``u(P) = Omega-rotation(P) + v_r(z(P)) e_x`` with
    ``v_r(z) = v_model(z) - v_d(z)``, ``v_d(z) = -Omega (R - z)`` and ``z(P) = e_z . P + R``;
    ``v_model`` is :func:`drumpiv.model.equations.velocity_profile` (eq:shear_rate integrated).
    Along
    ``e_x`` the rotation contributes ``-Omega (R - z)`` at every ``x_s``, so ``u . e_x`` is
    exactly ``v_model(z)`` on Sigma (and everywhere); rotation and a parallel shear are both
    divergence-free, so the grain density is conserved along the flow.

    Grains fill a reservoir disk larger than the drum (the drum plus a few diameters), also
    above the surface line; only those whose disk lies in the bed are drawn. Material that
    enters the bed (through the line on the downhill side, where the rotation pushes it in,
    or through the wall near the chord's ends) thus comes from a reservoir of the same
    density, and the bed never opens holes. Grains that leave the reservoir are dropped;
    holes open only in its edge ring (wider than a frame's displacement, invisible), where
    new grains are seeded by random sequential addition up to the initial number density.
    No grain is ever created or removed in the bed itself: grains only enter and leave it
    by crossing the wall or the surface line, far from Sigma's axis (the rotation's normal
    velocity at the line is ``Omega x_s``). Between non-interacting grains, the shear opens
    gaps and overlaps in the flowing layer; the coarse density stays that of the packing.

    Positions are integrated with RK4 (``substeps`` per frame); ``v_r`` is tabulated on a
    fine grid in ``z`` from the model (linear interpolation error < 1e-6 of max|v|), constant
    above the surface and zero below the wall.
    """

    def __init__(self, params: SynthParams, rng: np.random.Generator | None = None):
        from drumpiv.model.equations import drum_velocity, velocity_profile

        p = params
        self.p = p
        self.rng = np.random.default_rng(p.seed) if rng is None else rng
        self.R = p.R_m
        # the reservoir: the drum plus an invisible margin; its edge ring, where new grains
        # are seeded, is wider than the largest displacement per frame
        self.sign = 1.0 if p.rotation == "ccw" else -1.0
        self.theta = _theta_series(p, self.rng)
        self.frame = 0
        zg = np.linspace(0.0, p.H_m, 8193)
        self._zg = zg
        self._vr = velocity_profile(zg, **p.model_kwargs()) - drum_velocity(
            zg, p.omega_rad_s, p.R_m
        )
        self._vr[0] = 0.0
        self._ar = np.gradient(self._vr, zg)  # dv_r/dz, for the grains' spin only
        # the reservoir: the drum plus an invisible margin; its edge ring, where new grains
        # are seeded, is wider than the largest displacement per frame
        v_max = float(np.max(np.abs(self._vr))) + p.omega_rad_s * (p.R_m + 3.0 * p.d_m)
        self.ring_m = max(RESEED_RING_D * p.d_m, 1.5 * v_max * p.dt_s)
        self.r_res = p.R_m + 2.0 * p.d_m + self.ring_m
        # initial packing of the whole reservoir disk (the bed and its surroundings)
        d_res = 2.0 * self.r_res
        xy = pack_bed(
            self.rng,
            radius_px=self.r_res,
            c_px=-self.r_res + 1e-9,  # line above everything: the whole disk
            theta_rad=p.theta_rad,
            rotation=p.rotation,
            grain_diameter_px=p.d_m,
            n_darts=int(INIT_DARTS * d_res * d_res / (0.25 * math.pi * (0.76 * p.d_m) ** 2)),
        )
        self.X = xy[:, 0].copy()
        self.Y = xy[:, 1].copy()
        # the bed's number density, away from the packing's edge: holes are refilled to it
        r_in = self.r_res - 3.0 * p.d_m
        self.density_m2 = float(np.sum(self.X**2 + self.Y**2 < r_in**2)) / (math.pi * r_in**2)
        n = len(self.X)
        self.ids = np.arange(n)
        self._next_id = n
        self.radius_m, self.bright, self.angle = _grain_looks(self.rng, n, p.d_m)

    # ---- the field
    def surface(self, frame_or_time: float):
        """(theta_rad, c_m) of the surface line at a (fractional) frame index.

        With theta jitter the line turns about its foot on Sigma's axis of the mean line, so
        ``c = c_mean cos(theta - theta_mean)``.
        """
        i = min(max(frame_or_time, 0.0), len(self.theta) - 1.0)
        i0 = int(math.floor(i))
        i1 = min(i0 + 1, len(self.theta) - 1)
        th = self.theta[i0] + (i - i0) * (self.theta[i1] - self.theta[i0])
        return th, self.p.c_m * math.cos(th - self.p.theta_rad)

    def v_relative(self, z_m):
        """v_r(z) = v_model(z) - v_d(z) (m/s), constant above H, zero below the wall."""
        return np.interp(z_m, self._zg, self._vr)

    def velocity(self, X, Y, frame_or_time: float):
        """Field ``u`` at drum-frame points (m) -> (u_X, u_Y) in m/s."""
        th, c = self.surface(frame_or_time)
        e_x, e_z = surface_basis(th, self.p.rotation)
        z = X * e_z[0] + Y * e_z[1] + self.R
        vr = self.v_relative(z)
        om = self.sign * self.p.omega_rad_s
        return -om * Y + vr * e_x[0], om * X + vr * e_x[1]

    def spin(self, X, Y, frame_or_time: float):
        """Local rotation rate of the grains, half the vorticity (rad/s, counter-clockwise)."""
        th, _ = self.surface(frame_or_time)
        e_x, e_z = surface_basis(th, self.p.rotation)
        z = X * e_z[0] + Y * e_z[1] + self.R
        a = np.interp(z, self._zg, self._ar, left=0.0, right=0.0)
        det = e_x[0] * e_z[1] - e_x[1] * e_z[0]
        return self.sign * self.p.omega_rad_s - 0.5 * det * a

    # ---- one frame
    def visible(self, X=None, Y=None, frame=None):
        X = self.X if X is None else X
        Y = self.Y if Y is None else Y
        th, c = self.surface(self.frame if frame is None else frame)
        _, e_z = surface_basis(th, self.p.rotation)
        r = self.radius_m
        return (X * X + Y * Y <= (self.R - r) ** 2) & (X * e_z[0] + Y * e_z[1] <= -c - r)

    def snapshot(self) -> GrainSnapshot:
        th, c = self.surface(self.frame)
        return GrainSnapshot(
            frame=self.frame,
            time_s=self.frame * self.p.dt_s,
            ids=self.ids.copy(),
            X_m=self.X.copy(),
            Y_m=self.Y.copy(),
            visible=self.visible(),
            theta_rad=th,
            c_m=c,
            radius_m=self.radius_m.copy(),
            angle_rad=self.angle.copy(),
        )

    def step(self) -> None:
        """Advance one frame interval: RK4 sub-steps, spin, drop what left, seed holes."""
        p = self.p
        n_sub = p.substeps
        h = p.dt_s / n_sub
        X, Y = self.X, self.Y
        f0 = float(self.frame)
        for k in range(n_sub):
            t = f0 + k / n_sub
            th = 0.5 / n_sub
            k1x, k1y = self.velocity(X, Y, t)
            k2x, k2y = self.velocity(X + 0.5 * h * k1x, Y + 0.5 * h * k1y, t + th)
            k3x, k3y = self.velocity(X + 0.5 * h * k2x, Y + 0.5 * h * k2y, t + th)
            k4x, k4y = self.velocity(X + h * k3x, Y + h * k3y, t + 2 * th)
            Xn = X + h / 6.0 * (k1x + 2 * k2x + 2 * k3x + k4x)
            Yn = Y + h / 6.0 * (k1y + 2 * k2y + 2 * k3y + k4y)
            self.angle = self.angle + h * self.spin(0.5 * (X + Xn), 0.5 * (Y + Yn), t + th)
            X, Y = Xn, Yn
        self.X, self.Y = X, Y
        self.frame += 1
        keep = X * X + Y * Y <= self.r_res**2
        if not keep.all():
            self._select(keep)
        self._reseed()

    def _select(self, keep):
        self.X, self.Y, self.ids = self.X[keep], self.Y[keep], self.ids[keep]
        self.radius_m, self.bright = self.radius_m[keep], self.bright[keep]
        self.angle = self.angle[keep]

    def _reseed(self) -> None:
        p = self.p
        # darts in the reservoir's edge ring only, where material flows in (the ring is
        # wider than what flows in per frame); inside, the flow is incompressible and conserves
        # the density: filling the gaps that shear opens between non-interacting grains would
        # densify the bed.
        r1 = self.r_res
        r0 = r1 - self.ring_m
        area = math.pi * (r1 * r1 - r0 * r0)
        n_darts = int(RESEED_DARTS * area / (0.25 * math.pi * (0.76 * p.d_m) ** 2)) + 1
        rr = np.sqrt(self.rng.uniform(r0 * r0, r1 * r1, n_darts))
        ph = self.rng.uniform(0.0, 2.0 * math.pi, n_darts)
        cx, cy = rr * np.cos(ph), rr * np.sin(ph)
        s_min = 0.76 * p.d_m
        n_cells = int(math.ceil(2 * r1 / s_min))
        acc = _dart_throw(
            self.X, self.Y, cx, cy, s_min, -r1, -r1, n_cells, n_cells,
            COUNT_RADIUS_D * p.d_m, self.density_m2, r1, DENSITY_SLACK,
        )  # fmt: skip
        m = int(acc.sum())
        if m:
            rad, br, ang = _grain_looks(self.rng, m, p.d_m)
            self.X = np.concatenate([self.X, cx[acc]])
            self.Y = np.concatenate([self.Y, cy[acc]])
            self.ids = np.concatenate([self.ids, np.arange(self._next_id, self._next_id + m)])
            self._next_id += m
            self.radius_m = np.concatenate([self.radius_m, rad])
            self.bright = np.concatenate([self.bright, br])
            self.angle = np.concatenate([self.angle, ang])


def _jpeg_roundtrip(frame: np.ndarray, quality: int) -> np.ndarray:
    f8 = _to_8bit(frame)
    ok, buf = cv2.imencode(".jpg", f8, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    out = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    if frame.dtype == np.uint16:
        return out.astype(np.uint16) * 257
    return out


def iter_synth_frames(params: SynthParams, *, grains: bool = False):
    """Generate the frames of a synthetic drum video one by one (nothing holds the video).

    Parameters
    ----------
    params : SynthParams
    grains : bool
        Also yield each frame's :class:`GrainSnapshot` (positions before drawing), for tests
        and for checking the truth.

    Yields
    ------
    frame : (height, width) uint8/uint16 array
        or ``(frame, GrainSnapshot)`` when ``grains`` is true.
    """
    p = params
    rng = np.random.default_rng(p.seed)
    flow = GrainFlow(p, rng)
    noise_rng = np.random.default_rng([p.seed, 1])
    cx, cy = p.center
    R_px = p.radius_px
    s = p.px_per_m
    background = render_background((p.height_px, p.width_px), (cx, cy), R_px, rim=p.rim)
    for i in range(p.frames):
        if i > 0:
            flow.step()
        vis = flow.visible()
        img = background.copy()
        render_grains(
            img,
            cx + flow.X[vis] * s,
            cy - flow.Y[vis] * s,
            flow.radius_m[vis] * s,
            flow.bright[vis],
            angle_rad=flow.angle[vis],
            mark=p.grain_mark,
        )
        frame = finish_frame(
            img, noise_rng, blur_px=p.blur_px, noise=p.noise, bit_depth=p.bit_depth
        )
        if p.jpeg_quality is not None:
            frame = _jpeg_roundtrip(frame, p.jpeg_quality)
        yield (frame, flow.snapshot()) if grains else frame


def grain_top_height(
    snap: GrainSnapshot, params: SynthParams, *, window_d: float = 2.0, half_width_d: float = 6.0
) -> float:
    """Mean height of the bed's upper envelope near Sigma (m): in windows of ``window_d`` d
    along ``e_x`` within ``half_width_d`` d of Sigma's axis, the top of the highest drawn grain.

    The surface line touches the highest grains; the envelope of a random bed lies a fraction
    of a grain below it on average, which is where an image-based detection puts the bed's edge.
    """
    p = params
    e_x, e_z = surface_basis(snap.theta_rad, p.rotation)
    v = snap.visible
    xs = snap.X_m[v] * e_x[0] + snap.Y_m[v] * e_x[1]
    top = snap.X_m[v] * e_z[0] + snap.Y_m[v] * e_z[1] + p.R_m + 0.5 * p.d_m
    edges = np.arange(-half_width_d, half_width_d + 1e-9, window_d) * p.d_m
    idx = np.digitize(xs, edges) - 1
    best = [top[idx == i].max() for i in range(len(edges) - 1) if np.any(idx == i)]
    return float(np.mean(best)) if best else float("nan")


# the grain truth: what the grains of the video do in Sigma (centres and texture)

#: Bin widths of the grain truth, in d: the profile's bins (``analyze``'s default ``bin_d``)
#: and a fine grid.
TRUTH_BIN_D = 0.5
TRUTH_FINE_BIN_D = 0.1
#: Sampling of the texture truth: rows per fine bin, columns per grain diameter.
_TEXTURE_ROWS_PER_FINE_BIN = 4
_TEXTURE_COLS_PER_D = 20
#: A bin's centre truth is defined where it holds at least this fraction of the median count
#: of the bins (the top 0.5 d bin holds only the few centres of grains smaller than d).
TRUTH_MIN_COUNT_FRACTION = 0.1


def _truth_edges(H_m: float, d_m: float, bin_d: float) -> np.ndarray:
    """Bin edges from the wall to H, about ``bin_d`` d wide, stretched to end at H.

    The rule of :func:`drumpiv.piv.profile.bin_edges` (restated here, so that the truth does not
    depend on the analysis code): ``round(H / (bin_d d))`` equal bins.
    """
    n = max(1, int(round(H_m / (bin_d * d_m))))
    return np.linspace(0.0, float(H_m), n + 1)


@numba.njit(cache=True)
def _paint_labels(xs, zs, r, x0, dx, nx, z0, dz, nz):  # pragma: no cover - numba
    """Index of the top-most disk over each sample point of a grid (``-1``: no grain).

    Sample ``(i, j)`` sits at ``(x0 + (j + 1/2) dx, z0 + (i + 1/2) dz)``; disks are painted
    in array order, so a later disk covers an earlier one, as :func:`render_grains` draws.
    """
    lab = np.full((nz, nx), -1, np.int64)
    for k in range(xs.shape[0]):
        j0 = max(int(math.floor((xs[k] - r[k] - x0) / dx - 0.5)), 0)
        j1 = min(int(math.ceil((xs[k] + r[k] - x0) / dx - 0.5)), nx - 1)
        i0 = max(int(math.floor((zs[k] - r[k] - z0) / dz - 0.5)), 0)
        i1 = min(int(math.ceil((zs[k] + r[k] - z0) / dz - 0.5)), nz - 1)
        r2 = r[k] * r[k]
        for i in range(i0, i1 + 1):
            ddz = z0 + (i + 0.5) * dz - zs[k]
            for j in range(j0, j1 + 1):
                ddx = x0 + (j + 0.5) * dx - xs[k]
                if ddx * ddx + ddz * ddz <= r2:
                    lab[i, j] = k
    return lab


class GrainTruth:
    """The velocity of the grains of a synthetic video in Sigma, frame pair by frame pair.

    Two truths, both from the generator's own grain positions (no image, no PIV), in the
    analysis conventions (:func:`drumpiv.camera.drum_frame.surface_coordinates`: ``z`` from the wall
    along ``e_z``, ``x_s`` along the surface, ``v_x > 0`` downhill, ``v_z`` along ``e_z``):

    * **centres**: per ``z`` bin, the mean ``v_x`` (and ``v_z``) of the drawn grains whose
      centres lie in the bin and in Sigma (``|x_s| <= slice_width_d d / 2``), over all the
      consecutive frame pairs of the video. A grain of a pair (drawn in both frames) sits at
      the midpoint of its two centres and moves at their displacement over the frame
      interval: the generator moves each grain rigidly along the field at its centre (RK4),
      so this is the grain's velocity, as a symmetric PIV pair sees it.
    * **texture**: what an ideal correlation of the image at height ``z`` follows, the
      velocity of the grain material on the line ``z`` in Sigma. The pair's grains, at their
      midpoints, are painted on a grid in Sigma (``_TEXTURE_COLS_PER_D`` columns per d,
      ``_TEXTURE_ROWS_PER_FINE_BIN`` rows per fine bin) in drawing order, so that a grain
      hidden by a later one does not count; each sample point covered by a grain carries that
      grain's velocity. A bin's texture truth is the mean over the covered sample points of
      its rows, i.e. the average of the grains' velocities weighted by the area of each grain
      visible in the bin (its chord on each line ``z``), over all pairs. The grains' images
      do not rotate: the shading is lit from a fixed light and moves with the centre; only
      the small dark mark (:data:`GRAIN_MARK`) turns with the grain's spin. The texture
      truth is therefore that of the translation. ``*_rolling_*`` adds the rigid rotation
      of each grain at its spin (``v + omega e_perp x (P - C)``): what the texture would
      follow if all of it turned with the grain; it bounds the mark's effect.

    Parameters
    ----------
    params : SynthParams
    slice_width_d : float
        Width of Sigma in d (``analyze``'s ``--slice-width-d``, default 6).

    Notes
    -----
    The bins are those of ``analyze`` on the true ``H`` (:func:`_truth_edges`), 0.5 d, and a
    fine grid of 0.1 d. Bins where the count of grain centres is below
    :data:`TRUTH_MIN_COUNT_FRACTION` of the median bin count are NaN in the centre truth
    (the counts are given): centres lie at ``z <= H - r``, so the top 0.5 d bin holds only
    the few grains smaller than d, within a few hundredths of d of its bottom edge.
    """

    def __init__(self, params: SynthParams, *, slice_width_d: float = 6.0):
        p = params
        self.p = p
        self.slice_width_d = float(slice_width_d)
        self.half_width_m = 0.5 * self.slice_width_d * p.d_m
        self.edges = _truth_edges(p.H_m, p.d_m, TRUTH_BIN_D)
        self.fine_edges = _truth_edges(p.H_m, p.d_m, TRUTH_FINE_BIN_D)
        n_rows = _TEXTURE_ROWS_PER_FINE_BIN * (len(self.fine_edges) - 1)
        self.dz = p.H_m / n_rows
        self.row_z = (np.arange(n_rows) + 0.5) * self.dz
        self.nx = max(1, int(round(self.slice_width_d * _TEXTURE_COLS_PER_D)))
        self.dx = 2.0 * self.half_width_m / self.nx
        self.col_x = -self.half_width_m + (np.arange(self.nx) + 0.5) * self.dx
        # per texture row: covered samples and the sums of their velocities
        self._row = np.zeros((5, n_rows))  # n, vx, vz, vx rolling, vz rolling
        # per bin of each grid: count, sums of vx, vz and z of the centres
        self._cen = {"": np.zeros((4, len(self.edges) - 1)),
                     "_fine": np.zeros((4, len(self.fine_edges) - 1))}  # fmt: skip
        self.n_pairs = 0

    def add_pair(self, s0: GrainSnapshot, s1: GrainSnapshot) -> None:
        """Add the frame pair ``(s0, s1)`` (consecutive snapshots with radii and angles)."""
        p = self.p
        _, i0, i1 = np.intersect1d(s0.ids, s1.ids, assume_unique=True, return_indices=True)
        order = np.argsort(i0)  # drawing order: the order of the generator's arrays
        i0, i1 = i0[order], i1[order]
        vis = s0.visible[i0] & s1.visible[i1]
        i0, i1 = i0[vis], i1[vis]
        dt = s1.time_s - s0.time_s
        X = 0.5 * (s0.X_m[i0] + s1.X_m[i1])
        Y = 0.5 * (s0.Y_m[i0] + s1.Y_m[i1])
        vX = (s1.X_m[i1] - s0.X_m[i0]) / dt
        vY = (s1.Y_m[i1] - s0.Y_m[i0]) / dt
        spin = (s1.angle_rad[i1] - s0.angle_rad[i0]) / dt
        r = s0.radius_m[i0]
        e_x, e_z = surface_basis(0.5 * (s0.theta_rad + s1.theta_rad), p.rotation)
        det = e_x[0] * e_z[1] - e_x[1] * e_z[0]
        xs = X * e_x[0] + Y * e_x[1]
        z = X * e_z[0] + Y * e_z[1] + p.R_m
        vx = vX * e_x[0] + vY * e_x[1]
        vz = vX * e_z[0] + vY * e_z[1]
        # centres
        in_sigma = np.abs(xs) <= self.half_width_m
        for key, edges in (("", self.edges), ("_fine", self.fine_edges)):
            nb = len(edges) - 1
            b = np.searchsorted(edges, z, side="right") - 1
            ok = in_sigma & (b >= 0) & (b < nb)
            acc = self._cen[key]
            acc[0] += np.bincount(b[ok], minlength=nb)
            acc[1] += np.bincount(b[ok], vx[ok], minlength=nb)
            acc[2] += np.bincount(b[ok], vz[ok], minlength=nb)
            acc[3] += np.bincount(b[ok], z[ok], minlength=nb)
        # texture: the grains that reach Sigma's grid, painted in drawing order
        near = (np.abs(xs) <= self.half_width_m + r) & (z >= -r) & (z <= p.H_m + r)
        k = np.nonzero(near)[0]
        lab = _paint_labels(
            np.ascontiguousarray(xs[k]), np.ascontiguousarray(z[k]), np.ascontiguousarray(r[k]),
            -self.half_width_m, self.dx, self.nx, 0.0, self.dz, len(self.row_z),
        )  # fmt: skip
        cov = lab >= 0
        g = k[np.where(cov, lab, 0)]  # grain index of each sample (masked where uncovered)
        w = cov.astype(float)
        dzg = self.row_z[:, None] - z[g]
        dxg = self.col_x[None, :] - xs[g]
        self._row[0] += w.sum(axis=1)
        self._row[1] += (w * vx[g]).sum(axis=1)
        self._row[2] += (w * vz[g]).sum(axis=1)
        # rigid rotation at the spin omega (counter-clockwise): omega e_perp x (P - C) has
        # -det omega (z - z_c) along e_x and det omega (x_s - x_c) along e_z
        self._row[3] += (w * (vx[g] - det * spin[g] * dzg)).sum(axis=1)
        self._row[4] += (w * (vz[g] + det * spin[g] * dxg)).sum(axis=1)
        self.n_pairs += 1

    def to_dict(self) -> dict:
        """The truth.json entries (``truth_centres_*``, ``truth_texture_*``, definitions)."""
        out = {
            "truth_grains_definition": (
                "truth_centres_*: mean v_x, v_z of the drawn grains whose centres lie in the z "
                "bin and in Sigma (|x_s| <= truth_slice_width_m / 2), over all consecutive "
                "frame pairs, a grain at the midpoint of its centres moving at their "
                "displacement / dt; NaN where the bin holds fewer than "
                f"{TRUTH_MIN_COUNT_FRACTION:g} of the median count. truth_texture_*: mean "
                "velocity of the grain covering each point of the bin's area in Sigma (the "
                "top-most drawn grain), i.e. the grains' velocities weighted by their visible "
                "area in the bin; *_rolling_* adds each grain's rigid rotation at its spin "
                "(the synth shading does not turn, only the grain's mark does). Bins: "
                "truth_z_edges_m (0.5 d, analyze's rule on the true H) and "
                "truth_fine_z_edges_m (0.1 d); z from the wall, v_x > 0 downhill."
            ),
            "truth_slice_width_m": 2.0 * self.half_width_m,
            "truth_n_pairs": self.n_pairs,
            "truth_z_edges_m": self.edges,
            "truth_fine_z_edges_m": self.fine_edges,
        }
        for key, edges in (("", self.edges), ("_fine", self.fine_edges)):
            n, sx, sz, szz = self._cen[key]
            ok = n >= TRUTH_MIN_COUNT_FRACTION * np.median(n[n > 0]) if np.any(n > 0) else n > 0
            with np.errstate(invalid="ignore", divide="ignore"):
                out[f"truth_centres{key}_z_m"] = 0.5 * (edges[:-1] + edges[1:])
                out[f"truth_centres{key}_vx_m_s"] = np.where(ok, sx / n, np.nan)
                out[f"truth_centres{key}_vz_m_s"] = np.where(ok, sz / n, np.nan)
                out[f"truth_centres{key}_z_mean_m"] = np.where(n > 0, szz / n, np.nan)
                out[f"truth_centres{key}_n"] = n.astype(int)
            nb = len(edges) - 1
            b = np.clip(np.searchsorted(edges, self.row_z, side="right") - 1, 0, nb - 1)
            sums = np.stack([np.bincount(b, row, minlength=nb) for row in self._row])
            rows = np.bincount(b, minlength=nb)
            with np.errstate(invalid="ignore", divide="ignore"):
                mean = sums[1:] / sums[0]
                out[f"truth_texture{key}_z_m"] = 0.5 * (edges[:-1] + edges[1:])
                out[f"truth_texture{key}_vx_m_s"] = mean[0]
                out[f"truth_texture{key}_vz_m_s"] = mean[1]
                out[f"truth_texture{key}_rolling_vx_m_s"] = mean[2]
                out[f"truth_texture{key}_rolling_vz_m_s"] = mean[3]
                n_samples = rows * self.nx * max(self.n_pairs, 1)
                out[f"truth_texture{key}_coverage"] = sums[0] / n_samples
        return out


def grain_truth(params: SynthParams, *, slice_width_d: float = 6.0) -> dict:
    """The grain truth of a synthetic video (:class:`GrainTruth`) without drawing it.

    The generator's grains are moved exactly as :func:`iter_synth_frames` moves them (the
    same random stream; the drawing takes no random numbers), so this is the truth of the
    video those parameters make.
    """
    p = params
    flow = GrainFlow(p, np.random.default_rng(p.seed))
    acc = GrainTruth(p, slice_width_d=slice_width_d)
    prev = flow.snapshot()
    for _ in range(1, p.frames):
        flow.step()
        snap = flow.snapshot()
        acc.add_pair(prev, snap)
        prev = snap
    return acc.to_dict()


def synth_truth(params: SynthParams, theta_rad_per_frame=None, grains: dict | None = None) -> dict:
    """The truth of a synthetic video (what ``truth.json`` holds), from its parameters.

    ``profile_vx_m_s`` is :func:`drumpiv.model.equations.velocity_profile` on ``profile_z_m``
    (steps of
    d/4 from 0 to H): the exact v_x(z) along Sigma, the continuum field the grains move in.
    ``grains`` (:meth:`GrainTruth.to_dict`, or :func:`grain_truth`) adds what the grains of
    the video do: ``truth_centres_*`` and ``truth_texture_*`` (see :class:`GrainTruth`).
    """
    from drumpiv.model.equations import derived_quantities, drum_velocity, velocity_profile

    p = params
    z = np.arange(0.0, p.H_m, 0.25 * p.d_m)
    z = np.append(z, p.H_m) if p.H_m - z[-1] > 1e-12 else z
    vx = velocity_profile(z, **p.model_kwargs())
    der = derived_quantities(z_s_m=p.z_s_m, lambda_m=p.lambda_m, xi=p.xi, H_m=p.H_m)
    truth = {
        "generator": "drumpiv synth (prescribed field, no DEM)",
        "theta_deg": p.theta_deg,
        "H_m": p.H_m,
        "R_m": p.R_m,
        "c_m": p.c_m,
        "h_over_r": p.h_over_r,
        "d_m": p.d_m,
        "d_px": p.d_px,
        "omega_rad_s": p.omega_rad_s,
        "omega_rpm": p.omega_rad_s / RPM,
        "rotation": p.rotation,
        "px_per_m": p.px_per_m,
        "m_per_px": 1.0 / p.px_per_m,
        "center_px": list(p.center),
        "radius_px": p.radius_px,
        "drum_diameter_m": p.drum_diameter_m,
        "width_px": p.width_px,
        "height_px": p.height_px,
        "fps": p.fps,
        "n_frames": p.frames,
        "bit_depth": p.bit_depth,
        "k": p.k,
        "xi": p.xi,
        "z_s_m": p.z_s_m,
        "lambda_m": p.lambda_m,
        "z0_m": der["z0_m"],
        "l_m": der["l_m"],
        "zs_over_H": p.zs_over_h,
        "z0_over_H": der["z0_over_H"],
        "lambda_over_H": der["lambda_over_H"],
        "surface_definition": "grain disks lie below the line z = H (their tops touch it)",
        "max_speed_px_per_frame": float(np.max(np.abs(vx))) * p.px_per_m / p.fps,
        "profile_z_m": z,
        "profile_vx_m_s": vx,
        "profile_vd_m_s": drum_velocity(z, p.omega_rad_s, p.R_m),
        "params": p.to_dict(),
    }
    if theta_rad_per_frame is not None and p.theta_jitter_deg > 0:
        th = np.asarray(theta_rad_per_frame)
        truth["theta_deg_per_frame"] = np.degrees(th)
        truth["H_m_per_frame"] = p.R_m - p.c_m * np.cos(th - p.theta_rad)
        truth["theta_deg_std"] = float(np.degrees(th).std())
    if grains is not None:
        truth.update(grains)
    return truth


def write_synth_video(
    path: str | os.PathLike,
    params: SynthParams,
    *,
    truth_path: str | os.PathLike | None = None,
    progress=None,
) -> dict:
    """Write a synthetic drum video (or image folder) and ``truth.json`` beside it.

    Parameters
    ----------
    path : path
        ``.mp4`` (default codec 'mp4v'), ``.avi`` ('MJPG'), ``.mov``, ``.mkv``; a path with no
        suffix is a folder of images (``params.image_format``, 8 or 16 bit).
    params : SynthParams
    truth_path : path, optional
        Default ``truth.json`` in the folder that holds ``path``.
    progress : callable ``(i, n)``, optional
        Called after each frame.

    Returns
    -------
    dict
        The truth (also written), plus ``video`` and ``truth_path``. It also holds
        ``calibration`` (the exact calibration TOML written beside the video,
        :func:`write_exact_calibration`) and ``analyze_command`` (:func:`analyze_command`: the
        ``drumpiv analyze`` line with that calibration, the grain diameter, Omega and the
        model's k and xi, so that its fit.json compares with this truth).

    Notes
    -----
    The video, then the calibration, then ``truth.json`` are written, each complete or not at
    all; stale ones from an earlier run are removed first, so a failed run leaves no truth.
    """
    from drumpiv.io import write_json

    path = Path(path)
    truth_path = Path(truth_path) if truth_path is not None else path.parent / "truth.json"
    p = params
    for stale in (truth_path, calibration_path_for(path)):
        if stale.is_file():
            stale.unlink()
    gen = iter_synth_frames(p, grains=True)
    thetas, tops = [], []
    grains = GrainTruth(p)
    prev = []

    def frames():
        for i, (frame, snap) in enumerate(gen):
            thetas.append(snap.theta_rad)
            if i == 0:
                tops.append(grain_top_height(snap, p))
            else:
                grains.add_pair(prev[0], snap)
            prev[:] = [snap]
            yield frame
            if progress is not None:
                progress(i + 1, p.frames)

    out, n = write_frames(
        path, frames(), fps=p.fps, codec=p.codec, quality=p.quality, image_format=p.image_format
    )
    truth = synth_truth(p, theta_rad_per_frame=thetas, grains=grains.to_dict())
    # a diagnostic, not the truth: where an image's bed edge is expected on Sigma
    truth["H_grain_tops_m"] = tops[0] if tops else None
    truth["video"] = str(out)
    truth["n_frames"] = n
    cal_path = write_exact_calibration(
        out,
        center_px=p.center,
        radius_px=p.radius_px,
        m_per_px=1.0 / p.px_per_m,
        fps=p.fps,
        image_size=(p.width_px, p.height_px),
        rotation=p.rotation,
        theta_deg=p.theta_deg,
        written_by="drumpiv synth",
    )
    # the model's k and xi: the video's profile does not depend on them, its fit.json does
    extra = ["--k", f"{p.k:.12g}", "--xi", f"{p.xi:.12g}"]
    if out.suffix.lower() not in VIDEO_SUFFIXES:  # an image folder carries no frame rate
        extra += ["--fps", f"{p.fps:.12g}"]
    truth["calibration"] = str(cal_path)
    truth["analyze_command"] = analyze_command(
        out, cal_path, grain_diameter_m=p.d_m, omega_rad_s=p.omega_rad_s, extra_args=extra
    )
    write_json(truth_path, truth)
    truth["truth_path"] = str(truth_path)
    return truth
