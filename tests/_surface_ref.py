"""FROZEN reference for tests/test_surface_identity.py: drumpiv/surface.py as of main 94f0029,
before the speed work of issue #11. Do not edit; the fast detector must give what this gives.

Original module docstring follows.

The free surface in every frame, the rotation sense, and the flow regime.

* :func:`detect_surface` -- one frame -> :class:`SurfaceLine` (angle, offset ``c``, ``H = R - c``).
* :func:`surface_series` -- a frame source -> a table ``frame, time_s, theta_deg, H_m, ok, ...``.
* :func:`rotation_sense` -- ``"cw"`` / ``"ccw"`` from the tilt of the surface (majority).
* :func:`classify_regime` -- rolling, slumping, cataracting or unsteady, from ``theta(t)``.

Frames and signs are those of :mod:`drumpiv.geometry` (``docs/conventions.md``): ``c`` is the
signed distance from the drum centre to the surface line, ``c > 0`` below half full, and
``H = R - c`` is the bed height on the slice Sigma.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from functools import lru_cache

import cv2
import numpy as np
import pandas as pd

from drumpiv.camera.drum_frame import SURFACE_CHORD_FRACTION, DrumFrame, rotation_from_rise
from drumpiv.errors import InputError

__all__ = [
    "SurfaceLine",
    "detect_surface",
    "surface_series",
    "rotation_sense",
    "chord_px",
    "RegimeVerdict",
    "classify_regime",
    "REGIMES",
]

REGIMES = ("rolling", "slumping", "cataracting", "unsteady")
_BLUR_D = 0.2  # smoothing (Gaussian sigma) that merges grains into a bed, in diameters
_ENVELOPE_Q = 0.05  # the surface line leaves this fraction of the interface above it
_MIN_GRAIN_W = 4.0  # halve the frame no further than grains this many pixels wide


@dataclass(frozen=True)
class SurfaceLine:
    """The free-surface line of one frame.

    Attributes
    ----------
    theta_rad : float
        Inclination magnitude, radians (NaN if no line was found).
    rises_to_the_right : bool
        True if the surface rises to the right as the camera sees it (``"ccw"`` rotation).
    c_m : float
        Signed distance from the drum centre to the line, m (``> 0`` below half full).
    H_m : float
        Bed height on Sigma, ``R - c``, m.
    ok : bool
        The line is trustworthy (enough interface points, small residual, inside the drum).
    n_inliers : int
        Interface columns that carried the final fit.
    residual_px : float
        RMS distance of those points to the line, full-resolution pixels.
    roughness_px : float
        RMS scatter of the interface about a smooth (cubic) curve along the chord, pixels: the
        grains' roughness, not the curvature. An ``ok`` surface is not rougher than
        ``max_residual_d`` grain diameters.
    curvature_1_m : float
        Curvature of the interface over the fitted part of the chord, 1/m; ``> 0`` when it
        bulges upward (convex), ``< 0`` when it sags (concave).
    bed_agreement : float
        Fraction of the drum interior where "bright bed" and "below the line" agree (1 for a
        clean bed below a straight surface, about 0.5 for a frame without one).
    theta_sigma_rad : float
        Local inclination of the interface at Sigma, radians, against gravity: a line fitted to
        the interface points within ``sigma_window_d`` grain diameters of Sigma's axis (NaN if
        too few points there).
    H_sigma_m : float
        Height of the interface above the wall on Sigma's axis (the perpendicular from the
        centre to the chord line), m; equals ``H_m`` on a straight surface.
    n_sigma : int
        Interface points that carried the local fit at Sigma.
    """

    theta_rad: float
    rises_to_the_right: bool
    c_m: float
    H_m: float
    ok: bool
    n_inliers: int
    residual_px: float
    curvature_1_m: float = float("nan")
    bed_agreement: float = float("nan")
    roughness_px: float = float("nan")
    theta_sigma_rad: float = float("nan")
    H_sigma_m: float = float("nan")
    n_sigma: int = 0

    @property
    def theta_deg(self) -> float:
        return math.degrees(self.theta_rad)

    @property
    def theta_sigma_deg(self) -> float:
        return math.degrees(self.theta_sigma_rad)

    @property
    def c_sigma_m(self) -> float:
        """Signed distance from the centre to the local surface along Sigma's axis, m."""
        return self.c_m + (self.H_m - self.H_sigma_m)

    @property
    def rotation(self) -> str:
        """Rotation sense this tilt implies (:func:`drumpiv.geometry.rotation_from_rise`)."""
        return rotation_from_rise(self.rises_to_the_right)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["theta_deg"] = self.theta_deg
        d["theta_sigma_deg"] = self.theta_sigma_deg
        return d


_NO_LINE = dict(
    theta_rad=float("nan"),
    rises_to_the_right=False,
    c_m=float("nan"),
    H_m=float("nan"),
    ok=False,
    n_inliers=0,
    residual_px=float("nan"),
)


# -- per-source preparation (cached: the same drum and frame size for a whole video) ----------
@dataclass(frozen=True)
class _Plan:
    x0: int
    y0: int
    x1: int
    y1: int
    n_halvings: int  # the crop is halved this many times (INTER_AREA x2 is fast)
    interior: np.ndarray  # bool (h_w, w_w): inside the rim, away from it
    interior_idx: np.ndarray  # flat indices of ``interior``
    interior_X: np.ndarray  # drum-frame pixels (gravity frame, Y up) of the interior pixels
    interior_Y: np.ndarray
    bottom_idx: np.ndarray  # flat indices of the interior's lowest cap (always bed)
    top_w: np.ndarray  # per working column: first interior row
    bottom_w: np.ndarray  # per working column: last interior row
    cols: np.ndarray  # working columns with interior pixels
    blur_w: float
    min_area_w: float  # bright regions smaller than this (working px) are not bed
    r_in_px: float  # radius of the interior (drum-frame pixels): the rim band is left out
    # affine map drum-frame pixels (X, Y) -> working-image (col, row): w = A @ P + o
    A: np.ndarray
    o: np.ndarray


@lru_cache(maxsize=16)
def _plan(
    drum: DrumFrame, shape: tuple[int, int], work_px: int, grain_px: float, rim_margin: float
) -> _Plan:
    h, w = shape
    cx, cy = drum.center_px
    R = drum.radius_px
    # halve until the drum is about work_px across, but keep grains >= ~4 working px
    k = max(0, math.ceil(math.log2(max(2.0 * R / (1.5 * work_px), 1.0))))
    k = max(0, min(k, int(math.floor(math.log2(max(grain_px / _MIN_GRAIN_W, 1.0))))))
    f = 2**k
    # R is the rim's major semi-axis: the rim (circle or ellipse, rolled or not) lies within it
    x0, x1 = max(int(math.floor(cx - R)), 0), min(int(math.ceil(cx + R)) + 1, w)
    y0, y1 = max(int(math.floor(cy - R)), 0), min(int(math.ceil(cy + R)) + 1, h)
    x1 -= (x1 - x0) % f
    y1 -= (y1 - y0) % f
    if x1 - x0 < 8 * f or y1 - y0 < 8 * f:
        raise InputError("the drum lies outside the frame: check the calibration")
    ww, hw = (x1 - x0) // f, (y1 - y0) // f
    s = 1.0 / f
    blur_w = max(0.7, _BLUR_D * grain_px * s)
    # keep the (blurred) rim out of the bed: rim blur, our own blur, and a safety margin
    margin_w = rim_margin * R * s + 2.0 * blur_w + 1.0
    jj = (np.arange(ww) + 0.5) * f - 0.5 + x0
    ii = (np.arange(hw) + 0.5) * f - 0.5 + y0
    # The interior comes from the DrumFrame, never from the image: a drum whose empty part is
    # as dark as the background has no visible rim, and the rim ellipse and camera roll are
    # applied by the conversion to the gravity frame.
    X_m, Y_m = np.broadcast_arrays(*drum.to_drum(jj[None, :], ii[:, None]))
    X, Y = X_m / drum.m_per_px, Y_m / drum.m_per_px  # drum-frame pixels
    rr = np.hypot(X, Y) * s
    interior = rr < R * s - margin_w
    has = interior.any(axis=0)
    top = np.where(has, np.argmax(interior, axis=0), hw)
    bottom = np.where(has, hw - 1 - np.argmax(interior[::-1], axis=0), -1)
    low = interior & (Y < -0.8 * R)  # the lowest cap along gravity
    L = drum.linear_px()  # drum-frame pixels -> image offsets
    A = L / f
    o = (np.array([cx - x0, cy - y0]) + 0.5) / f - 0.5
    return _Plan(
        x0,
        y0,
        x1,
        y1,
        k,
        interior,
        np.flatnonzero(interior),
        X[interior],
        Y[interior],
        np.flatnonzero(low),
        top,
        bottom,
        np.nonzero(has)[0],
        blur_w,
        3.0 * math.pi / 4.0 * (grain_px * s) ** 2,
        float(R - margin_w * f),
        A,
        o,
    )


def _otsu(values: np.ndarray, n_bins: int = 128) -> float:
    """Otsu's threshold of a 1-D float array (between-class variance maximum)."""
    lo, hi = float(values.min()), float(values.max())
    if not hi > lo:
        return lo
    hist = np.bincount(
        np.minimum(((values - lo) * (n_bins / (hi - lo))).astype(np.int32), n_bins - 1),
        minlength=n_bins,
    ).astype(float)
    centers = lo + (np.arange(n_bins) + 0.5) * (hi - lo) / n_bins
    w0 = np.cumsum(hist)
    w1 = w0[-1] - w0
    m0 = np.cumsum(hist * centers)
    mu0 = m0 / np.maximum(w0, 1e-12)
    mu1 = (m0[-1] - m0) / np.maximum(w1, 1e-12)
    between = w0 * w1 * (mu0 - mu1) ** 2
    k = int(np.argmax(between[:-1]))
    return float(lo + (k + 1) * (hi - lo) / n_bins)


def _ls_line(x: np.ndarray, y: np.ndarray, w: np.ndarray):
    """Weighted least-squares ``y = a + b x`` (closed form); None if degenerate."""
    sw = w.sum()
    if sw <= 0:
        return None
    xm, ym = (w * x).sum() / sw, (w * y).sum() / sw
    dx = x - xm
    sxx = (w * dx * dx).sum()
    if sxx <= 0:
        return None
    b = (w * dx * (y - ym)).sum() / sxx
    return ym - b * xm, b


def _median(a: np.ndarray) -> float:
    """Median (upper middle element for an even count): np.median's overhead is not needed."""
    k = len(a) // 2
    return float(np.partition(a, k)[k])


def _robust_line(x: np.ndarray, y: np.ndarray, n_iter: int = 2, c_tukey: float = 4.685):
    """``y = a + b x`` by least squares with Tukey-biweight reweighting (robust, fast).

    Returns ``(a, b, weights)`` or None; the scale is the MAD of the residuals, floored at
    0.3 px so that an almost perfect line does not reject its own points.
    """
    w = np.ones_like(x)
    fit = _ls_line(x, y, w)
    if fit is None:
        return None
    for _ in range(n_iter):
        a, b = fit
        r = y - (a + b * x)
        med = _median(r)
        scale = max(1.4826 * _median(np.abs(r - med)), 0.3)
        u = (r - med) / (c_tukey * scale)
        w = np.where(np.abs(u) < 1, (1 - u * u) ** 2, 0.0)
        fit = _ls_line(x, y, w)
        if fit is None:
            return None
    return fit[0], fit[1], w


def _polyfit(x: np.ndarray, y: np.ndarray, deg: int, w: np.ndarray | None = None) -> np.ndarray:
    """Weighted least-squares polynomial (highest power first, as np.polyfit) by the normal
    equations: a few hundred points and degree <= 3, well conditioned on a normalised ``x``,
    and several times faster than np.polyfit's SVD."""
    V = np.vander(x, deg + 1)
    Vw = V if w is None else V * w[:, None]
    return np.linalg.solve(Vw.T @ V, Vw.T @ y)


def _roughness(
    x: np.ndarray, y: np.ndarray, upper: float, envelope: float | None, deg: int = 3
) -> tuple[float, float]:
    """Roughness of ``y(x)`` about a smooth curve, and the envelope offset of the top grains.

    A curved (S-shaped) surface is far from its chord line but not rough: the scatter about a
    Tukey-reweighted cubic is the grains' roughness whatever the curvature, and decides
    whether the interface is a surface at all. The same residuals give the offset from the
    fit on the ``upper`` fraction of the points to the ``envelope`` quantile (``y`` down), as
    the chord's envelope does but free of the curvature: the local surface at Sigma uses it.

    Returns ``(rms, offset)``, units of ``y``; NaN (and 0) when there are too few points.
    """
    n_min = 2 * (deg + 1)
    if len(x) < n_min:
        return math.nan, 0.0
    xm, xs = float(x.mean()), float(np.ptp(x)) or 1.0
    xn = (x - xm) / xs  # conditioning
    w = np.ones_like(xn)
    for _ in range(3):
        p = _polyfit(xn, y, deg, w)
        r = y - np.polyval(p, xn)
        med = _median(r)
        scale = max(1.4826 * _median(np.abs(r - med)), 0.3)
        u = (r - med) / (4.685 * scale)
        w = np.where(np.abs(u) < 1, (1 - u * u) ** 2, 0.0)
        if (w > 0).sum() < n_min:
            return math.nan, 0.0
    rk = r[w > 0]
    rms = float(np.sqrt(np.mean((rk - rk.mean()) ** 2)))
    if envelope is None:
        return rms, 0.0
    k_up = min(int(upper * len(rk)), len(rk) - 1)
    top = rk[rk <= np.partition(rk, k_up)[k_up]]
    k_env = int(envelope * (len(rk) - 1))
    return rms, float(np.partition(rk, k_env)[k_env] - top.mean())


def _upper_line(x: np.ndarray, y: np.ndarray, w: np.ndarray, keep: float, a, b, n_iter: int = 2):
    """Refit ``y = a + b x`` on the upper part of the interface (image ``y`` down).

    The grains of the top layer touch the surface line; holes between them lie below it.
    The residuals are thus one-sided, and the ``keep`` fraction of the inlier points closest
    to the top carries the line with less scatter than all of them (a trimmed, quantile-like
    regression).
    """
    use = w > 0
    if use.sum() < 6:
        return a, b
    for _ in range(n_iter):
        r = y - (a + b * x)
        ru = r[use]
        k = min(int(keep * len(ru)), len(ru) - 1)
        cut = np.partition(ru, k)[k]
        fit = _ls_line(x, y, (use & (r <= cut)).astype(float))
        if fit is None:
            break
        a, b = fit
    return a, b


def _local_threshold(img_s, bed, inner, top, has, thr, grain_px, step, step_v):
    """A threshold per strip column that follows the lighting along the surface.

    Under a light ramp or a back-light's falloff, one threshold puts the interface higher where
    the drum is brighter: the angle tilts (0.4-0.6 deg for +-50 %). The empty-drum level just
    above the interface and the bed level in the three grain diameters below it are averaged
    per column, smoothed along the surface over ~8 grains; the threshold keeps the global one's
    place between the two levels, so under even light nothing changes. None if either level is
    missing.
    """
    n_rows = img_s.shape[0]
    rows = np.arange(n_rows)[:, None]
    k = max(2, int(round(3.0 * grain_px / step_v)))
    above = inner & has[None, :] & (rows < top[None, :]) & (img_s <= thr)
    below = bed & has[None, :] & (rows < top[None, :] + k)
    ne, nb = above.sum(axis=0).astype(float), below.sum(axis=0).astype(float)
    if ne.sum() == 0 or nb.sum() == 0:
        return None
    se, sb = np.where(above, img_s, 0).sum(axis=0), np.where(below, img_s, 0).sum(axis=0)
    e_g, b_g = se.sum() / ne.sum(), sb.sum() / nb.sum()
    if not b_g > e_g:
        return None
    rho = (thr - e_g) / (b_g - e_g)
    m = max(3, int(round(8.0 * grain_px / step)) | 1)
    kern = np.ones(m)
    cse, cne = np.convolve(se, kern, "same"), np.convolve(ne, kern, "same")
    csb, cnb = np.convolve(sb, kern, "same"), np.convolve(nb, kern, "same")
    e = np.where(cne > 0, cse / np.maximum(cne, 1), e_g)
    b = np.where(cnb > 0, csb / np.maximum(cnb, 1), b_g)
    return (e + rho * (b - e)).astype(np.float32)


def _strip_interface(
    small, bed_mask, plan, thr, F, t, n, half, band, step, step_v, grain_px, excl=None
):
    """Interface points sampled along the normals of a first line, in that line's frame.

    The smoothed image and the bed mask are resampled on a strip ``u`` along the line (the
    tangent ``t``, from ``-half`` to ``half``), ``v`` across it (the normal ``n``, up, from
    ``+band`` down to ``-band``), all in drum-frame pixels. Down every strip column the
    interface is the first bed pixel, refined to where the smoothed intensity crosses the
    threshold. Sampling across the surface, not down image columns, keeps a steep surface as
    well sampled as a flat one, and the strip is in the gravity frame whatever the camera roll.

    ``step`` and ``step_v`` are the sampling steps along and across the line (drum-frame
    pixels); the threshold follows the lighting along the surface (:func:`_local_threshold`).
    Returns ``(u, v)`` arrays, drum-frame pixels.
    """
    n_cols = int(2 * half / step) + 1
    n_rows = int(2 * band / step_v) + 1
    At, An = plan.A @ t, plan.A @ n
    T = plan.o + plan.A @ (F - half * t + band * n)
    M = np.array(
        [[At[0] * step, -An[0] * step_v, T[0]], [At[1] * step, -An[1] * step_v, T[1]]],
        dtype=np.float64,
    )
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    img_s = cv2.warpAffine(small, M, (n_cols, n_rows), flags=flags, borderMode=cv2.BORDER_REPLICATE)
    bed_s = cv2.warpAffine(
        bed_mask.astype(np.float32), M, (n_cols, n_rows), flags=flags, borderValue=0.0
    )
    u = -half + step * np.arange(n_cols)
    v = band - step_v * np.arange(n_rows)
    # interior of the drum on the strip (analytic: the rim band is never bed nor empty)
    r2 = (F[0] + u[None, :] * t[0] + v[:, None] * n[0]) ** 2 + (
        F[1] + u[None, :] * t[1] + v[:, None] * n[1]
    ) ** 2
    inner = r2 < plan.r_in_px**2
    if excl is not None:  # the user's mask: neither bed nor empty drum, no interface on it
        excl_s = cv2.warpAffine(
            excl.astype(np.float32), M, (n_cols, n_rows), flags=flags, borderValue=0.0
        )
        inner &= excl_s <= 0.0
    # bed: above the threshold and part of a kept bed region (not a lone grain)
    member = (bed_s > 0.25) & inner
    bed = (img_s > thr) & member
    top = np.argmax(bed, axis=0)
    thr_u = _local_threshold(img_s, bed, inner, top, bed.any(axis=0), thr, grain_px, step, step_v)
    if thr_u is not None:
        bed = (img_s > thr_u[None, :]) & member
        top = np.argmax(bed, axis=0)
    else:
        thr_u = np.full(n_cols, thr, dtype=np.float32)
    has = bed.any(axis=0)
    cols = np.arange(n_cols)
    # the pixel above the interface must be empty drum (not the band's edge, not the wall)
    ok = has & (top > 0)
    top_c = np.maximum(top, 1)
    ok &= inner[top_c - 1, cols] & inner[top_c, cols]
    cols, top = cols[ok], top[ok]
    if len(cols) == 0:
        return np.empty(0), np.empty(0)
    above = img_s[top - 1, cols]
    at = img_s[top, cols]
    frac = np.clip((at - thr_u[cols]) / np.maximum(at - above, 1e-9), 0.0, 1.0)
    return u[cols], v[0] - step_v * (top - frac)


def _local_at_sigma(s_pos, res, s_sigma, window, upper_fraction, min_points):
    """Offset and slope of the interface near Sigma, relative to the chord line.

    ``s_pos`` is the position along the chord line, ``res`` the distance below it (pixels);
    the points within ``window`` of Sigma's axis ``s_sigma`` carry a robust line, refitted on
    its upper part as the chord is (so that on a straight surface the two agree). Returns
    ``(alpha, beta, n)``: the interface at Sigma lies ``alpha`` below the chord line with a slope
    ``beta`` (down per unit along the chord), or None when fewer than ``min_points`` are there.
    """
    near = np.abs(s_pos - s_sigma) <= window
    if near.sum() < min_points:
        return None
    x, y = s_pos[near] - s_sigma, res[near]
    fit = _robust_line(x, y)
    if fit is None:
        return None
    a, b, w = fit
    if (w > 0).sum() < min_points:
        return None
    if upper_fraction < 1.0:
        a, b = _upper_line(x, y, w, upper_fraction, a, b)
    return float(a), float(b), int((w > 0).sum())


def detect_surface(
    frame: np.ndarray,
    drum: DrumFrame,
    *,
    grain_diameter_m: float | None = None,
    chord_fraction: float = SURFACE_CHORD_FRACTION,
    upper_fraction: float = 0.4,
    work_px: int = 120,
    rim_margin: float = 0.02,
    min_columns: int = 12,
    max_residual_d: float = 1.5,
    min_agreement: float = 0.85,
    bed: str = "auto",
    envelope_quantile: float | None = _ENVELOPE_Q,
    sigma_window_d: float = 3.0,
    mask: np.ndarray | None = None,
) -> SurfaceLine:
    """The free-surface line of one frame, and the local surface at Sigma.

    Parameters
    ----------
    frame : (h, w) array
        Grey frame, any dtype (uint8, uint16, float).
    drum : DrumFrame
        Drum centre, radius, scale, camera roll and rim ellipse (from
        :func:`drumpiv.geometry.detect_drum` or a calibration file). The line is measured in
        its gravity frame, so the angles are against gravity, not the image rows.
    grain_diameter_m : float, optional
        Grain size; sets the smoothing that merges the grains into one bed. Default 5 % of the
        drum radius.
    chord_fraction : float
        Central fraction of the chord used for the line: the ends, where the surface curls
        against the wall, are left out.
    upper_fraction : float
        After the robust fit, the line is refitted on this fraction of the inlier points
        nearest the top (the top grains touch the surface, the holes between them lie below
        it); 1 keeps the plain robust fit.
    work_px : int
        The drum is analysed on a copy halved until it is about this many pixels across
        (speed), keeping grains at least ~4 pixels wide; the interface is found with
        sub-pixel precision on it.
    rim_margin : float
        Band inside the rim (fraction of ``R``) left out, so the rim never counts as bed.
    min_columns : int
        Least number of interface points for an ``ok`` line.
    max_residual_d : float
        Largest roughness (:attr:`SurfaceLine.roughness_px`) of an ``ok`` surface, in grain
        diameters. The scatter about a smooth curve, not about the line: a strongly curved
        (S-shaped) surface is a surface too.
    min_agreement : float
        Least :attr:`SurfaceLine.bed_agreement` of an ``ok`` line.
    envelope_quantile : float or None
        The line's slope comes from the fit; its offset is then raised to the envelope of the
        interface, leaving this fraction of the inlier points above it (the free surface is
        where the top grains end, not the mean of the rough interface). None: keep the
        fitted offset (about 0.15 grain diameters lower).
    bed : {"auto", "bright", "dark"}
        Whether the grains look brighter than the empty drum (lit grains on a dark back, the
        usual set-up) or darker (back-lit drum). ``"auto"``: the bed is whatever fills the
        bottom of the drum.
    sigma_window_d : float
        Half-width, in grain diameters along the surface, of the window around Sigma's axis
        whose interface points give ``theta_sigma`` and ``H_sigma``.
    mask : (h, w) bool array, optional
        True where the image is excluded (glare, a bolt, a label: :mod:`drumpiv.mask`). Those
        pixels, grown by the smoothing's reach, are neither bed nor empty drum: they are left
        out of the threshold, of the bed and of the line's check, and a column whose interface
        would lie on them gives no point.

    Returns
    -------
    SurfaceLine

    Notes
    -----
    1. Crop the drum, downscale (``cv2.INTER_AREA``), smooth at the grain scale.
    2. Bed = brighter than Otsu's threshold of the drum interior (the interior comes from the
       DrumFrame: no rim needs to be visible); only bed regions of more than a few grains are
       kept, so that grains bouncing above the surface do not count.
    3. A first line through the top-most bed pixel of each image column, fitted in the drum
       (gravity) frame.
    4. The interface is sampled again along that line's normals (:func:`_strip_interface`):
       first bed pixel down each normal, refined to where the smoothed intensity crosses the
       threshold. Steep surfaces are sampled as densely as flat ones.
    5. Line by least squares with Tukey-biweight reweighting on the central ``chord_fraction``
       of the chord, refitted on its upper part (``upper_fraction``); the offset is raised to
       the interface's envelope (``envelope_quantile``). ``theta`` against gravity; ``c`` the
       distance of the drum centre to the line; ``H = R - c``.
    6. At Sigma (the perpendicular from the centre to that line): the same robust, upper fit
       on the interface points within ``sigma_window_d`` grain diameters gives the local
       angle ``theta_sigma`` and the height ``H_sigma`` of the interface on Sigma's axis.
    """
    img = np.asarray(frame)
    if img.ndim != 2:
        raise InputError(f"a frame must be a 2-D grey image, got shape {img.shape}")
    R = drum.radius_px
    grain_px = 0.05 * R if grain_diameter_m is None else grain_diameter_m / drum.m_per_px
    plan = _plan(drum, img.shape, int(work_px), float(grain_px), float(rim_margin))
    crop = img[plan.y0 : plan.y1, plan.x0 : plan.x1]
    if crop.dtype not in (np.uint8, np.uint16, np.float32):
        crop = crop.astype(np.float32)
    small = crop
    for _ in range(plan.n_halvings):
        hh, ww = small.shape
        small = cv2.resize(small, (ww // 2, hh // 2), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small.astype(np.float32), (0, 0), plan.blur_w)
    excl = None if mask is None else _excluded_work(mask, plan, img.shape)
    use = slice(None) if excl is None else ~excl.ravel()[plan.interior_idx]
    inside = small.ravel()[plan.interior_idx[use]]
    if inside.size == 0:
        return SurfaceLine(**_NO_LINE)
    lo, hi = float(inside.min()), float(inside.max())
    if not hi - lo > 1e-6 * max(abs(hi), 1.0):
        return SurfaceLine(**_NO_LINE)
    thr = _otsu(inside)
    bottom_idx = plan.bottom_idx
    if excl is not None:
        bottom_idx = bottom_idx[~excl.ravel()[bottom_idx]]
    interior = plan.interior if excl is None else plan.interior & ~excl
    if bed not in ("auto", "bright", "dark"):
        raise ValueError(f"bed must be auto, bright or dark, got {bed!r}")
    dark = bed == "dark" or (
        bed == "auto" and len(bottom_idx) and np.mean(small.ravel()[bottom_idx] > thr) < 0.5
    )
    if dark:  # a dark bed on a bright drum: flip the intensities, the rest is the same
        small, inside, thr = -small, -inside, -thr
    bed_mask = ((small > thr) & interior).astype(np.uint8)
    n_lab, labels = cv2.connectedComponents(bed_mask, connectivity=8)
    if n_lab < 2:
        return SurfaceLine(**_NO_LINE)
    # Grains flying above the surface are not the bed: drop bright regions of less than a few
    # grains (the bed itself may come in several large pieces where it is loose).
    area = np.bincount(labels.ravel(), minlength=n_lab)
    area[0] = 0
    keep = area >= min(plan.min_area_w, area.max())
    bed_mask = keep[labels]

    # -- 3. first line: top-most bed pixel of each image column, in the drum frame ----------
    cols = plan.cols
    colbed = bed_mask[:, cols]
    has = colbed.any(axis=0)
    top = np.argmax(colbed, axis=0)
    # a column whose bed starts at the wall is not on the surface
    free = has & (top > plan.top_w[cols] + 1) & (top < plan.bottom_w[cols])
    if excl is not None:  # the interface is hidden where the pixel above the bed is excluded
        free &= ~excl[np.maximum(top - 1, 0), cols]
    cols, top = cols[free], top[free]
    if len(cols) < min_columns:
        return SurfaceLine(**_NO_LINE)
    f = 2**plan.n_halvings
    xs = (cols + 0.5) * f - 0.5 + plan.x0
    ys = (top + 0.5) * f - 0.5 + plan.y0
    Xm, Ym = drum.to_drum(xs, ys)
    fit = _robust_line(Xm / drum.m_per_px, Ym / drum.m_per_px)
    if fit is None:
        return SurfaceLine(**_NO_LINE)
    a0, b0, _ = fit
    norm0 = math.hypot(1.0, b0)
    t = np.array([1.0, b0]) / norm0  # along the first line (X increasing), drum frame
    n = np.array([-b0, 1.0]) / norm0  # its normal, up (against gravity)
    c0 = -a0 / norm0  # > 0: below the centre
    if not abs(c0) < plan.r_in_px:
        return SurfaceLine(**_NO_LINE)
    half = math.sqrt(plan.r_in_px**2 - c0 * c0)
    F = -c0 * n  # foot of the perpendicular from the centre

    # -- 4. the interface along the first line's normals -----------------------------------
    # the band holds an S-shaped surface (the real case: 5.5 % of R off the chord) and a
    # first line tilted by the column sampling of a steep surface
    band = max(0.25 * R, 4.0 * grain_px)
    u, v = _strip_interface(
        small, bed_mask, plan, thr, F, t, n, half, band, float(f), 0.5 * f, grain_px, excl
    )
    if len(u) < min_columns:
        return SurfaceLine(**_NO_LINE)
    wdown = -v  # distance below the first line: the fit code counts "down" positive

    # -- 5. the chord line, in the first line's frame ---------------------------------------
    # the chord is the line's, wall to wall (R, not the interior's radius): its central part
    central = np.abs(u) <= chord_fraction * math.sqrt(max(R * R - c0 * c0, 0.0))
    if central.sum() < min_columns:
        return SurfaceLine(**_NO_LINE)
    u_c, w_c = u[central], wdown[central]
    fit = _robust_line(u_c, w_c)
    if fit is None:
        return SurfaceLine(**_NO_LINE)
    a, b, wt = fit
    if upper_fraction < 1.0:
        a, b = _upper_line(u_c, w_c, wt, upper_fraction, a, b)
    inl = wt > 0
    norm = math.hypot(1.0, b)
    res_all = (wdown - (a + b * u)) / norm  # every interface point, below the fitted line
    res = res_all[central]
    resid = float(np.sqrt(np.mean((res[inl] - res[inl].mean()) ** 2))) if inl.any() else math.nan
    q = 0.0
    if envelope_quantile is not None and inl.sum() >= min_columns:
        # the surface is where the top grains end: raise the line to the envelope of the
        # interface (all but the top ``envelope_quantile`` of the inlier points below it)
        ri = res[inl]
        k = int(envelope_quantile * (len(ri) - 1))
        q = float(np.partition(ri, k)[k])
    # the line w = a + b u in drum-frame vectors: direction e, up-normal n_line
    e = (t - b * n) / norm
    n_line = (n + b * t) / norm
    c_fit = (c0 + a) / norm  # the fitted line (before the envelope), signed distance
    c_px = c_fit + q  # q < 0 raises the line
    theta = math.atan2(abs(e[1]), abs(e[0]))
    curvature = float("nan")
    s_all = (u + b * (wdown - a)) / norm  # position along the fitted line
    if inl.sum() >= 6:
        # quadratic in the line's own frame: s along it, res across (down)
        s_in = s_all[central][inl]
        scale_s = float(np.ptp(s_in)) or 1.0  # normalised for the normal equations
        kq = _polyfit(s_in / scale_s, res[inl], 2)[0] / scale_s**2
        curvature = float(2.0 * kq / drum.m_per_px)  # res down: k > 0 is a bulge upward

    rough, q_rough = _roughness(s_all[central], res, upper_fraction, envelope_quantile)

    # -- 6. the local surface at Sigma -------------------------------------------------------
    # Sigma's axis: the centre (u = 0, w = -c0 in the first line's frame) projected on the line
    s_sigma = b * (-c0 - a) / norm
    theta_sigma = H_sigma = math.nan
    n_sigma = 0
    loc = _local_at_sigma(
        s_all, res_all, s_sigma, sigma_window_d * grain_px, upper_fraction, max(min_columns // 2, 6)
    )
    if loc is not None:
        alpha, beta, n_sigma = loc
        # alpha: the local upper fit below the chord's (pre-envelope) fit; raised to the
        # envelope by the roughness offset (the chord's own offset holds the curvature too)
        H_sigma = R - (c_fit + alpha + q_rough)
        d_loc = e - beta * n_line  # the local direction (beta: down per unit along e)
        theta_sigma = math.atan2(abs(d_loc[1]), abs(d_loc[0]))

    # does the line explain the picture? bright bed below it, empty drum above it
    below = plan.interior_X[use] * n_line[0] + plan.interior_Y[use] * n_line[1] < -c_fit
    agreement = float(np.mean(below == (inside > thr)))
    ok = bool(
        agreement >= min_agreement
        and inl.sum() >= min_columns
        and rough <= max(max_residual_d * grain_px, 1.0)
        and theta < math.radians(80.0)
    )
    m = drum.m_per_px
    return SurfaceLine(
        theta_rad=float(theta),
        rises_to_the_right=bool(e[0] * e[1] > 0),
        c_m=float(c_px * m),
        H_m=float((R - c_px) * m),
        ok=ok,
        n_inliers=int(inl.sum()),
        residual_px=resid,
        curvature_1_m=curvature,
        bed_agreement=agreement,
        roughness_px=rough,
        theta_sigma_rad=float(theta_sigma),
        H_sigma_m=float(H_sigma * m),
        n_sigma=int(n_sigma),
    )


def _excluded_work(mask: np.ndarray, plan: _Plan, shape) -> np.ndarray:
    """The excluded pixels on the working grid, grown by the smoothing's reach (a bright glare
    spot blurred into its neighbours must not count as bed there either)."""
    m = np.asarray(mask, dtype=bool)
    if m.shape != tuple(shape):
        raise InputError(f"mask {m.shape[::-1]} and frame {tuple(shape)[::-1]} differ in size")
    small = m[plan.y0 : plan.y1, plan.x0 : plan.x1].astype(np.float32)
    for _ in range(plan.n_halvings):
        hh, ww = small.shape
        small = cv2.resize(small, (ww // 2, hh // 2), interpolation=cv2.INTER_AREA)
    r = int(math.ceil(2.0 * plan.blur_w))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.dilate((small > 0).astype(np.uint8), kernel).astype(bool)


def chord_px(line: SurfaceLine, drum: DrumFrame) -> tuple[tuple[float, float], tuple[float, float]]:
    """End points ``((x0, y0), (x1, y1))`` in image pixels of the surface chord (for overlays)."""
    from drumpiv.camera.drum_frame import drum_coordinates

    R = drum.radius_m
    c = line.c_m
    half = math.sqrt(max(R * R - c * c, 0.0))
    rot = line.rotation
    pts = [drum_coordinates(s * half, R - c, line.theta_rad, rot, R) for s in (-1.0, 1.0)]
    (xa, ya), (xb, yb) = (drum.to_image(X, Y) for X, Y in pts)
    return (float(xa), float(ya)), (float(xb), float(yb))


def surface_series(source, drum: DrumFrame, *, frames=None, **detect_kw) -> pd.DataFrame:
    """The surface line of every frame of a source, as a table.

    Parameters
    ----------
    source : drumpiv.video.FrameSource or iterable of ``(index, frame)``
        Frames to analyse; a ``FrameSource`` also gives the times (``time_s``).
    drum : DrumFrame
    frames : range, optional
        Absolute frame indices to analyse (default: the source's selection), e.g. one
        worker's chunk from ``source.chunks(n)``.
    **detect_kw
        Passed to :func:`detect_surface`.

    Returns
    -------
    pandas.DataFrame
        Columns ``frame, time_s, theta_deg, H_m, ok, c_m, rises_to_the_right, n_inliers,
        residual_px, curvature_1_m, theta_sigma_deg, H_sigma_m, roughness_px``; one row per
        frame; units in ``df.attrs["units"]``.
    """
    if frames is not None:
        it = source.iter_range(frames.start, frames.stop, frames.step)
    else:
        it = iter(source)
    fps = getattr(source, "fps", None)

    def _time(index):  # the container's time where the source has one (variable frame rate)
        if hasattr(source, "time_s"):
            return float(source.time_s(index))
        return index / fps if fps else float("nan")

    rows = [series_row(index, _time(index), detect_surface(frame, drum, **detect_kw))
            for index, frame in it]
    return series_frame(rows)


SERIES_COLUMNS = (
    "frame",
    "time_s",
    "theta_deg",
    "H_m",
    "ok",
    "c_m",
    "rises_to_the_right",
    "n_inliers",
    "residual_px",
    "curvature_1_m",
    "theta_sigma_deg",
    "H_sigma_m",
    "roughness_px",
)
SERIES_UNITS = {
    "time_s": "s",
    "theta_deg": "deg",
    "H_m": "m",
    "c_m": "m",
    "residual_px": "px",
    "curvature_1_m": "1/m",
    "theta_sigma_deg": "deg",
    "H_sigma_m": "m",
    "roughness_px": "px",
}


def series_row(index: int, time_s: float, line: SurfaceLine) -> tuple:
    """One row of a surface series (columns :data:`SERIES_COLUMNS`) from a frame's line."""
    return (
        int(index),
        float(time_s),
        line.theta_deg,
        line.H_m,
        bool(line.ok),
        line.c_m,
        bool(line.rises_to_the_right),
        line.n_inliers,
        line.residual_px,
        line.curvature_1_m,
        line.theta_sigma_deg,
        line.H_sigma_m,
        line.roughness_px,
    )


def series_frame(rows) -> pd.DataFrame:
    """The surface-series table from rows made by :func:`series_row`, with units in attrs."""
    df = pd.DataFrame(list(rows), columns=list(SERIES_COLUMNS))
    df = df.astype({"frame": "int64", "ok": "bool", "rises_to_the_right": "bool"})
    df.attrs["units"] = dict(SERIES_UNITS)
    return df


def rotation_sense(series: pd.DataFrame, override: str | None = None) -> str:
    """Rotation sense ``"cw"`` or ``"ccw"`` from the surface tilt, by majority of ok frames.

    Parameters
    ----------
    series : DataFrame
        Output of :func:`surface_series` (columns ``ok``, ``rises_to_the_right``).
    override : {"cw", "ccw", "auto", None}
        A forced sense (``--rotation``) is returned as is; ``"auto"``/None reads the tilt.

    Raises
    ------
    InputError
        No ok frame, or as many frames rising to the left as to the right.
    """
    if override not in (None, "auto"):
        if override not in ("cw", "ccw"):
            raise InputError(f"rotation must be cw, ccw or auto, got {override!r}")
        return override
    ok = series[series["ok"]]
    if ok.empty:
        raise InputError("cannot tell the rotation sense: no frame with a free surface found")
    n_right = int(ok["rises_to_the_right"].sum())
    n_left = len(ok) - n_right
    if n_right == n_left:
        raise InputError(
            f"cannot tell the rotation sense: {n_right} frames rise to the right and as many to "
            "the left; give it with --rotation cw|ccw"
        )
    return rotation_from_rise(n_right > n_left)


# -- regime -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class RegimeVerdict:
    """The flow regime of a run and the numbers behind it.

    Attributes
    ----------
    regime : str
        ``"rolling"`` (steady surface), ``"slumping"`` (periodic avalanches: saw-tooth
        ``theta(t)``), ``"cataracting"`` (strongly curved surface, grains thrown) or
        ``"unsteady"`` (none of these: large irregular fluctuations, or too few frames).
    reason : str
        One sentence: which numbers decided.
    theta_mean_deg, theta_std_deg : float
        Mean and standard deviation of ``theta`` over ok frames.
    theta_p2p_deg : float
        Robust peak-to-peak amplitude (5th to 95th percentile).
    noise_deg : float
        Frame-to-frame measurement noise, ``1.4826 MAD(diff theta) / sqrt 2``.
    autocorr_peak : float
        Height of the first autocorrelation maximum after its first zero crossing (0 if none):
        close to 1 for a periodic signal, near 0 for noise.
    period_s : float
        Lag of that maximum (NaN if none).
    sawtooth_skew : float
        Skewness of ``diff theta``: strongly negative for slow rises and sudden drops.
    ok_fraction : float
        Fraction of frames with a surface.
    curvature_R : float
        Median ``|curvature| R`` of the surface (0 for a straight line), NaN if not given.
    froude : float
        ``Omega^2 R / g`` if ``omega_rad_s`` and ``R_m`` were given, NaN otherwise.
    n_frames : int
    """

    regime: str
    reason: str
    theta_mean_deg: float
    theta_std_deg: float
    theta_p2p_deg: float
    noise_deg: float
    autocorr_peak: float
    period_s: float
    sawtooth_skew: float
    ok_fraction: float
    curvature_R: float
    froude: float
    n_frames: int

    def to_dict(self) -> dict:
        return asdict(self)


def _autocorr_peak(x: np.ndarray) -> tuple[float, int]:
    """First autocorrelation maximum after the first zero crossing: ``(height, lag)``."""
    n = len(x)
    x = x - x.mean()
    var = float((x * x).sum())
    if n < 8 or var <= 0:
        return 0.0, 0
    f = np.fft.rfft(x, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[: n // 2] / var
    neg = np.nonzero(ac < 0)[0]
    if len(neg) == 0:
        return 0.0, 0
    start = int(neg[0])
    if start >= len(ac) - 2:
        return 0.0, 0
    lag = start + int(np.argmax(ac[start:]))
    return float(max(ac[lag], 0.0)), lag


def classify_regime(
    theta_deg,
    time_s,
    *,
    ok=None,
    curvature_1_m=None,
    R_m: float | None = None,
    omega_rad_s: float | None = None,
    min_ok_fraction: float = 0.5,
    periodic_min: float = 0.3,
    skew_min: float = 1.0,
    amplitude_min_deg: float = 1.0,
    unsteady_std_deg: float = 3.0,
    cataract_curvature_R: float = 0.5,
    cataract_froude: float = 0.1,
    g: float = 9.81,
) -> RegimeVerdict:
    """Classify a run's flow regime from its surface-angle series.

    Parameters
    ----------
    theta_deg, time_s : array-like
        Surface angle per frame (NaN where none was found) and frame times.
    ok : array-like of bool, optional
        Frames to use (default: finite ``theta``).
    curvature_1_m : array-like, optional
        Surface curvature per frame (``SurfaceLine.curvature_1_m``); needs ``R_m``.
    R_m, omega_rad_s : float, optional
        Drum radius and speed, for the curvature in units of ``1/R`` and the Froude number.
    min_ok_fraction : float
        Fewer frames with a surface than this -> ``"unsteady"``.
    periodic_min, skew_min, amplitude_min_deg : float
        Slumping needs an autocorrelation peak above ``periodic_min`` (and above
        ``2 / sqrt(n)``, twice the scatter of a white-noise autocorrelation over ``n`` samples: a
        short series' peaks are noise), a saw-tooth asymmetry
        ``|skew(diff theta)| > skew_min`` and a peak-to-peak amplitude above both
        ``amplitude_min_deg`` and four times the measurement noise.
    unsteady_std_deg : float
        Larger fluctuations that are not slumping -> ``"unsteady"``.
    cataract_curvature_R, cataract_froude : float
        Cataracting when the median ``|curvature| R`` or ``Omega^2 R / g`` exceeds these
        (cataracting sets in at Froude numbers of order 0.1; Mellmann 2001).

    Returns
    -------
    RegimeVerdict

    Notes
    -----
    In the rolling regime the paper's analysis holds: the surface angle is steady and its
    histogram narrow. Slumping drums avalanche periodically: ``theta`` climbs slowly as the
    drum carries the bed up, then drops at once, so ``theta(t)`` is a saw-tooth -- periodic
    (an autocorrelation peak) and asymmetric (its increments are skewed). Cataracting drums
    throw grains: the surface is S-shaped, far from a line.
    """
    th = np.asarray(theta_deg, dtype=float)
    t = np.asarray(time_s, dtype=float)
    use = np.isfinite(th) if ok is None else (np.asarray(ok, dtype=bool) & np.isfinite(th))
    n = len(th)
    ok_fraction = float(use.mean()) if n else 0.0
    nan = float("nan")
    froude = (
        float(omega_rad_s**2 * R_m / g) if (omega_rad_s is not None and R_m is not None) else nan
    )
    curv_R = nan
    if curvature_1_m is not None and R_m is not None:
        cv = np.asarray(curvature_1_m, dtype=float)[use]
        cv = cv[np.isfinite(cv)]
        if len(cv):
            curv_R = float(np.median(np.abs(cv)) * R_m)
    x = th[use]
    tt = t[use]
    if len(x) < 8 or ok_fraction < min_ok_fraction:
        return RegimeVerdict(
            "unsteady",
            f"a free surface was found in only {ok_fraction:.0%} of {n} frames",
            float(np.mean(x)) if len(x) else nan,
            float(np.std(x)) if len(x) else nan,
            nan,
            nan,
            0.0,
            nan,
            nan,
            ok_fraction,
            curv_R,
            froude,
            n,
        )
    # Gaps (frames without a surface) are bridged by interpolation on the frame times, so
    # that the autocorrelation sees a regularly sampled signal.
    order = np.argsort(tt)
    tt, x = tt[order], x[order]
    dt = float(np.median(np.diff(tt))) if len(tt) > 1 else 1.0
    if not dt > 0:
        dt = 1.0
    grid = np.arange(tt[0], tt[-1] + 0.5 * dt, dt)
    xg = np.interp(grid, tt, x)
    d = np.diff(xg)
    mean, std = float(np.mean(x)), float(np.std(x))
    p2p = float(np.percentile(x, 95) - np.percentile(x, 5))
    noise = float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2)) if len(d) else 0.0
    ds = d.std()
    skew = float(np.mean((d - d.mean()) ** 3) / ds**3) if ds > 0 else 0.0
    peak, lag = _autocorr_peak(xg - np.polyval(np.polyfit(grid, xg, 1), grid))
    period = lag * dt if lag else nan
    nums = (mean, std, p2p, noise, peak, period, skew, ok_fraction, curv_R, froude, n)

    if (np.isfinite(froude) and froude > cataract_froude) or (
        np.isfinite(curv_R) and curv_R > cataract_curvature_R
    ):
        why = (
            f"Froude number {froude:.3g} > {cataract_froude}"
            if np.isfinite(froude) and froude > cataract_froude
            else f"surface curvature |k| R = {curv_R:.2f} > {cataract_curvature_R}"
        )
        return RegimeVerdict("cataracting", why, *nums)
    big = p2p > max(amplitude_min_deg, 4.0 * noise)
    # a peak is periodicity only if it stands out of the noise of a short series' estimate
    periodic = peak > max(periodic_min, 2.0 / math.sqrt(max(len(xg), 1)))
    if periodic and abs(skew) > skew_min and big:
        return RegimeVerdict(
            "slumping",
            f"saw-tooth theta(t): autocorrelation peak {peak:.2f} at {period:.3g} s, "
            f"increment skewness {skew:.2f}, amplitude {p2p:.2f} deg",
            *nums,
        )
    if std > unsteady_std_deg:
        return RegimeVerdict(
            "unsteady",
            f"theta fluctuates by {std:.2f} deg (std) without a periodic saw-tooth",
            *nums,
        )
    return RegimeVerdict(
        "rolling",
        f"steady theta: std {std:.2f} deg, no periodic saw-tooth (autocorrelation peak "
        f"{peak:.2f}, increment skewness {skew:.2f})",
        *nums,
    )
