"""Synthetic drum frames and videos whose truth is exact (no DEM).

Two levels, one renderer:

* **Static lab-like frames** (for the rim and free-surface detection):
  :func:`drum_frame` returns a grey frame -- dark drum interior, a visible rim (lit or dark),
  a dark outside, and a dense bed of lit, shaded grains below a line of known angle -- and a
  :class:`FrameTruth` (centre, radius, theta, c, H in pixels).
* **Moving grains** (added in a later step, see :func:`iter_synth_frames`).

Writers stream frame by frame: :func:`write_frames` writes an iterable of frames to a video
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

Examples
--------
>>> frame, truth = drum_frame((480, 640), theta_deg=30.0, rotation="ccw", h_over_r=0.9,
...                           grain_diameter_px=16.0, seed=1)
>>> frame.dtype, frame.shape, round(truth.theta_deg, 1)
(dtype('uint8'), (480, 640), 30.0)
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numba
import numpy as np

from drumpiv.errors import InputError
from drumpiv.geometry import ROTATIONS, surface_basis

__all__ = [
    "FrameTruth",
    "RIMS",
    "VIDEO_SUFFIXES",
    "drum_frame",
    "pack_bed",
    "render_background",
    "render_grains",
    "finish_frame",
    "write_frames",
]

RIMS = ("lit", "dark")
VIDEO_SUFFIXES = {".mp4": "mp4v", ".avi": "MJPG", ".mov": "mp4v", ".mkv": "mp4v"}
IMAGE_FORMATS = ("png", "tif")

# Grey levels (0..1) of the scene. The interior is dark as behind the drum's back glass; a lit rim
# is a bright ring on a dark housing, a dark rim a black ring on a lighter housing.
_LEVELS = {
    "lit": {"interior": 0.07, "rim": 0.80, "outside": 0.12},
    "dark": {"interior": 0.10, "rim": 0.01, "outside": 0.32},
}
# Light from the upper left, slightly in front: grains get a lit side and a highlight.
_LIGHT = np.array([-0.35, 0.45, 0.82]) / np.linalg.norm([-0.35, 0.45, 0.82])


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


# --------------------------------------------------------------------------------------------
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


# --------------------------------------------------------------------------------------------
# packing: random sequential addition on a cell grid (numba)


@numba.njit(cache=True)
def _dart_throw(ex, ey, cx, cy, s_min, x0, y0, nx, ny):  # pragma: no cover - numba
    """Accept candidates (cx, cy) in order if no grain (existing or accepted) is within s_min."""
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
    for k in range(n_c):
        ix = min(max(int((cx[k] - x0) / s_min), 0), nx - 1)
        iy = min(max(int((cy[k] - y0) / s_min), 0), ny - 1)
        ok = True
        for jy in range(max(iy - 1, 0), min(iy + 2, ny)):
            for jx in range(max(ix - 1, 0), min(ix + 2, nx)):
                m = head[jy * nx + jx]
                while m >= 0:
                    ddx = px[m] - cx[k]
                    ddy = py[m] - cy[k]
                    if ddx * ddx + ddy * ddy < s2:
                        ok = False
                        break
                    m = nxt[m]
                if not ok:
                    break
            if not ok:
                break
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
    )
    return np.column_stack([X[acc], Y[acc]])


def _segment_area(R: float, c: float) -> float:
    """Area of the part of a disk of radius R below a chord at signed distance c from the centre."""
    c = min(max(c, -R), R)
    return R * R * math.acos(c / R) - c * math.sqrt(max(R * R - c * c, 0.0))


# --------------------------------------------------------------------------------------------
# rendering


def render_background(
    shape: tuple[int, int],
    center_px: tuple[float, float],
    radius_px: float,
    *,
    rim: str = "lit",
    rim_width_px: float | None = None,
) -> np.ndarray:
    """The empty drum: dark interior, a rim ring (lit or dark), the housing outside.

    Returns a float32 image in 0..1; edges are anti-aliased (coverage of a 1 px ramp).
    """
    if rim not in RIMS:
        raise InputError(f"rim must be one of {RIMS}, got {rim!r}")
    lv = _LEVELS[rim]
    if rim_width_px is None:
        rim_width_px = _default_rim_width(radius_px)
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r = np.hypot(xx - np.float32(center_px[0]), yy - np.float32(center_px[1]))
    inner = np.clip(radius_px - r + 0.5, 0.0, 1.0)
    outer = np.clip(radius_px + rim_width_px - r + 0.5, 0.0, 1.0)
    # a faint vignetting of the interior, as under LED light
    interior = lv["interior"] * (1.0 - 0.25 * (r / radius_px) ** 2)
    img = lv["outside"] * (1.0 - outer) + lv["rim"] * (outer - inner) + interior * inner
    return img.astype(np.float32)


def _default_rim_width(radius_px: float) -> float:
    return max(3.0, 0.035 * radius_px)


@numba.njit(cache=True)
def _render_grains(img, gx, gy, gr, gb, lx, ly, lz, hx, hy, hz):  # pragma: no cover - numba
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
                lam = nx * lx + ny * ly + nz * lz
                if lam < 0.0:
                    lam = 0.0
                sp = nx * hx + ny * hy + nz * hz
                if sp < 0.0:
                    sp = 0.0
                sp = sp * sp
                sp = sp * sp
                sp = sp * sp
                sp = sp * sp  # ^16: a soft highlight
                val = gb[k] * (0.22 + 0.78 * lam) + 0.25 * sp
                img[i, j] = img[i, j] * (1.0 - a) + a * val


def render_grains(
    img: np.ndarray,
    x_px: np.ndarray,
    y_px: np.ndarray,
    radius_px: np.ndarray,
    brightness: np.ndarray,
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
    """
    view = np.array([0.0, 0.0, 1.0])
    half = _LIGHT + view
    half /= np.linalg.norm(half)
    _render_grains(
        img,
        np.ascontiguousarray(x_px, dtype=np.float64),
        np.ascontiguousarray(y_px, dtype=np.float64),
        np.ascontiguousarray(radius_px, dtype=np.float64),
        np.ascontiguousarray(brightness, dtype=np.float64),
        _LIGHT[0],
        _LIGHT[1],
        _LIGHT[2],
        half[0],
        half[1],
        half[2],
    )
    return img


def finish_frame(
    img: np.ndarray,
    rng: np.random.Generator | None,
    *,
    blur_px: float = 0.0,
    noise: float = 0.0,
    bit_depth: int = 8,
) -> np.ndarray:
    """Optics and sensor: Gaussian blur (sigma, px), additive Gaussian noise (sigma, fraction of
    full scale), then quantisation to uint8 or uint16."""
    if bit_depth not in (8, 16):
        raise InputError(f"bit depth must be 8 or 16, got {bit_depth}")
    out = img
    if blur_px > 0:
        out = cv2.GaussianBlur(out, (0, 0), sigmaX=float(blur_px), sigmaY=float(blur_px))
    if noise > 0:
        if rng is None:
            raise ValueError("noise needs a random generator")
        out = out + rng.standard_normal(out.shape, dtype=np.float32) * np.float32(noise)
    full = 255.0 if bit_depth == 8 else 65535.0
    out = np.clip(out * np.float32(full) + np.float32(0.5), 0, full)
    return out.astype(np.uint8 if bit_depth == 8 else np.uint16)


def _grain_looks(rng: np.random.Generator, n: int, d_px: float):
    """Per-grain radius (3 % spread) and brightness (lit grains, varying reflectance)."""
    radius = 0.5 * d_px * np.clip(1.0 + 0.03 * rng.standard_normal(n), 0.9, 1.1)
    bright = rng.uniform(0.62, 0.95, n)
    return radius, bright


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


# --------------------------------------------------------------------------------------------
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
    radius, bright = _grain_looks(rng, len(xy), grain_diameter_px)
    img = render_background((h, w), center_px, radius_px, rim=rim, rim_width_px=rim_width_px)
    render_grains(img, center_px[0] + xy[:, 0], center_px[1] - xy[:, 1], radius, bright)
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


# --------------------------------------------------------------------------------------------
# writers


def _to_8bit(frame: np.ndarray) -> np.ndarray:
    if frame.dtype == np.uint8:
        return frame
    if frame.dtype == np.uint16:
        return (frame >> 8).astype(np.uint8)
    raise InputError(f"frames must be uint8 or uint16, got {frame.dtype}")


def write_frames(
    path: str | os.PathLike,
    frames: Iterable[np.ndarray],
    *,
    fps: float,
    codec: str | None = None,
    quality: int | None = None,
    image_format: str = "png",
) -> tuple[Path, int]:
    """Stream grey frames to a video file or to a folder of images.

    Nothing is held in memory but the current frame. The output appears only when complete
    (written under a temporary name, then renamed).

    Parameters
    ----------
    path : path
        A video if the suffix is one of ``.mp4, .avi, .mov, .mkv``; otherwise a folder that
        receives ``frame_000000.png`` (or ``.tif``) ...
    frames : iterable of (h, w) uint8/uint16 arrays
        Videos are 8 bit (16-bit frames are reduced); image folders keep the frame's depth.
    fps : float
        Frame rate written in the video's header.
    codec : str, optional
        FourCC; default 'mp4v' for .mp4/.mov/.mkv, 'MJPG' for .avi.
    quality : int, optional
        Encoder quality 0-100 where the backend honours it (MJPG).
    image_format : {"png", "tif"}
        Image folder format.

    Returns
    -------
    (Path, int)
        The path written and the number of frames.
    """
    path = Path(path)
    if not (fps > 0 and math.isfinite(fps)):
        raise InputError(f"fps must be a positive number, got {fps}")
    suffix = path.suffix.lower()
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix in VIDEO_SUFFIXES:
        return _write_video(path, frames, fps=fps, codec=codec or VIDEO_SUFFIXES[suffix],
                            quality=quality)
    if suffix:
        raise InputError(
            f"unknown video suffix {suffix!r} for {path}: use one of {sorted(VIDEO_SUFFIXES)} "
            "or a folder name without suffix for images"
        )
    if image_format not in IMAGE_FORMATS:
        raise InputError(f"image format must be one of {IMAGE_FORMATS}, got {image_format!r}")
    return _write_folder(path, frames, image_format=image_format)


def _write_video(path: Path, frames, *, fps, codec, quality):
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    writer = None
    n = 0
    try:
        for frame in frames:
            f8 = _to_8bit(np.asarray(frame))
            if writer is None:
                h, w = f8.shape
                writer = cv2.VideoWriter(
                    str(tmp), cv2.VideoWriter_fourcc(*codec), float(fps), (w, h), isColor=False
                )
                if not writer.isOpened():
                    raise InputError(f"OpenCV cannot write a {codec!r} video to {path}")
                if quality is not None:
                    writer.set(cv2.VIDEOWRITER_PROP_QUALITY, float(quality))
            writer.write(f8)
            n += 1
        if writer is None:
            raise InputError(f"no frames to write to {path}")
        writer.release()
        writer = None
        os.replace(tmp, path)
    finally:
        if writer is not None:
            writer.release()
        if tmp.exists():
            tmp.unlink()
    return path, n


def _write_folder(path: Path, frames, *, image_format):
    import shutil

    tmp = path.with_name(f".{path.name}.partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    n = 0
    try:
        for frame in frames:
            frame = np.asarray(frame)
            if frame.dtype not in (np.uint8, np.uint16):
                raise InputError(f"frames must be uint8 or uint16, got {frame.dtype}")
            name = tmp / f"frame_{n:06d}.{image_format}"
            if not cv2.imwrite(str(name), frame):
                raise InputError(f"OpenCV could not write {name}")
            n += 1
        if n == 0:
            raise InputError(f"no frames to write to {path}")
        if path.exists():
            frame_name = re.compile(r"frame_\d{6}\.(png|tif)")
            others = [p for p in path.iterdir() if not frame_name.fullmatch(p.name)]
            if others:
                raise InputError(
                    f"{path} exists and holds other files than frames ({others[0].name}); "
                    "not overwriting it"
                )
            shutil.rmtree(path)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return path, n
