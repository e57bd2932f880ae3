"""PIV in the slice Sigma: masked window-deformation multipass on a surface-frame strip.

The public entry point is :func:`measure_slice` (one call per frame pair), which is
:func:`measure_strip` of :func:`extract_strip` (the strip resampling and its mask, a small
picklable :class:`StripPair`, then the multipass: the two halves can run in different processes);
:func:`piv_pair` is the same multipass on a plain image pair in pixels.

Method (details and the measurements behind each choice: ``docs/piv.md``):

1. Only the region around Sigma is read: it is resampled (``cv2.warpAffine``, one rotation by θ)
   into a *strip* in the surface frame: columns along ``+e_x`` (downhill), rows down from above the
   free surface to below the wall, so window rows are lines of constant ``z``. Windows can then be
   long along ``x_s`` and short across ``z`` (strong shear is across ``z``).
2. The mask is exact in the strip: a pixel is in the bed when ``z <= H`` and it lies inside the
   drum. Windows with less than ``mask_threshold`` of their pixels in the bed give no vector.
3. OpenPIV's window-deformation scheme (``openpiv.windef``): a first pass, then passes on
   images deformed symmetrically by the interpolated predictor, each validated (signal-to-noise,
   a bound on the displacement, the normalised local median on the fluctuation about row and
   column medians) with outliers replaced (``openpiv.filters.replace_outliers``) before the next.
4. Correlation: the first pass (a predictor) uses OpenPIV's FFT correlation on zero-mean,
   mask-zeroed windows; the later passes the normalised cross-correlation over the pixels that
   overlap at each shift (no wrap-around: circular FFT correlation is biased on granular
   images), and for windows cut by the surface or the wall Padfield's masked NCC, normalised over
   the pixels valid in both windows, so empty drum does not drag them to zero. A cut window's
   position is the centroid of its valid pixels. Masked grid nodes are filled from their nearest
   measured neighbour for the predictor only (OpenPIV fills them with 0, which pulls the top of
   the profile down); they are never reported.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np
import scipy.fft as sfft
from numpy.lib.stride_tricks import as_strided, sliding_window_view

from drumpiv.camera.drum_frame import (
    DrumFrame,
    surface_basis,
    surface_coordinates,
    velocity_to_surface,
)
from drumpiv.errors import InputError
from drumpiv.piv import _correlation, prefilter

__all__ = [
    "PIVSettings",
    "PIVField",
    "SliceField",
    "piv_pair",
    "measure_slice",
    "extract_strip",
    "measure_strip",
    "StripPair",
    "SlicePredictor",
    "strip_transform",
    "window_sizes_for_grain",
    "strip_scale",
    "normalized_median_test",
    "windef_reference",
]


#: Grains (strip px) from which the first pass is binned 2x2 by default (``first_pass_bin``):
#: binned, a 27 px grain keeps 13 px of texture and measured the same profiles; 16 px grains
#: (8 px binned) lost accuracy on the DEM films.
FIRST_PASS_BIN_MIN_GRAIN_PX = 24.0


# -- compiled kernels (numba, a dependency already) --------------------------------------------
# A pass's grid is small (~10 x 3 nodes in the first pass of a 720p strip, ~25 x 2 in the last):
# the numpy path of the validation, the outlier replacement and the predictor's extrapolation
# to the nodes costs its ~200 whole-array calls per pass (~1 us each), not their arithmetic.
# drumpiv/piv/_kernels.py does them in loops that give the numpy path's numbers to the bit (how:
# that module's docstring); tests/test_piv_identity.py runs both paths against the frozen copy
# of the PIV. Imported on the first pair, not with this module (numba takes ~0.3 s to import).
USE_NUMBA = True  # False: the numpy path (the same results; for tests and where numba fails)


@functools.lru_cache(maxsize=1)
def _load_nb():
    """The compiled kernels (:mod:`drumpiv.piv._kernels`), or None without numba."""
    try:
        from drumpiv.piv import _kernels
    except ImportError:  # pragma: no cover - numba is a dependency
        return None
    return _kernels


def _nb():
    """The kernels when :data:`USE_NUMBA` is on and numba imports, else None."""
    return _load_nb() if USE_NUMBA else None


def _pair(v) -> tuple[int, int]:
    if np.ndim(v) == 0:
        return (int(v), int(v))
    a, b = v
    return (int(a), int(b))


@dataclass(frozen=True)
class PIVSettings:
    """Every setting of the PIV, with defaults for granular images (grains of 15-40 px).

    Sizes are ``(rows, columns)`` in pixels; in the surface-frame strip rows run across ``z`` and
    columns along ``x_s``, so ``(16, 64)`` is a window 16 px tall in ``z`` and 64 px long along
    the flow. A single int means a square window.

    Attributes
    ----------
    window_sizes : tuple of (int, int)
        Interrogation window per pass, first (coarse) to last.
    overlaps : tuple of (int, int)
        Overlap between neighbouring windows per pass (50 % by default).
    passes : {2, 3}
        Number of passes when the window sizes follow the grain size (``window_sizes=None``):
        2 (``L/2 x L`` then ``h x L``) by default; 3 adds a first ``L x L`` pass, which did not
        improve any profile measured (docs/piv.md) and costs half as much again.
    subpixel_method : {"gaussian", "parabolic", "centroid"}
        Three-point peak estimator.
    normalized_correlation : bool
        Divide each window by its std (over its valid pixels) before the FFT correlation, as
        OpenPIV's ``normalized_correlation``. The mean over the valid pixels is always removed and
        the masked pixels then set to zero. The masked NCC is normalised by construction.
    correlation : {"auto", "masked", "fft"}
        ``"auto"``: in the last pass, masked NCC for the windows the mask cuts, FFT correlation
        for the others; FFT correlation in the predictor passes. ``"masked"``: masked NCC for every
        window of every pass (slow; the reference). ``"fft"``: FFT correlation everywhere.
    first_pass_correlation : {"same", "fft"}
        ``"fft"``: the first pass (the predictor only) uses OpenPIV's FFT correlation on
        zero-mean, mask-zeroed windows, which is cheaper and biased; the later passes correct it.
    backend : {"auto", "rust", "scipy"}
        OpenPIV correlation backend; ``"auto"`` uses openpiv-rust when installed.
    deformation_method : {"symmetric", "second image"}
        As ``openpiv.windef``.
    interpolation : {"linear", "cubic"}
        Image interpolation for the strip resampling and the window deformation.
    sig2noise_threshold : float
        Peak-to-second-peak ratio below which a vector is rejected.
    sig2noise_width : int
        Half size of the square around the first peak excluded from the second-peak search.
    median_threshold : float
        Normalised local median test threshold (Westerweel & Scarano 2005; 2 is their value).
    median_epsilon_px : float
        Noise level ε of the normalised median test, pixels.
    median_size : int
        Neighbourhood half size of the median test, in grid nodes.
    max_displacement_px : float or None
        Bound on ``|u|`` and ``|v|``; vectors beyond it are rejected. None: half the first
        window's longer side.
    max_speed_m_s : float or None
        The same bound given as a speed (measure_slice converts it with the scale and dt); the
        smaller of the two bounds applies.
    mask_threshold : float
        Fraction of a window's pixels that must lie in the bed for it to give a vector.
    min_overlap_ratio : float
        Masked NCC: shifts overlapping fewer valid pixels than this fraction of the best are not
        considered.
    search_radius_px : int
        Largest residual searched in the passes after the first (the predictor is already there).
    replace_method, replace_max_iter, replace_kernel_size
        ``openpiv.filters.replace_outliers`` options for the predictor of the next pass.
    surface_frame : bool
        Resample Sigma into the surface frame (True) or interrogate the image frame directly.
    surface_margin_px : float
        Pixels within this distance below the detected surface line count as empty (> 0 if the
        detected line sits a little inside a rough surface).
    wall_margin_px : float
        Pixels within this distance of the drum rim count as empty (the rim itself).
    strip_margin_px : int
        Extra strip beyond Sigma on each side along ``x_s`` and beyond the wall and surface,
        so the first pass and the deformation have texture to work with.
    strip_grain_px : float or None
        Largest grain, in strip pixels, that the strip is sampled at: when the windows follow
        the grain size (``window_sizes=None``) and the grains appear larger than this in the
        image (1080p, 4K), the strip is resampled with area averaging to ``strip_grain_px`` per
        grain (:func:`strip_scale`; docs/piv.md "Large grains in pixels"). None: always full
        resolution. The window sizes, ``search_radius_px``, ``sig2noise_width``,
        ``median_epsilon_px`` and ``strip_margin_px`` are then in strip pixels;
        ``max_displacement_px``, ``surface_margin_px`` and ``wall_margin_px`` stay in image
        pixels.
    first_pass_bin : {1, 2, 3, 4} or None
        In the strip (:func:`measure_strip`), the first pass, a predictor only, correlates the
        strips area-averaged by this factor (windows ``h/f x w/f`` over the same pixels, mask
        averaged too): 2 costs a quarter of the FFTs and measured the same profiles on 27 px
        grains (docs/piv.md, "Speed"). 1: full resolution. None (the default): 2 for grains of
        at least :data:`FIRST_PASS_BIN_MIN_GRAIN_PX` strip pixels, 1 below, where the binned
        grains lose their texture (16 px DEM films: profile RMS 4.5 -> 6.4 % of max|v| binned).
        Only with ``first_pass_correlation="fft"`` and where the binned windows keep at least
        8 px; ``piv_pair`` and the whole-bed field always use 1.
    high_pass_d : float or None
        Sigma's strips minus their Gaussian blur of this standard deviation, in grain
        diameters, before the correlation (:func:`drumpiv.piv.prefilter.high_pass`, OpenPIV's
        ``preprocess.high_pass`` normalised over the bed). None (the default): off. It removes
        light that varies slowly against a grain (gradients, vignetting, wide glare) but not
        the glare of the random suite, whose spots (3-18 px) and streaks (1-3 px) are at or
        below the grain scale: at 1 d the eight glare-on-Sigma scenes moved by under 1 % of
        max|v| (001 10.1 -> 9.9 %, 011 7.9 -> 7.2 %), the passing ones unchanged (docs/piv.md).
    intensity_cap_std : float or None
        Sigma's strips capped at ``median + n std`` of the bed before the correlation
        (PIVlab's intensity capping, :func:`drumpiv.piv.prefilter.cap_intensity`). None (the
        default): off. At 2: v_x RMS 001 10.1 -> 7.2 %, 012 14.8 -> 13.3 %, 024 9.3 -> 7.8 %,
        027 4.4 -> 3.5 % of max|v|, the passing scenes within 0.8 % of their RMS; no failing
        scene crossed its bars, and not every lab case was measured with it (docs/piv.md).
    static_light : bool
        Subtract from each frame of a pair the static light over the moving bed, estimated
        on the frames sampled before the pass (:func:`drumpiv.piv.prefilter.static_light`;
        ``analyze`` does it, not :func:`measure_strip`). Off by default (docs/piv.md).
    """

    window_sizes: tuple | None = None
    overlaps: tuple | None = None
    passes: int = 2
    subpixel_method: str = "gaussian"
    normalized_correlation: bool = True
    correlation: str = "auto"
    first_pass_correlation: str = "fft"
    backend: str = "scipy"
    deformation_method: str = "symmetric"
    interpolation: str = "linear"
    sig2noise_threshold: float = 1.05
    sig2noise_width: int = 2
    median_threshold: float = 2.0
    median_epsilon_px: float = 0.1
    median_size: int = 1
    max_displacement_px: float | None = None
    max_speed_m_s: float | None = None
    mask_threshold: float = 0.5
    min_overlap_ratio: float = 0.5
    search_radius_px: int = 4
    replace_method: str = "localmean"
    replace_max_iter: int = 4
    replace_kernel_size: int = 1
    surface_frame: bool = True
    surface_margin_px: float = 0.0
    wall_margin_px: float = 2.0
    strip_margin_px: int = 16
    strip_grain_px: float | None = 28.0
    first_pass_bin: int | None = None
    high_pass_d: float | None = None
    intensity_cap_std: float | None = None
    static_light: bool = False

    def __post_init__(self):
        if (self.window_sizes is None) != (self.overlaps is None):
            raise ValueError("give both window_sizes and overlaps, or neither (from grain size)")
        if self.window_sizes is None:
            self._check_rest()
            return
        ws = tuple(_pair(w) for w in self.window_sizes)
        ov = tuple(_pair(o) for o in self.overlaps)
        object.__setattr__(self, "window_sizes", ws)
        object.__setattr__(self, "overlaps", ov)
        if len(ws) == 0 or len(ws) != len(ov):
            raise ValueError("window_sizes and overlaps need one entry per pass, at least one")
        for w, o in zip(ws, ov, strict=True):
            if min(w) < 4 or o[0] >= w[0] or o[1] >= w[1] or min(o) < 0:
                raise ValueError(f"bad window {w} / overlap {o}: need 0 <= overlap < window >= 4")
        self._check_rest()

    def _check_rest(self):
        if self.correlation not in ("auto", "masked", "fft"):
            raise ValueError("correlation must be 'auto', 'masked' or 'fft'")
        if self.passes not in (2, 3):
            raise ValueError("passes must be 2 or 3")
        if self.first_pass_correlation not in ("same", "fft"):
            raise ValueError("first_pass_correlation must be 'same' or 'fft'")
        if self.deformation_method not in ("symmetric", "second image"):
            raise ValueError("deformation_method must be 'symmetric' or 'second image'")
        if self.interpolation not in ("linear", "cubic"):
            raise ValueError("interpolation must be 'linear' or 'cubic'")
        if not 0.0 < self.mask_threshold <= 1.0:
            raise ValueError("mask_threshold must be in (0, 1]")
        if self.first_pass_bin not in (None, 1, 2, 3, 4):
            raise ValueError("first_pass_bin must be 1, 2, 3 or 4 (or unset: by grain size)")
        if self.high_pass_d is not None and not self.high_pass_d > 0:
            raise ValueError("high_pass_d must be positive (grain diameters), or None")
        if self.intensity_cap_std is not None and not self.intensity_cap_std > 0:
            raise ValueError("intensity_cap_std must be positive, or None")
        if self.strip_grain_px is not None and not self.strip_grain_px >= 8.0:
            raise ValueError("strip_grain_px must be at least 8 px, or None")
        _correlation.resolve_backend(self.backend)

    def resolved(self, grain_px: float) -> PIVSettings:
        """These settings with the window sizes and the first pass's binning filled in from
        the grain diameter (where unset)."""
        out = self
        if self.first_pass_bin is None:
            out = dataclasses.replace(
                out, first_pass_bin=2 if grain_px >= FIRST_PASS_BIN_MIN_GRAIN_PX else 1)
        if self.window_sizes is not None:
            return out
        ws, ov = window_sizes_for_grain(grain_px, self.passes)
        return dataclasses.replace(out, window_sizes=ws, overlaps=ov)

    def to_dict(self, grain_px: float | None = None) -> dict:
        """Plain JSON-able dict of every setting (for run.json), with the backend resolved.

        Window sizes left to follow the grain size are None, unless ``grain_px`` is given: then
        the sizes actually used for such grains are recorded (in strip pixels), with
        ``strip_scale`` (strip pixels per image pixel, :func:`strip_scale`).
        """
        if grain_px is not None:
            scale = strip_scale(self, grain_px)
            d = self.resolved(scale * grain_px).to_dict()
            d["strip_scale"] = scale
            return d
        d = dataclasses.asdict(self)
        if self.window_sizes is not None:
            d["window_sizes"] = [list(w) for w in self.window_sizes]
            d["overlaps"] = [list(o) for o in self.overlaps]
        d["backend_resolved"] = _correlation.resolve_backend(self.backend)
        return d


@dataclass
class PIVField:
    """Vectors of one image pair on the last pass's grid (image frame, pixels, ``v`` down).

    ``x_px, y_px`` are window centres (pixel-centre convention: pixel ``i`` is at ``i``), moved to
    the centroid of the valid pixels for windows cut by the mask. ``u_px, v_px`` are displacements
    from frame A to frame B. ``valid`` is False for rejected vectors (their values are kept, or
    NaN if the peak fit failed) and for windows too masked to measure (``u = v = NaN``).
    ``valid_fraction`` is the fraction of each window's pixels in the bed; ``in_bed`` says which
    windows were measured at all.
    """

    x_px: np.ndarray
    y_px: np.ndarray
    u_px: np.ndarray
    v_px: np.ndarray
    valid: np.ndarray
    s2n: np.ndarray
    valid_fraction: np.ndarray
    in_bed: np.ndarray
    passes: list = field(default_factory=list)

    @property
    def n_total(self) -> int:
        return int(self.in_bed.sum())

    @property
    def n_rejected(self) -> int:
        return int((self.in_bed & ~self.valid).sum())


@dataclass
class SliceField:
    """Vectors of one frame pair in the surface frame (SI, v_x > 0 downhill, z from the wall).

    1-D arrays of equal length, one entry per interrogation window in Sigma whose window lies
    mostly in the bed. ``valid`` is False for vectors rejected by the validation; ``n_rejected``
    and ``n_total`` count them among the vectors returned.
    """

    x_s_m: np.ndarray
    z_m: np.ndarray
    vx_m_s: np.ndarray
    vz_m_s: np.ndarray
    valid: np.ndarray
    s2n: np.ndarray
    n_rejected: int
    n_total: int

    @property
    def rejected_fraction(self) -> float:
        return self.n_rejected / self.n_total if self.n_total else 1.0


def window_sizes_for_grain(grain_px: float, passes: int = 3) -> tuple[tuple, tuple]:
    """Default passes for grains of ``grain_px`` pixels: ``(window_sizes, overlaps)``.

    Windows are ``rows x columns``, i.e. across ``z`` x along ``x_s`` in the strip. With
    ``L = max(64, 3.2 d)`` and ``h = max(16, 0.8 d)`` (rounded up to multiples of 16 and 8 px):
    ``passes=2`` gives ``L/2 x L`` then ``h x L``; ``passes=3`` starts with ``L x L``. Overlap
    50 %, except the last pass: rows at most ``0.45 d`` apart (so every ``0.5 d`` bin gets
    vectors) and no overlap along ``x_s``. For 15-20 px grains: 32x64 then 16x64. A window must
    hold a few grains along the flow, while its height across ``z`` sets how much of the shear
    it averages (docs/piv.md: 16 px tall windows on 32 px grains reject a quarter of the
    vectors).
    """
    d = float(grain_px)
    L = int(max(64, 16 * np.ceil(3.2 * d / 16)))
    h = int(max(16, 8 * np.ceil(0.8 * d / 8 - 0.25)))
    h2 = max(h, (L // 2) // 8 * 8)
    ws = ((L, L), (h2, L), (h, L))
    ov = [(a // 2, b // 2) for a, b in ws]
    # the last pass's rows at most 0.45 d apart, so that every 0.5 d bin gets its vectors
    step = min(h // 2, max(4, int(0.45 * d)))
    # along x_s the last pass does not overlap: overlapping columns add correlated samples of
    # the same v_x(z) at the cost of twice the windows (docs/piv.md)
    ov[-1] = (h - step, 0)
    if passes == 2:
        return ws[1:], tuple(ov[1:])
    if passes != 3:
        raise ValueError("passes must be 2 or 3")
    return ws, tuple(ov)


# --------------------------------------------------------------------------------------------
# grids, windows, interpolation


def _regular_centres(n_px: int, win: int, step: int) -> np.ndarray:
    """Window tops (as starts) for windows wholly inside ``n_px`` pixels, OpenPIV's layout."""
    n = (n_px - win) // step + 1
    if n < 1:
        return np.zeros(0, dtype=int)
    return np.arange(n) * step


def _integral(mask: np.ndarray) -> np.ndarray:
    return cv2.integral(mask.astype(np.uint8), sdepth=cv2.CV_32S)


def _window_sums(ii: np.ndarray, tops: np.ndarray, lefts: np.ndarray, h: int, w: int) -> np.ndarray:
    t = tops[:, None]
    lft = lefts[None, :]
    return ii[t + h, lft + w] - ii[t, lft + w] - ii[t + h, lft] + ii[t, lft]


def _window_view(img: np.ndarray, h: int, w: int) -> np.ndarray:
    """``sliding_window_view(img, (h, w))`` of a 2-D array, read-only: the same view without
    its argument checks, which cost three times the view (~10 us, nine times a pair)."""
    ny, nx = img.shape
    return as_strided(img, shape=(ny - h + 1, nx - w + 1, h, w), strides=img.strides * 2,
                      writeable=False)


def _interp_grid(yc, xc, f, yq, xq, *, cubic: bool = True) -> np.ndarray:
    """Interpolate a field given on a regular grid (node centres ``yc`` x ``xc``) at the query
    points ``(yq, xq)`` (arrays of one shape), constant beyond the outermost nodes.

    Bicubic (``cv2.remap``), as windef's cubic splines but in a fraction of the time.
    """
    f32 = np.ascontiguousarray(f, dtype=np.float32)
    dy = (yc[-1] - yc[0]) / (len(yc) - 1) if len(yc) > 1 else 1.0
    dx = (xc[-1] - xc[0]) / (len(xc) - 1) if len(xc) > 1 else 1.0
    my = np.clip((np.asarray(yq, dtype=np.float32) - yc[0]) / dy, 0, len(yc) - 1)
    mx = np.clip((np.asarray(xq, dtype=np.float32) - xc[0]) / dx, 0, len(xc) - 1)
    flag = cv2.INTER_CUBIC if cubic else cv2.INTER_LINEAR
    out = cv2.remap(
        f32, mx.astype(np.float32), my.astype(np.float32), flag, borderMode=cv2.BORDER_REPLICATE
    )
    return out.astype(np.float64).reshape(np.shape(yq))


def _cubic_weights(nodes: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Matrix ``W`` (len(query) x len(nodes)) of Keys cubic-convolution interpolation on a
    regular 1-D grid, constant beyond the end nodes: ``f(query) = W @ f(nodes)``."""
    n = len(nodes)
    W = np.zeros((len(query), n))
    if n == 1:
        W[:, 0] = 1.0
        return W
    step = (nodes[-1] - nodes[0]) / (n - 1)
    t = np.clip((np.asarray(query, dtype=float) - nodes[0]) / step, 0.0, n - 1.0)
    i0 = np.floor(t).astype(int)
    f = t - i0
    a = -0.5
    rows = np.arange(len(query))
    k = np.arange(-1, 3)[:, None]
    x = np.abs(f[None, :] - k)
    wk = np.where(
        x <= 1,
        (a + 2) * x**3 - (a + 3) * x**2 + 1,
        np.where(x < 2, a * x**3 - 5 * a * x**2 + 8 * a * x - 4 * a, 0.0),
    )
    # the four taps in order (k = -1 .. 2), summed where the clipped ones meet at an end
    flat = rows[None, :] * n + np.clip(i0[None, :] + k, 0, n - 1)
    W += np.bincount(flat.ravel(), wk.ravel(), minlength=W.size).reshape(W.shape)
    return W


def _pixel_weights(nodes: np.ndarray, n: int) -> np.ndarray:
    """``_cubic_weights(nodes, np.arange(n))``, read-only, kept for the next pair.

    The deformation's weights depend only on the previous pass's node positions and the strip's
    size, which the pairs of a video share (the first row of windows is at a fixed offset from
    the strip's top; only the number of rows follows the bed height), while building them costs
    as much as the deformation's two matrix products and half its remaps.
    """
    return _pixel_weights_cached(np.ascontiguousarray(nodes, dtype=float).tobytes(), int(n))


@functools.lru_cache(maxsize=16)
def _pixel_weights_cached(nodes_bytes: bytes, n: int) -> np.ndarray:
    W = _cubic_weights(np.frombuffer(nodes_bytes, dtype=float), np.arange(n))
    W.flags.writeable = False
    return W


def _to_nodes(f, ycen, xcen, yc, xc, ok):
    """Values measured at window centroids -> values at the grid nodes.

    A window cut by the mask measures the flow around the centroid of its valid pixels, not at
    its node; the predictor grid needs node values, so those are extrapolated linearly from the
    neighbour on the centroid's side (the bed side). Only for the predictor, never reported.
    """
    if (nb := _nb()) is not None:
        return nb.to_nodes(
            np.ascontiguousarray(f, dtype=float), np.ascontiguousarray(ycen, dtype=float),
            np.ascontiguousarray(xcen, dtype=float), np.ascontiguousarray(yc, dtype=float),
            np.ascontiguousarray(xc, dtype=float), np.ascontiguousarray(ok, dtype=bool),
        )
    out = f.copy()
    for axis, cen, node in ((0, ycen, yc[:, None]), (1, xcen, xc[None, :])):
        off = np.broadcast_to(node, cen.shape) - cen
        for sgn in (1, -1):
            # sgn = 1: the centroid lies towards higher index -> use the neighbour at +1
            sel = (-sgn * off > 0.25) & ok
            if not sel.any():
                continue
            nb, nbc, nbok = (_neighbour(x, sgn, axis) for x in (out, cen, ok))
            use = sel & nbok & (np.abs(nbc - cen) > 0.5)
            with np.errstate(invalid="ignore", divide="ignore"):
                g = (nb - out) / (nbc - cen)
            out = np.where(use, out + g * off, out)
    return out


def _neighbour(x: np.ndarray, sgn: int, axis: int) -> np.ndarray:
    """``x`` shifted so that element ``i`` holds ``x[i + sgn]`` along ``axis`` (False/NaN/0 past
    the edge)."""
    out = np.zeros_like(x) if x.dtype == bool else np.full(x.shape, np.nan, dtype=float)
    src = [slice(None)] * 2
    dst = [slice(None)] * 2
    if sgn > 0:
        src[axis], dst[axis] = slice(1, None), slice(None, -1)
    else:
        src[axis], dst[axis] = slice(None, -1), slice(1, None)
    out[tuple(dst)] = x[tuple(src)]
    return out


def _fill_nearest(f: np.ndarray, known: np.ndarray) -> np.ndarray:
    if known.all():
        return f
    if not known.any():
        return np.zeros_like(f)
    from scipy import ndimage

    idx = ndimage.distance_transform_edt(~known, return_distances=False, return_indices=True)
    return f[tuple(idx)]


# --------------------------------------------------------------------------------------------
# one pass


def _zero_mean_windows(win, m, mean, std=None):
    """Windows minus their valid mean, masked pixels then set to 0 (and divided by their valid
    std if given). Zeroing *after* removing the mean is what keeps the empty drum from
    correlating: a zero-filled raw window carries the surface edge, which does not move."""
    w = np.asarray(win, dtype=np.float32) - mean[:, None, None].astype(np.float32)
    if m is not None:
        w *= m
    if std is not None:
        w /= np.maximum(std, 1e-6)[:, None, None].astype(np.float32)
    return w


def _valid_stats(img, m, tops, lefts, h, w, n_valid=None):
    """Mean and std of each window over its valid pixels, from integral images."""
    x = img.astype(np.float64) * m
    if n_valid is None:
        n_valid = _window_sums(cv2.integral(m.astype(np.uint8)), tops, lefts, h, w)
    n = np.maximum(n_valid, 1.0)
    i1, i2 = cv2.integral2(x)  # Σ x and Σ x² = Σ img² over the valid pixels (m is 0/1)
    mean = _window_sums(i1, tops, lefts, h, w) / n
    std = np.sqrt(np.maximum(_window_sums(i2, tops, lefts, h, w) / n - mean**2, 0.0))
    return mean, std


def _correlate_pass(a, b, ma, mb, ii_a, tops, lefts, h, w, predictor, settings, bound, last):
    """Correlate every measurable window of one pass; returns u, v, s2n, frac, in_bed."""
    nr, nc = len(tops), len(lefts)
    n_valid = _window_sums(ii_a, tops, lefts, h, w)
    frac = n_valid / float(h * w)
    in_bed = frac >= settings.mask_threshold
    u = np.full((nr, nc), np.nan)
    v = np.full((nr, nc), np.nan)
    s2n = np.zeros((nr, nc))
    if not in_bed.any():
        return u, v, s2n, frac, in_bed
    if predictor is None:
        ry = min(h // 2 - 1, int(np.ceil(bound)) + 1)
        rx = min(w // 2 - 1, int(np.ceil(bound)) + 1)
    else:
        ry = min(h // 2 - 1, settings.search_radius_px)
        rx = min(w // 2 - 1, settings.search_radius_px)
    def pick(img, sel):  # the windows of img where sel, in row-major order (as img[sel])
        ti, lj = np.nonzero(sel)
        return _window_view(img, h, w)[tops[ti], lefts[lj]]

    cut = in_bed & (n_valid < h * w)
    if predictor is None and settings.first_pass_correlation == "fft":
        ncc, full, fft = np.zeros_like(in_bed), np.zeros_like(in_bed), in_bed
    elif settings.correlation == "masked":
        ncc, full, fft = in_bed, np.zeros_like(in_bed), np.zeros_like(in_bed)
    elif settings.correlation == "auto":
        ncc, full, fft = cut, in_bed & ~cut, np.zeros_like(in_bed)
    else:
        ncc, full, fft = np.zeros_like(in_bed), np.zeros_like(in_bed), in_bed
    peak = dict(
        radius=(ry, rx), method=settings.subpixel_method, s2n_width=settings.sig2noise_width,
        kernels=_nb(),
    )
    maps = []  # (selection, NCC maps)
    if full.any():
        ti, lj = np.nonzero(full)
        corr = _correlation.full_ncc(
            pick(a, full),
            pick(b, full),
            tops=tops[ti],
            lefts=lefts[lj],
            integrals_a=_correlation.integral_images(a),
            integrals_b=_correlation.integral_images(b),
            max_shift=(ry, rx),
            kernels=_nb(),
        )
        maps.append((full, corr))
    if fft.any():
        stats_a = _valid_stats(a, ma, tops, lefts, h, w, n_valid if ma is mb else None)
        stats_b = _valid_stats(b, mb, tops, lefts, h, w, n_valid if ma is mb else None)
        cut_f = cut[fft]
        za, zb = [], []
        for img, m_img, (mean, std), out in ((a, ma, stats_a, za), (b, mb, stats_b, zb)):
            sd = std[fft] if settings.normalized_correlation else None
            z = _zero_mean_windows(pick(img, fft), None, mean[fft], sd)
            if cut_f.any():
                z[cut_f] *= pick(m_img, fft & cut)
            out.append(z)
        corr = _correlation.circular_correlation(
            za[0], zb[0], normalized=False, backend=settings.backend
        )
        dy, dx, sn = _correlation.peak_subpixel(corr, (h // 2, w // 2), **peak)
        u[fft], v[fft], s2n[fft] = dx, dy, sn
    if ncc.any():
        corr = _correlation.masked_ncc(
            pick(a, ncc),
            pick(b, ncc),
            pick(ma, ncc),
            pick(mb, ncc),
            max_shift=(ry, rx),
            min_overlap_ratio=settings.min_overlap_ratio,
        )
        maps.append((ncc, corr))
    if maps:  # the NCC maps of both kinds share their layout: one peak search
        dy, dx, sn = _correlation.peak_subpixel(
            np.concatenate([c for _, c in maps]), (ry + 1, rx + 1), **peak
        )
        k = 0
        for sel, c in maps:
            n_sel = len(c)
            u[sel], v[sel], s2n[sel] = dx[k : k + n_sel], dy[k : k + n_sel], sn[k : k + n_sel]
            k += n_sel
    if predictor is not None:
        u = u + predictor[0]
        v = v + predictor[1]
    return u, v, s2n, frac, in_bed


def _nanmedian_last(x: np.ndarray) -> np.ndarray:
    """Median over the last axis ignoring NaN (NaN where all are NaN); sort-based, as
    ``np.nanmedian`` is slow on many short rows."""
    xs = np.sort(x, axis=-1)  # NaN sorts last
    n = np.isfinite(xs).sum(axis=-1)
    lo = np.take_along_axis(xs, np.maximum((n - 1) // 2, 0)[..., None], -1)[..., 0]
    hi = np.take_along_axis(xs, np.maximum(n // 2, 0)[..., None], -1)[..., 0]
    return np.where(n > 0, 0.5 * (lo + hi), np.nan)


def normalized_median_test(u, v, *, epsilon: float, threshold: float, size: int = 1):
    """Westerweel & Scarano's normalised median test; True marks an outlier.

    ``r = |u0 - um| / (median_i |u_i - um| + ε)`` over the ``(2 size + 1)²`` neighbours (centre
    excluded, NaN neighbours ignored), combined over both components as
    ``sqrt(r_u² + r_v²) > threshold`` (J. Westerweel, F. Scarano, Exp. Fluids 39, 1096 (2005);
    the formula of ``openpiv.validation.local_norm_median_val``). Vectorised with numpy: OpenPIV's
    Python version loops per node (40 ms on a 45 x 5 grid) and its Rust one starts a thread pool
    that competes with the pipeline's worker processes.
    """
    f = np.stack([np.asarray(u, dtype=float), np.asarray(v, dtype=float)])
    ny, nx = f.shape[1:]
    pad = np.full((2, ny + 2 * size, nx + 2 * size), np.nan)
    pad[:, size : size + ny, size : size + nx] = f
    offsets = [(i, j) for i in range(-size, size + 1) for j in range(-size, size + 1) if i or j]
    nb = np.stack(
        [pad[:, size + i : size + i + ny, size + j : size + j + nx] for i, j in offsets], axis=-1
    )
    um = _nanmedian_last(nb)
    rm = _nanmedian_last(np.abs(nb - um[..., None]))
    with np.errstate(invalid="ignore"):
        r2 = (((f - um) / (rm + epsilon)) ** 2).sum(axis=0)
        out = np.sqrt(r2) > threshold
    return out & np.isfinite(u) & np.isfinite(v)


def _detrend_rows(f: np.ndarray) -> np.ndarray:
    """``f`` minus an additive row term and column term (one sweep of Tukey's median polish).

    In the strip a row is a line of constant ``z`` and the flow is ``v_x(z)`` plus the drum's
    rotation, whose ``v_z = Ω x_s`` is a column term: the polish removes both and leaves the
    fluctuations (and the outliers) for the median test. Medians, so one outlier does not move
    the fit. ``f`` may be a stack ``(c, rows, columns)`` of fields, each polished on its own.
    """
    r = f - np.nan_to_num(_nanmedian_last(f))[..., None]
    return r - np.nan_to_num(_nanmedian_last(np.swapaxes(r, -1, -2)))[..., None, :]


def _validate(u, v, s2n, in_bed, bound, settings, detrend_rows=False):
    """Flags (True = outlier) among the measured vectors: s2n, bound, normalised median.

    ``detrend_rows``: test the fluctuation about additive row and column terms (median polish)
    instead of the field itself. In the surface-frame strip a row is a line of constant ``z``:
    the shear across rows would make the steep top layer fail the test (measured: half the
    vectors of the top row rejected, the survivors biased), and the drum's rotation makes
    ``v_z`` grow linearly along a row (``Ω x_s``), which fails the edge columns (measured: 60 %
    of the vectors rejected on a synthetic drum at 60 fps).
    """
    if (nb := _nb()) is not None:
        return nb.validate(
            np.ascontiguousarray(u, dtype=float), np.ascontiguousarray(v, dtype=float),
            np.ascontiguousarray(s2n, dtype=float), np.ascontiguousarray(in_bed, dtype=bool),
            float(bound), float(settings.sig2noise_threshold), float(settings.median_epsilon_px),
            float(settings.median_threshold), int(settings.median_size), bool(detrend_rows),
        )
    bad = in_bed & ~(np.isfinite(u) & np.isfinite(v))
    with np.errstate(invalid="ignore"):  # openpiv.validation.sig2noise_val, without its import
        bad |= in_bed & (s2n < settings.sig2noise_threshold)
    with np.errstate(invalid="ignore"):
        bad |= in_bed & ((np.abs(u) > bound) | (np.abs(v) > bound))
    uu = np.where(in_bed & ~bad, u, np.nan)
    vv = np.where(in_bed & ~bad, v, np.nan)
    if detrend_rows and np.isfinite(uu).any():
        uu, vv = _detrend_rows(np.stack([uu, vv]))
    if np.isfinite(uu).sum() >= 3:
        bad |= in_bed & normalized_median_test(
            uu,
            vv,
            epsilon=settings.median_epsilon_px,
            threshold=settings.median_threshold,
            size=settings.median_size,
        )
    return bad


def _replace_localmean(f, flags, max_iter, tol=1e-3):
    """``openpiv.filters.replace_outliers(u, v, flags, method="localmean", kernel_size=1)`` for
    the components stacked in ``f`` (c, ny, nx) at once (its ``lib.replace_nans``, the same
    operations, each component stopping on its own tolerance test): the flagged values are set
    to NaN, then every NaN replaced by the mean of its finite 3x3 neighbours, ``max_iter``
    sweeps or until the mean squared change is below ``tol``."""
    if (nb := _nb()) is not None:
        return nb.replace_localmean(
            np.ascontiguousarray(f, dtype=float), np.ascontiguousarray(flags, dtype=bool),
            int(max_iter), float(tol),
        )
    f = np.array(f, dtype=float)
    f[:, flags] = np.nan
    nan = np.isnan(f)
    active = nan.reshape(len(f), -1).any(axis=1)
    old = [np.zeros(int(nan[c].sum())) for c in range(len(f))]
    kernel_b = np.ones((1, 1, 1, 3, 3), dtype=int)
    for _ in range(max_iter):
        if not active.any():
            break
        padded = np.pad(f, ((0, 0), (1, 1), (1, 1)), mode="constant", constant_values=np.nan)
        windows = sliding_window_view(padded, (3, 3), axis=(1, 2))
        valid = ~np.isnan(windows)
        non_nan = np.where(valid, kernel_b, 0).sum(axis=(3, 4))
        weighted_sum = (np.where(valid, windows, 0) * kernel_b).sum(axis=(3, 4))
        full_new = np.divide(
            weighted_sum, non_nan, out=np.full(f.shape, np.nan), where=non_nan > 0
        )
        for c in np.nonzero(active)[0]:
            new = full_new[c][nan[c]]
            f[c][nan[c]] = new
            if np.mean((new - old[c]) ** 2) < tol:
                active[c] = False
            else:
                old[c] = new
    return f


def _predictor(u, v, bad, in_bed, settings):
    """Outliers replaced (OpenPIV), masked nodes filled by their nearest measured neighbour."""
    good = in_bed & ~bad & np.isfinite(u) & np.isfinite(v)
    if not good.any():
        return np.zeros_like(u), np.zeros_like(v)
    # masked nodes first (nearest good node), so the outlier replacement works on a full grid
    uf = np.where(in_bed, u, _fill_nearest(u, good))
    vf = np.where(in_bed, v, _fill_nearest(v, good))
    out = bad & in_bed
    if out.any() and settings.replace_method == "localmean" and settings.replace_kernel_size == 1:
        uf, vf = _replace_localmean(np.stack([uf, vf]), out, settings.replace_max_iter)
    elif out.any():
        from openpiv import filters

        uf, vf = filters.replace_outliers(
            uf,
            vf,
            out,
            method=settings.replace_method,
            max_iter=settings.replace_max_iter,
            kernel_size=settings.replace_kernel_size,
        )
        uf = np.asarray(uf, dtype=float)
        vf = np.asarray(vf, dtype=float)
    known = np.isfinite(uf) & np.isfinite(vf)
    return _fill_nearest(uf, known), _fill_nearest(vf, known)


def _deform(a, b, ma, mb, yc, xc, up, vp, settings):
    """Images (and masks) deformed by the predictor field, as openpiv.windef does."""
    ny, nx = a.shape
    # separable cubic interpolation of the node field to every pixel: two small matrix products
    wy = _pixel_weights(yc, ny)
    wx = _pixel_weights(xc, nx).T
    ut = (wy @ up @ wx).astype(np.float32)
    vt = (wy @ vp @ wx).astype(np.float32)
    gx = np.arange(nx, dtype=np.float32)[None, :]
    gy = np.arange(ny, dtype=np.float32)[:, None]
    flag = cv2.INTER_CUBIC if settings.interpolation == "cubic" else cv2.INTER_LINEAR
    if settings.deformation_method == "symmetric":
        fa, fb = 0.5, 0.5
    else:
        fa, fb = 0.0, 1.0

    def warp(images, s):
        if s == 0.0:
            return images
        mx, my = gx + s * ut, gy + s * vt
        return [
            cv2.remap(img, mx, my, interp, borderMode=cv2.BORDER_REPLICATE)
            for img, interp in zip(images, (flag, cv2.INTER_NEAREST), strict=True)
        ]

    a2, ma2 = warp((a, ma), -fa)
    b2, mb2 = warp((b, mb), fb)
    return a2, b2, ma2, mb2


def _centroids(mask, ii, tops, lefts, h, w):
    """Centroid ``(y, x)`` of each window's valid pixels (the window's centre when it is wholly
    valid, 0 when it has none). Exact integer sums: only the windows the mask cuts are summed."""
    cnt = _window_sums(ii, tops, lefts, h, w)
    if (nb := _nb()) is not None:
        return nb.centroids(
            np.ascontiguousarray(mask, dtype=np.uint8), np.ascontiguousarray(cnt, dtype=np.int64),
            np.ascontiguousarray(tops, dtype=np.int64), np.ascontiguousarray(lefts, dtype=np.int64),
            int(h), int(w),
        )
    shape = cnt.shape
    ycen = np.broadcast_to(tops[:, None] + (h - 1) / 2.0, shape).astype(float)
    xcen = np.broadcast_to(lefts[None, :] + (w - 1) / 2.0, shape).astype(float)
    ycen[cnt == 0] = 0.0
    xcen[cnt == 0] = 0.0
    cut = (cnt > 0) & (cnt < h * w)
    if cut.any():
        ti, lj = np.nonzero(cut)
        t, lft = tops[ti].astype(np.int64), lefts[lj].astype(np.int64)
        mw = _window_view(mask, h, w)[t, lft]
        n = cnt[ti, lj].astype(np.int64)
        sy = t * n + mw.sum(axis=2, dtype=np.int64) @ np.arange(h, dtype=np.int64)
        sx = lft * n + mw.sum(axis=1, dtype=np.int64) @ np.arange(w, dtype=np.int64)
        ycen[ti, lj] = sy / n
        xcen[ti, lj] = sx / n
    return ycen, xcen


def _binned_first_pass(a, b, mask, ii, tops, lefts, h, w, settings, bound, f):
    """The first (predictor) pass with the FFT correlation on ``f x f`` area-averaged images.

    Which windows are measured, and their positions, come from the full-resolution mask (as
    :func:`_correlate_pass`); only the correlation is coarser: windows ``h/f x w/f`` over the same
    pixels (the binning starts at the windows' parity), the mask averaged too (a weight in
    [0, 1] for the cut windows), displacements scaled back by ``f``. Returns what
    :func:`_correlate_pass` returns.
    """
    nr, nc = len(tops), len(lefts)
    n_valid = _window_sums(ii, tops, lefts, h, w)
    frac = n_valid / float(h * w)
    in_bed = frac >= settings.mask_threshold
    u = np.full((nr, nc), np.nan)
    v = np.full((nr, nc), np.nan)
    s2n = np.zeros((nr, nc))
    if not in_bed.any():
        return u, v, s2n, frac, in_bed
    oy, ox = int(tops[0]) % f, int(lefts[0]) % f
    ny, nx = (a.shape[0] - oy) // f, (a.shape[1] - ox) // f
    hb, wb = h // f, w // f

    def binned(img):
        return cv2.resize(
            img[oy : oy + f * ny, ox : ox + f * nx], (nx, ny), interpolation=cv2.INTER_AREA
        )

    mb = binned(mask.astype(np.float32))  # 1 where the f x f pixels are all bed
    ti, lj = np.nonzero(in_bed)
    tb, lb = (tops[ti] - oy) // f, (lefts[lj] - ox) // f
    view = (hb, wb)
    wins = np.stack([_window_view(binned(x), hb, wb)[tb, lb] for x in (a, b)])
    wm = _window_view(mb, hb, wb)[tb, lb]
    nm = np.maximum(wm.sum(axis=(1, 2)), 1e-6)[:, None, None]
    # valid (weighted) mean removed, masked pixels then zero, divided by the valid std
    z = (wins - (wins * wm).sum(axis=(2, 3), keepdims=True) / nm) * wm
    if settings.normalized_correlation:
        z /= np.maximum(np.sqrt((z * z).sum(axis=(2, 3), keepdims=True) / nm), 1e-6)
    n = len(ti)
    fz = sfft.rfft2(z.reshape(2 * n, hb, wb))
    corr = np.fft.fftshift(sfft.irfft2(np.conj(fz[:n]) * fz[n:], s=view), axes=(-2, -1))
    ry = min(hb // 2 - 1, int(np.ceil(bound / f)) + 1)
    rx = min(wb // 2 - 1, int(np.ceil(bound / f)) + 1)
    dy, dx, sn = _correlation.peak_subpixel(
        corr, (hb // 2, wb // 2), radius=(ry, rx), method=settings.subpixel_method,
        s2n_width=settings.sig2noise_width, kernels=_nb(),
    )
    u[ti, lj], v[ti, lj], s2n[ti, lj] = f * dx, f * dy, sn
    return u, v, s2n, frac, in_bed


def _multipass(
    a, b, mask, settings, layouts, bound, detrend_rows=False, first_bin=1, initial=None,
    timings=None,
):
    """Window-deformation multipass on float32 images with a bed mask (uint8 1 = bed).

    ``layouts`` gives per pass ``(tops, lefts)`` of the windows (ints, windows inside the image,
    regular steps). Every value is measured, validated and predicted at the centroid of its
    window's valid pixels. ``first_bin > 1``: the first pass correlates ``first_bin``-binned
    images (:func:`_binned_first_pass`). ``initial = (yc, xc, u, v)``: a predictor on a regular
    grid of nodes (pixels), which replaces the first pass (skipped when there are two or more).
    ``timings``: a dict that gains ``correlation_s`` (the correlation maps and their peaks) and
    ``validation_s`` (everything else: validation, replacement, predictor, deformation).
    """
    t_start = time.thread_time()  # CPU of this thread: what a stage costs, not what it waits
    t_corr = 0.0
    ii = _integral(mask)
    up = vp = None
    yc_prev = xc_prev = None
    info = []
    n_pass = len(settings.window_sizes)
    start = 0
    if initial is not None:
        yc_prev, xc_prev, up, vp = initial
        start = 1 if n_pass > 1 else 0
    for k in range(start, n_pass):
        (h, w), (tops, lefts) = settings.window_sizes[k], layouts[k]
        yc = tops + (h - 1) / 2.0
        xc = lefts + (w - 1) / 2.0
        ycen, xcen = _centroids(mask, ii, tops, lefts, h, w)
        if up is None:
            a_k, b_k, ma_k, mb_k = a, b, mask, mask
            pred = None
        else:
            a_k, b_k, ma_k, mb_k = _deform(a, b, mask, mask, yc_prev, xc_prev, up, vp, settings)
            pred = (
                _interp_grid(yc_prev, xc_prev, up, ycen, xcen),
                _interp_grid(yc_prev, xc_prev, vp, ycen, xcen),
            )
        t0 = time.thread_time()
        if (
            up is None
            and first_bin > 1
            and settings.first_pass_correlation == "fft"
            and min(h, w) >= 8 * first_bin  # binned windows of at least 8 px
        ):
            u, v, s2n, frac, in_bed = _binned_first_pass(
                a, b, mask, ii, tops, lefts, h, w, settings, bound, first_bin
            )
        else:
            u, v, s2n, frac, in_bed = _correlate_pass(
                a_k, b_k, ma_k, mb_k, ii, tops, lefts, h, w, pred, settings, bound,
                k == n_pass - 1,
            )
        t_corr += time.thread_time() - t0
        bad = _validate(u, v, s2n, in_bed, bound, settings, detrend_rows)
        info.append(
            {
                "window": (h, w),
                "n_in_bed": int(in_bed.sum()),
                "n_rejected": int((bad & in_bed).sum()),
            }
        )
        if k < n_pass - 1:
            good = in_bed & ~bad
            u_n = _to_nodes(np.where(good, u, np.nan), ycen, xcen, yc, xc, good)
            v_n = _to_nodes(np.where(good, v, np.nan), ycen, xcen, yc, xc, good)
            up, vp = _predictor(u_n, v_n, bad, in_bed, settings)
            yc_prev, xc_prev = yc, xc
    valid = in_bed & ~bad
    u = np.where(in_bed, u, np.nan)
    v = np.where(in_bed, v, np.nan)
    if timings is not None:
        timings["correlation_s"] = timings.get("correlation_s", 0.0) + t_corr
        timings["validation_s"] = (timings.get("validation_s", 0.0)
                                   + time.thread_time() - t_start - t_corr)
    return PIVField(xcen, ycen, u, v, valid, s2n, frac, in_bed, info)


def _as_float(img) -> np.ndarray:
    arr = np.asarray(img)
    if arr.ndim != 2:
        raise InputError(f"PIV needs grey 2-D frames, got an array of shape {arr.shape}")
    return np.ascontiguousarray(arr, dtype=np.float32)


def piv_pair(
    frame_a, frame_b, *, mask=None, settings: PIVSettings = PIVSettings(), grain_px: float = 20.0
) -> PIVField:
    """Masked window-deformation PIV of one image pair, in pixels.

    Parameters
    ----------
    frame_a, frame_b : 2-D arrays
        Grey frames of equal shape (any numeric dtype).
    mask : 2-D bool array, optional
        True where the image shows the bed (pixels that may be correlated). None: everything.
    grain_px : float
        Grain diameter in pixels, for the window sizes when ``settings`` leaves them unset.
    settings : PIVSettings
        Window sizes, overlaps and validation. Windows are laid out as OpenPIV's
        ``get_rect_coordinates`` does (from the top-left corner, wholly inside the image).

    Returns
    -------
    PIVField
        Vectors of the last pass, image frame (``v`` down), pixels per frame pair.

    Notes
    -----
    With ``mask=None`` this is the algorithm of ``openpiv.windef.simple_multipass`` (first pass,
    validation, replacement, symmetric deformation passes), whose output it reproduces; see
    ``tests/test_piv.py``. Rejected vectors of the last pass are flagged, not replaced.
    """
    settings = settings.resolved(grain_px)
    a = _as_float(frame_a)
    b = _as_float(frame_b)
    if a.shape != b.shape:
        raise InputError(f"frames differ in shape: {a.shape} and {b.shape}")
    m = (
        np.ones(a.shape, np.uint8)
        if mask is None
        else np.asarray(mask, dtype=bool).astype(np.uint8)
    )
    if m.shape != a.shape:
        raise InputError("mask and frames differ in shape")
    layouts = []
    for (h, w), (oh, ow) in zip(settings.window_sizes, settings.overlaps, strict=True):
        tops = _regular_centres(a.shape[0], h, h - oh)
        lefts = _regular_centres(a.shape[1], w, w - ow)
        if len(tops) == 0 or len(lefts) == 0:
            raise InputError(f"image {a.shape} is smaller than the {h}x{w} window")
        layouts.append((tops, lefts))
    return _multipass(a, b, m, settings, layouts, _bound(settings, None))


def _bound(settings: PIVSettings, px_per_speed: float | None) -> float:
    h0, w0 = settings.window_sizes[0]
    # along the flow the first window is the long side; across it the window's height limits
    # the search anyway
    bound = max(h0, w0) / 2.0
    if settings.max_displacement_px is not None:
        bound = min(bound, float(settings.max_displacement_px))
    if settings.max_speed_m_s is not None and px_per_speed is not None:
        bound = min(bound, float(settings.max_speed_m_s) * px_per_speed)
    return bound


# --------------------------------------------------------------------------------------------
# the slice Sigma


def strip_scale(settings: PIVSettings, grain_px: float) -> float:
    """Strip pixels per image pixel for grains of ``grain_px`` image pixels (<= 1).

    ``settings.strip_grain_px / grain_px`` when the windows follow the grain size, the strip is
    in the surface frame and the grains are larger than ``strip_grain_px``; else 1. The PIV's
    constants in pixels (the second-peak exclusion of ``sig2noise_width``, the residual search
    of ``search_radius_px``, ``median_epsilon_px``) were set on 15-30 px grains: on 81 px grains
    (4K) the correlation peak is ~80 px wide, so the second peak found 3 px from the first is
    as high and every first-pass vector failed the signal-to-noise test (docs/piv.md). The
    profile is binned in 0.5 d and the windows are >= 0.8 d tall, so ~28 px per grain loses no
    resolution the profile uses.
    """
    g = settings.strip_grain_px
    if g is None or settings.window_sizes is not None or not settings.surface_frame:
        return 1.0
    d = float(grain_px)
    return 1.0 if not d > g else g / d


def _strip_px(settings: PIVSettings, drum: DrumFrame, d_m: float):
    """``(scale, settings, drum)`` in strip pixels: the settings resolved for the strip's grain
    size, with the margins and the displacement bound given in image pixels converted, and the
    drum of a virtual image ``scale`` times the real one (``scale = 1``: the inputs)."""
    grain_px = d_m / drum.m_per_px
    scale = strip_scale(settings, grain_px)
    settings = settings.resolved(scale * grain_px)
    if scale == 1.0:
        return scale, settings, drum
    settings = dataclasses.replace(
        settings,
        surface_margin_px=settings.surface_margin_px * scale,
        wall_margin_px=settings.wall_margin_px * scale,
        max_displacement_px=(
            None if settings.max_displacement_px is None
            else settings.max_displacement_px * scale
        ),
    )
    cx, cy = drum.center_px
    drum = dataclasses.replace(
        drum,
        center_px=(cx * scale, cy * scale),
        radius_px=drum.radius_px * scale,
        m_per_px=drum.m_per_px / scale,
    )
    return scale, settings, drum


def uses_circular_fft(settings: PIVSettings, drum: DrumFrame, d_m: float) -> bool:
    """Whether :func:`measure_strip` on this drum and grain may correlate with OpenPIV's
    circular FFT (:func:`drumpiv.piv._correlation.circular_correlation`, whose
    ``openpiv.pyprocess`` takes scipy.signal with it): with ``correlation="fft"``, or an FFT
    first pass at full resolution. False only where it certainly does not: the first pass
    binned (grains of at least :data:`FIRST_PASS_BIN_MIN_GRAIN_PX` strip pixels, the
    default) and the later passes by NCC. The whole-bed field always may (its first pass is
    not binned)."""
    if settings.correlation == "fft":
        return True
    if settings.first_pass_correlation != "fft":
        return False
    _, s, _ = _strip_px(settings, drum, d_m)
    h, w = s.window_sizes[0]
    f = s.first_pass_bin or 1
    return not (f > 1 and min(h, w) >= 8 * f)  # the binned first pass of _multipass


#: Strip scales below which the image is area-averaged before the warp (grains above
#: ``strip_grain_px / AREA_PRESAMPLE_BELOW`` = 37 px by default).
AREA_PRESAMPLE_BELOW = 0.75


def _area_presample(images, M, size, scale):
    """Images and strip map ready for ``cv2.warpAffine`` when the strip is coarser than the
    image (``scale < 1``): the image region under the strip, area-averaged (``cv2.INTER_AREA``,
    float32) by ``scale``, and ``M`` (strip -> image) composed with that resize. Sampling the
    full-resolution image at every 1/scale pixel instead would alias the grain edges and the
    sensor noise. ``scale >= AREA_PRESAMPLE_BELOW``: unchanged (the warp samples the image
    directly: a 0.93x sampling of 30 px grains aliases nothing, and the area average of a
    region cost 1 ms per frame, as much as the rest of the strip)."""
    if scale >= AREA_PRESAMPLE_BELOW:
        return images, M
    n_cols, n_rows = size
    cols = np.array([0, n_cols - 1, 0, n_cols - 1], dtype=float)
    rows = np.array([0, 0, n_rows - 1, n_rows - 1], dtype=float)
    xs = M[0, 0] * cols + M[0, 1] * rows + M[0, 2]
    ys = M[1, 0] * cols + M[1, 1] * rows + M[1, 2]
    ny, nx = images[0].shape
    pad = 2.0 / scale + 2.0
    x0 = int(np.clip(np.floor(xs.min() - pad), 0, nx - 1))
    x1 = int(np.clip(np.ceil(xs.max() + pad) + 1, x0 + 1, nx))
    y0 = int(np.clip(np.floor(ys.min() - pad), 0, ny - 1))
    y1 = int(np.clip(np.ceil(ys.max() + pad) + 1, y0 + 1, ny))
    nw = max(1, int(round((x1 - x0) * scale)))
    nh = max(1, int(round((y1 - y0) * scale)))
    fx, fy = nw / (x1 - x0), nh / (y1 - y0)
    out = [
        cv2.resize(
            np.ascontiguousarray(im[y0:y1, x0:x1], dtype=np.float32), (nw, nh),
            interpolation=cv2.INTER_AREA,
        )
        for im in images
    ]
    # image pixel centre x -> resized pixel centre (x - x0 + 0.5) fx - 0.5
    A = np.array([[fx, 0.0, (0.5 - x0) * fx - 0.5], [0.0, fy, (0.5 - y0) * fy - 0.5]])
    M2 = A[:, :2] @ M
    M2[:, 2] += A[:, 2]
    return out, M2


def strip_transform(
    drum: DrumFrame, theta_rad: float, rotation: str, z_top_px: float, x0_px: float
):
    """Affine map strip pixel ``(col, row)`` -> image pixel ``(x, y)``, as a 2x3 matrix.

    Strip column ``j`` is at ``x_s = j - x0_px`` and row ``i`` at ``z = z_top_px - i`` (pixels),
    so the strip shows the bed the right way up with ``+e_x`` (downhill) to the right.
    """
    e_x, e_z = surface_basis(theta_rad, rotation)
    cx, cy = drum.center_px
    r = drum.radius_px
    # drum-frame pixels (X, Y) = x_s e_x + (z - R) e_z, then the camera's map to the image
    # (roll and rim ellipse in DrumFrame.linear_px; image y down)
    L = drum.linear_px()
    d_col = L @ e_x  # strip column j -> x_s = j - x0
    d_row = -(L @ e_z)  # strip row i -> z = z_top - i
    h0 = z_top_px - r
    t = np.array([cx, cy]) - x0_px * d_col + h0 * (L @ e_z)
    return np.array([[d_col[0], d_row[0], t[0]], [d_col[1], d_row[1], t[1]]])


def _strip_layouts(settings, n_rows, n_cols, x0, z_top, H_px, half_w_px):
    """Window tops/lefts in the strip: columns symmetric about Sigma's axis (the last pass keeps
    its centres within Sigma), rows stepping down from a window centred on the surface."""
    layouts = []
    n_pass = len(settings.window_sizes)
    for k, ((h, w), (oh, ow)) in enumerate(
        zip(settings.window_sizes, settings.overlaps, strict=True)
    ):
        sy, sx = h - oh, w - ow
        limit = half_w_px if k == n_pass - 1 else (n_cols - w) / 2.0
        n_x = max(1, int(np.floor(2 * limit / sx)) + 1)
        left0 = int(np.round(x0 - (w - 1) / 2.0 - (n_x - 1) / 2.0 * sx))
        lefts = left0 + sx * np.arange(n_x)
        lefts = lefts[(lefts >= 0) & (lefts + w <= n_cols)]
        # row of the window centred on the surface, then every step down to below the wall
        top0 = int(np.round(z_top - H_px - (h - 1) / 2.0))
        tops = top0 + sy * np.arange(-(top0 // sy), (n_rows - h - top0) // sy + 1)
        tops = tops[(tops >= 0) & (tops + h <= n_rows)]
        if len(tops) == 0 or len(lefts) == 0:
            raise InputError(f"the slice region is smaller than the {h}x{w} window")
        layouts.append((tops, lefts))
    return layouts


def windef_reference(frame_a, frame_b, openpiv_settings, *, mask=None):
    """OpenPIV's own window-deformation PIV on whole frames: the baseline drumpiv is held to.

    ``windef.process_image_pair`` without its file I/O (``windef.simple_multipass`` ignores
    ``max_filter_iteration`` and fails on lab frames): first pass, typical validation, outlier
    replacement, then the deformation passes. With a ``mask`` (True = empty drum), the images are
    zero-filled there and the mask is given to OpenPIV as its static mask, which is "the easy
    version" the design warns about: windows that straddle the surface are pulled towards zero.

    Parameters
    ----------
    frame_a, frame_b : 2-D arrays
    openpiv_settings : openpiv.settings.PIVSettings
    mask : 2-D bool array, optional

    Returns
    -------
    x, y, u, v : arrays on OpenPIV's grid (pixels, ``v`` down); masked nodes are NaN
    grid_mask, flags : bool arrays (masked nodes; vectors OpenPIV flagged in its last pass)
    """
    from openpiv import filters, validation, windef
    from scipy import ndimage

    s = openpiv_settings
    a = np.asarray(frame_a, dtype=float)
    b = np.asarray(frame_b, dtype=float)
    if mask is not None:
        s.static_mask = np.asarray(mask, dtype=bool)
        a = np.where(s.static_mask, 0.0, a)
        b = np.where(s.static_mask, 0.0, b)
    x, y, u, v, s2n = windef.first_pass(a, b, s)
    if mask is None:
        grid_mask = np.zeros(u.shape, dtype=bool)
    else:
        grid_mask = ndimage.map_coordinates(s.static_mask, [y, x]).astype(bool)
    u = np.ma.masked_array(u, mask=grid_mask)
    v = np.ma.masked_array(v, mask=grid_mask)
    flags = validation.typical_validation(u, v, s2n, s)
    u, v = filters.replace_outliers(
        u, v, flags, method=s.filter_method, max_iter=s.max_filter_iteration,
        kernel_size=s.filter_kernel_size,
    )
    for i in range(1, s.num_iterations):
        x, y, u, v, gm, flags = windef.multipass_img_deform(a, b, i, x, y, u, v, s)
        if mask is not None:
            grid_mask = np.asarray(gm, dtype=bool)
    return x, y, np.ma.filled(u, np.nan), np.ma.filled(v, np.nan), grid_mask, np.asarray(flags)


def measure_slice(
    frame_a,
    frame_b,
    *,
    drum: DrumFrame,
    theta_rad: float,
    rotation: str,
    c_m: float,
    d_m: float,
    dt_s: float,
    slice_width_m: float,
    settings: PIVSettings = PIVSettings(),
    H_sigma_m: float | None = None,
    excluded: np.ndarray | None = None,
) -> SliceField:
    """Velocity vectors in the slice Sigma for one frame pair, in the surface frame.

    Parameters
    ----------
    frame_a, frame_b : 2-D arrays
        Grey frames as decoded (uint8/uint16/float), frame B ``dt_s`` after frame A.
    drum : DrumFrame
        Drum centre, radius and scale.
    theta_rad, rotation, c_m : float, str, float
        The free surface of this pair: inclination magnitude, rotation sense (``"cw"``/``"ccw"``)
        and signed distance from the drum centre to the surface line (``H = R - c``).
    d_m : float
        Grain diameter: sets the window sizes when ``settings`` leaves them unset
        (:func:`window_sizes_for_grain`).
    dt_s : float
        Time between the two frames (``pair_gap / fps``).
    slice_width_m : float
        Width of Sigma along the surface.
    settings : PIVSettings
    H_sigma_m : float, optional
        Height of the local surface above the wall on Sigma's axis
        (:attr:`drumpiv.surface.detect.SurfaceLine.H_sigma_m`): the mask's top and the row of
        windows
        centred on the surface follow it, so that a curved surface, above or below its chord
        at Sigma, neither loses its top layer nor counts empty drum as bed. The strip keeps the
        chord's orientation (Sigma is the chord's perpendicular) and ``z`` is from the wall
        either way. Default (or NaN): the chord's height ``R - c``.
    excluded : (h, w) bool array, optional
        The user's mask (:mod:`drumpiv.camera.mask`), True = excluded: those pixels never count as
        bed in a window (resampled into the strip with nearest-neighbour).

    Returns
    -------
    SliceField
        One entry per window of the last pass centred in Sigma (``|x_s| <= w/2``) and mostly in
        the bed; ``v_x > 0`` downhill, ``z`` from the wall (conventions of
        ``drumpiv.camera.drum_frame``).
    """
    if dt_s <= 0 or slice_width_m <= 0 or d_m <= 0:
        raise InputError("dt_s, d_m and slice_width_m must be positive")
    if settings.surface_frame:
        return measure_strip(
            extract_strip(
                frame_a, frame_b, drum=drum, theta_rad=theta_rad, rotation=rotation, c_m=c_m,
                d_m=d_m, dt_s=dt_s, slice_width_m=slice_width_m, settings=settings,
                H_sigma_m=H_sigma_m, excluded=excluded,
            )
        )
    a, b = _check_frames(frame_a, frame_b)
    scale, settings, drum = _strip_px(settings, drum, d_m)
    m_per_px = drum.m_per_px
    H_px = _bed_height_px(drum, c_m, H_sigma_m)
    half_w = 0.5 * slice_width_m / m_per_px
    bound = _bound(settings, dt_s / m_per_px)
    fld, offset = _image_piv(
        a, b, drum, theta_rad, rotation, H_px, half_w, settings, bound, excluded
    )
    X, Y = drum.to_drum(fld.x_px + offset[0], fld.y_px + offset[1])
    xs_m, z_m_all = surface_coordinates(X, Y, theta_rad, rotation, drum.radius_m)
    vX, vY = drum.velocity_to_drum(fld.u_px, fld.v_px, dt_s)
    vx_all, vz_all = velocity_to_surface(vX, vY, theta_rad, rotation)
    keep = fld.in_bed & (np.abs(xs_m) <= 0.5 * slice_width_m)
    return _slice_field(
        fld, keep, xs_m[keep] / m_per_px, z_m_all[keep] / m_per_px, vx_all[keep], vz_all[keep],
        m_per_px,
    )


def _check_frames(frame_a, frame_b):
    a = np.asarray(frame_a)
    b = np.asarray(frame_b)
    if a.ndim != 2 or a.shape != b.shape:
        raise InputError(f"PIV needs two grey frames of one shape, got {a.shape} and {b.shape}")
    return a, b


def _bed_height_px(drum, c_m, H_sigma_m):
    """Height of the bed on Sigma's axis in (strip) pixels: the local surface ``H_sigma_m``
    where given and inside the drum, else the chord's ``R - c``."""
    m_per_px = drum.m_per_px
    R_px = drum.radius_px
    H_px = R_px - c_m / m_per_px
    if not 0 < H_px <= 2 * R_px:
        raise InputError(f"the surface line (c = {c_m:.4g} m) does not cut the drum")
    if H_sigma_m is not None and math.isfinite(H_sigma_m) and 0 < H_sigma_m / m_per_px <= 2 * R_px:
        H_px = H_sigma_m / m_per_px  # the local surface at Sigma bounds the bed
    return H_px


def _slice_field(fld, keep, x_s_px, z_px, vx, vz, m_per_px):
    valid = fld.valid[keep]
    return SliceField(
        x_s_m=x_s_px * m_per_px,
        z_m=z_px * m_per_px,
        vx_m_s=np.asarray(vx, dtype=float),
        vz_m_s=np.asarray(vz, dtype=float),
        valid=np.asarray(valid, dtype=bool),
        s2n=np.asarray(fld.s2n[keep], dtype=float),
        n_rejected=int((~valid).sum()),
        n_total=int(valid.size),
    )


@dataclass
class StripPair:
    """The two frames of a pair resampled into Sigma's surface-frame strip, with everything the
    PIV still needs (:func:`extract_strip`, then :func:`measure_strip`).

    Small (two strips of ~100 KB at 720p) and picklable, so the process that decodes the video
    and detects the surface can ship it to a worker that only runs the PIV.

    Attributes
    ----------
    a, b : (n_rows, n_cols) arrays
        The strips of frames A and B: uint8 when the frames are uint8 (what ``cv2.warpAffine``
        returns for them), float32 otherwise. Columns along ``+e_x``, rows down from above the
        surface (:func:`strip_transform`).
    mask : (n_rows, n_cols) uint8 array
        1 where a strip pixel is bed (inside the drum, under the surface, in the image, not
        excluded by the user's mask).
    settings : PIVSettings
        Resolved settings, in strip pixels (window sizes filled in, margins converted).
    layouts : list of (tops, lefts)
        Window corners per pass (:func:`_strip_layouts`).
    x0_px, z_top_px : float
        Strip column of ``x_s = 0`` and ``z`` of strip row 0 (strip pixels).
    H_px, half_w_px : float
        Bed height on Sigma's axis and Sigma's half width (strip pixels).
    bound_px : float
        Bound on ``|u|, |v|`` (strip pixels per pair).
    m_per_px : float
        Metres per strip pixel.
    dt_s : float
        Time between the two frames.
    scale : float
        Strip pixels per image pixel (:func:`strip_scale`; 1 at 720p).
    grain_px : float
        Grain diameter in strip pixels (the pre-filters' scale, ``high_pass_d``).
    """

    a: np.ndarray
    b: np.ndarray
    mask: np.ndarray
    settings: PIVSettings
    layouts: list
    x0_px: float
    z_top_px: float
    H_px: float
    half_w_px: float
    bound_px: float
    m_per_px: float
    dt_s: float
    scale: float = 1.0
    grain_px: float = float("nan")

    @property
    def nbytes(self) -> int:
        return int(self.a.nbytes + self.b.nbytes + self.mask.nbytes)


def extract_strip(
    frame_a,
    frame_b,
    *,
    drum: DrumFrame,
    theta_rad: float,
    rotation: str,
    c_m: float,
    d_m: float,
    dt_s: float,
    slice_width_m: float,
    settings: PIVSettings = PIVSettings(),
    H_sigma_m: float | None = None,
    excluded: np.ndarray | None = None,
) -> StripPair:
    """First step of :func:`measure_slice`: the pair resampled into Sigma's strip, and its mask.

    Parameters are those of :func:`measure_slice`. Only the surface-frame strip
    (``settings.surface_frame``, the default) is split this way.

    Returns
    -------
    StripPair
        For :func:`measure_strip`, in this process or another.

    Raises
    ------
    InputError
        Bad frames or geometry, a slice smaller than a window, or ``surface_frame=False``.
    """
    if dt_s <= 0 or slice_width_m <= 0 or d_m <= 0:
        raise InputError("dt_s, d_m and slice_width_m must be positive")
    if not settings.surface_frame:
        raise InputError("extract_strip needs surface_frame=True (use measure_slice)")
    a, b = _check_frames(frame_a, frame_b)
    # large grains in pixels: the strip is sampled coarser, and everything below is in its px
    scale, settings, drum = _strip_px(settings, drum, d_m)
    m_per_px = drum.m_per_px
    H_px = _bed_height_px(drum, c_m, H_sigma_m)
    half_w = 0.5 * slice_width_m / m_per_px
    bound = _bound(settings, dt_s / m_per_px)
    sa, sb, mask, x0, z_top = _strip_images(
        a, b, drum, theta_rad, rotation, H_px, half_w, settings, excluded, scale
    )
    layouts = _strip_layouts(settings, mask.shape[0], mask.shape[1], x0, z_top, H_px, half_w)
    return StripPair(
        a=sa, b=sb, mask=mask, settings=settings, layouts=layouts, x0_px=float(x0),
        z_top_px=float(z_top), H_px=float(H_px), half_w_px=float(half_w), bound_px=float(bound),
        m_per_px=float(m_per_px), dt_s=float(dt_s), scale=float(scale),
        grain_px=float(d_m / m_per_px),
    )


@dataclass(frozen=True)
class SlicePredictor:
    """A guess of the flow in Sigma that replaces the first (predictor) pass of the PIV.

    For :func:`measure_strip` when the flow is known roughly beforehand, e.g. the profile of
    the pairs measured so far (a pilot or ensemble field): the passes after the first search
    only ``search_radius_px`` around it, so it must be within a few pixels of each pair's
    displacement (a steady flow's fluctuations; docs/piv.md).

    Attributes
    ----------
    z_m, vx_m_s : 1-D arrays
        ``v_x(z)``: interpolated linearly, constant beyond the ends; non-finite values ignored.
    vz_per_xs_1_s : float
        ``v_z = vz_per_xs_1_s * x_s``: the drum's rigid rotation in Sigma is ``-Omega``
        (``Omega > 0`` the angular speed, either sense: ``v_x = -Omega (R - z)``,
        ``v_z = -Omega x_s``). 0: no ``v_z``.
    """

    z_m: np.ndarray
    vx_m_s: np.ndarray
    vz_per_xs_1_s: float = 0.0

    def grid(self, strip: StripPair):
        """The predictor on a grid of strip nodes, ``(yc, xc, u, v)`` in strip pixels per pair:
        rows at the last pass's window centres, five columns across the strip."""
        z = np.asarray(self.z_m, dtype=float)
        vx = np.asarray(self.vx_m_s, dtype=float)
        ok = np.isfinite(z) & np.isfinite(vx)
        if not ok.any():
            raise InputError("the predictor profile has no finite value")
        order = np.argsort(z[ok])
        z, vx = z[ok][order], vx[ok][order]
        (h, _), (tops, _) = strip.settings.window_sizes[-1], strip.layouts[-1]
        yc = tops + (h - 1) / 2.0
        xc = np.linspace(0.0, strip.a.shape[1] - 1.0, 5)
        m, dt = strip.m_per_px, strip.dt_s
        u_row = np.interp((strip.z_top_px - yc) * m, z, vx) * dt / m
        v_col = -self.vz_per_xs_1_s * (xc - strip.x0_px) * dt
        return yc, xc, np.repeat(u_row[:, None], len(xc), axis=1), np.repeat(
            v_col[None, :], len(yc), axis=0
        )


def measure_strip(
    strip: StripPair, predictor: SlicePredictor | None = None, *, timings: dict | None = None
) -> SliceField:
    """Second step of :func:`measure_slice`: the multipass on a :class:`StripPair`.

    Parameters
    ----------
    strip : StripPair
        From :func:`extract_strip`.
    predictor : SlicePredictor, optional
        A guess of the flow that replaces the first pass (about 30 % of the time; docs/piv.md).
        None: the pair's own first pass.
    timings : dict, optional
        Gains ``correlation_s`` and ``validation_s`` (seconds; what ``run.json`` reports).

    Returns
    -------
    SliceField
        As :func:`measure_slice` (``measure_slice(...) == measure_strip(extract_strip(...))``).
    """
    sa, sb = _prefiltered(strip)
    fld = _multipass(
        sa, sb, strip.mask, strip.settings, strip.layouts, strip.bound_px, detrend_rows=True,
        first_bin=strip.settings.first_pass_bin or 1,
        initial=None if predictor is None else predictor.grid(strip), timings=timings,
    )
    x_s_px, z_px = fld.x_px - strip.x0_px, strip.z_top_px - fld.y_px
    keep = fld.in_bed & (np.abs(x_s_px) <= strip.half_w_px + 0.5)
    m, dt = strip.m_per_px, strip.dt_s
    return _slice_field(
        fld, keep, x_s_px[keep], z_px[keep], fld.u_px[keep] * m / dt, -fld.v_px[keep] * m / dt, m
    )


def _prefiltered(strip: StripPair):
    """The strips as float32, capped and high-passed as the settings ask (:mod:`.prefilter`)."""
    s = strip.settings
    out = []
    for img in (strip.a, strip.b):
        img = img.astype(np.float32, copy=False)
        if s.intensity_cap_std is not None:
            img = prefilter.cap_intensity(img, strip.mask, s.intensity_cap_std)
        if s.high_pass_d is not None:
            img = prefilter.high_pass(img, strip.mask, s.high_pass_d * strip.grain_px)
        out.append(img)
    return out


def _strip_geometry(settings, H_px, half_w):
    """Strip size: wide enough for the last pass's windows (centred within Sigma) and every
    first-pass window, plus a margin; tall enough for windows centred on the wall and the
    surface."""
    h_max = max(h for h, _ in settings.window_sizes)
    (_, w_last), (_, ow_last) = settings.window_sizes[-1], settings.overlaps[-1]
    sx = w_last - ow_last
    n_x = max(1, int(np.floor(2 * half_w / sx)) + 1)
    extent = (n_x - 1) / 2.0 * sx + w_last / 2.0
    extent = max(extent, max(w for _, w in settings.window_sizes) / 2.0)
    mg = settings.strip_margin_px
    n_cols = int(np.ceil(2 * (extent + mg))) + 1
    x0 = (n_cols - 1) / 2.0
    pad = h_max / 2.0 + mg
    z_top = H_px + pad
    n_rows = int(np.ceil(H_px + 2 * pad)) + 1
    return n_rows, n_cols, x0, z_top


def _strip_images(
    a, b, drum, theta_rad, rotation, H_px, half_w, settings, excluded=None, scale=1.0
):
    """Both frames resampled into the strip (uint8 kept uint8, else float32) and its bed mask
    (uint8, 1 = bed): ``(sa, sb, mask, x0, z_top)``."""
    n_rows, n_cols, x0, z_top = _strip_geometry(settings, H_px, half_w)
    # drum is in strip pixels (_strip_px): M / scale maps the strip to the real image
    M = strip_transform(drum, theta_rad, rotation, z_top, x0) / scale
    flag = (
        cv2.INTER_CUBIC if settings.interpolation == "cubic" else cv2.INTER_LINEAR
    ) | cv2.WARP_INVERSE_MAP
    src_a = a if a.dtype in (np.uint8, np.float32) else a.astype(np.float32)
    src_b = b if b.dtype in (np.uint8, np.float32) else b.astype(np.float32)
    (src_a, src_b), M_src = _area_presample((src_a, src_b), M, (n_cols, n_rows), scale)
    sa = cv2.warpAffine(src_a, M_src, (n_cols, n_rows), flags=flag, borderMode=cv2.BORDER_CONSTANT)
    sb = cv2.warpAffine(src_b, M_src, (n_cols, n_rows), flags=flag, borderMode=cv2.BORDER_CONSTANT)
    xs = np.arange(n_cols) - x0
    zs = z_top - np.arange(n_rows)
    r_in = drum.radius_px - settings.wall_margin_px
    in_drum = xs[None, :] ** 2 + (zs[:, None] - drum.radius_px) ** 2 <= r_in**2
    below = zs[:, None] <= H_px - settings.surface_margin_px
    mask = in_drum & below
    # a drum cut by the frame's edge: strip pixels that map outside the image are not bed
    cols = np.array([0, n_cols - 1, 0, n_cols - 1], dtype=float)
    rows = np.array([0, 0, n_rows - 1, n_rows - 1], dtype=float)
    cx = M[0, 0] * cols + M[0, 1] * rows + M[0, 2]
    cy = M[1, 0] * cols + M[1, 1] * rows + M[1, 2]
    ny_img, nx_img = a.shape
    if cx.min() < 0 or cy.min() < 0 or cx.max() > nx_img - 1 or cy.max() > ny_img - 1:
        jj, ii = np.meshgrid(np.arange(n_cols, dtype=float), np.arange(n_rows, dtype=float))
        xi = M[0, 0] * jj + M[0, 1] * ii + M[0, 2]
        yi = M[1, 0] * jj + M[1, 1] * ii + M[1, 2]
        mask &= (xi >= 0) & (yi >= 0) & (xi <= nx_img - 1) & (yi <= ny_img - 1)
    if excluded is not None:  # the user's mask: never bed
        from drumpiv.camera.mask import warp_mask

        mask &= ~warp_mask(excluded, M, (n_cols, n_rows))
    return sa, sb, mask.astype(np.uint8), x0, z_top


def _image_piv(a, b, drum, theta_rad, rotation, H_px, half_w, settings, bound, excluded=None):
    """PIV on the image-frame bounding box of Sigma (the alternative to the strip)."""
    from drumpiv.camera.drum_frame import drum_coordinates

    w_max = max(max(w) for w in settings.window_sizes)
    mg = settings.strip_margin_px + w_max / 2.0
    R = drum.radius_px
    corners_xs = np.array([-half_w - mg, half_w + mg, -half_w - mg, half_w + mg])
    corners_z = np.array([-mg, -mg, H_px + mg, H_px + mg])
    X, Y = drum_coordinates(corners_xs, corners_z, theta_rad, rotation, R)
    # through the DrumFrame: the camera roll and the rim ellipse (drum-frame pixels -> image)
    xi, yi = drum.to_image(X * drum.m_per_px, Y * drum.m_per_px)
    x_lo = int(max(0, np.floor(xi.min())))
    x_hi = int(min(a.shape[1], np.ceil(xi.max()) + 1))
    y_lo = int(max(0, np.floor(yi.min())))
    y_hi = int(min(a.shape[0], np.ceil(yi.max()) + 1))
    ca = a[y_lo:y_hi, x_lo:x_hi].astype(np.float32)
    cb = b[y_lo:y_hi, x_lo:x_hi].astype(np.float32)
    yy, xx = np.mgrid[y_lo:y_hi, x_lo:x_hi]
    Xp, Yp = drum.to_drum(xx, yy)
    Xp, Yp = Xp / drum.m_per_px, Yp / drum.m_per_px  # drum-frame pixels, gravity frame
    xs_p, z_p = surface_coordinates(Xp, Yp, theta_rad, rotation, R)
    mask = (Xp**2 + Yp**2 <= (R - settings.wall_margin_px) ** 2) & (
        z_p <= H_px - settings.surface_margin_px
    )
    if excluded is not None:
        mask &= ~np.asarray(excluded, dtype=bool)[y_lo:y_hi, x_lo:x_hi]
    fld = piv_pair(ca, cb, mask=mask, settings=settings)  # settings already resolved
    return fld, (x_lo, y_lo)
