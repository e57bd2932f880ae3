"""Ensemble correlation in the slice Sigma: the mean profile v_x(z) of a steady flow, and its RMS.

Pair-by-pair PIV (:mod:`drumpiv.piv.strip`) finds one correlation peak per window and pair and then
averages the vectors. For a steady flow the correlation *maps* of a window can be summed over
all pairs first and the peak found once (Meinhart, Wereley & Santiago 2000; Westerweel,
Geelhoed & Lindken 2004; Willert 2008): noise averages out before the peak fit, so the windows
can be far smaller. In the surface-frame strip of :func:`drumpiv.piv.strip.strip_transform` a row
is a
line of constant ``z`` whatever θ does, so the maps are accumulated **per strip row** over the
whole video and bands of any height (down to ~0.1 d) are formed at the end.

Order of use (one pass = one sweep over the pairs, or a subsample for the first pass)::

    geom = ensemble_strip_geometry(drum, d_m, slice_width_m, H_max_m)
    pred = None
    for search in (first_pass_search(geom.d_px), (4, 4), (4, 4)):
        geom, pred = fit_geometry(geom, pred, search)   # margins for predictor + search
        acc = EnsembleAccumulator(geom, predictor=pred, search_px=search)
        for each pair (chunks may use their own accumulators, then ``merge``):
            a, b, ma, mb = extract_ensemble_strips(fa, fb, geom, theta, rotation, H_sigma_m,
                                                   predictor=acc.predictor)
            acc.add(a, b, ma, mb)
        field = ensemble_result(acc, band_px=..., dt_s=dt)
        pred = field.predictor()        # per-row predictor for the next pass
    rows = field.per_z()                # fine bands; to_profile(field, z_edges_m) -> Profile

Fluctuations wider than 1 px per pair need a wider last search and kernel: ``plan =
final_pass_plan(field, geom.d_px)`` on a pass with the autocorrelation, then the last pass
with ``plan["search_px"]`` and ``ensemble_result(..., rms_taps=plan["rms_taps"])`` (bands
still at the fit's bound are censored: NaN RMS, ``u_rms_censored``/``v_rms_censored``).

Details, equations and measurements: ``docs/ensemble.md``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np
import scipy.fft as sfft
from numba import njit

from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.errors import InputError
from drumpiv.piv import strip as piv

__all__ = [
    "EnsembleStrip",
    "ensemble_strip_geometry",
    "extract_ensemble_strips",
    "RowPredictor",
    "EnsembleAccumulator",
    "EnsembleField",
    "ensemble_result",
    "to_profile",
    "FIRST_PASS_SEARCH",
    "first_pass_search",
    "fit_geometry",
    "final_pass_plan",
]

#: smallest search of a first pass without predictor, (rows, columns) in strip px
#: (:func:`first_pass_search` widens the columns with the grain size).
FIRST_PASS_SEARCH = (4, 16)


def first_pass_search(d_px: float) -> tuple[int, int]:
    """The search of a first pass without predictor, ``(rows, columns)`` strip px, for grains of
    ``d_px`` strip px: it must reach the fastest grains, 1.2 d per pair along the surface (the
    top of the 8 rpm synth drum moves 27 px = 1.0 d per frame, where +-16 px found no band
    above 0.88 H)."""
    return FIRST_PASS_SEARCH[0], max(FIRST_PASS_SEARCH[1], math.ceil(1.2 * d_px))

#: A fitted PDF variance at or above this fraction of its bound (``n_taps - 1`` px^2) is
#: censored: the map was too small for the fluctuation, the value is a lower bound.
RMS_BOUND_FRACTION = 0.98
#: Half size, px, of the map region the RMS fit uses beyond the kernel's reach (the last
#: pass's +-4 px search with 2 kernel factors: the fit's points are the +-2 px about the
#: predictor) and its value for fluctuations wider than that (the "wide check" of
#: docs/ensemble.md: +-10 px, 6 factors).
RMS_FIT_HALF_PX = (2, 4)
#: A measured (not censored) variance is planned for with this factor: the last pass, over
#: every pair, must not find the band at the bound the pilot pairs kept it below.
RMS_PLAN_MARGIN = 1.25
#: Largest last-pass search per axis, strip px: a pass's cost grows with its lags,
#: ``(2 s + 1)^2`` (+-16 px on both axes costs ~13x the default +-4 px); it holds a variance
#: of 11 px^2 (3.3 px per pair; on the 60 r DEM film all but the top 0.6 d). Wider
#: fluctuations are censored (flagged), not measured.
RMS_SEARCH_MAX_PX = 16

#: strip px under the surface always left out: the rows a resampling reads across the
#: surface's (static) edge; measured on the shear pair, the top row then read u ~ 0 (-98 %).
SURFACE_EDGE_PX = 1.5


# -- geometry ------------------------------------------------------------------------------
@dataclass(frozen=True)
class EnsembleStrip:
    """One strip grid for every pair of a video (strip pixels).

    Row ``i`` is at height ``z = z_top_px - i`` above the wall, column ``j`` at
    ``x_s = j - x0_px``, whatever the pair's θ: a row means the same ``z`` in every pair.
    Frame A is used over Sigma (``|x_s| <= half_width_px``); frame B over the whole row, which
    reaches ``margin_px`` beyond Sigma on each side so that a predictor shift plus the residual
    search stays inside it.

    Attributes
    ----------
    n_rows, n_cols : int
        Strip shape.
    x0_px, z_top_px : float
        Column of ``x_s = 0`` and height of row 0, strip px.
    half_width_px : float
        Half width of Sigma, strip px.
    margin_px : int
        Columns beyond Sigma on each side (largest ``|predictor u| + search``).
    row_pad_px : int
        Rows above ``H_max`` and below the wall (largest ``|v| + search``).
    H_max_px : float
        Highest surface the grid holds, strip px.
    scale : float
        Strip pixels per image pixel (``<= 1``: grains above ``strip_grain_px`` are
        area-averaged first, :func:`drumpiv.piv.strip.strip_scale`).
    drum : DrumFrame
        The drum in strip pixels (a virtual image ``scale`` times the real one).
    image_drum : DrumFrame
        The drum as given (image pixels).
    d_px : float
        Grain diameter, strip px.
    wall_margin_px, surface_margin_px : float
        Strip px within the rim / below the surface that count as empty (the latter at least
        ``SURFACE_EDGE_PX``: a static edge in both frames correlates at zero shift, and with
        rows one pixel tall nothing else outweighs it).
    interpolation : int
        OpenCV interpolation flag of both resamplings (the same for A and B, so that the
        auto- and cross-correlation peaks have the same shape).
    """

    n_rows: int
    n_cols: int
    x0_px: float
    z_top_px: float
    half_width_px: float
    margin_px: int
    row_pad_px: int
    H_max_px: float
    scale: float
    drum: DrumFrame
    image_drum: DrumFrame
    d_px: float
    wall_margin_px: float
    surface_margin_px: float
    interpolation: int = cv2.INTER_LINEAR

    @property
    def m_per_px(self) -> float:
        """Metres per strip pixel."""
        return self.drum.m_per_px

    @property
    def z_px(self) -> np.ndarray:
        """Height above the wall of every strip row, strip px."""
        return self.z_top_px - np.arange(self.n_rows, dtype=float)

    @property
    def x_s_px(self) -> np.ndarray:
        """``x_s`` of every strip column, strip px."""
        return np.arange(self.n_cols, dtype=float) - self.x0_px


def ensemble_strip_geometry(
    drum: DrumFrame,
    d_m: float,
    slice_width_m: float,
    H_max_m: float,
    settings: piv.PIVSettings = piv.PIVSettings(),
    *,
    max_shift_px: tuple[float, float] | None = None,
) -> EnsembleStrip:
    """The fixed strip grid of a whole video.

    Parameters
    ----------
    drum : DrumFrame
        Drum centre, radius and scale (image pixels).
    d_m : float
        Grain diameter; grains above ``settings.strip_grain_px`` pixels are area-averaged to it
        (as :func:`drumpiv.piv.strip.measure_slice`; constants in px below are then strip px).
    slice_width_m : float
        Width of Sigma along the surface.
    H_max_m : float
        Highest local surface height ``H_Sigma`` of the video (the grid's top; a pair whose
        surface is higher is refused by :func:`extract_ensemble_strips`). Give the largest
        ``H_sigma_m`` seen plus a grain or so.
    settings : PIVSettings
        ``strip_grain_px``, ``wall_margin_px``, ``surface_margin_px`` and ``interpolation`` are
        used (the margins in image px, as in ``measure_slice``).
    max_shift_px : (rows, cols), optional
        Largest ``|predictor| + search`` a pass may use, strip px. Default
        ``(4 + 0.15 d, first_pass_search(d)[1] + 5)``: room for a first pass and, after it,
        a predictor as fast plus a +-4 px search.

    Returns
    -------
    EnsembleStrip
    """
    if not (d_m > 0 and slice_width_m > 0 and H_max_m > 0):
        raise InputError("d_m, slice_width_m and H_max_m must be positive")
    grain_px = d_m / drum.m_per_px
    # strip px as measure_slice (the settings' window sizes are irrelevant here)
    s = dataclasses.replace(settings, window_sizes=None, overlaps=None)
    scale, s_px, drum_s = piv._strip_px(s, drum, d_m)
    d_px = grain_px * scale
    H_px = H_max_m / drum_s.m_per_px
    if not 0 < H_px <= 2 * drum_s.radius_px:
        raise InputError(f"H_max = {H_max_m:.4g} m does not fit the drum")
    if max_shift_px is None:
        max_shift_px = (4 + 0.15 * d_px, first_pass_search(d_px)[1] + 5)
    row_pad = int(math.ceil(max_shift_px[0])) + 1
    margin = int(math.ceil(max_shift_px[1])) + 1
    half_w = 0.5 * slice_width_m / drum_s.m_per_px
    interp = cv2.INTER_CUBIC if settings.interpolation == "cubic" else cv2.INTER_LINEAR
    return EnsembleStrip(
        **_grid(H_px, half_w, margin, row_pad),
        H_max_px=float(H_px),
        scale=float(scale),
        drum=drum_s,
        image_drum=drum,
        d_px=float(d_px),
        wall_margin_px=float(s_px.wall_margin_px),
        surface_margin_px=float(max(s_px.surface_margin_px, SURFACE_EDGE_PX)),
        interpolation=interp,
    )


def _grid(H_px: float, half_w_px: float, margin_px: int, row_pad_px: int) -> dict:
    """The strip grid's shape and origin for Sigma's half width, the top ``H_px`` and the
    margins (the :class:`EnsembleStrip` fields they set)."""
    n_half = int(math.ceil(half_w_px)) + margin_px
    return {
        "n_rows": int(math.ceil(H_px + 2 * row_pad_px)) + 1,
        "n_cols": 2 * n_half + 1,
        "x0_px": float(n_half),
        "z_top_px": float(H_px + row_pad_px),
        "half_width_px": float(half_w_px),
        "margin_px": int(margin_px),
        "row_pad_px": int(row_pad_px),
    }


def fit_geometry(geometry: EnsembleStrip, predictor, search_px):
    """The grid a pass with this predictor and search needs, and the predictor on its rows.

    A pass reads frame B at ``predictor + search`` beyond Sigma and beyond the bed's rows; the
    predictor of a pass is the previous pass's field, which can be faster than the margins
    the grid was first built with (a surface faster than the first pass's search: that pass
    misses the top bands, the next one finds them up to its own search further). Rather than
    refuse, the margins grow to hold it; nothing else changes (the rows keep their ``z``, the
    columns their ``x_s``), so a pass that fits gets ``geometry`` itself back.

    Parameters
    ----------
    geometry : EnsembleStrip
    predictor : RowPredictor or None
        On ``geometry``'s rows.
    search_px : (int, int)
        The pass's search ``(rows, columns)``, strip px.

    Returns
    -------
    geometry : EnsembleStrip
        ``geometry`` itself, or the same grid with larger margins.
    predictor : RowPredictor or None
        The predictor on the returned grid's rows (by ``z``; the ends hold their nearest).
    """
    g = geometry
    if predictor is None:
        u_max = v_max = 0.0
    else:
        u_max = float(np.abs(predictor.u_px).max())
        v_max = float(np.abs(predictor.v_px).max())
    sy, sx = (int(search_px[0]), int(search_px[1]))
    # the rules of _check_predictor and EnsembleAccumulator (|pred| + search <= margin)
    margin = max(g.margin_px, int(math.ceil(u_max + sx)) + 1, int(math.floor(u_max)) + 2)
    pad = max(g.row_pad_px, int(math.ceil(v_max + sy)) + 1, int(math.floor(v_max)) + 2)
    if margin == g.margin_px and pad == g.row_pad_px:
        return g, predictor
    new = dataclasses.replace(g, **_grid(g.H_max_px, g.half_width_px, margin, pad))
    if predictor is None:
        return new, None
    z_old = g.z_px[::-1]  # increasing
    z_new = new.z_px
    u = np.interp(z_new, z_old, np.asarray(predictor.u_px, float)[::-1])
    v = np.interp(z_new, z_old, np.asarray(predictor.v_px, float)[::-1])
    return new, RowPredictor(u, v)


@dataclass(frozen=True)
class RowPredictor:
    """Predicted displacement of every strip row, strip px per pair (``u`` along ``+x_s``,
    ``v`` along the strip rows, i.e. ``-z``); rows without a value hold their nearest."""

    u_px: np.ndarray
    v_px: np.ndarray

    @staticmethod
    def zero(geometry: EnsembleStrip) -> RowPredictor:
        return RowPredictor(np.zeros(geometry.n_rows), np.zeros(geometry.n_rows))


def _check_predictor(pred, geometry) -> RowPredictor:
    if pred is None:
        return RowPredictor.zero(geometry)
    u = np.asarray(pred.u_px, dtype=float)
    v = np.asarray(pred.v_px, dtype=float)
    if u.shape != (geometry.n_rows,) or v.shape != (geometry.n_rows,):
        raise InputError(f"the predictor needs one value per strip row ({geometry.n_rows})")
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(v))):
        raise InputError("the predictor has non-finite values")
    if np.abs(u).max() >= geometry.margin_px - 1 or np.abs(v).max() >= geometry.row_pad_px - 1:
        raise InputError(
            f"the predictor (|u| <= {np.abs(u).max():.1f}, |v| <= {np.abs(v).max():.1f} px) "
            f"leaves the strip's margins ({geometry.margin_px}, {geometry.row_pad_px} px): "
            "widen the geometry for it (fit_geometry)"
        )
    return RowPredictor(u, v)


# -- extraction ------------------------------------------------------------------------------
def extract_ensemble_strips(
    frame_a,
    frame_b,
    geometry: EnsembleStrip,
    theta_rad: float,
    rotation: str,
    H_sigma_m,
    excluded: np.ndarray | None = None,
    *,
    predictor: RowPredictor | None = None,
):
    """The two strips of one pair on the video's fixed grid, frame B moved by the predictor.

    Frame A: one ``cv2.warpAffine`` onto the grid. Frame B: one ``cv2.remap`` sampling it at
    ``(col + u_p(row), row + v_p(row))``, so that B's texture sits over A's up to the residual
    the accumulator then searches (for a converged predictor within a pixel). Both use the same
    interpolation (``geometry.interpolation``) so their autocorrelations have one shape.

    Parameters
    ----------
    frame_a, frame_b : 2-D arrays
        Grey frames of one shape (uint8, uint16 or float).
    geometry : EnsembleStrip
    theta_rad, rotation : float, str
        The pair's chord angle and rotation sense (``measure_slice``'s): the strip is turned
        by this pair's θ, so row ``i`` is at the grid's ``z`` whatever θ does.
    H_sigma_m : float or (float, float)
        Local surface height on Sigma's axis. One value: both frames (the pair's mean, as
        ``measure_slice``). Two values ``(H_a, H_b)``: **each frame its own**, recommended:
        a mask says where an image has texture, and each frame's own surface is where its
        grains end (the surface moves by a fraction of a grain between frames; with the mean a
        row of empty drum in one frame counts as bed). The accumulator normalises over the
        pixels valid in *both* strips at each shift, so the two masks need not agree.
    excluded : (h, w) bool array, optional
        The user's mask (True = excluded), resampled with the bilinear footprint rule of
        :func:`drumpiv.camera.mask.warp_mask`.
    predictor : RowPredictor, optional
        Per-row displacement, strip px per pair (``EnsembleAccumulator.predictor``).

    Returns
    -------
    a, b : (n_rows, n_cols) float32
        Strip of frame A and displaced strip of frame B.
    mask_a, mask_b : (n_rows, n_cols) bool
        Pixels in the bed: inside the drum (rim margin), ``z <= H - surface_margin``, inside the
        image, not excluded, over the whole strip row (the accumulator correlates A's pixels
        within Sigma, ``|x_s| <= w/2``, with B's whole row and, for the autocorrelation, with
        A's whole row: all three high-passed alike).
    """
    g = geometry
    fa = np.asarray(frame_a)
    fb = np.asarray(frame_b)
    if fa.ndim != 2 or fa.shape != fb.shape:
        raise InputError(
            f"ensemble PIV needs two grey frames of one shape, got {fa.shape}, {fb.shape}"
        )
    if excluded is not None and np.shape(excluded) != fa.shape:
        raise InputError(f"the mask is {np.shape(excluded)}, the frames {fa.shape}")
    H = np.broadcast_to(np.asarray(H_sigma_m, dtype=float), (2,)) / g.m_per_px
    if not np.all(np.isfinite(H)) or np.any(H <= 0):
        raise InputError("H_sigma_m must be positive")
    if np.any(H > g.H_max_px + 0.5):
        raise InputError(
            f"the surface (H = {H.max() * g.m_per_px:.4g} m) is above the grid's H_max "
            f"({g.H_max_px * g.m_per_px:.4g} m): build the geometry with a larger H_max_m"
        )
    pred = _check_predictor(predictor, g)
    M = piv.strip_transform(g.drum, theta_rad, rotation, g.z_top_px, g.x0_px) / g.scale
    src = [im if im.dtype in (np.uint8, np.float32) else im.astype(np.float32) for im in (fa, fb)]
    size = (g.n_cols, g.n_rows)
    if g.scale < 1.0:
        # area-average the region under the strip plus B's predictor reach
        (src_a, src_b), M_src = piv._area_presample(src, M, size, g.scale)
    else:
        (src_a, src_b), M_src = src, M
    flag = g.interpolation
    a = cv2.warpAffine(
        src_a, M_src, size, flags=flag | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT
    ).astype(np.float32, copy=False)
    mask_a = np.empty((g.n_rows, g.n_cols), np.bool_)
    mask_b = np.empty((g.n_rows, g.n_cols), np.bool_)
    mx = np.empty((g.n_rows, g.n_cols), np.float32)
    my = np.empty((g.n_rows, g.n_cols), np.float32)
    R = float(g.drum.radius_px)
    # masks exact in the strip (image coordinates through M, not M_src)
    _strip_maps(
        np.ascontiguousarray(M, dtype=np.float64), np.ascontiguousarray(M_src, dtype=np.float64),
        pred.u_px, pred.v_px, g.x0_px, g.z_top_px, R, R - g.wall_margin_px,
        float(H[0]) - g.surface_margin_px, float(H[1]) - g.surface_margin_px,
        fa.shape[1], fa.shape[0], mask_a, mask_b, mx, my,
    )
    b = cv2.remap(src_b, mx, my, flag, borderMode=cv2.BORDER_CONSTANT).astype(
        np.float32, copy=False
    )
    if excluded is not None:
        from drumpiv.camera.mask import warp_mask

        ex = np.ascontiguousarray(excluded, dtype=np.float32)
        mask_a &= ~warp_mask(excluded, M, size)
        cb = np.arange(g.n_cols, dtype=np.float32)[None, :] + pred.u_px.astype(np.float32)[:, None]
        rb = np.arange(g.n_rows, dtype=np.float32)[:, None] + pred.v_px.astype(np.float32)[:, None]
        ib_x = M[0, 0] * cb + M[0, 1] * rb + M[0, 2]
        ib_y = M[1, 0] * cb + M[1, 1] * rb + M[1, 2]
        ex_b = cv2.remap(
            ex, ib_x.astype(np.float32), ib_y.astype(np.float32), cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT, borderValue=0,
        )
        mask_b &= ~(ex_b > 1e-3)
    return a, b, mask_a, mask_b


# -- numba kernels (one thread, no shared state: ``nogil`` lets chunks run in threads) -------
@njit(cache=True, nogil=True)
def _strip_maps(M, Ms, u, v, x0, z_top, R, r_in, lim_a, lim_b, nx, ny, mask_a, mask_b, mx, my):
    """Bed masks of A and B and B's remap maps, one pass over the strip.

    A's pixel ``(i, j)`` is at ``x_s = j - x0``, ``z = z_top - i`` and image ``M (j, i, 1)``;
    B's is read at ``(cb, rb) = (j + u_i, i + v_i)`` (float32, as ``cv2.remap`` gets it), at
    image ``M (cb, rb, 1)`` and presampled source ``Ms (cb, rb, 1)`` (``mx, my``). A pixel is in
    the bed when inside the rim margin (``r_in``), at ``z <= lim`` and inside the image."""
    n_rows, n_cols = mask_a.shape
    r2 = r_in * r_in
    xmax = nx - 1.0
    ymax = ny - 1.0
    for i in range(n_rows):
        zs = z_top - i
        ui = np.float32(u[i])
        vi = np.float32(v[i])
        rbf = np.float32(np.float32(i) + vi)
        rb = np.float64(rbf)
        zb = z_top - rb
        for j in range(n_cols):
            xs = j - x0
            ix = M[0, 0] * j + M[0, 1] * i + M[0, 2]
            iy = M[1, 0] * j + M[1, 1] * i + M[1, 2]
            mask_a[i, j] = (
                xs * xs + (zs - R) * (zs - R) <= r2 and zs <= lim_a
                and ix >= 0.0 and iy >= 0.0 and ix <= xmax and iy <= ymax
            )
            cb = np.float64(np.float32(np.float32(j) + ui))
            mx[i, j] = np.float32(Ms[0, 0] * cb + Ms[0, 1] * rb + Ms[0, 2])
            my[i, j] = np.float32(Ms[1, 0] * cb + Ms[1, 1] * rb + Ms[1, 2])
            xb = cb - x0
            jx = M[0, 0] * cb + M[0, 1] * rb + M[0, 2]
            jy = M[1, 0] * cb + M[1, 1] * rb + M[1, 2]
            mask_b[i, j] = (
                xb * xb + (zb - R) * (zb - R) <= r2 and zb <= lim_b
                and jx >= 0.0 and jy >= 0.0 and jx <= xmax and jy <= ymax
            )


@njit(cache=True, nogil=True)
def _highpass_rows(img, mask, k, p, c1, c2, lo, hi):
    """:func:`_highpass` and the per-row quantities the accumulator needs, in one kernel.

    ``p = (img - local valid mean) * mask`` (box of ``k`` px, float64);
    ``c1, c2``: row prefix sums of ``p`` and ``p^2`` (float64, ``c[r, x]`` = sum over columns
    ``< x``); ``lo, hi``: first valid column and one past the last per row (0, 0 if none).
    Returns whether every row's valid pixels are one run."""
    n_rows, n_cols = img.shape
    hl = k // 2  # the box of cv2.blur: [x - k // 2, x + k - 1 - k // 2]
    hr = k - 1 - hl
    filt = k > 1
    vs = np.zeros(n_cols)  # running column sums of img * mask over rows [i - hl, i + hr]
    vc = np.zeros(n_cols)
    for i in range(min(hr, n_rows)):
        for j in range(n_cols):
            if mask[i, j]:
                vs[j] += img[i, j]
                vc[j] += 1.0
    one_run = True
    for i in range(n_rows):
        ia = i + hr
        if ia < n_rows:
            for j in range(n_cols):
                if mask[ia, j]:
                    vs[j] += img[ia, j]
                    vc[j] += 1.0
        ib = i - hl - 1
        if ib >= 0:
            for j in range(n_cols):
                if mask[ib, j]:
                    vs[j] -= img[ib, j]
                    vc[j] -= 1.0
        # horizontal running sums over columns [j - hl, j + hr]
        hs = 0.0
        hc = 0.0
        for j in range(min(hr, n_cols)):
            hs += vs[j]
            hc += vc[j]
        s1 = 0.0
        s2 = 0.0
        c1[i, 0] = 0.0
        c2[i, 0] = 0.0
        first = -1
        last = -1
        runs = 0
        prev = False
        for j in range(n_cols):
            ja = j + hr
            if ja < n_cols:
                hs += vs[ja]
                hc += vc[ja]
            jb = j - hl - 1
            if jb >= 0:
                hs -= vs[jb]
                hc -= vc[jb]
            m = mask[i, j]
            val = 0.0
            if m:
                val = img[i, j] - hs / hc if filt and hc > 0.5 else np.float64(img[i, j])
                if first < 0:
                    first = j
                last = j
                if not prev:
                    runs += 1
            prev = m
            p[i, j] = val
            s1 += val
            s2 += val * val
            c1[i, j + 1] = s1
            c2[i, j + 1] = s2
        if first >= 0:
            lo[i] = first
            hi[i] = last + 1
        else:
            lo[i] = 0
            hi[i] = 0
        if runs > 1:
            one_run = False
    return one_run


@njit(cache=True, nogil=True)
def _prefix_sums(p, r0, r1, c1, c2):
    """Row prefix sums of ``p`` and ``p^2`` (float64) for rows ``[r0, r1)``: ``c[r, x]`` is the
    sum over columns ``< x``."""
    n = p.shape[1]
    for r in range(max(r0, 0), min(r1, p.shape[0])):
        s1 = 0.0
        s2 = 0.0
        c1[r, 0] = 0.0
        c2[r, 0] = 0.0
        for x in range(n):
            val = np.float64(p[r, x])
            s1 += val
            s2 += val * val
            c1[r, x + 1] = s1
            c2[r, x + 1] = s2


@njit(cache=True, nogil=True, fastmath={"reassoc", "nsz"})
def _dot(x, y, lo, up, off):
    """``sum_{k in [lo, up)} x[k] y[k + off]`` (float64)."""
    xs = x[lo:up]
    ys = y[lo + off : up + off]  # slices: no negative-index test in the loop, which vectorises
    s = 0.0
    for k in range(xs.shape[0]):
        s += xs[k] * ys[k]
    return s


@njit(cache=True, nogil=True)
def _accumulate(pa, la, ha, ca1, ca2, pb, lb, hb, cb1, cb2, r0, r1, sy, sx, padfield,
                C, K, Da, Db):
    """Add one pair's correlation and Padfield terms of rows ``[r0, r1)`` of ``pa`` with rows
    ``r + dy`` of ``pb`` at every ``(dy, dx)`` of the search (``C[r, sy + dy, sx + dx]``...).

    ``[la, ha)``, ``[lb, hb)``: per row, the first valid column and one past the last (the
    factors are zero outside their masks, so the correlation over the overlap of the two
    spans is the full one). ``padfield``: the spans are the masks (one run per row) and the
    overlap's sums come from the prefix sums ``ca1, ca2, cb1, cb2``; else only ``C``."""
    n_rows = pb.shape[0]
    for r in range(r0, r1):
        a_lo = la[r]
        a_hi = ha[r]
        if a_hi <= a_lo:
            continue
        for jy in range(2 * sy + 1):
            rb = r + jy - sy
            if rb < 0 or rb >= n_rows:
                continue
            b_lo = lb[rb]
            b_hi = hb[rb]
            if b_hi <= b_lo:
                continue
            for jx in range(2 * sx + 1):
                dx = jx - sx
                lo = max(a_lo, b_lo - dx)
                up = min(a_hi, b_hi - dx)
                if up <= lo:
                    continue
                C[r, jy, jx] += _dot(pa[r], pb[rb], lo, up, dx)
                if padfield:
                    inv = 1.0 / (up - lo)
                    sa = ca1[r, up] - ca1[r, lo]
                    saa = ca2[r, up] - ca2[r, lo]
                    sb = cb1[rb, up + dx] - cb1[rb, lo + dx]
                    sbb = cb2[rb, up + dx] - cb2[rb, lo + dx]
                    K[r, jy, jx] += sa * sb * inv
                    Da[r, jy, jx] += max(saa - sa * sa * inv, 0.0)
                    Db[r, jy, jx] += max(sbb - sb * sb * inv, 0.0)


# -- accumulation ----------------------------------------------------------------------------
def _row_intervals(mask):
    """``(lo, hi, is_interval)`` per row: first valid column and one past the last (0, 0 when
    the row is empty), and whether every row's valid pixels are one run."""
    any_ = mask.any(axis=1)
    n = mask.shape[1]
    lo = np.where(any_, np.argmax(mask, axis=1), 0)
    hi = np.where(any_, n - np.argmax(mask[:, ::-1], axis=1), 0)
    ok = bool(np.all(mask.sum(axis=1) == hi - lo))
    return lo, hi, ok


def _highpass(img, mask, k):
    """``(img - local valid mean) * mask`` (box of ``k`` px), float32."""
    m = mask.astype(np.float32)
    if k and k > 1:
        s = cv2.blur(img * m, (k, k), borderType=cv2.BORDER_CONSTANT)
        c = cv2.blur(m, (k, k), borderType=cv2.BORDER_CONSTANT)
        mean = s / np.maximum(c, 1e-6)
        return (img - mean) * m
    return img * m


class EnsembleAccumulator:
    """Masked correlation of strip rows summed over pairs; bands of any height at the end.

    For strip row ``r`` of frame A, row ``r + dy`` of the displaced frame B and column shift
    ``dx`` (``|dy| <= search_px[0]``, ``|dx| <= search_px[1]``), over every pair ``p``:

    * ``X[r, dy, dx] = sum_p sum_x a'_p(r, x) b'_p(r + dy, x + dx)``: the correlation of the
      high-passed, mask-zeroed rows (A's over Sigma), summed directly at the searched lags
      (numba, float64; the FFT of the first version cost more for 9-33 lags and was only
      float32-exact);
    * ``Y``: the same with B replaced by A's whole row (the autocorrelation, for the
      fluctuations);
    * Padfield's masked-NCC terms per pair over the pixels valid in both rows at that shift:
      ``K = S_a S_b / N``, ``D_a = S_aa - S_a^2 / N``, ``D_b = S_bb - S_b^2 / N`` (``S`` sums
      over the overlap, ``N`` its size), summed over pairs, so that a band's map
      ``(sum C - sum K) / sqrt(sum D_a sum D_b)`` is a masked NCC after summation.

    Memory is ``O(n_rows * n_dy * n_dx)``, whatever the number of pairs. ``merge`` adds
    float64 sums: exact up to rounding, and associative.

    Parameters
    ----------
    geometry : EnsembleStrip
    predictor : RowPredictor, optional
        The per-row displacement frame B was moved by (``extract_ensemble_strips``); the
        result adds it back. None: zero (a first pass, with a wide ``search_px``).
    search_px : (int, int)
        Largest residual ``(|dy|, |dx|)`` accumulated, strip px. ``(4, 4)`` after the first
        pass; the first pass needs the whole displacement (``FIRST_PASS_SEARCH``).
    highpass_px : int, optional
        Box size of the local mean removed from each strip (over valid pixels) before the
        correlation; default the odd integer nearest ``d``. It removes the lighting and the
        grain-scale mean that would otherwise widen the peak.
    auto : bool
        Accumulate the autocorrelation of A (needed for the fluctuations; ~1/3 of ``add``:
        give False on the predictor passes).
    """

    def __init__(
        self,
        geometry: EnsembleStrip,
        predictor: RowPredictor | None = None,
        search_px=(4, 4),
        *,
        highpass_px: int | None = None,
        auto: bool = True,
    ):
        g = geometry
        self.geometry = g
        self.predictor = _check_predictor(predictor, g)
        sy, sx = (int(search_px[0]), int(search_px[1])) if np.ndim(search_px) else (
            int(search_px), int(search_px))
        if sy < 1 or sx < 1:
            raise InputError("search_px must be >= 1 in both directions")
        lim_u = g.margin_px - np.abs(self.predictor.u_px).max()
        lim_v = g.row_pad_px - np.abs(self.predictor.v_px).max()
        if sx > lim_u or sy > lim_v:
            raise InputError(
                f"search ({sy}, {sx}) px plus the predictor leaves the strip's margins "
                f"({g.row_pad_px}, {g.margin_px}) px: widen the geometry for them "
                "(fit_geometry)"
            )
        self.search_px = (sy, sx)
        if highpass_px is None:
            highpass_px = int(2 * round((g.d_px - 1) / 2) + 1)
        self.highpass_px = int(highpass_px)
        self.auto = bool(auto)
        self.nfft = sfft.next_fast_len(g.n_cols + 1, real=True)  # general-mask path only
        ndy, ndx = 2 * sy + 1, 2 * sx + 1
        n = g.n_rows
        self.X = np.zeros((n, ndy, ndx))
        self.K = np.zeros((n, ndy, ndx))
        self.Da = np.zeros((n, ndy, ndx))
        self.Db = np.zeros((n, ndy, ndx))
        if self.auto:
            self.Y = np.zeros((n, ndy, ndx))
            self.KA = np.zeros((n, ndy, ndx))
            self.DA = np.zeros((n, ndy, ndx))
            self.DF = np.zeros((n, ndy, ndx))
        self._sigma_cols = (np.abs(g.x_s_px) <= g.half_width_px)[None, :]
        # row prefix sums of the first and second factor (and their squares), per pair
        self._scratch = np.zeros((4, n, g.n_cols + 1))
        sig = np.flatnonzero(self._sigma_cols[0])
        self._sigma_span = (int(sig[0]), int(sig[-1]) + 1)
        self.n_valid = np.zeros(n)  # valid A pixels per row, summed over pairs
        self.n_pairs_row = np.zeros(n, dtype=np.int64)
        self.n_pairs = 0

    # ---- helpers
    @property
    def dy(self) -> np.ndarray:
        return np.arange(-self.search_px[0], self.search_px[0] + 1)

    @property
    def dx(self) -> np.ndarray:
        return np.arange(-self.search_px[1], self.search_px[1] + 1)

    def nbytes(self) -> int:
        """Bytes held by the sums (independent of the number of pairs)."""
        arrs = [self.X, self.K, self.Da, self.Db, self.n_valid, self.n_pairs_row]
        if self.auto:
            arrs += [self.Y, self.KA, self.DA, self.DF]
        return int(sum(a.nbytes for a in arrs))

    def _norm_terms(self, pa, ma, pb, mb, rows, general=False):
        """Padfield's terms ``(K, D_a, D_b)`` for every row of ``rows``, dy, dx (float64)."""
        sy, sx = self.search_px
        n_rows, n_cols = pa.shape
        dys, dxs = self.dy, self.dx
        la, ha, ia = _row_intervals(ma)
        lb, hb, ib = _row_intervals(mb)
        shape = (len(rows), len(dys), len(dxs))
        if ia and ib and not general:
            ca1 = np.zeros((n_rows, n_cols + 1))
            ca2 = np.zeros((n_rows, n_cols + 1))
            cb1 = np.zeros((n_rows, n_cols + 1))
            cb2 = np.zeros((n_rows, n_cols + 1))
            np.cumsum(pa, axis=1, out=ca1[:, 1:])
            np.cumsum(pa.astype(np.float64) ** 2, axis=1, out=ca2[:, 1:])
            np.cumsum(pb, axis=1, out=cb1[:, 1:])
            np.cumsum(pb.astype(np.float64) ** 2, axis=1, out=cb2[:, 1:])
            r = rows[:, None, None]
            rb = np.clip(r + dys[None, :, None], 0, n_rows - 1)
            dx = dxs[None, None, :]
            lo = np.maximum(la[r], lb[rb] - dx)
            up = np.minimum(ha[r], hb[rb] - dx)
            N = np.maximum(up - lo, 0)
            up = np.maximum(up, lo)
            Sa = ca1[r, up] - ca1[r, lo]
            Saa = ca2[r, up] - ca2[r, lo]
            Sb = cb1[rb, up + dx] - cb1[rb, lo + dx]
            Sbb = cb2[rb, up + dx] - cb2[rb, lo + dx]
        else:  # general masks (a user's mask cut the rows): the sums by FFT correlation
            fa = sfft.rfft(ma.astype(np.float64), self.nfft, axis=1)
            fb = sfft.rfft(mb.astype(np.float64), self.nfft, axis=1)
            fpa = sfft.rfft(pa.astype(np.float64), self.nfft, axis=1)
            fpb = sfft.rfft(pb.astype(np.float64), self.nfft, axis=1)
            fpa2 = sfft.rfft(pa.astype(np.float64) ** 2, self.nfft, axis=1)
            fpb2 = sfft.rfft(pb.astype(np.float64) ** 2, self.nfft, axis=1)
            N = self._rowcorr(fa, fb, rows)
            Sa = self._rowcorr(fpa, fb, rows)
            Saa = self._rowcorr(fpa2, fb, rows)
            Sb = self._rowcorr(fa, fpb, rows)
            Sbb = self._rowcorr(fa, fpb2, rows)
            N = np.rint(N)
        assert N.shape == shape
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(N > 0, 1.0 / np.maximum(N, 1), 0.0)
        K = Sa * Sb * inv
        Da = np.maximum(Saa - Sa * Sa * inv, 0.0)
        Db = np.maximum(Sbb - Sb * Sb * inv, 0.0)
        return K, Da, Db

    def _general_terms(self, pa, ma, pb, mb, r0, r1, K, Da, Db):
        """Padfield terms of masks that are not one run per row (a user's mask), added."""
        k, da, db = self._norm_terms(pa, ma, pb, mb, np.arange(r0, r1), general=True)
        K[r0:r1] += k
        Da[r0:r1] += da
        Db[r0:r1] += db

    def _rowcorr(self, F, G, rows):
        """``sum_x f(r, x) g(r + dy, x + dx)`` for rows, dy, dx from row spectra."""
        n_rows = F.shape[0]
        out = np.zeros((len(rows), len(self.dy), len(self.dx)))
        for j, dy in enumerate(self.dy):
            rb = rows + dy
            ok = (rb >= 0) & (rb < n_rows)
            c = sfft.irfft(np.conj(F[rows[ok]]) * G[rb[ok]], self.nfft, axis=1)
            out[ok, j, :] = c[:, self.dx % self.nfft]
        return out

    # ---- public
    def add(self, a, b, mask_a, mask_b) -> EnsembleAccumulator:
        """Accumulate one pair (the output of :func:`extract_ensemble_strips`)."""
        g = self.geometry
        shape = (g.n_rows, g.n_cols)
        arrs = [np.asarray(x) for x in (a, b, mask_a, mask_b)]
        if any(x.shape != shape for x in arrs):
            raise InputError(
                f"ensemble strips must be {shape}, got {[x.shape for x in arrs]}"
            )
        a, b = (np.asarray(x, dtype=np.float32) for x in arrs[:2])
        ma, mb = (np.asarray(x, dtype=bool) for x in arrs[2:])
        if not ma.any() or not mb.any():
            raise InputError("a strip of this pair has no pixel in the bed (empty mask)")
        a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
        ma, mb = np.ascontiguousarray(ma), np.ascontiguousarray(mb)
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            raise InputError("the strips hold non-finite values")
        # high-pass each strip over its whole bed (A's row is also the autocorrelation's
        # second factor); A's Sigma columns are the first factor: A's Sigma pixels, B's row and
        # A's row are filtered alike. Within Sigma the first factor is A's filtered row, so
        # its prefix sums are A's.
        n, w = a.shape
        k = self.highpass_px
        c = self._scratch
        pf = np.empty((n, w))
        pb = np.empty((n, w))
        lf, hf = np.empty(n, np.int64), np.empty(n, np.int64)
        lb, hb = np.empty(n, np.int64), np.empty(n, np.int64)
        i_f = _highpass_rows(a, ma, k, pf, c[0], c[1], lf, hf)
        ib = _highpass_rows(b, mb, k, pb, c[2], c[3], lb, hb)
        s0, s1 = self._sigma_span
        if i_f:
            la = np.maximum(lf, s0)
            ha = np.maximum(np.minimum(hf, s1), la)
            cnt = ha - la
        else:  # a user's mask cut the rows: Sigma's pixels and their spans by mask
            ms = ma & self._sigma_cols
            la, ha, _ = _row_intervals(ms)
            cnt = ms.sum(axis=1)
        rows_any = np.flatnonzero(cnt > 0)
        if len(rows_any) == 0:
            raise InputError("frame A's strip has no bed pixel within Sigma (empty mask)")
        r0, r1 = int(rows_any[0]), int(rows_any[-1]) + 1
        sy, sx = self.search_px
        _accumulate(pf, la, ha, c[0], c[1], pb, lb, hb, c[2], c[3], r0, r1, sy, sx,
                    i_f and ib, self.X, self.K, self.Da, self.Db)
        if not (i_f and ib):
            pa, ms = pf * self._sigma_cols, ma & self._sigma_cols
            self._general_terms(pa, ms, pb, mb, r0, r1, self.K, self.Da, self.Db)
        if self.auto:
            _accumulate(pf, la, ha, c[0], c[1], pf, lf, hf, c[0], c[1], r0, r1, sy, sx,
                        i_f, self.Y, self.KA, self.DA, self.DF)
            if not i_f:
                self._general_terms(pa, ms, pf, ma, r0, r1, self.KA, self.DA, self.DF)
        self.n_valid += cnt
        self.n_pairs_row += cnt > 0
        self.n_pairs += 1
        return self

    def add_frames(self, frame_a, frame_b, theta_rad, rotation, H_sigma_m, excluded=None):
        """:func:`extract_ensemble_strips` with this accumulator's predictor, then :meth:`add`."""
        a, b, ma, mb = extract_ensemble_strips(
            frame_a, frame_b, self.geometry, theta_rad, rotation, H_sigma_m, excluded,
            predictor=self.predictor,
        )
        return self.add(a, b, ma, mb)

    def _compatible(self, other):
        return (
            isinstance(other, EnsembleAccumulator)
            and other.geometry == self.geometry
            and other.search_px == self.search_px
            and other.highpass_px == self.highpass_px
            and other.auto == self.auto
            and np.array_equal(other.predictor.u_px, self.predictor.u_px)
            and np.array_equal(other.predictor.v_px, self.predictor.v_px)
        )

    def merge(self, other: EnsembleAccumulator) -> EnsembleAccumulator:
        """Add another chunk's sums (same geometry, predictor and search); returns self."""
        if not self._compatible(other):
            raise InputError("cannot merge ensemble accumulators of different geometry/pass")
        names = ["X", "K", "Da", "Db", "n_valid", "n_pairs_row"]
        if self.auto:
            names += ["Y", "KA", "DA", "DF"]
        for nm in names:
            getattr(self, nm).__iadd__(getattr(other, nm))
        self.n_pairs += other.n_pairs
        return self

    def copy(self) -> EnsembleAccumulator:
        new = object.__new__(EnsembleAccumulator)
        new.__dict__.update({k: (v.copy() if isinstance(v, np.ndarray) else v)
                             for k, v in self.__dict__.items()})
        return new


# -- result ------------------------------------------------------------------------------
@dataclass
class EnsembleField:
    """Ensemble displacement per band of strip rows (one band per entry, top to bottom).

    Displacements are strip px per pair (``u`` along ``+x_s``, ``v`` along strip rows = ``-z``);
    speeds in m/s (``vx = u m_per_px / dt``, ``vz = -v m_per_px / dt``: the strip's rows run down
    in ``z``, as in ``measure_slice``). RMS values are the fluctuation estimates from the peak
    widths (NaN where the fit failed); ``valid`` is False where no trustworthy peak was found.
    """

    row_centre: np.ndarray  # band centre row (float)
    z_px: np.ndarray  # centroid height of the band's valid A pixels, strip px
    u_px: np.ndarray
    v_px: np.ndarray
    u_rms_px: np.ndarray
    v_rms_px: np.ndarray
    peak: np.ndarray  # NCC at the peak
    valid: np.ndarray
    n_pairs: np.ndarray  # pairs that contributed a row to the band
    n_valid_px: np.ndarray  # valid A pixels in the band, summed over pairs
    band_px: int
    m_per_px: float
    dt_s: float
    n_rows: int
    cross_width_px: np.ndarray | None = None  # (n, 2) sigma of C along (y, x)
    auto_width_px: np.ndarray | None = None  # (n, 2) sigma of A along (y, x)
    # the RMS fit's variance at its bound (NaN RMS): the fluctuation is >= rms_bound_px
    u_rms_censored: np.ndarray | None = None
    v_rms_censored: np.ndarray | None = None
    rms_bound_px: tuple = (1.0, 1.0)  # (v, u): sqrt(rms_taps - 1)
    search_px: tuple = (4, 4)  # (rows, columns) of the pass
    # (n, 2) (v, u) PDF variance from Gaussian widths, sigma_C^2 - sigma_A^2 - row spread,
    # px^2: biased high (+40-110 %) but not bounded by the map; what final_pass_plan reads
    width_var_px2: np.ndarray | None = None

    @property
    def z_m(self):
        return self.z_px * self.m_per_px

    @property
    def vx_m_s(self):
        return self.u_px * self.m_per_px / self.dt_s

    @property
    def vz_m_s(self):
        return -self.v_px * self.m_per_px / self.dt_s

    @property
    def vx_rms_m_s(self):
        return self.u_rms_px * self.m_per_px / self.dt_s

    @property
    def vz_rms_m_s(self):
        return self.v_rms_px * self.m_per_px / self.dt_s

    def _censored(self, which):
        c = self.u_rms_censored if which == "u" else self.v_rms_censored
        return np.zeros(len(self.valid), dtype=bool) if c is None else np.asarray(c, bool)

    def per_z(self) -> dict:
        """The fine-band profile: ``z_m, vx_m_s, vz_m_s, vx_rms_m_s, vz_rms_m_s,
        vx_rms_censored, vz_rms_censored, n_pairs, n_valid_px, peak, valid`` (1-D arrays,
        bottom of the bed first; ``*_censored``: the RMS fit at its bound, the RMS NaN)."""
        o = np.argsort(self.z_px)
        return {
            "z_m": self.z_m[o],
            "vx_m_s": self.vx_m_s[o],
            "vz_m_s": self.vz_m_s[o],
            "vx_rms_m_s": self.vx_rms_m_s[o],
            "vz_rms_m_s": self.vz_rms_m_s[o],
            "vx_rms_censored": self._censored("u")[o],
            "vz_rms_censored": self._censored("v")[o],
            "n_pairs": self.n_pairs[o],
            "n_valid_px": self.n_valid_px[o],
            "peak": self.peak[o],
            "valid": self.valid[o],
        }

    def predictor(self, smooth_rows: int = 0) -> RowPredictor:
        """Per-row predictor for the next pass: the valid bands' displacement interpolated onto
        every strip row (nearest value beyond the ends), optionally smoothed."""
        ok = self.valid & np.isfinite(self.u_px) & np.isfinite(self.v_px)
        rows = np.arange(self.n_rows, dtype=float)
        if not ok.any():
            return RowPredictor(np.zeros(self.n_rows), np.zeros(self.n_rows))
        rc = self.row_centre[ok]
        o = np.argsort(rc)
        u = np.interp(rows, rc[o], self.u_px[ok][o])
        v = np.interp(rows, rc[o], self.v_px[ok][o])
        if smooth_rows > 1:
            k = np.ones(smooth_rows) / smooth_rows
            sr = smooth_rows
            u = np.convolve(np.pad(u, sr, mode="edge"), k, "same")[sr:-sr]
            v = np.convolve(np.pad(v, sr, mode="edge"), k, "same")[sr:-sr]
        return RowPredictor(u, v)


def _gauss3(cm, c0, cp):
    """Sub-pixel offset and log-curvature of three samples (Gaussian; parabola if any <= 0)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        pos = (cm > 0) & (c0 > 0) & (cp > 0)
        lm, l0, lp = (np.log(np.where(pos, c, 1.0)) for c in (cm, c0, cp))
        g = (lm - lp) / (2 * lm - 4 * l0 + 2 * lp)
        p = (cm - cp) / (2 * cm - 4 * c0 + 2 * cp)
        off = np.where(pos, g, p)
    return np.where(np.isfinite(off) & (np.abs(off) <= 1), off, np.nan)


def _gauss_cov(maps, pi, pj, half=2, exclude_centre=False):
    """Covariance (sigma_yy, sigma_xx, sigma_xy) of a 2-D Gaussian fitted to the log of each map
    on the ``(2 half + 1)^2`` points around ``(pi, pj)`` (least squares of a full quadratic,
    weighted by the map value squared so the flanks, where the log is noisy, count less).
    ``exclude_centre``: leave the point at ``(pi, pj)`` out (the noise spike of an
    autocorrelation at zero shift)."""
    n, H, W = maps.shape
    out = np.full((n, 3), np.nan)
    oy, ox = np.mgrid[-half : half + 1, -half : half + 1]
    oy, ox = oy.ravel().astype(float), ox.ravel().astype(float)
    keep = ~((oy == 0) & (ox == 0)) if exclude_centre else np.ones(oy.size, bool)
    oy, ox = oy[keep], ox[keep]
    Amat = np.stack([np.ones_like(oy), oy, ox, oy * oy, ox * ox, oy * ox], axis=1)
    for i in range(n):
        ci, cj = int(pi[i]), int(pj[i])
        if ci - half < 0 or cj - half < 0 or ci + half >= H or cj + half >= W:
            continue
        vals = maps[i, ci - half : ci + half + 1, cj - half : cj + half + 1].ravel()[keep]
        if np.any(vals <= 0):
            continue
        w = vals / vals.max()
        coef, *_ = np.linalg.lstsq(Amat * w[:, None], np.log(vals) * w, rcond=None)
        Hs = np.array([[2 * coef[3], coef[5]], [coef[5], 2 * coef[4]]])
        if not (Hs[0, 0] < 0 and Hs[1, 1] < 0 and np.linalg.det(Hs) > 0):
            continue
        S = -np.linalg.inv(Hs)
        out[i] = (S[0, 0], S[1, 1], S[0, 1])
    return out


def _kernel(mu, var, n=2):
    """Discrete kernel of ``2 n + 1`` taps with mean ``mu`` and variance ``var`` exactly: ``n``
    3-tap kernels of mean ``mu / n`` and variance ``var / n`` convolved (non-negative while
    ``var / n + (mu / n)^2 <= 1``)."""
    m, v = mu / n, var / n
    s2 = v + m * m
    k1 = np.array([0.5 * (s2 - m), 1.0 - s2, 0.5 * (s2 + m)])
    k = k1
    for _ in range(n - 1):
        k = np.convolve(k, k1)
    return k


def _conv_fit(C, A, pi, pj, sy, sx, n_taps=2):
    """``(var_y, var_x)`` of the displacement PDF per band, and whether each sits at its bound.

    Least squares of the band's cross-correlation map ``C`` on ``alpha (A * k_y k_x)``, where
    ``k_y, k_x`` are discrete kernels with the PDF's exact mean and variance (:func:`_kernel`):
    the ensemble relation ``<C> = <A> * p`` (Scharnowski, Hain & Kähler 2012) to second order
    in the PDF's moments, with the measured autocorrelation ``A`` whatever its shape (a grain
    texture's is far from Gaussian: fitting Gaussians to both peaks overestimated sigma by
    20-45 %). Points are those of the map whose model needs only shifts of ``A`` inside it.
    A's zero-shift value (the sensor-noise spike) is replaced first by the Gaussian
    interpolation of its four neighbours when that is lower.

    ``n_taps`` (one value or ``(rows, columns)``): the kernel of an axis is ``n`` 3-tap
    factors, ``2 n + 1`` taps, whose variance is bounded by ``n - 1`` px^2 (with ``|mean| <=
    1``, so that the factors stay non-negative); the fit uses the ``2 (s - n) + 1`` points
    per axis of a map searched +-``s``. Returns ``(var, at_bound)``: ``var`` (n, 2) NaN where
    the fit failed, ``at_bound`` (n, 2) True where the variance is at its upper bound (the
    PDF is at least that wide: censored, not measured).
    """
    from scipy.optimize import least_squares

    n, Hh, Ww = C.shape
    ry, rx = (int(n_taps[0]), int(n_taps[1])) if np.ndim(n_taps) else (int(n_taps),) * 2
    out = np.full((n, 2), np.nan)
    at_bound = np.zeros((n, 2), dtype=bool)
    if ry < 1 or rx < 1:
        return out, at_bound
    ty = np.arange(ry, Hh - ry)
    tx = np.arange(rx, Ww - rx)
    if len(ty) == 0 or len(tx) == 0:
        return out, at_bound
    lim = np.array([ry - 1.0, rx - 1.0])  # var/r + (mu/r)^2 <= 1 keeps the kernels >= 0
    for i in range(n):
        Ai = A[i].copy()
        with np.errstate(divide="ignore", invalid="ignore"):
            c0 = Ai[sy, sx]
            vals = (Ai[sy - 1, sx], Ai[sy + 1, sx], Ai[sy, sx - 1], Ai[sy, sx + 1])
            if min(vals) > 0:
                l0y = _log_parabola_top(Ai[sy - 2, sx], vals[0], vals[1], Ai[sy + 2, sx])
                l0x = _log_parabola_top(Ai[sy, sx - 2], vals[2], vals[3], Ai[sy, sx + 2])
                est = np.nanmean([l0y, l0x])
                if np.isfinite(est):
                    Ai[sy, sx] = min(c0, est)
        target = C[i][np.ix_(ty, tx)]
        # every shifted copy of A the model needs, (2ry+1, 2rx+1, len(ty), len(tx))
        sh = np.empty((2 * ry + 1, 2 * rx + 1, len(ty), len(tx)))
        for a_ in range(2 * ry + 1):
            for b_ in range(2 * rx + 1):
                sh[a_, b_] = Ai[np.ix_(ty - (a_ - ry), tx - (b_ - rx))]

        def resid(p, sh=sh, target=target):
            ky = _kernel(p[0], p[2], ry)
            kx = _kernel(p[1], p[3], rx)
            m = np.einsum("a,b,abij->ij", ky, kx, sh)
            return (p[4] * m - target).ravel()

        p0 = [pi[i] - sy, pj[i] - sx, 0.1, 0.1, C[i, pi[i], pj[i]] / max(Ai[sy, sx], 1e-9)]
        p0 = [float(np.clip(p0[0], -0.9, 0.9)), float(np.clip(p0[1], -0.9, 0.9)),
              float(min(0.1, 0.5 * lim[0])), float(min(0.1, 0.5 * lim[1])),
              float(np.clip(p0[4], 1e-3, 9))]
        if lim.min() <= 0:  # one 3-tap factor: no room for a variance on that axis
            continue
        try:
            res = least_squares(
                resid, p0, bounds=([-1, -1, 0, 0, 0], [1, 1, lim[0], lim[1], 10]),
                x_scale=[0.1, 0.1, 0.1, 0.1, 0.1],
            )
        except ValueError:
            continue
        if res.success:
            out[i] = (res.x[2], res.x[3])
            # at the bound: the fit wanted a wider kernel than the map allows
            at_bound[i] = (res.active_mask[2:4] > 0) | (res.x[2:4] >= RMS_BOUND_FRACTION * lim)
    return out, at_bound


def _log_parabola_top(cm2, cm1, cp1, cp2):
    """Value at 0 of the parabola in log fitted to the samples at -2, -1, 1, 2 (NaN if any
    is <= 0)."""
    v = np.array([cm2, cm1, cp1, cp2], dtype=float)
    if np.any(v <= 0):
        return np.nan
    x = np.array([-2.0, -1.0, 1.0, 2.0])
    c = np.polyfit(x, np.log(v), 2)
    return float(np.exp(c[-1]))


def _band_sums(arr, starts, band):
    """Sum of ``arr[s : s + band]`` along axis 0 for every start (cumulative sums, float64 or
    complex128)."""
    c = np.concatenate([np.zeros((1,) + arr.shape[1:], arr.dtype), np.cumsum(arr, axis=0)])
    return c[starts + band] - c[starts]


def ensemble_result(
    acc: EnsembleAccumulator,
    band_px: int,
    dt_s: float,
    *,
    step_px: int = 1,
    min_peak: float = 0.2,
    min_fraction: float = 0.5,
    fluctuations: bool = True,
    fit_half_px: int = 2,
    rms_taps=2,
) -> EnsembleField:
    """Peak and fluctuations of the summed maps per band of ``band_px`` strip rows.

    Per band (rows ``[s, s + band_px)``, ``s`` every ``step_px`` rows): the masked NCC
    ``(sum C - sum K) / sqrt(sum D_a sum D_b)`` over the band's rows and all pairs, its maximum
    within the search, a Gaussian 3-point sub-pixel fit per axis (as ``drumpiv.piv.strip``), and the
    displacement ``predictor(row) + peak``. A band is valid when its peak is inside the search
    (not on its edge), its NCC at the peak is ``>= min_peak``, and it holds at least
    ``min_fraction`` of the valid pixels of the band with the most.

    Fluctuations (Willert 2008; Scharnowski, Hain & Kähler 2012, Exp. Fluids 52:985): for a
    steady flow with displacement ``s = <s> + s'`` between the frames, the ensemble
    cross-correlation of A with B is the autocorrelation of A convolved with the displacement
    PDF, ``<C>(δ) = (<A> ⊛ p_s)(δ)``, so with Gaussian fits the covariances add:
    ``Σ_C = Σ_A + Σ_s``, i.e. ``σ_u² = σ_{C,x}² − σ_{A,x}²`` and ``σ_v² = σ_{C,y}² − σ_{A,y}²``.
    ``A`` here is the autocorrelation of frame A's strips (the same images, interpolation and
    masks as C's first factor, so the same shape). Within a band the mean displacement itself
    varies with the row (the residual shear the predictor did not remove); its variance over
    the band's rows is subtracted too. The relation assumes the displacement is uniform over a
    correlation length (a grain): a per-pair rigid displacement or per-grain patches, not a
    per-pixel noise. The widths come from a 2-D Gaussian (full quadratic of the log, tilt
    included) fitted on the ``(2 fit_half_px + 1)^2`` points around the peak; the
    autocorrelation's zero-shift point is left out (its sensor-noise spike).

    Parameters
    ----------
    acc : EnsembleAccumulator
    band_px : int
        Band height in strip rows (``>= 1``; e.g. ``round(0.1 d)``).
    dt_s : float
        Time between the frames of a pair.
    step_px : int
        Rows between band starts (1: every row is a band centre).
    min_peak, min_fraction : float
        Validity thresholds (above).
    fluctuations : bool
        Fit the widths (needs ``acc.auto``).
    fit_half_px : int
        Half size of the width fit's footprint.
    rms_taps : int or (int, int)
        3-tap factors of the RMS fit's kernel per axis ``(rows, columns)`` (:func:`_conv_fit`):
        the PDF's variance is bounded by ``rms_taps - 1`` px^2 and the fit needs
        ``search > rms_taps``. 2 (default) suits the +-4 px search of a last pass and bounds
        the RMS at 1 px per pair; :func:`final_pass_plan` chooses both from a previous pass.
        A band whose variance sits at the bound has NaN RMS and ``u_rms_censored`` /
        ``v_rms_censored`` True (the fluctuation is at least ``sqrt(rms_taps - 1)`` px).

    Returns
    -------
    EnsembleField
    """
    if acc.n_pairs == 0:
        raise InputError("no pair was accumulated")
    if dt_s <= 0:
        raise InputError("dt_s must be positive")
    band = int(band_px)
    if band < 1 or band > acc.geometry.n_rows:
        raise InputError(f"band_px must be in [1, {acc.geometry.n_rows}], got {band_px}")
    g = acc.geometry
    sy, sx = acc.search_px
    rows_any = np.flatnonzero(acc.n_valid > 0)
    r_first, r_last = int(rows_any[0]), int(rows_any[-1])
    starts = np.arange(max(0, r_first - band + 1), min(r_last, g.n_rows - band) + 1, step_px)
    nv = _band_sums(acc.n_valid, starts, band)
    keep = nv > 0
    starts, nv = starts[keep], nv[keep]
    rr = np.arange(g.n_rows, dtype=float)
    rows_w = _band_sums(acc.n_valid * rr, starts, band) / nv
    npairs = np.array([acc.n_pairs_row[s : s + band].max() for s in starts])

    def ncc(Xs, Ks, Das, Dbs):
        C = _band_sums(Xs, starts, band)
        K = _band_sums(Ks, starts, band)
        den = np.sqrt(_band_sums(Das, starts, band) * _band_sums(Dbs, starts, band))
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(den > 0, (C - K) / den, 0.0)

    Cn = ncc(acc.X, acc.K, acc.Da, acc.Db)
    n = len(starts)
    flat = Cn.reshape(n, -1)
    k = np.argmax(flat, axis=1)
    pi, pj = np.divmod(k, Cn.shape[2])
    idx = np.arange(n)
    peak = flat[idx, k]
    on_edge = (pi == 0) | (pi == Cn.shape[1] - 1) | (pj == 0) | (pj == Cn.shape[2] - 1)
    pic = np.clip(pi, 1, Cn.shape[1] - 2)
    pjc = np.clip(pj, 1, Cn.shape[2] - 2)
    oy = _gauss3(Cn[idx, pic - 1, pjc], Cn[idx, pic, pjc], Cn[idx, pic + 1, pjc])
    ox = _gauss3(Cn[idx, pic, pjc - 1], Cn[idx, pic, pjc], Cn[idx, pic, pjc + 1])
    dy = (pic - sy) + oy
    dx = (pjc - sx) + ox
    # the predictor at the rows the band's texture came from (the band's weighted centre)
    up = np.interp(rows_w, rr, acc.predictor.u_px)
    vp = np.interp(rows_w, rr, acc.predictor.v_px)
    u = up + dx
    v = vp + dy
    valid = (~on_edge) & np.isfinite(u) & np.isfinite(v) & (peak >= min_peak)
    valid &= nv >= min_fraction * nv.max()
    u = np.where(valid, u, np.nan)
    v = np.where(valid, v, np.nan)
    z_px = g.z_top_px - rows_w

    u_rms = np.full(n, np.nan)
    v_rms = np.full(n, np.nan)
    u_cens = np.zeros(n, dtype=bool)
    v_cens = np.zeros(n, dtype=bool)
    taps = (int(rms_taps[0]), int(rms_taps[1])) if np.ndim(rms_taps) else (int(rms_taps),) * 2
    cw = aw = width_var = None
    if fluctuations and acc.auto:
        An = ncc(acc.Y, acc.KA, acc.DA, acc.DF)
        Sc = _gauss_cov(Cn, pic, pjc, fit_half_px, exclude_centre=True)
        Sa = _gauss_cov(An, np.full(n, sy), np.full(n, sx), fit_half_px, exclude_centre=True)
        # the PDF's variances from C = alpha (A * kernel) (Gaussian widths of both peaks
        # were biased +20-45 % on grain textures); Sc keeps C's own fitted covariance for the
        # reported widths' tilt only
        V, at_bound = _conv_fit(Cn, An, pic, pjc, sy, sx, n_taps=rms_taps)
        gauss_var = Sc[:, :2] - Sa[:, :2]  # the biased but unbounded estimate (the plan's)
        Sc = Sc.copy()
        Sc[:, 0] = Sa[:, 0] + V[:, 0]
        Sc[:, 1] = Sa[:, 1] + V[:, 1]
        # the band's own spread of the mean displacement over its rows (residual shear)
        res = np.where(valid, dx, np.nan)
        var_u = _row_spread(rows_w, res, band)
        var_v = _row_spread(rows_w, np.where(valid, dy, np.nan), band)
        su2 = Sc[:, 1] - Sa[:, 1] - var_u
        sv2 = Sc[:, 0] - Sa[:, 0] - var_v
        u_cens = valid & at_bound[:, 1]
        v_cens = valid & at_bound[:, 0]
        u_rms = np.where(valid & ~u_cens, np.sqrt(np.clip(su2, 0, None)), np.nan)
        v_rms = np.where(valid & ~v_cens, np.sqrt(np.clip(sv2, 0, None)), np.nan)
        width_var = np.where(valid[:, None],
                             gauss_var - np.stack([var_v, var_u], axis=1), np.nan)
        cw = np.sqrt(np.clip(Sc[:, :2], 0, None))
        aw = np.sqrt(np.clip(Sa[:, :2], 0, None))
    return EnsembleField(
        row_centre=rows_w,
        z_px=z_px,
        u_px=u,
        v_px=v,
        u_rms_px=u_rms,
        v_rms_px=v_rms,
        peak=peak,
        valid=valid,
        n_pairs=npairs,
        n_valid_px=nv,
        band_px=band,
        m_per_px=g.m_per_px,
        dt_s=float(dt_s),
        n_rows=g.n_rows,
        cross_width_px=cw,
        auto_width_px=aw,
        u_rms_censored=u_cens,
        v_rms_censored=v_cens,
        rms_bound_px=(math.sqrt(max(taps[0] - 1, 0)), math.sqrt(max(taps[1] - 1, 0))),
        search_px=(sy, sx),
        width_var_px2=width_var,
    )


def final_pass_plan(field: EnsembleField, d_px: float, base_search=(4, 4)) -> dict:
    """The search and RMS kernel per axis a pass needs for the fluctuations ``field`` measured.

    The RMS fit (:func:`_conv_fit`) bounds the PDF's variance by ``n_taps - 1`` px^2 and
    needs a map of ``+-(n_taps + fit half size)`` px: with the default +-4 px and 2 factors
    a fluctuation above 1 px per pair reads 1 px. Per axis and valid band, the variance to
    hold is the measured one times :data:`RMS_PLAN_MARGIN` where the fit was free, and, where
    it sat at its bound (censored), the Gaussian-width estimate ``width_var_px2`` (not
    bounded by the kernel, but noisy: it read low on the DEM's wide PDFs on a +-4 px map,
    and up to 140 px^2 on a synth video's surface bands) held between twice and four times
    the bound. The widest over the bands (a running median over 5 bands
    first, so that one band's failed fit does not set the plan) gives
    ``n_taps = ceil(var) + 1`` (at least 2) and the search ``n_taps`` plus
    :data:`RMS_FIT_HALF_PX` (2 px for 2 factors, up to 4 for more). Fluctuations within
    ``1 / RMS_PLAN_MARGIN`` px^2 keep ``base_search`` and 2 factors: the default pass, so the
    same mean profile. The search is bounded by :data:`RMS_SEARCH_MAX_PX` (a pass's cost
    grows with its lags); bands still wider are censored by :func:`ensemble_result`.

    A plan made from a censored field is a lower bound: run a pass with it (on a subsample)
    and plan again until the plan stops growing (``analyze`` does, on its pilot pairs).

    Parameters
    ----------
    field : EnsembleField
        A pass's result with ``fluctuations=True``.
    d_px : float
        Grain diameter, strip px.
    base_search : (int, int)
        The search when the fluctuations are small (the default last pass's).

    Returns
    -------
    dict
        ``search_px`` (rows, columns), ``rms_taps`` (rows, columns), ``width_var_px2`` (the
        variances planned for, rows then columns), ``censored`` (per axis: bands of
        ``field`` at their bound), ``capped`` (per axis: the search hit its bound).
    """
    if field.width_var_px2 is None:
        raise InputError("final_pass_plan needs a field with fluctuations (ensemble_result)")
    ok = field.valid
    o = np.argsort(field.z_px[ok])
    cap = max(max(base_search), RMS_SEARCH_MAX_PX)
    out = {k: [] for k in ("search_px", "rms_taps", "width_var_px2", "censored", "capped")}
    for axis, rms, cens in ((0, field.v_rms_px, field._censored("v")),
                            (1, field.u_rms_px, field._censored("u"))):
        bound2 = field.rms_bound_px[axis] ** 2
        gauss = np.nan_to_num(field.width_var_px2[:, axis], nan=0.0)
        b2 = max(bound2, 0.5)
        need = np.where(cens, np.clip(gauss, 2.0 * b2, 4.0 * b2),
                        RMS_PLAN_MARGIN * np.nan_to_num(rms, nan=0.0) ** 2)
        w = need[ok][o]
        if len(w) >= 5:
            w = np.array([np.median(w[max(0, i - 2): i + 3]) for i in range(len(w))])
        var = max(float(np.max(w)) if len(w) else 0.0, 0.0)
        taps = max(2, int(math.ceil(var)) + 1)
        half = min(RMS_FIT_HALF_PX[1], max(RMS_FIT_HALF_PX[0], taps))
        search = max(int(base_search[axis]), taps + half)
        capped = search > cap
        if capped:
            search = cap
            taps = max(2, cap - half)
        out["search_px"].append(search)
        out["rms_taps"].append(taps)
        out["width_var_px2"].append(var)
        out["censored"].append(int(cens[ok].sum()))
        out["capped"].append(bool(capped))
    return {k: tuple(v) for k, v in out.items()}


def _row_spread(rows_c, f, band):
    """Variance over a band of ``band`` rows of the linear trend of ``f`` (by row) about each
    band's centre: ``(slope)^2 (band^2 - 1) / 12``; 0 for one-row bands."""
    if band <= 1:
        return np.zeros_like(rows_c)
    ok = np.isfinite(f)
    if ok.sum() < 3:
        return np.zeros_like(rows_c)
    o = np.argsort(rows_c[ok])
    r, v = rows_c[ok][o], f[ok][o]
    slope = np.gradient(v, r) if len(r) > 1 else np.zeros_like(r)
    s = np.interp(rows_c, r, slope)
    return s**2 * (band**2 - 1) / 12.0


def to_profile(field: EnsembleField, z_edges_m):
    """The fine bands averaged onto the pipeline's bins (:class:`drumpiv.piv.profile.Profile`).

    A bin's ``vx_m_s`` is the mean of the valid bands whose centre falls in it; ``vx_std_m_s``
    is the ensemble fluctuation RMS (the mean of the bands' ``vx_rms_m_s``: the flow's
    fluctuation, comparable with the pair mode's std of the vectors; NaN when a band of the
    bin is censored, :func:`ensemble_result`'s ``rms_taps``); ``vx_sem_m_s`` is the
    spread of the bands' values over the bin divided by ``sqrt(n_bands)`` (a lower bound: bands
    overlap and share the same pairs); ``n`` is the number of pairs. Band values stay available
    from :meth:`EnsembleField.per_z`.
    """
    from drumpiv.piv.profile import Profile

    e = np.asarray(z_edges_m, dtype=float)
    nb = len(e) - 1
    if nb < 1 or np.any(np.diff(e) <= 0):
        raise InputError("z_edges_m must be increasing, with at least one bin")
    ok = field.valid
    idx = np.searchsorted(e, field.z_m, side="right") - 1
    ok = ok & (idx >= 0) & (idx < nb)
    out = {k: np.full(nb, np.nan) for k in ("vx", "vxs", "vxe", "vz", "vzs", "vze")}
    n = np.zeros(nb, dtype=np.int64)
    nband = np.zeros(nb, dtype=np.int64)
    n_cens = {"vxs": 0, "vzs": 0}
    for i in range(nb):
        s = ok & (idx == i)
        m = int(s.sum())
        nband[i] = m
        if m == 0:
            continue
        vx, vz = field.vx_m_s[s], field.vz_m_s[s]
        out["vx"][i], out["vz"][i] = vx.mean(), vz.mean()
        for key, rms, cens in (("vxs", field.vx_rms_m_s[s], field._censored("u")[s]),
                               ("vzs", field.vz_rms_m_s[s], field._censored("v")[s])):
            # a censored band is the widest of its bin: the others' mean would read low
            if cens.any():
                n_cens[key] += 1
            elif np.isfinite(rms).any():
                out[key][i] = np.nanmean(rms)
        out["vxe"][i] = vx.std(ddof=1) / math.sqrt(m) if m > 1 else np.nan
        out["vze"][i] = vz.std(ddof=1) / math.sqrt(m) if m > 1 else np.nan
        n[i] = int(field.n_pairs[s].max())
    n_pairs = int(field.n_pairs.max()) if len(field.n_pairs) else 0
    return Profile(
        z_m=0.5 * (e[:-1] + e[1:]),
        vx_m_s=out["vx"],
        vx_std_m_s=out["vxs"],
        vx_sem_m_s=out["vxe"],
        n=n,
        vz_m_s=out["vz"],
        vz_std_m_s=out["vzs"],
        vz_sem_m_s=out["vze"],
        n_blocks=nband,
        z_edges_m=e,
        n_vectors_offered=int(len(field.valid)),
        n_vectors_valid=int(field.valid.sum()),
        n_pairs=n_pairs,
        attrs={"method": "ensemble", "band_px": field.band_px,
               "vx_rms_censored_bins": n_cens["vxs"], "vz_rms_censored_bins": n_cens["vzs"]},
    )
