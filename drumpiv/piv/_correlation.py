"""Batched correlation maps and their peaks, for drumpiv.piv.strip (private).

Two correlations are used, both batched over the first axis ``(n, h, w)``:

* :func:`circular_correlation`: OpenPIV's FFT correlation (``openpiv.pyprocess``), with the
  ``openpiv-rust`` backend when it is installed. Used for windows that lie wholly in the bed.
* :func:`masked_ncc`: the masked normalised cross-correlation of Padfield (2012), normalised over
  the pixels valid in *both* windows at each shift, so the empty drum above the free surface (or
  beyond the wall) neither adds nor removes correlation. Used for windows the mask cuts.

Both return maps whose zero-shift element sits at ``(h // 2, w // 2)`` (circular) or ``(h, w)``
(masked, size ``2h x 2w``) and whose peak lies at ``+(dy, dx)`` when frame B shows the pattern of
frame A moved by ``(dy, dx)`` pixels.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np
import scipy.fft as sfft

__all__ = [
    "has_rust",
    "resolve_backend",
    "circular_correlation",
    "masked_ncc",
    "full_ncc",
    "integral_images",
    "peak_subpixel",
]



@functools.lru_cache(maxsize=1)
def _pyprocess():
    """``openpiv.pyprocess``, imported on first use: it takes ~0.9 s (scipy.signal), which a
    process that only reads settings (the CLI, the main process of a parallel run) never pays.
    """
    from openpiv import pyprocess

    return pyprocess


def has_rust() -> bool:
    """True when OpenPIV's openpiv-rust correlation backend is installed."""
    return bool(_pyprocess().HAS_RUST)


def resolve_backend(backend: str) -> str:
    """``"auto"`` -> ``"rust"`` when openpiv-rust is installed, else ``"scipy"``.

    ``openpiv.pyprocess.fft_correlate_images`` treats ``"auto"`` as scipy, so the choice is made
    here.
    """
    if backend == "auto":
        return "rust" if has_rust() else "scipy"
    if backend not in ("rust", "scipy"):
        raise ValueError(f"backend must be 'auto', 'rust' or 'scipy', got {backend!r}")
    if backend == "rust" and not has_rust():
        raise ValueError("backend='rust' asked for but openpiv-rust is not installed")
    return backend


def circular_correlation(
    win_a: np.ndarray, win_b: np.ndarray, *, normalized: bool = True, backend: str = "auto"
) -> np.ndarray:
    """OpenPIV's circular FFT cross-correlation of stacked windows ``(n, h, w)``.

    Returns ``(n, h, w)`` maps with zero shift at ``(h // 2, w // 2)``.
    """
    return _pyprocess().fft_correlate_images(
        win_a,
        win_b,
        correlation_method="circular",
        normalized_correlation=normalized,
        backend=resolve_backend(backend),
    )


def masked_ncc(
    win_a: np.ndarray,
    win_b: np.ndarray,
    mask_a: np.ndarray,
    mask_b: np.ndarray,
    *,
    max_shift: tuple[int, int] | None = None,
    min_overlap_ratio: float = 0.5,
) -> np.ndarray:
    """Masked normalised cross-correlation of stacked windows (Padfield's method).

    Parameters
    ----------
    win_a, win_b : (n, h, w) arrays
        Interrogation windows of frames A and B.
    mask_a, mask_b : (n, h, w) bool arrays
        True where a pixel belongs to the bed (valid).
    max_shift : (int, int), optional
        Largest shift ``(|dy|, |dx|)`` wanted. The map is returned for shifts up to one more
        than this (so a peak on the edge can still be fitted) and the FFTs are only as large as
        that needs (``h + max_shift + 1``), not the full ``2h - 1``. None: ``(h - 2, w - 2)``.
    min_overlap_ratio : float
        Shifts where fewer than this fraction of the largest number of overlapping valid pixels
        overlap get a correlation of 0 (too few pixels to trust).

    Returns
    -------
    (n, 2 ry + 3, 2 rx + 3) float32 array
        NCC in [-1, 1] for shifts ``-ry - 1 .. ry + 1`` (rows) and ``-rx - 1 .. rx + 1``
        (columns); zero shift at index ``(ry + 1, rx + 1)``.

    Notes
    -----
    With ``N(s)`` the number of pixels valid in A at ``x`` and in B at ``x + s``,
    ``NCC(s) = [Σ ab - Σa Σb / N] / sqrt([Σ a² - (Σa)²/N] [Σ b² - (Σb)²/N])``, every sum taken
    over those pixels only (D. Padfield, "Masked object registration in the Fourier domain",
    IEEE Trans. Image Process. 21, 2706 (2012)). It is the formula of
    ``skimage.registration._masked_phase_cross_correlation.cross_correlate_masked``, written with
    batched real FFTs. A circular correlation of length ``P`` equals the linear one for shifts
    ``|s| <= P - h``, hence the FFT size.
    """
    n, h, w = win_a.shape
    ry, rx = (h - 2, w - 2) if max_shift is None else (int(max_shift[0]), int(max_shift[1]))
    ry = max(0, min(ry, h - 2))
    rx = max(0, min(rx, w - 2))
    py = sfft.next_fast_len(h + ry + 1, real=True)
    px = sfft.next_fast_len(w + rx + 1, real=True)
    ma = mask_a.astype(np.float32)
    mb = mask_b.astype(np.float32)
    # subtracting each window's valid mean keeps Σa² - (Σa)²/N well conditioned (float32 is
    # then plenty: the sums are over at most a few thousand pixels)
    a = np.asarray(win_a, dtype=np.float32)
    b = np.asarray(win_b, dtype=np.float32)
    na = np.maximum(ma.sum(axis=(1, 2), keepdims=True), 1.0)
    nb = np.maximum(mb.sum(axis=(1, 2), keepdims=True), 1.0)
    a = (a - (a * ma).sum(axis=(1, 2), keepdims=True) / na) * ma
    b = (b - (b * mb).sum(axis=(1, 2), keepdims=True) / nb) * mb
    shape = (py, px)
    buf = np.zeros((6, n, py, px), np.float32)  # zero-padded in place (no stack, no pad copy)
    for i, x in enumerate((a, a * a, ma, b, b * b, mb)):
        buf[i, :, :h, :w] = x
    fa, fa2, fma, fb, fb2, fmb = sfft.rfft2(buf)
    cfa, cfa2, cfma = np.conj(fa), np.conj(fa2), np.conj(fma)
    # shifts -ry-1..ry+1 and -rx-1..rx+1, wrapped
    iy = np.arange(-ry - 1, ry + 2) % py
    ix = np.arange(-rx - 1, rx + 2) % px
    inv = _irfft2_rows(
        np.stack([cfma * fmb, cfa * fmb, cfma * fb, cfa * fb, cfa2 * fmb, cfma * fb2]), shape, iy
    )[..., ix]
    n_ov, s_a, s_b, s_ab, s_a2, s_b2 = inv
    n_ov = np.round(n_ov)
    safe = np.maximum(n_ov, 1.0)
    num = s_ab - s_a * s_b / safe
    den_a = np.maximum(s_a2 - s_a * s_a / safe, 0.0)
    den_b = np.maximum(s_b2 - s_b * s_b / safe, 0.0)
    den = np.sqrt(den_a * den_b)
    # the overlap at zero shift is the largest one for a mask pair
    max_ov = n_ov[:, ry + 1, rx + 1][:, None, None]
    tiny = 1e-6 * np.maximum(den.reshape(n, -1).max(axis=1), 1e-30)[:, None, None]
    ok = (n_ov >= min_overlap_ratio * max_ov) & (den > tiny)
    out = np.zeros_like(num)
    np.divide(num, den, out=out, where=ok)
    return out


def _irfft2_rows(spec, shape, rows):
    """``irfft2(spec, s=shape)[..., rows, :]`` computing only those rows: the inverse along
    the rows' axis for every column, then the real inverse along the last axis of the rows kept
    (the shifts searched are a few of the map's rows)."""
    return sfft.irfft(sfft.ifft(spec, n=shape[0], axis=-2)[..., rows, :], n=shape[1], axis=-1)


def integral_images(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sum and squared-sum integral images ``(h+1, w+1)`` (float64) of an image, for
    :func:`full_ncc`."""
    img = np.ascontiguousarray(img)
    if img.dtype not in (np.uint8, np.float32, np.float64):
        img = img.astype(np.float64)
    s, sq = cv2.integral2(img, sdepth=cv2.CV_64F, sqdepth=cv2.CV_64F)
    return s, sq


def _gather_rects(iis, tops, lefts, y0, y1, x0, x1, kernels=None):
    """Sums over the rectangles ``[top + y0, top + y1) x [left + x0, left + x1)`` of each
    integral image of ``iis`` (of one shape), for every window ``k`` and every (y-range,
    x-range) pair: a list of ``(n, len(y0), len(x0))``. One flat gather of all the corners per
    image, then four slices (``kernels``: :mod:`drumpiv.piv._kernels`' loop, the same sums)."""
    if kernels is not None:
        idx = [np.ascontiguousarray(x, dtype=np.int64) for x in (tops, lefts, y0, y1, x0, x1)]
        return [kernels.rect_sums(np.ascontiguousarray(ii, dtype=np.float64), *idx) for ii in iis]
    ny, nx = len(y0), len(x0)
    ys = tops[:, None, None] + np.concatenate([y0, y1])[None, :, None]
    xs = lefts[:, None, None] + np.concatenate([x0, x1])[None, None, :]
    flat = ys * iis[0].shape[1] + xs
    out = []
    for ii in iis:
        g = ii.ravel().take(flat)
        out.append(g[:, ny:, nx:] - g[:, :ny, nx:] - g[:, ny:, :nx] + g[:, :ny, :nx])
    return out


def full_ncc(
    win_a: np.ndarray,
    win_b: np.ndarray,
    *,
    tops: np.ndarray,
    lefts: np.ndarray,
    integrals_a: tuple[np.ndarray, np.ndarray],
    integrals_b: tuple[np.ndarray, np.ndarray],
    max_shift: tuple[int, int],
    kernels=None,
) -> np.ndarray:
    """Normalised cross-correlation of stacked windows with no masked pixel.

    The same quantity as :func:`masked_ncc` with all-true masks (normalised over the pixels
    that overlap at each shift, no wrap-around), at about the cost of a plain FFT correlation:
    without a mask the overlap at a shift is a rectangle of each window, so ``Σa, Σa², Σb, Σb²``
    over it are four look-ups in the frames' integral images, and only ``Σab`` needs FFTs.

    Parameters
    ----------
    win_a, win_b : (n, h, w) arrays
        Windows of frames A and B, whose top-left corners in their frames are
        ``(tops[k], lefts[k])``.
    integrals_a, integrals_b : (sum, squared sum) integral images of the frames
        From :func:`integral_images`.
    max_shift : (int, int)
        As :func:`masked_ncc`.
    kernels : module, optional
        :mod:`drumpiv.piv._kernels` (as :func:`peak_subpixel`): the rectangle sums are its
        loop, the same numbers. None: numpy.

    Returns
    -------
    (n, 2 ry + 3, 2 rx + 3) float32 array
        Zero shift at ``(ry + 1, rx + 1)``, as :func:`masked_ncc`.
    """
    n, h, w = win_a.shape
    ry = max(0, min(int(max_shift[0]), h - 2))
    rx = max(0, min(int(max_shift[1]), w - 2))
    py = sfft.next_fast_len(h + ry + 1, real=True)
    px = sfft.next_fast_len(w + rx + 1, real=True)
    tops = np.asarray(tops, dtype=np.intp)
    lefts = np.asarray(lefts, dtype=np.intp)
    sy = np.arange(-ry - 1, ry + 2)
    sx = np.arange(-rx - 1, rx + 2)
    # overlap of A at shift s: rows [max(0, -s), h - max(0, s)); of B: the same plus s
    ya0, ya1 = np.maximum(0, -sy), h - np.maximum(0, sy)
    xa0, xa1 = np.maximum(0, -sx), w - np.maximum(0, sx)
    n_ov = ((ya1 - ya0)[:, None] * (xa1 - xa0)[None, :]).astype(np.float64)[None]
    ra = (ya0, ya1, xa0, xa1)
    rb = (ya0 + sy, ya1 + sy, xa0 + sx, xa1 + sx)
    s_a, s_a2 = _gather_rects(integrals_a, tops, lefts, *ra, kernels=kernels)
    s_b, s_b2 = _gather_rects(integrals_b, tops, lefts, *rb, kernels=kernels)
    # window means (the zero-shift overlap is the whole window) for a well-conditioned
    # float32 FFT
    mu_a = s_a[:, ry + 1, rx + 1] / (h * w)
    mu_b = s_b[:, ry + 1, rx + 1] / (h * w)
    buf = np.zeros((2 * n, py, px), np.float32)  # both frames, zero-padded in place
    np.subtract(
        np.asarray(win_a, dtype=np.float32), mu_a[:, None, None].astype(np.float32),
        out=buf[:n, :h, :w],
    )
    np.subtract(
        np.asarray(win_b, dtype=np.float32), mu_b[:, None, None].astype(np.float32),
        out=buf[n:, :h, :w],
    )
    fab = sfft.rfft2(buf)
    s_ab = _irfft2_rows(np.conj(fab[:n]) * fab[n:], (py, px), sy % py)[..., sx % px]
    var_a = np.maximum(s_a2 - s_a**2 / n_ov, 0.0)
    var_b = np.maximum(s_b2 - s_b**2 / n_ov, 0.0)
    # the covariance is blind to the constants removed before the FFT
    s_a -= n_ov * mu_a[:, None, None]
    s_b -= n_ov * mu_b[:, None, None]
    num = s_ab - s_a * s_b / n_ov
    den = np.sqrt(var_a * var_b)
    res = np.zeros(num.shape, np.float32)
    tiny = 1e-9 * np.maximum(den.reshape(n, -1).max(axis=1), 1e-30)[:, None, None]
    np.divide(num, den, out=res, where=den > tiny)
    return res


def peak_subpixel(
    corr: np.ndarray,
    centre: tuple[int, int],
    *,
    radius: tuple[int, int],
    method: str = "gaussian",
    s2n_width: int = 2,
    kernels=None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sub-pixel peak of stacked correlation maps, searched within ``radius`` of ``centre``.

    Parameters
    ----------
    corr : (n, H, W) array
        Correlation maps.
    centre : (int, int)
        Index of zero shift in the maps.
    radius : (int, int)
        Largest shift ``(|dy|, |dx|)`` searched; limiting it keeps a spurious peak at a map's
        edge (few overlapping pixels) from winning.
    method : {"gaussian", "parabolic", "centroid"}
        Three-point estimator per axis, as OpenPIV's. The Gaussian one needs positive values and
        falls back to the parabola where a neighbour is <= 0 (as OpenPIV does).
    s2n_width : int
        Half size of the square around the first peak excluded when looking for the second.
    kernels : module, optional
        :mod:`drumpiv.piv._kernels` (what ``drumpiv.piv.strip`` passes when its ``USE_NUMBA``
        is on): the peaks' search is its loop, the same numbers. None: numpy.

    Returns
    -------
    dy, dx : (n,) arrays
        Shift in pixels; NaN when the peak sits on the edge of the searched region (no valid
        three-point fit: the true peak is probably outside it).
    s2n : (n,) array
        Peak-to-second-peak ratio within the searched region (0 when the first peak is <= 0).
    """
    if method not in ("gaussian", "parabolic", "centroid"):
        raise ValueError(f"subpixel method must be gaussian, parabolic or centroid, got {method!r}")
    n, big_h, big_w = corr.shape
    cy, cx = centre
    ry = int(min(radius[0], cy - 1, big_h - 2 - cy))
    rx = int(min(radius[1], cx - 1, big_w - 2 - cx))
    sh, sw = 2 * ry + 1, 2 * rx + 1
    if kernels is not None:
        # one loop per map instead of ~20 whole-array calls (a copy of the region, a mask of
        # the square around the first peak, two reductions); comparisons only, so exact
        pi, pj, c0, cu, cd, cl, cr, c1 = kernels.peak_search(
            np.ascontiguousarray(corr), int(cy), int(cx), ry, rx, int(s2n_width)
        )
    else:
        sub = corr[:, cy - ry : cy + ry + 1, cx - rx : cx + rx + 1]
        flat = sub.reshape(n, -1)
        k = np.argmax(flat, axis=1)
        pi, pj = np.divmod(k, sw)
        idx = np.arange(n)
        c0 = flat[idx, k]
        # indices in the full map, so the neighbours exist even on the searched region's edge
        gi = pi + cy - ry
        gj = pj + cx - rx
        cu = corr[idx, gi - 1, gj]
        cd = corr[idx, gi + 1, gj]
        cl = corr[idx, gi, gj - 1]
        cr = corr[idx, gi, gj + 1]
        # second peak: outside a (2 width + 1)^2 square around the first one
        masked = sub.copy()
        yy = np.arange(sh)[None, :, None]
        xx = np.arange(sw)[None, None, :]
        near = (np.abs(yy - pi[:, None, None]) <= s2n_width) & (
            np.abs(xx - pj[:, None, None]) <= s2n_width
        )
        masked[near] = -np.inf
        c1 = masked.reshape(n, -1).max(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        if method == "centroid":
            sy = (cd - cu) / (cu + c0 + cd)
            sx = (cr - cl) / (cl + c0 + cr)
        else:
            py_ = (cu - cd) / (2 * cu - 4 * c0 + 2 * cd)
            px_ = (cl - cr) / (2 * cl - 4 * c0 + 2 * cr)
            if method == "gaussian":
                pos = (c0 > 0) & (cu > 0) & (cd > 0) & (cl > 0) & (cr > 0)
                lc = np.log(np.where(pos, c0, 1.0))
                lu, ld = np.log(np.where(pos, cu, 1.0)), np.log(np.where(pos, cd, 1.0))
                ll, lr = np.log(np.where(pos, cl, 1.0)), np.log(np.where(pos, cr, 1.0))
                gy = (lu - ld) / (2 * lu - 4 * lc + 2 * ld)
                gx = (ll - lr) / (2 * ll - 4 * lc + 2 * lr)
                sy = np.where(pos, gy, py_)
                sx = np.where(pos, gx, px_)
            else:
                sy, sx = py_, px_
    sy = np.where(np.isfinite(sy) & (np.abs(sy) <= 1.0), sy, 0.0)
    sx = np.where(np.isfinite(sx) & (np.abs(sx) <= 1.0), sx, 0.0)
    dy = (pi - ry) + sy
    dx = (pj - rx) + sx
    on_edge = (pi == 0) | (pi == sh - 1) | (pj == 0) | (pj == sw - 1)
    dy = np.where(on_edge, np.nan, dy)
    dx = np.where(on_edge, np.nan, dx)
    with np.errstate(divide="ignore", invalid="ignore"):
        s2n = np.where(c1 > 0, c0 / c1, np.inf)
    s2n = np.where(c0 > 0, s2n, 0.0)
    s2n = np.where(np.isfinite(s2n), s2n, 1e3)
    return dy, dx, s2n
