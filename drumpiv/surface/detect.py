"""The bed and its free surface in one frame: the chord line and the local surface at Sigma.

Takes one greyscale frame, the drum (:class:`~drumpiv.camera.drum_frame.DrumFrame`) and the
grain diameter; gives a :class:`SurfaceLine` (angle, offset ``c``, ``H = R - c``, the local
angle and height at Sigma, the detector's agreement and roughness).

* :func:`detect_surface` -- the bed by Otsu's threshold of the smoothed drum interior, refined
  by a local threshold, the interface found column by column on a strip, the chord line fitted
  robustly over the central 80 % of the chord and the local line near Sigma.
* :func:`chord_px` -- the chord's end points in pixels (for overlays).

Frames and signs are those of :mod:`drumpiv.camera.drum_frame` (``docs/conventions.md``): ``c``
is the signed distance from the drum centre to the surface line, ``c > 0`` below half full,
and ``H = R - c`` is the bed height on the slice Sigma. The hot loops are numba kernels in
:mod:`drumpiv.surface._kernels` (``USE_NUMBA = False``: the numpy path, the same numbers).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from functools import lru_cache

import cv2
import numpy as np

from drumpiv.camera.drum_frame import SURFACE_CHORD_FRACTION, DrumFrame, rotation_from_rise
from drumpiv.errors import InputError

__all__ = [
    "SurfaceLine",
    "detect_surface",
    "chord_px",
    "why_no_surface",
]

_BLUR_D = 0.2  # smoothing (Gaussian sigma) that merges grains into a bed, in diameters
# Each grain's edge at this fraction from the empty drum to its own peak (_edge_threshold); the
# half-way level of a smoothed step lies on the step whatever its height. It gives the chord's
# slope alone (theta); every level stays the threshold's (see detect_surface, step 6). What
# moves alone (a background given, no brightness refinement) uses it too: off there, random
# 024 went -0.95 -> -0.47 deg but 009 -0.12 -> -0.44 (a pass lost) and 003 -0.04 -> -0.11.
EDGE_FRACTION = 0.5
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
    above_px : float
        Length along the central chord (pixels) where the interface stands more than
        :data:`ABOVE_LINE_D` grain diameters above the line and the robust fit left it out:
        the raised ends of a curved (S-shaped or bowed) surface whose curve stays within a
        grain row, which the least-squares chord would follow (0 on a straight surface; NaN
        without a line). :func:`drumpiv.pipeline.measure.surface_warnings` reads it.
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
    above_px: float = float("nan")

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
        """The rotation sense this tilt implies (``drum_frame.rotation_from_rise``)."""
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
    X: np.ndarray  # drum-frame pixels of every working pixel (h_w, w_w): the first line's points
    Y: np.ndarray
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
        X,
        Y,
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


# -- compiled kernels (numba, a dependency already) --------------------------------------------
# The numpy path does each step as whole-array operations on small arrays (a strip of ~12k
# pixels, ~150 interface points): at this size the calls, not the arithmetic, cost, ~1 us each
# and about a thousand per frame. drumpiv/surface/_kernels.py does the strip's column scans, Otsu's
# threshold, the robust fits, the bed regions and the bed check in loops that give the numpy
# path's numbers to the bit (how: that module's docstring); tests/test_surface_identity.py runs
# both paths against the frozen copy of the detector. It is imported on the first frame, not
# with this module (numba takes ~0.3 s to import).
USE_NUMBA = True  # False: the numpy path (the same results; for tests and where numba fails)

_NO_EXCL = np.zeros((0, 0), bool)  # "no mask" for the kernels (one array type, one compilation)


@lru_cache(maxsize=1)
def _load_nb():
    """The compiled kernels (:mod:`drumpiv.surface._kernels`), or None without numba."""
    try:
        from drumpiv.surface import _kernels as _surface_nb
    except ImportError:  # pragma: no cover - numba is a dependency
        return None
    return _surface_nb


@lru_cache(maxsize=1)
def _kernels():
    """The compiled column scans, Otsu and agreement (``scan, rescan, otsu, agreement``)."""
    nb = _load_nb()
    return None if nb is None else (nb.scan, nb.rescan, nb.otsu, nb.agreement)


@lru_cache(maxsize=1)
def _fit_kernels():
    """The compiled robust fits (``robust_line, upper_line, tukey``)."""
    nb = _load_nb()
    return None if nb is None else (nb.robust_line, nb.upper_line, nb.tukey)


def _working_image(img: np.ndarray, plan: _Plan) -> np.ndarray:
    """The drum's crop, halved ``plan.n_halvings`` times (``INTER_AREA``), as float32."""
    crop = img[plan.y0 : plan.y1, plan.x0 : plan.x1]
    if crop.dtype not in (np.uint8, np.uint16, np.float32):
        crop = crop.astype(np.float32)
    small = crop
    for _ in range(plan.n_halvings):
        hh, ww = small.shape
        small = cv2.resize(small, (ww // 2, hh // 2), interpolation=cv2.INTER_AREA)
    return small.astype(np.float32)


def _otsu(values: np.ndarray, n_bins: int = 128, lo=None, hi=None) -> float:
    """Otsu's threshold of a 1-D float array (between-class variance maximum).

    ``lo`` and ``hi`` are the array's minimum and maximum if the caller has them already.
    """
    if lo is None or hi is None:
        lo, hi = float(values.min()), float(values.max())
    if not hi > lo:
        return lo
    kernels = _kernels() if USE_NUMBA and values.dtype == np.float32 else None
    if kernels is not None:  # the same float32 bins, in one pass
        return float(kernels[2](values, float(lo), float(hi), n_bins))
    # the bin of each value, in place: one float and one integer temporary, not four
    t = values - lo
    t *= n_bins / (hi - lo)
    # the maximum falls in bin n_bins (or just below): counted there, then folded into the
    # last bin, as clipping the indices would (without a pass over the values)
    hist = np.bincount(t.astype(np.intp), minlength=n_bins + 1).astype(float)
    if len(hist) > n_bins:
        hist[n_bins - 1] += hist[n_bins:].sum()
        hist = hist[:n_bins]
    return _otsu_from_hist(hist, lo, hi, n_bins)


def _otsu_from_hist(hist: np.ndarray, lo: float, hi: float, n_bins: int) -> float:
    """Otsu's threshold from the histogram of ``n_bins`` equal bins over ``[lo, hi]``."""
    centers = lo + (np.arange(n_bins) + 0.5) * (hi - lo) / n_bins
    w0 = np.cumsum(hist)
    w1 = w0[-1] - w0
    m0 = np.cumsum(hist * centers)
    mu0 = m0 / np.maximum(w0, 1e-12)
    mu1 = (m0[-1] - m0) / np.maximum(w1, 1e-12)
    between = w0 * w1 * (mu0 - mu1) ** 2
    k = int(np.argmax(between[:-1]))
    return float(lo + (k + 1) * (hi - lo) / n_bins)


_sum = np.add.reduce  # ndarray.sum without its Python wrapper: the same pairwise sum


def _ls_line(x: np.ndarray, y: np.ndarray, w: np.ndarray | None):
    """Weighted least-squares ``y = a + b x`` (closed form); None if degenerate.

    ``w`` None: unit weights (the same numbers as ``np.ones_like(x)``, fewer operations).
    """
    if w is None:
        sw = float(len(x))
        if sw <= 0:
            return None
        xm, ym = _sum(x) / sw, _sum(y) / sw
        dx = x - xm
        wdx = dx
    else:
        sw = _sum(w)
        if sw <= 0:
            return None
        xm, ym = _sum(w * x) / sw, _sum(w * y) / sw
        dx = x - xm
        wdx = w * dx
    sxx = _sum(wdx * dx)
    if sxx <= 0:
        return None
    b = _sum(wdx * (y - ym)) / sxx
    return ym - b * xm, b


#: Tukey's biweight constant (95 % efficiency at the normal) of every robust fit here.
TUKEY_C = 4.685


def _median(a: np.ndarray, scratch: bool = False) -> float:
    """Median (upper middle element for an even count): np.median's overhead is not needed.

    ``scratch``: ``a`` is a temporary the caller drops, partitioned in place (no copy).
    """
    k = len(a) // 2
    if not scratch:
        a = a.copy()
    a.partition(k)
    return float(a[k])


def _np_median_in_place(a: np.ndarray) -> float:
    """``float(np.median(a))`` of a 1-D float array the caller drops, from one partition in
    place.

    np.median partitions a copy at the two middle elements and the last (its NaN check), then
    takes their mean through np.mean: ~57 us on the ~16 000 pixels of a 720p drum's interior,
    where partitioning at the upper middle alone takes ~12. The lower middle is the largest
    value below it, the mean of the two is taken in the array's dtype as np.mean takes it
    (``(a + b) / 2``, exact in halving), and a NaN anywhere (sorted to the upper part) gives
    NaN as np.median does: the same number.
    """
    n = len(a)
    k = n // 2
    a.partition(k)
    if np.isnan(a[k:].max()):
        return math.nan
    if n % 2:
        return float(a[k])
    return float((a[:k].max() + a[k]) / a.dtype.type(2))


def _rms_about_mean(a: np.ndarray) -> float:
    """``sqrt(mean((a - mean(a))**2))``, the same sums as np.mean's, without its wrapper."""
    n = len(a)
    d = a - _sum(a) / n
    return math.sqrt(_sum(d * d) / n)


def _tukey(r: np.ndarray, c_tukey: float = TUKEY_C) -> np.ndarray:
    """Tukey-biweight weights of residuals ``r`` about their median, on their MAD scale
    (floored at 0.3 px so that an almost perfect line does not reject its own points)."""
    kernels = _fit_kernels() if USE_NUMBA else None
    if kernels is not None:
        return kernels[2](np.ascontiguousarray(r, dtype=np.float64), c_tukey)
    med = _median(r)
    d = r - med
    scale = max(1.4826 * _median(np.abs(d), scratch=True), 0.3)
    u = d / (c_tukey * scale)
    uu = u * u
    # |u| < 1 as u * u < 1: the same points (u * u rounds below 1 exactly when |u| < 1)
    return np.where(uu < 1, (1 - uu) ** 2, 0.0)


def _robust_line(x: np.ndarray, y: np.ndarray, n_iter: int = 2, c_tukey: float = TUKEY_C):
    """``y = a + b x`` by least squares with Tukey-biweight reweighting (robust, fast).

    Returns ``(a, b, weights)`` or None; the scale is the MAD of the residuals, floored at
    0.3 px so that an almost perfect line does not reject its own points.
    """
    kernels = _fit_kernels() if USE_NUMBA else None
    if kernels is not None:
        ok, a, b, w = kernels[0](
            np.ascontiguousarray(x, dtype=np.float64), np.ascontiguousarray(y, dtype=np.float64),
            n_iter, c_tukey,
        )
        return (a, b, w) if ok else None
    w = np.ones_like(x)
    fit = _ls_line(x, y, None)
    if fit is None:
        return None
    for _ in range(n_iter):
        a, b = fit
        w = _tukey(y - (a + b * x), c_tukey)
        fit = _ls_line(x, y, w)
        if fit is None:
            return None
    return fit[0], fit[1], w


def _vander(x: np.ndarray, n: int) -> np.ndarray:
    """``np.vander(x, n)`` (highest power first; powers by repeated products, as numpy's)."""
    V = np.empty((len(x), n))
    V[:, n - 1] = 1.0
    if n > 1:
        V[:, n - 2] = x
        for j in range(n - 3, -1, -1):
            np.multiply(V[:, j + 1], x, out=V[:, j])
    return V


def _polyfit(
    x: np.ndarray, y: np.ndarray, deg: int, w: np.ndarray | None = None, V: np.ndarray | None = None
) -> np.ndarray:
    """Weighted least-squares polynomial (highest power first, as np.polyfit) by the normal
    equations: a few hundred points and degree <= 3, well conditioned on a normalised ``x``,
    and several times faster than np.polyfit's SVD. ``V``: ``np.vander(x, deg + 1)`` if the
    caller refits on the same ``x``."""
    if V is None:
        V = _vander(x, deg + 1)
    Vw = V if w is None else V * w[:, None]
    return np.linalg.solve(Vw.T @ V, Vw.T @ y)


def _polyval3(p: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``np.polyval`` of a cubic, the same Horner steps without its checks."""
    y = p[0] * x + p[1]
    y *= x
    y += p[2]
    y *= x
    y += p[3]
    return y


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
    xm, xs = float(_sum(x) / len(x)), float(x.max() - x.min()) or 1.0  # mean, ptp
    xn = (x - xm) / xs  # conditioning
    w = None  # unit weights: V * 1 is V
    V = _vander(xn, deg + 1)
    nb = _load_nb() if USE_NUMBA and deg == 3 else None
    if nb is not None:
        # the residuals, their weights and their count in one compiled call (~1/3 of this
        # loop's small numpy steps), and the end likewise: the same numbers
        xn = np.ascontiguousarray(xn, dtype=np.float64)
        y = np.ascontiguousarray(y, dtype=np.float64)
        for _ in range(3):
            r, w, n_w = nb.cubic_tukey(_polyfit(xn, y, deg, w, V), xn, y, TUKEY_C)
            if n_w < n_min:
                return math.nan, 0.0
        if envelope is not None:
            ok, rms, offset = nb.rough_tail(r, w, float(upper), float(envelope))
            if ok:
                return float(rms), float(offset)
    else:
        for _ in range(3):
            p = _polyfit(xn, y, deg, w, V)
            r = y - (_polyval3(p, xn) if deg == 3 else np.polyval(p, xn))
            w = _tukey(r)
            if np.count_nonzero(w) < n_min:
                return math.nan, 0.0
    rk = r[w > 0]
    rms = _rms_about_mean(rk)
    if envelope is None:
        return rms, 0.0
    k_up = min(int(upper * len(rk)), len(rk) - 1)
    top = rk[rk <= np.partition(rk, k_up)[k_up]]
    k_env = int(envelope * (len(rk) - 1))
    return rms, float(np.partition(rk, k_env)[k_env] - _sum(top) / len(top))  # top.mean()


def _smooth_cubic(s_pts, r_pts, deg: int = 3):
    """The Tukey-reweighted cubic of :func:`_roughness` through ``r_pts(s_pts)``: ``(p, xm,
    xs)``, evaluated as ``_polyval3(p, (s - xm) / xs)``; None with too few points."""
    n_min = 2 * (deg + 1)
    if len(s_pts) < n_min:
        return None
    xm, xs = float(_sum(s_pts) / len(s_pts)), float(s_pts.max() - s_pts.min()) or 1.0
    xn = (s_pts - xm) / xs
    V = _vander(xn, deg + 1)
    w = None
    for _ in range(3):
        p = _polyfit(xn, r_pts, deg, w, V)
        w = _tukey(r_pts - _polyval3(p, xn))
        if np.count_nonzero(w) < n_min:
            return None
    return p, xm, xs


def _curve_agreement(s_pts, r_pts, s_px, r_px, is_bed, deg: int = 3) -> float:
    """Fraction of the drum where "bed" and "below the interface's smooth curve" agree.

    ``s_pts, r_pts``: the interface points (position along the line, distance below it);
    ``s_px, r_px``: the same coordinates of the interior pixels, ``is_bed`` their bed test. The
    curve is the Tukey-reweighted cubic of :func:`_roughness`, held constant beyond the
    points' ends (the chord ends curl against the wall; extrapolating a cubic there would not).
    """
    cubic = _smooth_cubic(s_pts, r_pts, deg)
    if cubic is None:
        return 0.0
    p, xm, xs = cubic
    sp = (np.clip(s_px, s_pts.min(), s_pts.max()) - xm) / xs
    below = r_px > _polyval3(p, sp)
    return float(np.count_nonzero(below == is_bed) / max(len(is_bed), 1))


def _curve_depth(s_pts, r_pts, n_samples: int = 64) -> float:
    """How far the smooth curve of the interface (:func:`_smooth_cubic`) leaves its own
    least-squares line over the points' span, units of ``r_pts`` (0 with too few points)."""
    cubic = _smooth_cubic(s_pts, r_pts)
    if cubic is None:
        return 0.0
    p, xm, span = cubic
    lo = (float(s_pts.min()) - xm) / span  # the normalised points span [lo, lo + 1]
    xs = np.linspace(lo, lo + 1.0, n_samples)
    curve = _polyval3(p, xs)
    return float(np.abs(curve - np.polyval(np.polyfit(xs, curve, 1), xs)).max())


#: Interface points left out by the robust line that stand more than this many grain
#: diameters above it are counted in :attr:`SurfaceLine.above_px`. Measured on 12 frames each
#: with the plain detector: none in any frame of the lab-camera clean, light_gradient-2 and
#: colour-2 cases nor of random scenes 008, 016, 017 (holes, not bumps); 4-26 px in 11 of 12
#: frames of random scene 023 (an S of 0.46 d and a bow of 0.75 d under rows 1.12 d apart:
#: one grain raised at the chord's uphill end, theta -1.2 deg) and in 8 of 12 of scene 020.
ABOVE_LINE_D = 0.5

#: Interface points within this many grain diameters of the strip band's edge are taken as
#: cut by it; when more than :data:`BAND_EDGE_SHARE` of them are, the strip is sampled again
#: in a band twice as wide (a strongly bowed surface: :func:`detect_surface`, step 4).
BAND_EDGE_D = 0.5
BAND_EDGE_SHARE = 0.02

#: An interface whose smooth curve leaves its chord line by more than this many grain
#: diameters (within the central chord) is curved: its chord is then the least-squares line
#: of the smooth curve (:func:`_chord_of_curve`), not the robust line of its points.
S_CHORD_D = 0.75
#: ... and by more than this many times the roughness about the curve.
S_CHORD_ROUGHNESS = 5.0


def _chord_of_curve(u, w, a, b, min_dev_px: float, n_samples: int = 64):
    """The chord line of a curved interface, or None for a straight one.

    ``u, w``: the interface points of the central chord (``w`` down), ``a + b u`` their
    robust, upper line. On an S-shaped or bowed surface the Tukey line takes the curve's
    ends for outliers and the upper fit follows its bulge: both tilt it (1.3-1.5 deg on a
    12 px S in a 160 px drum). The design's chord is the least-squares line of the
    interface over the central chord: fitted here to the Tukey-reweighted cubic of the
    points (the smooth interface, free of the grains' roughness and of flying grains),
    sampled evenly along ``u``. A curve that stays within ``min_dev_px`` of the line is
    straight: None, and the line is kept as it is.
    """
    n_min = 8
    if len(u) < n_min:
        return None
    r0 = w - (a + b * u)
    # A cheap look first (most surfaces are straight, and the cubic costs ~0.15 ms): the means
    # of the residuals in 8 stretches along the chord, less their own line, and the scatter
    # about those means. A curve that passes both tests below shows at least half of its
    # deviation in these means, and its scatter within a stretch is about its roughness.
    lo_u, span = float(u.min()), float(u.max() - u.min()) or 1.0
    k = np.minimum(((u - lo_u) * (8.0 / span)).astype(np.intp), 7)
    cnt = np.bincount(k, minlength=8)
    if np.count_nonzero(cnt) >= 4:
        has = cnt > 0
        c = np.maximum(cnt, 1)
        mean_all = np.bincount(k, weights=r0, minlength=8) / c
        mid = (np.bincount(k, weights=u, minlength=8) / c)[has]
        mean = mean_all[has]
        # the means as ndarray.mean sums them (np.add.reduce over n), without its wrapper
        dm, dr = mid - _sum(mid) / len(mid), mean - _sum(mean) / len(mean)
        slope = float(dm @ dr) / max(float(dm @ dm), 1e-300)
        dev_b = float(np.abs(dr - slope * dm).max())
        within = r0 - mean_all[k]
        rms_in = math.sqrt(float(within @ within) / len(within))
        if dev_b < 0.5 * min_dev_px or dev_b < 0.5 * S_CHORD_ROUGHNESS * rms_in:
            return None
    um, us = float(_sum(u) / len(u)), span
    un = (u - um) / us
    V = _vander(un, 4)
    wt = None
    for _ in range(3):
        p = _polyfit(un, r0, 3, wt, V)
        wt = _tukey(r0 - _polyval3(p, un))
        if np.count_nonzero(wt) < n_min:
            return None
    xs = np.linspace(float(un.min()), float(un.max()), n_samples)
    curve = _polyval3(p, xs)  # the smooth interface, below the line
    # the straight part of the curve is the line itself (offset, tilt): what is left is shape
    lin = np.polyfit(xs, curve, 1)
    shape = curve - np.polyval(lin, xs)
    dev = float(np.abs(shape).max())
    # curved: well beyond a grain, and well beyond the grains' own scatter about the curve (a
    # straight interface's cubic wanders by up to ~2.5 x its roughness; an S by 20 x and more)
    rough = _rms_about_mean((r0 - _polyval3(p, un))[wt > 0])
    if not (dev > min_dev_px and dev > S_CHORD_ROUGHNESS * rough):
        return None
    # the line of the smooth curve in (u, w): w = a + b u + lin(un)
    b_new = b + lin[0] / us
    a_new = a + lin[1] - lin[0] * um / us
    return a_new, b_new


def _upper_line(x: np.ndarray, y: np.ndarray, w: np.ndarray, keep: float, a, b, n_iter: int = 2):
    """Refit ``y = a + b x`` on the upper part of the interface (image ``y`` down).

    The grains of the top layer touch the surface line; holes between them lie below it.
    The residuals are thus one-sided, and the ``keep`` fraction of the inlier points closest
    to the top carries the line with less scatter than all of them (a trimmed, quantile-like
    regression).
    """
    kernels = _fit_kernels() if USE_NUMBA else None
    if kernels is not None:
        return kernels[1](
            np.ascontiguousarray(x, dtype=np.float64), np.ascontiguousarray(y, dtype=np.float64),
            np.ascontiguousarray(w, dtype=np.float64), float(keep), float(a), float(b), n_iter,
        )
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


def _along_width(grain_px, step):
    """Columns (odd) the per-column levels are smoothed over along the surface: ~8 grains."""
    return max(3, int(round(8.0 * grain_px / step)) | 1)


def _level_along(s, n, m, fallback):
    """The mean level of the pixels counted in ``n`` (their sum ``s``) per column, over ``m``
    columns about it (``np.convolve``'s "same"); ``fallback`` where none is."""
    kern = np.ones(m)
    cs, cn = np.convolve(s, kern, "same"), np.convolve(n, kern, "same")
    return np.where(cn > 0, cs / np.maximum(cn, 1), fallback)


def _empty_level(ne, se, m):
    """The empty drum's level per column (:func:`_level_along` of its pixels, the global mean
    where none is near), as :func:`_threshold_from_sums` and :func:`_edge_threshold` take it
    over ``m`` columns; None if no column has an empty-drum pixel."""
    if ne.sum() == 0:
        return None
    return _level_along(se, ne, m, se.sum() / ne.sum())


def _threshold_from_sums(ne, nb, se, sb, thr, grain_px, step, empty=None):
    """The per-column threshold from the per-column sums (see :func:`_local_threshold`).

    ``empty``: the empty drum's level per column (:func:`_empty_level` over
    :func:`_along_width` columns) if the caller has it already (the same array).
    """
    if ne.sum() == 0 or nb.sum() == 0:
        return None
    e_g, b_g = se.sum() / ne.sum(), sb.sum() / nb.sum()
    if not b_g > e_g:
        return None
    rho = (thr - e_g) / (b_g - e_g)
    m = _along_width(grain_px, step)
    e = _level_along(se, ne, m, e_g) if empty is None else empty
    b = _level_along(sb, nb, m, b_g)
    return (e + rho * (b - e)).astype(np.float32)


def _edge_threshold(img_s, member, top, ok, ne, se, thr_u, k, grain_px, step, edge_fraction,
                    empty=None, peak=None):
    """A threshold per strip column at ``edge_fraction`` of the way from the empty drum's level
    to the peak of that column's own top grain.

    Grains differ in brightness (labcam draws each one's level from the scene's range, as real
    beads do): one threshold, even one following the light (:func:`_local_threshold`), crosses a
    dim grain's smoothed edge lower than a bright one's, and where the top row's dim grains
    happen to gather at one end of the chord the line tilts. A large-grain video holds only a
    chord or so of top-row grains over a second, so this does not average out: random 028,
    20 px grains, a steady +0.41 deg; 010 -0.49, 022 +0.16. The half-way level of a smoothed
    step is at the step whatever its height, so at 0.5 each grain's edge is found where it is:
    028 -0.06, 010 -0.08, 022 -0.01 (32 frames each, against labcam's line); 008 -0.15 -> -0.27,
    029 +0.23 -> +0.17; the interface comes 0.07-0.1 d lower (the envelope offset follows).

    The threshold is only ever raised from ``thr_u`` (a grain under it is not bed here either):
    ``top`` and ``ok`` are the columns' first bed rows under ``thr_u``, the peak is the highest
    smoothed level of the ``k`` bed-member rows from there. ``ne`` and ``se`` are the columns'
    empty-drum pixel counts and sums, smoothed along the surface over ~8 grains as in
    :func:`_threshold_from_sums`. None if no column has an empty-drum level.

    ``empty``: the empty drum's level per column over :func:`_along_width` columns
    (:func:`_empty_level`), taken where this function smooths over as many (all but a chord
    shorter than that); ``peak``: each column's peak, if the caller has them (the compiled
    scans: ``member`` is then not read).
    """
    if ne.sum() == 0:
        return None
    m_along = _along_width(grain_px, step)
    # "same" is as long as the longer of the two (a short chord)
    m = min(m_along, (len(se) - 1) | 1)
    if empty is None or m != m_along:
        empty = _level_along(se, ne, m, se.sum() / ne.sum())
    n_cols = img_s.shape[1]
    if peak is None:
        # the highest bed level of rows top .. top + k - 1 (cut at the strip's foot): a k x 1
        # dilation anchored at its top, read at the top rows (a k x n_cols fancy-index gather
        # took 0.15 ms of the 720p frame, this 0.02)
        masked = np.where(member, img_s, np.float32(-np.inf))
        win = cv2.dilate(masked, np.ones((k, 1), np.uint8), anchor=(0, 0),
                         borderType=cv2.BORDER_CONSTANT, borderValue=-np.inf)
        peak = win[top, np.arange(n_cols)]
    edge = empty + edge_fraction * (peak - empty)
    # _threshold_from_sums's thr_u is longer than the strip where its kernel is (a short
    # chord: np.convolve's "same"); the scans read its first n_cols values
    thr_u = thr_u[:n_cols]
    return np.where(ok & np.isfinite(peak), np.maximum(edge, thr_u), thr_u).astype(np.float32)


def _crossing(img_s, top, ok, thr_u, v0, step_v):
    """Height (strip ``v``) per column where the smoothed level crosses ``thr_u`` above the
    first bed row ``top``; NaN where the column has no interface point (``ok`` False)."""
    cols = np.nonzero(ok)[0]
    out = np.full(img_s.shape[1], np.nan)
    if len(cols):
        t = top[cols]
        above, at = img_s[t - 1, cols], img_s[t, cols]
        frac = np.clip((at - thr_u[cols]) / np.maximum(at - above, 1e-9), 0.0, 1.0)
        out[cols] = v0 - step_v * (t - frac)
    return out


def _points(u, v0, step_v, img_s, top, ok, thr_u):
    """The interface points ``(u, v)`` of one scan (:func:`_crossing`), columns without one
    left out."""
    v = _crossing(img_s, top, ok, thr_u, v0, step_v)
    keep = np.isfinite(v)
    return u[keep], v[keep]


def _local_threshold(img_s, bed, inner, top, thr, grain_px, step, step_v):
    """A threshold per strip column that follows the lighting along the surface.

    Under a light ramp or a back-light's falloff, one threshold puts the interface higher where
    the drum is brighter: the angle tilts (0.4-0.6 deg for +-50 %). The empty-drum level just
    above the interface and the bed level in the three grain diameters below it are averaged
    per column, smoothed along the surface over ~8 grains; the threshold keeps the global one's
    place between the two levels, so under even light nothing changes. None if either level is
    missing.

    ``top`` is the first bed row of each column, 0 where the column has no bed (``argmax``).
    """
    n_rows = img_s.shape[0]
    k = max(2, int(round(3.0 * grain_px / step_v)))
    # Only the rows above the lowest interface (and k below it) can count: the sums run over
    # those alone. The column sums add the rows in order (numpy's axis-0 reduction), and the
    # rows left out would add exact zeros, so the sums are the same. A column without bed has
    # top = 0 (nothing above it) and no bed pixel (nothing below it).
    ra = int(top.max())
    rb = min(ra + k, n_rows)
    rows = np.arange(rb)[:, None]
    above = inner[:ra] & (rows[:ra] < top[None, :]) & (img_s[:ra] <= thr)
    below = bed[:rb] & (rows < top[None, :] + k)
    ne, nb = above.sum(axis=0).astype(float), below.sum(axis=0).astype(float)
    if ne.sum() == 0 or nb.sum() == 0:
        return None
    # a product, not np.where (three times faster): the same sums (a masked pixel adds a zero,
    # at worst -0.0, which changes no sum that has any other term)
    se = (img_s[:ra] * above).sum(axis=0)
    sb = (img_s[:rb] * below).sum(axis=0)
    return _threshold_from_sums(ne, nb, se, sb, thr, grain_px, step)


def _strip_interface(
    small, bed_mask, plan, thr, F, t, n, half, band, step, step_v, grain_px, excl=None,
    edge_fraction=None,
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
    Returns ``(u, v, edges)``: the threshold's interface points (drum-frame pixels), and
    ``edges``, the points ``(u, v)`` at each top grain's own edge (:func:`_edge_threshold`),
    or None (``edge_fraction`` None, or no empty-drum level).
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
    compiled = _load_nb() if USE_NUMBA else None
    if compiled is not None:
        scan, rescan = compiled.scan, compiled.rescan
        if excl is not None:
            excl_s = cv2.warpAffine(
                excl.astype(np.float32), M, (n_cols, n_rows), flags=flags, borderValue=0.0
            )
        else:
            excl_s = np.empty((0, 0), np.float32)
        k = max(2, int(round(3.0 * grain_px / step_v)))
        state, top, ne, nb, se, sb = scan(
            img_s, bed_s, excl_s, F[0] + u * t[0], F[1] + u * t[1], v * n[0], v * n[1],
            plan.r_in_px**2, np.float32(thr), k,
        )
        # the empty drum's level along the surface, once for the threshold and the edges
        empty = _empty_level(ne, se, _along_width(grain_px, step))
        thr_u = _threshold_from_sums(ne, nb, se, sb, thr, grain_px, step, empty)
        if thr_u is None:
            thr_u = np.full(n_cols, thr, dtype=np.float32)
        top, ok = rescan(img_s, state, thr_u)
        v0 = float(v[0])
        edges = None
        if edge_fraction is not None:
            thr_e = _edge_threshold(img_s, None, top, ok, ne, se, thr_u, k, grain_px, step,
                                    edge_fraction, empty, compiled.top_peaks(img_s, state, top, k))
            if thr_e is not None:
                edges = compiled.crossings(img_s, *rescan(img_s, state, thr_e), thr_e, u, v0,
                                           float(step_v))
        # the points as _points gives them (compiled: the same float32 and float64 steps)
        return (*compiled.crossings(img_s, top, ok, thr_u, u, v0, float(step_v)), edges)
    # interior of the drum on the strip (analytic: the rim band is never bed nor empty)
    # (the same operations as (F0 + u t0 + v n0)**2 + (F1 + u t1 + v n1)**2, in place)
    rx = (v * n[0])[:, None] + (F[0] + u * t[0])
    ry = (v * n[1])[:, None] + (F[1] + u * t[1])
    np.multiply(rx, rx, out=rx)
    np.multiply(ry, ry, out=ry)
    rx += ry
    inner = rx < plan.r_in_px**2
    if excl is not None:  # the user's mask: neither bed nor empty drum, no interface on it
        excl_s = cv2.warpAffine(
            excl.astype(np.float32), M, (n_cols, n_rows), flags=flags, borderValue=0.0
        )
        inner &= excl_s <= 0.0
    # bed: above the threshold and part of a kept bed region (not a lone grain)
    member = (bed_s > 0.25) & inner
    bed = (img_s > thr) & member
    top = top0 = np.argmax(bed, axis=0)
    thr_u = _local_threshold(img_s, bed, inner, top, thr, grain_px, step, step_v)
    if thr_u is not None:
        bed = (img_s > thr_u[None, :]) & member
        top = np.argmax(bed, axis=0)
    else:
        thr_u = np.full(n_cols, thr, dtype=np.float32)
    cols = np.arange(n_cols)

    def usable(bed, top):
        has = bed[top, cols]  # argmax is 0 in a column without bed: bed.any(axis=0), cheaper
        # the pixel above the interface must be empty drum (not the band's edge, not the wall)
        ok = has & (top > 0)
        top_c = np.maximum(top, 1)
        return ok & inner[top_c - 1, cols] & inner[top_c, cols]

    ok = usable(bed, top)
    edges = None
    if edge_fraction is not None:
        k = max(2, int(round(3.0 * grain_px / step_v)))
        above = inner & (np.arange(img_s.shape[0])[:, None] < top0[None, :]) & (img_s <= thr)
        thr_e = _edge_threshold(img_s, member, top, ok, above.sum(axis=0).astype(float),
                                (img_s * above).sum(axis=0), thr_u, k, grain_px, step,
                                edge_fraction)
        if thr_e is not None:
            bed_e = (img_s > thr_e[None, :]) & member
            top_e = np.argmax(bed_e, axis=0)
            edges = _points(u, v[0], step_v, img_s, top_e, usable(bed_e, top_e), thr_e)
    return (*_points(u, v[0], step_v, img_s, top, ok, thr_u), edges)


def _chord_fit(u_c, w_c, upper_fraction, grain_px):
    """The chord line ``w = a + b u`` of the central interface points (``w`` down).

    The robust line, refitted on its upper part, or, on a curved interface, the least-squares
    line of the smooth curve (:func:`_chord_of_curve`). Returns ``(a, b, weights,
    curved_chord)``, ``curved_chord`` None for a straight interface; None if no line.
    """
    fit = _robust_line(u_c, w_c)
    if fit is None:
        return None
    a, b, wt = fit
    if upper_fraction < 1.0:
        a, b = _upper_line(u_c, w_c, wt, upper_fraction, a, b)
    curved_chord = None
    if np.count_nonzero(wt > 0) >= 8:
        curved_chord = _chord_of_curve(u_c, w_c, a, b, S_CHORD_D * grain_px)
        if curved_chord is not None:
            a, b = curved_chord
    return a, b, wt, curved_chord


def _edge_slope(edges, half_chord, upper_fraction, grain_px, min_columns):
    """The chord's slope (down per unit ``u``) fitted, as the threshold's, on the edge points
    ``edges = (u, v)`` of :func:`_strip_interface`; None without them or with too few."""
    if edges is None:
        return None
    u_e, v_e = edges
    central = np.abs(u_e) <= half_chord
    if np.count_nonzero(central) < min_columns:
        return None
    fit = _chord_fit(u_e[central], -v_e[central], upper_fraction, grain_px)
    if fit is None or np.count_nonzero(fit[2] > 0) < min_columns:
        return None
    return fit[1]


def _turned(t, n, b):
    """The direction ``e``, up-normal ``n_line`` and angle (rad, from the horizontal) of a
    line of slope ``b`` (down per unit along ``t``) in the first line's frame ``(t, n)``."""
    norm = math.hypot(1.0, b)
    e = (t - b * n) / norm
    return e, (n + b * t) / norm, math.atan2(abs(e[1]), abs(e[0]))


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


_NO_BED = object()  # _bed_regions' "no line" (a cached outcome too)


def _bed_regions(small, plan, excl, bed, bright):
    """Steps 1-2 of :func:`detect_surface` on a smoothed working image: Otsu's threshold of the
    drum's interior, the bed's side, and the bed's regions of more than a few grains.

    Returns ``(small, inside, thr, interior, use, bed_mask)`` (``small``, ``inside`` and
    ``thr`` negated for a dark bed; ``use`` selects the interior pixels not excluded;
    ``bright``: the bed is the bright side whatever ``bed`` says, as on what moves), or
    :data:`_NO_BED` where no line can be found. Its arrays are shared between the detections
    of one frame: read, never written to.
    """
    use = slice(None) if excl is None else ~excl.ravel()[plan.interior_idx]
    inside = small.ravel()[plan.interior_idx[use]]
    if inside.size == 0:
        return _NO_BED
    lo, hi = float(inside.min()), float(inside.max())
    if not hi - lo > 1e-6 * max(abs(hi), 1.0):
        return _NO_BED
    thr = _otsu(inside, lo=lo, hi=hi)
    bottom_idx = plan.bottom_idx
    if excl is not None:
        bottom_idx = bottom_idx[~excl.ravel()[bottom_idx]]
    interior = plan.interior if excl is None else plan.interior & ~excl
    if bed not in ("auto", "bright", "dark"):
        raise ValueError(f"bed must be auto, bright or dark, got {bed!r}")
    if bright:
        bed = "bright"
    dark = bed == "dark" or (bed == "auto" and len(bottom_idx) and _bottom_is_dark(
        small.ravel()[bottom_idx], inside, thr))
    if dark:  # a dark bed on a bright drum: flip the intensities, the rest is the same
        small, inside, thr = -small, -inside, -thr
    bed_mask = ((small > thr) & interior).astype(np.uint8)
    n_lab, labels = cv2.connectedComponents(bed_mask, connectivity=8)
    if n_lab < 2:
        return _NO_BED
    # Grains flying above the surface are not the bed: drop bright regions of less than a few
    # grains (the bed itself may come in several large pieces where it is loose).
    if n_lab == 2:  # one region (the usual bed): the largest, always kept; no areas needed
        bed_mask = bed_mask.view(bool)
    elif (nb := _load_nb() if USE_NUMBA else None) is not None:
        bed_mask = nb.keep_regions(labels, n_lab, float(plan.min_area_w))
    else:
        area = np.bincount(labels.ravel(), minlength=n_lab)
        area[0] = 0
        keep = area >= min(plan.min_area_w, area.max())
        bed_mask = keep[labels]
    return small, inside, thr, interior, use, bed_mask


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
    background=None,
    refine_brightness: bool = True,
    edge_fraction: float | None = EDGE_FRACTION,
    _shared: dict | None = None,
) -> SurfaceLine:
    """The free-surface line of one frame, and the local surface at Sigma.

    Parameters
    ----------
    frame : (h, w) array
        Grey frame, any dtype (uint8, uint16, float).
    drum : DrumFrame
        Drum centre, radius, scale, camera roll and rim ellipse (from
        :func:`drumpiv.camera.rim.detect_drum` or a calibration file). The line is measured in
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
        whose interface points give ``theta_sigma`` and ``H_sigma`` (at least
        :data:`MIN_SIGMA_WINDOW_STEPS` working pixels and :data:`MIN_SIGMA_WINDOW_R` R: a
        powder finer than a pixel).
    mask : (h, w) bool array, optional
        True where the image is excluded (glare, a bolt, a label: :mod:`drumpiv.camera.mask`). Those
        pixels, grown by the smoothing's reach, are neither bed nor empty drum: they are left
        out of the threshold, of the bed and of the line's check, and a column whose interface
        would lie on them gives no point.
    background : drumpiv.surface.background.StillBackground, optional
        What does not move in this video (the back, glare, reflections, the drum's marks),
        from frames sampled across it (:func:`drumpiv.surface.background.still_background`).
        It is taken out of the frame (after the frame's gain is divided out) before the bed
        is told from the rest, so that only what moves is left: the bed is then brighter than
        everything else whatever the light, and ``bed`` is ignored.
    refine_brightness : bool
        With a ``background``: the interface is then found in the frame's own brightness,
        within what moves grown by :data:`MOVED_GROW_D` grain diameters, where the bed's and
        the back's levels there differ by more than :data:`MIN_LEVEL_STEP` of the bed's
        (``bed_agreement`` is still measured on what moves). False: on what moves alone.
    edge_fraction : float or None
        Each top grain's edge is where the smoothed level crosses this fraction of the way
        from the empty drum's level to that grain's own peak (never below the threshold that
        found it): grains of unequal brightness then give the same edge
        (:func:`_edge_threshold`). None: the threshold alone (before issue #19).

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
    # ``_shared``: one frame's detections in a row (surface.background) share its smoothed
    # working image and what moves in it, the same arrays each would compute (not written to)
    shared = {} if _shared is None else _shared
    key = (plan, id(img))
    if shared.get("key") != key:
        shared.clear()
        shared["key"] = key
    small = shared.get("small")
    if small is None:
        small = shared["small"] = cv2.GaussianBlur(_working_image(img, plan), (0, 0),
                                                   plan.blur_w)
    raw = None
    if background is not None:  # what does not move taken out: only the moving bed is left
        sub = shared.get(("sub", id(background)))
        if sub is None:
            sub = shared[("sub", id(background))] = background.subtract(small, plan.interior)
        raw, small = small, sub
    # the excluded grid and the bed's regions, shared too: against the same background the
    # detection of what moves alone and the refinement inside it start from the same bed
    excl_key = ("excl", id(mask))
    if mask is None:
        excl = None
    elif (excl := shared.get(excl_key)) is None:
        excl = shared[excl_key] = _excluded_work(mask, plan, img.shape)
    bed_key = ("bed", id(background), id(mask), bed)
    if (front := shared.get(bed_key)) is None:
        front = shared[bed_key] = _bed_regions(small, plan, excl, bed, background is not None)
    if front is _NO_BED:
        return SurfaceLine(**_NO_LINE)
    small, inside, thr, interior, use, bed_mask = front
    moved = None
    if raw is not None and refine_brightness:
        # What moves says where the bed is; the frame's own brightness, where it tells the
        # bed from the back, says where its edge is (the subtraction's merged bed is a
        # smoothed one). Glare and marks above the surface stay out: they do not move.
        ref = _brightness_inside_motion(raw, bed_mask, interior, background, plan, grain_px)
        if ref is not None:
            moved = (small, thr)  # the line's check stays on what moves
            small, thr, bed_mask = ref

    # -- 3. first line: top-most bed pixel of each image column, in the drum frame ----------
    if (nb := _load_nb() if USE_NUMBA else None) is not None:
        cols, top = nb.first_points(bed_mask, plan.cols, plan.top_w, plan.bottom_w,
                                    _NO_EXCL if excl is None else excl)
    else:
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
    # the plan's drum-frame grid holds these points' coordinates (the same conversion)
    fit = _robust_line(plan.X[top, cols], plan.Y[top, cols])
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
    u, v, edges = _strip_interface(
        small, bed_mask, plan, thr, F, t, n, half, band, float(f), 0.5 * f, grain_px, excl,
        edge_fraction,
    )
    if len(u) and band < plan.r_in_px and np.count_nonzero(
            np.abs(v) > band - BAND_EDGE_D * grain_px) > BAND_EDGE_SHARE * len(u):
        # a surface bowed beyond the band (its raised ends 5 d above the first line in the
        # steep bow of tests/test_surface_scenes.py) is cut at the band's edge and loses its
        # ends: sampled again in a band twice as wide (only then: a straight surface stays
        # within a few grains of its first line)
        band = min(2.0 * band, plan.r_in_px)
        u, v, edges = _strip_interface(
            small, bed_mask, plan, thr, F, t, n, half, band, float(f), 0.5 * f, grain_px,
            excl, edge_fraction,
        )
    if len(u) < min_columns:
        return SurfaceLine(**_NO_LINE)
    wdown = -v  # distance below the first line: the fit code counts "down" positive

    # -- 5. the chord line, in the first line's frame ---------------------------------------
    # the chord is the line's, wall to wall (R, not the interior's radius): its central part
    half_chord = chord_fraction * math.sqrt(max(R * R - c0 * c0, 0.0))
    central = np.abs(u) <= half_chord
    if np.count_nonzero(central) < min_columns:
        return SurfaceLine(**_NO_LINE)
    u_c, w_c = u[central], wdown[central]
    fit = _chord_fit(u_c, w_c, upper_fraction, grain_px)
    if fit is None:
        return SurfaceLine(**_NO_LINE)
    a, b, wt, curved_chord = fit
    inl = wt > 0
    n_inl = np.count_nonzero(inl)
    norm = math.hypot(1.0, b)
    res_all = (wdown - (a + b * u)) / norm  # every interface point, below the fitted line
    res = res_all[central]
    ri = res[inl]
    # the bed above the line that the robust fit left out (one pass over the ~100 points)
    above_px = float(np.count_nonzero((res < -ABOVE_LINE_D * grain_px) & ~inl)) * f
    resid = _rms_about_mean(ri) if n_inl else math.nan
    q = 0.0
    if curved_chord is not None:
        pass  # the line is the smooth curve's chord: its envelope is the roughness's, below
    elif envelope_quantile is not None and n_inl >= min_columns:
        # the surface is where the top grains end: raise the line to the envelope of the
        # interface (all but the top ``envelope_quantile`` of the inlier points below it)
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
    if n_inl >= 6:
        # quadratic in the line's own frame: s along it, res across (down)
        s_in = s_all[central][inl]
        scale_s = float(s_in.max() - s_in.min()) or 1.0  # normalised for the normal equations
        kq = _polyfit(s_in / scale_s, ri, 2)[0] / scale_s**2
        curvature = float(2.0 * kq / drum.m_per_px)  # res down: k > 0 is a bulge upward

    rough, q_rough = _roughness(s_all[central], res, upper_fraction, envelope_quantile)
    if curved_chord is not None:
        # the chord through the middle of a curved interface: raised to the top grains by the
        # offset measured about the smooth curve (the line's own residuals hold the curve)
        q = q_rough
        c_px = c_fit + q

    # -- 6. the local surface at Sigma -------------------------------------------------------
    # Sigma's axis: the centre (u = 0, w = -c0 in the first line's frame) projected on the line
    s_sigma = b * (-c0 - a) / norm
    theta_sigma = H_sigma = math.nan
    n_sigma = 0
    loc = _local_at_sigma(
        s_all, res_all, s_sigma, max(sigma_window_d * grain_px, MIN_SIGMA_WINDOW_STEPS * f,
                                    MIN_SIGMA_WINDOW_R * R),
        upper_fraction, max(min_columns // 2, 6)
    )
    if loc is not None:
        alpha, beta, n_sigma = loc
        # alpha: the local upper fit below the chord's (pre-envelope) fit; raised to the
        # envelope by the roughness offset (the chord's own offset holds the curvature too)
        H_sigma = R - (c_fit + alpha + q_rough)
        d_loc = e - beta * n_line  # the local direction (beta: down per unit along e)
        theta_sigma = math.atan2(abs(d_loc[1]), abs(d_loc[0]))

    # the chord's slope from each top grain's own edge, its distance from the centre (H)
    # and every level above (the envelope, H_sigma, theta_sigma, the roughness) from the
    # threshold's points, on which the offsets were set: with the edges' points carrying them
    # too the clean lab case's fit moved (z0/H -0.005 -> -0.040) and random 008's (+0.036)
    b_edge = _edge_slope(edges, half_chord, upper_fraction, grain_px, min_columns)
    if b_edge is not None:
        e, n_line, theta = _turned(t, n, b_edge)

    # does the line explain the picture? bright bed below it, empty drum above it
    kernels = _kernels() if USE_NUMBA else None
    check_vals, check_thr = inside, thr  # what the bed check compares: bed above thr
    if moved is not None:  # moving below the line, still above it
        sub, thr_sub = moved
        check_vals, check_thr = sub.ravel()[plan.interior_idx[use]], thr_sub
        below = plan.interior_X[use] * n_line[0] + plan.interior_Y[use] * n_line[1] < -c_fit
        agreement = np.count_nonzero(below == (check_vals > thr_sub)) / below.size
    elif kernels is not None:  # one pass; thr in float32, as numpy compares the float32 image
        X_in, Y_in = plan.interior_X[use], plan.interior_Y[use]
        n_agree = kernels[3](X_in, Y_in, float(n_line[0]), float(n_line[1]), float(c_fit),
                             inside, np.float32(thr))
        agreement = n_agree / len(X_in)
    else:
        below = plan.interior_X[use] * n_line[0] + plan.interior_Y[use] * n_line[1] < -c_fit
        agreement = np.count_nonzero(below == (inside > thr)) / below.size
    shape_agrees = agreement >= min_agreement
    if not shape_agrees and n_inl >= 8:
        # A cascading or S-shaped surface leaves bed above its chord and drum below it: the
        # check is then made against the smooth interface (the cubic of the roughness),
        # which is what a person draws. ``bed_agreement`` stays the line's.
        X_in, Y_in = plan.interior_X[use], plan.interior_Y[use]
        u_p = (X_in - F[0]) * t[0] + (Y_in - F[1]) * t[1]
        w_p = -((X_in - F[0]) * n[0] + (Y_in - F[1]) * n[1])
        s_px, r_px = (u_p + b * (w_p - a)) / norm, (w_p - (a + b * u_p)) / norm
        curve_agree = _curve_agreement(s_all[central], res, s_px, r_px, check_vals > check_thr)
        shape_agrees = curve_agree >= min_agreement
        if not shape_agrees and _curve_depth(s_all[central], res) > max(
                CLOSED_MIN_DEPTH_D * grain_px, CLOSED_MIN_DEPTH_ROUGHNESS * rough):
            # A strongly bowed surface (8 d in tests/test_surface_scenes.py's steep bow) is
            # looser where it rises: 30 % of its bed dark between the grains, against 15 % on
            # a straight one, and even its true curve agrees at 0.83 only. Judged as a person
            # sees it: the bed's gaps closed at the grain scale, against the smooth curve of
            # the whole chord (its raised ends too), by a bar that leaves a wrong line no
            # more room than min_agreement does on a straight bed. Only where the curve is
            # deep on the drum's scale and beyond its roughness: the cubic absorbs the line's
            # tilt, so this check does not test theta, and a mildly curved bed that fails the
            # raw check is one the brightness does not show.
            img_c = small if moved is None else moved[0]
            bed_c = _closed_bed(img_c, check_thr, interior, grain_px / f)
            curve_agree = _curve_agreement(s_all, res_all, s_px, r_px,
                                           bed_c.ravel()[plan.interior_idx[use]])
            shape_agrees = curve_agree >= closed_agreement_bar(min_agreement)
    ok = bool(
        shape_agrees
        and n_inl >= min_columns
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
        n_inliers=int(n_inl),
        residual_px=resid,
        curvature_1_m=curvature,
        bed_agreement=agreement,
        roughness_px=rough,
        theta_sigma_rad=float(theta_sigma),
        H_sigma_m=float(H_sigma * m),
        n_sigma=int(n_sigma),
        above_px=above_px,
    )


def why_no_surface(lines, *, grain_px: float, min_agreement: float = 0.85,
                   min_columns: int = 12, max_residual_d: float = 1.5,
                   hint: bool = True) -> str:
    """Why none of ``lines`` was trusted, from the detector's own tests, in words.

    Each :class:`SurfaceLine` that is not ``ok`` failed at least one of :func:`detect_surface`'s
    tests; this names, over the frames, how often each failed and by how much (medians), and
    what to try. Used for the refusal when no sampled frame has a surface, so that the message
    names the measured cause rather than the drum or the bed in general.

    Parameters
    ----------
    lines : sequence of SurfaceLine
        The frames' results (any mix of ok and not).
    grain_px : float
        Grain diameter, pixels (the roughness test's scale).
    min_agreement, min_columns, max_residual_d : float
        The tests' thresholds, as given to :func:`detect_surface`.
    hint : bool
        Add what to try (False: the measured causes alone, for a message of its own).
    """
    lines = list(lines)
    n = len(lines)
    if n == 0:
        return "no frame was examined"
    none = [ln for ln in lines if not ln.n_inliers]
    tried = [ln for ln in lines if ln.n_inliers]
    parts = []
    if none:
        parts.append(f"no bed edge was found across the drum in {len(none)} of {n} frames "
                     "(the smoothed interior splits into bed and back nowhere along the chord)")
    if tried:
        agree = np.array([ln.bed_agreement for ln in tried], float)
        low = np.isfinite(agree) & (agree < min_agreement)
        if low.any():
            parts.append(
                f"bed agreement (bright below the line, dark above it) "
                f"{np.nanmedian(agree[low]):.2f} in {int(low.sum())} of {n} frames, "
                f"{min_agreement:g} needed")
        cols = np.array([ln.n_inliers for ln in tried])
        few = cols < min_columns
        if few.any():
            parts.append(f"{int(np.median(cols[few]))} interface columns in {int(few.sum())} "
                         f"of {n} frames, {min_columns} needed")
        rough = np.array([ln.roughness_px for ln in tried], float)
        bound = max(max_residual_d * grain_px, 1.0)
        bad = np.isfinite(rough) & (rough > bound)
        if bad.any():
            parts.append(f"interface roughness {np.median(rough[bad]) / grain_px:.1f} d in "
                         f"{int(bad.sum())} of {n} frames, {max_residual_d:g} d allowed")
        steep = np.array([ln.theta_rad for ln in tried], float) >= math.radians(80.0)
        if steep.any():
            parts.append(f"a line steeper than 80 deg in {int(steep.sum())} of {n} frames")
    text = "; ".join(parts) or "every frame failed the detector's tests"
    if not hint:
        return text
    advice = (" By brightness a bed agreement near 0.5 means the bed and the back are not told "
              "apart (a grey or lit back, grains barely brighter than it, glare or flicker); "
              "give glare a --mask, or light the drum from behind.")
    return text + "." + advice


#: The window around Sigma's axis is at least this many strip steps wide on each side (working
#: pixels): with a powder finer than a pixel, 3 d would hold too few interface points, and the
#: local surface would be lost where the chord is found (the real GranuDrum image, 0.15 mm).
MIN_SIGMA_WINDOW_STEPS = 6
#: ... and at least this fraction of R: a powder's local angle from a few pixels is noise.
MIN_SIGMA_WINDOW_R = 0.1

#: What moves is grown by this many grain diameters before the brightness looks for the edge
#: in it: the top grains may move less than the rest (z0 near the surface).
MOVED_GROW_D = 0.75
#: The bed's brightness and the back's must differ by this fraction of the bed's (the
#: frame's gain divided out) for the brightness to place the edge.
MIN_LEVEL_STEP = 0.05


def _brightness_inside_motion(raw, moving, interior, background, plan, grain_px):
    """The frame's brightness, threshold and bed mask inside what moves (None: it does not
    tell the bed from the back). ``raw`` is the smoothed working image, ``moving`` the bed
    found on what moves."""
    f = 2**plan.n_halvings
    r = max(1, int(round(MOVED_GROW_D * grain_px / f)))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    member = cv2.dilate(moving.astype(np.uint8), kernel).view(bool) & interior
    empty = interior & ~member & ~background.never_bed
    if np.count_nonzero(moving) < 16 or np.count_nonzero(empty) < 16:
        return None
    bed_lv = _np_median_in_place(raw[moving])  # np.median's number (the gathers are copies)
    back_lv = _np_median_in_place(raw[empty])
    if not abs(bed_lv - back_lv) > MIN_LEVEL_STEP * max(abs(bed_lv), abs(back_lv), 1e-9):
        return None
    if bed_lv < back_lv:  # dark grains (a back-lit drum): flip, the rest is the same
        raw, bed_lv, back_lv = -raw, -bed_lv, -back_lv
    thr = 0.5 * (bed_lv + back_lv)
    return raw, thr, member & (raw > thr)


#: The dark share of a straight bed's pixels between its grains (the smoothed image under
#: Otsu's threshold: 15 % in labcam's scenes; the true surface agrees at 0.92 there), which
#: the line's agreement bar ``min_agreement`` absorbs: half of it, over a half-full drum.
BED_GAPS = 0.15
#: The gaps between grains are closed by a disc of this radius, grain diameters, before the
#: smooth curve of a strongly curved surface is checked (:func:`_closed_bed`): the true curve
#: of labcam's 8 d bow then agrees at 0.98 (0.83 before closing), a straight one at 0.99.
CLOSE_GAPS_D = 0.5
#: ... and only on a surface curved on the drum's scale: its smooth curve over the central
#: chord (:func:`_curve_depth`) more than this many grain diameters off its own line. The
#: loose bed the closed check forgives is that of rows fanned out by a strong bow (labcam's
#: 8 d bow: 2.6-4.1 d in every frame of tests/test_surface_scenes.py's steep bows); on a mildly
#: curved surface a bed that fails the raw check is one the brightness does not show (random
#: scene 018, colour, blur and noise on a 1.55 d bow: 0.2-0.8 d; closed, wrong lines agreed at
#: 0.95, 5-10 deg off in 7 of 60 frames, the run's theta -1.52 -> -2.81 deg).
CLOSED_MIN_DEPTH_D = 1.5
#: ... and more than this many times the interface's roughness about that curve (a straight
#: interface's cubic wanders by up to ~2.5 x its roughness, :data:`S_CHORD_ROUGHNESS`): the
#: steep bows 5.9-31; random scene 017, flat, small grains and holes in its top row, 1.8 d at
#: 2.4 x in its frame 13, where the closed check took a line 3.0 deg off (surface_jumps).
CLOSED_MIN_DEPTH_ROUGHNESS = 4.0


def closed_agreement_bar(min_agreement: float) -> float:
    """The agreement a closed bed (:func:`_closed_bed`) must reach against the smooth curve.

    ``min_agreement`` on the line's check leaves ``1 - min_agreement`` of the drum to the
    bed's gaps (:data:`BED_GAPS` of a half-full bed) and to what is wrong; the gaps closed,
    what is wrong keeps the same share: ``1 - (1 - min_agreement - BED_GAPS / 2)``, 0.925 for
    0.85.
    """
    return min(1.0, min_agreement + 0.5 * BED_GAPS)


def _closed_bed(img: np.ndarray, thr: float, interior: np.ndarray, grain_w: float) -> np.ndarray:
    """The bed (``img > thr`` inside ``interior``) with its gaps between grains closed by a
    disc of :data:`CLOSE_GAPS_D` grain diameters (``grain_w``: grain diameter, working px)."""
    r = max(1, int(round(CLOSE_GAPS_D * grain_w)))
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    bed = ((img > thr) & interior).astype(np.uint8)
    return cv2.morphologyEx(bed, cv2.MORPH_CLOSE, disc).view(bool) & interior


def _bottom_is_dark(bottom: np.ndarray, inside: np.ndarray, thr: float) -> bool:
    """Whether the drum's lowest cap (always bed) is dark: the bed is then the dark part.

    Less than half of the cap above the threshold says so, unless the cap is still brighter
    than the drum's interior as a whole: a loose bright bed (the raised ends of a strongly
    bowed surface drawn with its rows fanned out, 30 % of its pixels dark between the grains)
    leaves about half of its cap under Otsu's threshold (0.49 in frame 1 of
    tests/test_surface_scenes.py's steep bow, taken for a dark bed before), but its cap is
    brighter than the interior, where the empty drum lowers the share (0.40 there); a dark
    bed's cap holds only the light between its grains, less than the interior's empty half.
    """
    frac_bottom = np.count_nonzero(bottom > thr) / len(bottom)
    if frac_bottom >= 0.5:
        return False
    return frac_bottom < np.count_nonzero(inside > thr) / max(len(inside), 1)


def _excluded_work(mask: np.ndarray, plan: _Plan, shape) -> np.ndarray:
    """The excluded pixels on the working grid, grown by the smoothing's reach (a bright glare
    spot blurred into its neighbours must not count as bed there either)."""
    m = np.asarray(mask, dtype=bool)
    if m.shape != tuple(shape):
        raise InputError(f"mask {m.shape[::-1]} and frame {tuple(shape)[::-1]} differ in size")
    # A working pixel is excluded if any pixel of its block is: the area average of the 0/1 mask
    # is > 0. On 0/255 bytes the halving's rounded average ((a+b+c+d+2)>>2) of a block holding
    # one nonzero pixel is 64, then 16, 4, 1: up to four halvings "> 0" is that same "any",
    # several times faster than on floats.
    crop = m[plan.y0 : plan.y1, plan.x0 : plan.x1]
    if plan.n_halvings <= 4:
        small = crop.view(np.uint8) * np.uint8(255)
    else:
        small = crop.astype(np.float32)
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
