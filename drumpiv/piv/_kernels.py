"""Compiled (numba) kernels of :mod:`drumpiv.piv.strip`'s validation: the numpy path's numbers.

The grids these loops run on are small (a strip's pass is ~10 x 3 or ~25 x 2 nodes): there the
numpy path's cost is its ~200 whole-array calls per pass, not their arithmetic, so the
outlier test, the outlier replacement and the centroid-to-node extrapolation of the predictor
are loops here, and so are the centroids of the windows the mask cuts (a sum over each such
window's pixels, where numpy pays a strided view and two reductions per pass). Imported by
:mod:`drumpiv.piv.strip` on first use, not with it (numba takes ~0.3 s to import);
module-level functions, so that ``cache=True`` keeps their machine code between runs.

Every function gives what the numpy code it replaces gives, to the bit:

* no fast-math: no fused multiply-add, no reassociation (so no dependence on the CPU's SIMD);
  every operation of the numpy path, in its order;
* a median is the same order statistic of the same finite values (sorted here and there);
* a 1-D mean is numpy's pairwise sum (:func:`psum`) over the length;
* the local mean of :func:`replace_localmean` adds each 3x3 neighbourhood row by row, each row
  left to right, as numpy's two-axis reduction of the strided windows does.

``tests/test_piv_identity.py`` holds both paths to a frozen copy of the PIV.
"""

import numba
import numpy as np

# numpy's pairwise sum, to the bit: the surface detector's kernel (one copy of that recursion)
from drumpiv.surface._kernels import psum


@numba.njit(cache=True, nogil=True, inline="always")
def _median_sorted(buf, n):  # pragma: no cover
    """``_nanmedian_last`` of the ``n`` finite values in ``buf[:n]`` (sorted in place)."""
    if n == 0:
        return np.nan
    buf[:n].sort()
    return 0.5 * (buf[(n - 1) // 2] + buf[n // 2])


@numba.njit(cache=True, nogil=True)
def _polish(f):  # pragma: no cover
    """:func:`drumpiv.piv.strip._detrend_rows` of one field: minus its row medians, then minus
    the column medians of that (a missing median counts as 0)."""
    ny, nx = f.shape
    r = np.empty_like(f)
    buf = np.empty(max(ny, nx))
    for i in range(ny):
        n = 0
        for j in range(nx):
            if np.isfinite(f[i, j]):
                buf[n] = f[i, j]
                n += 1
        med = _median_sorted(buf, n)
        if not np.isfinite(med):
            med = 0.0
        for j in range(nx):
            r[i, j] = f[i, j] - med
    for j in range(nx):
        n = 0
        for i in range(ny):
            if np.isfinite(r[i, j]):
                buf[n] = r[i, j]
                n += 1
        med = _median_sorted(buf, n)
        if not np.isfinite(med):
            med = 0.0
        for i in range(ny):
            r[i, j] = r[i, j] - med
    return r


@numba.njit(cache=True, nogil=True)
def _median_test(uu, vv, epsilon, threshold, size):  # pragma: no cover
    """:func:`drumpiv.piv.strip.normalized_median_test` (True = outlier)."""
    ny, nx = uu.shape
    out = np.zeros((ny, nx), np.bool_)
    k = (2 * size + 1) ** 2 - 1
    nb = np.empty(k)
    dev = np.empty(k)
    for i in range(ny):
        for j in range(nx):
            if not (np.isfinite(uu[i, j]) and np.isfinite(vv[i, j])):
                continue
            r2 = 0.0
            for c in range(2):
                f = uu if c == 0 else vv
                n = 0
                for di in range(-size, size + 1):
                    ii = i + di
                    if ii < 0 or ii >= ny:
                        continue
                    for dj in range(-size, size + 1):
                        jj = j + dj
                        if (di == 0 and dj == 0) or jj < 0 or jj >= nx:
                            continue
                        x = f[ii, jj]
                        if np.isfinite(x):
                            nb[n] = x
                            n += 1
                um = _median_sorted(nb, n)
                for q in range(n):
                    dev[q] = abs(nb[q] - um)
                rm = _median_sorted(dev, n)
                t = (f[i, j] - um) / (rm + epsilon)
                r2 = r2 + t * t  # the u term, then the v term (numpy's sum over the stack)
            out[i, j] = np.sqrt(r2) > threshold
    return out


@numba.njit(cache=True, nogil=True)
def validate(u, v, s2n, in_bed, bound, s2n_threshold, epsilon, threshold, size,
             detrend):  # pragma: no cover
    """:func:`drumpiv.piv.strip._validate`: outlier flags among the measured vectors."""
    ny, nx = u.shape
    bad = np.zeros((ny, nx), np.bool_)
    uu = np.full((ny, nx), np.nan)
    vv = np.full((ny, nx), np.nan)
    n_ok = 0
    for i in range(ny):
        for j in range(nx):
            if not in_bed[i, j]:
                continue
            b = not (np.isfinite(u[i, j]) and np.isfinite(v[i, j]))
            b = b or s2n[i, j] < s2n_threshold
            b = b or abs(u[i, j]) > bound or abs(v[i, j]) > bound
            bad[i, j] = b
            if not b:
                uu[i, j] = u[i, j]
                vv[i, j] = v[i, j]
                n_ok += 1
    if detrend and n_ok > 0:
        uu = _polish(uu)
        vv = _polish(vv)
    n_fin = 0
    for i in range(ny):
        for j in range(nx):
            if np.isfinite(uu[i, j]):
                n_fin += 1
    if n_fin >= 3:
        out = _median_test(uu, vv, epsilon, threshold, size)
        for i in range(ny):
            for j in range(nx):
                if in_bed[i, j] and out[i, j]:
                    bad[i, j] = True
    return bad


@numba.njit(cache=True, nogil=True)
def replace_localmean(f, flags, max_iter, tol):  # pragma: no cover
    """:func:`drumpiv.piv.strip._replace_localmean` of the stacked components ``f`` (c, ny, nx),
    float64: flagged values set to NaN, then each NaN replaced by the mean of its finite 3x3
    neighbours, every component on its own stopping test."""
    nc, ny, nx = f.shape
    out = f.copy()
    for c in range(nc):
        for i in range(ny):
            for j in range(nx):
                if flags[i, j]:
                    out[c, i, j] = np.nan
    for c in range(nc):
        g = out[c]
        n_nan = 0
        for i in range(ny):
            for j in range(nx):
                if np.isnan(g[i, j]):
                    n_nan += 1
        if n_nan == 0:
            continue
        ni = np.empty(n_nan, np.int64)
        nj = np.empty(n_nan, np.int64)
        q = 0
        for i in range(ny):  # row-major, as numpy's boolean indexing
            for j in range(nx):
                if np.isnan(g[i, j]):
                    ni[q], nj[q] = i, j
                    q += 1
        old = np.zeros(n_nan)
        new = np.empty(n_nan)
        d2 = np.empty(n_nan)
        for _ in range(max_iter):
            # every new value from the sweep's starting values (numpy computes them at once)
            for q in range(n_nan):
                i, j = ni[q], nj[q]
                total = 0.0
                cnt = 0
                for di in range(-1, 2):
                    ii = i + di
                    row = 0.0
                    for dj in range(-1, 2):
                        jj = j + dj
                        x = 0.0  # numpy's zero for a NaN or padded neighbour
                        if 0 <= ii < ny and 0 <= jj < nx and not np.isnan(g[ii, jj]):
                            x = g[ii, jj]
                            cnt += 1
                        row = x if dj == -1 else row + x
                    total = row if di == -1 else total + row
                new[q] = total / cnt if cnt > 0 else np.nan
            for q in range(n_nan):
                g[ni[q], nj[q]] = new[q]
                d = new[q] - old[q]
                d2[q] = d * d
            if psum(d2) / n_nan < tol:
                break
            old[:] = new
    return out


@numba.njit(cache=True, nogil=True)
def to_nodes(f, ycen, xcen, yc, xc, ok):  # pragma: no cover
    """:func:`drumpiv.piv.strip._to_nodes`: values at the windows' centroids extrapolated to
    their nodes from the neighbour on the centroid's side; rows first, then columns, each
    direction from the values the one before left."""
    ny, nx = f.shape
    out = f.copy()
    prev = np.empty_like(f)
    for axis in range(2):
        for sgn in (1, -1):
            prev[:, :] = out
            for i in range(ny):
                for j in range(nx):
                    if not ok[i, j]:
                        continue
                    if axis == 0:
                        cen, off = ycen[i, j], yc[i] - ycen[i, j]
                        pi, pj = i + sgn, j
                        if pi < 0 or pi >= ny:
                            continue
                        nbc = ycen[pi, pj]
                    else:
                        cen, off = xcen[i, j], xc[j] - xcen[i, j]
                        pi, pj = i, j + sgn
                        if pj < 0 or pj >= nx:
                            continue
                        nbc = xcen[pi, pj]
                    if not (-sgn * off > 0.25) or not ok[pi, pj] or not abs(nbc - cen) > 0.5:
                        continue
                    g = (prev[pi, pj] - prev[i, j]) / (nbc - cen)
                    out[i, j] = prev[i, j] + g * off
    return out


@numba.njit(cache=True, nogil=True)
def centroids(mask, cnt, tops, lefts, h, w):  # pragma: no cover
    """:func:`drumpiv.piv.strip._centroids`: the centroid ``(y, x)`` of each window's valid
    pixels (its centre when wholly valid, 0 when empty), from exact integer sums."""
    nr, nc = cnt.shape
    ycen = np.empty((nr, nc))
    xcen = np.empty((nr, nc))
    for r in range(nr):
        t = tops[r]
        for c in range(nc):
            lft = lefts[c]
            n = cnt[r, c]
            if n == 0:
                ycen[r, c] = 0.0
                xcen[r, c] = 0.0
            elif n == h * w:
                ycen[r, c] = t + (h - 1) / 2.0
                xcen[r, c] = lft + (w - 1) / 2.0
            else:
                sy = np.int64(0)
                sx = np.int64(0)
                for i in range(h):
                    for j in range(w):
                        m = np.int64(mask[t + i, lft + j])  # 0/1: the numpy path's sums
                        sy += i * m
                        sx += j * m
                ycen[r, c] = (t * n + sy) / n
                xcen[r, c] = (lft * n + sx) / n
    return ycen, xcen


@numba.njit(cache=True, nogil=True)
def peak_search(corr, cy, cx, ry, rx, s2n_width):  # pragma: no cover
    """The discrete part of :func:`drumpiv.piv._correlation.peak_subpixel` for maps ``(n, H,
    W)``: per map, the first maximum ``(pi, pj)`` of the region ``cy - ry .. cy + ry`` x
    ``cx - rx .. cx + rx`` (a NaN counts as the maximum, as ``np.argmax``), its value and its
    four neighbours in the full map, and the largest value of the region outside the square of
    half size ``s2n_width`` around it (-inf if none; NaN if a NaN is there, as ``np.max``)."""
    n = corr.shape[0]
    sh, sw = 2 * ry + 1, 2 * rx + 1
    pi = np.empty(n, np.int64)
    pj = np.empty(n, np.int64)
    c0 = np.empty(n, corr.dtype)
    cu = np.empty(n, corr.dtype)
    cd = np.empty(n, corr.dtype)
    cl = np.empty(n, corr.dtype)
    cr = np.empty(n, corr.dtype)
    c1 = np.empty(n, corr.dtype)
    for q in range(n):
        y0, x0 = cy - ry, cx - rx
        best = corr[q, y0, x0]
        bi, bj = 0, 0
        if not np.isnan(best):
            for i in range(sh):
                for j in range(sw):
                    x = corr[q, y0 + i, x0 + j]
                    if np.isnan(x):
                        best, bi, bj = x, i, j
                        break
                    if x > best:
                        best, bi, bj = x, i, j
                if np.isnan(best):
                    break
        pi[q], pj[q], c0[q] = bi, bj, best
        gi, gj = bi + y0, bj + x0
        cu[q] = corr[q, gi - 1, gj]
        cd[q] = corr[q, gi + 1, gj]
        cl[q] = corr[q, gi, gj - 1]
        cr[q] = corr[q, gi, gj + 1]
        second = -np.inf
        for i in range(sh):
            for j in range(sw):
                if abs(i - bi) <= s2n_width and abs(j - bj) <= s2n_width:
                    continue
                x = corr[q, y0 + i, x0 + j]
                if np.isnan(x):
                    second = x
                    break
                if x > second:
                    second = x
            if np.isnan(second):
                break
        c1[q] = second
    return pi, pj, c0, cu, cd, cl, cr, c1


@numba.njit(cache=True, nogil=True)
def rect_sums(ii, tops, lefts, y0, y1, x0, x1):  # pragma: no cover
    """:func:`drumpiv.piv._correlation._gather_rects` for one integral image: the sums over
    ``[top + y0, top + y1) x [left + x0, left + x1)``, ``(n, len(y0), len(x0))``, from the four
    corners in numpy's order, ``((c11 - c01) - c10) + c00``."""
    n, ny, nx = tops.shape[0], y0.shape[0], x0.shape[0]
    out = np.empty((n, ny, nx))
    for k in range(n):
        t, lft = tops[k], lefts[k]
        for i in range(ny):
            r0, r1 = t + y0[i], t + y1[i]
            for j in range(nx):
                c0, c1 = lft + x0[j], lft + x1[j]
                out[k, i, j] = ((ii[r1, c1] - ii[r0, c1]) - ii[r1, c0]) + ii[r0, c0]
    return out
