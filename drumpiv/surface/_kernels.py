"""Compiled (numba) kernels of :mod:`drumpiv.surface.detect`: the same numbers as its numpy path.

Imported by :mod:`drumpiv.surface.detect` on the first frame, not with it (numba takes ~0.3 s to
import); module-level functions, so that ``cache=True`` keeps their machine code between runs
(closures would be compiled again, ~9 s, in every process).

Every function here gives what the numpy code it replaces gives, to the bit:

* no fast-math: no fused multiply-add, no reassociation; every operation the numpy path does,
  in its order;
* a float32 array compared with a Python float is compared in float32 by numpy (NEP 50): the
  threshold comes in as ``np.float32``;
* column sums over the strip's rows (numpy's axis-0 reduction) add the rows in order;
* a 1-D sum (``np.add.reduce``) is numpy's pairwise sum (:func:`psum`);
* a median is the same order statistic (sorted here, partitioned there).

``tests/test_surface_identity.py`` holds both paths to a frozen copy of the detector.
"""

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def scan(img_s, bed_s, excl_s, ex, ey, cx, cy, r_in2, thr32, k):  # pragma: no cover
    """Per column: interior and bed-member flags (state bit 0, 1), first bed row ``top``
    (0 if none), and the empty-drum / bed sums of the local threshold."""
    n_rows, n_cols = img_s.shape
    state = np.zeros((n_rows, n_cols), np.uint8)
    top = np.zeros(n_cols, np.int64)
    ne = np.zeros(n_cols)
    nb = np.zeros(n_cols)
    se = np.zeros(n_cols, np.float32)
    sb = np.zeros(n_cols, np.float32)
    use_excl = excl_s.shape[0] > 0
    for j in range(n_cols):
        first = -1
        for i in range(n_rows):
            x = cx[i] + ex[j]  # (v n0) + (F0 + u t0), as the numpy path adds them
            y = cy[i] + ey[j]
            inner = x * x + y * y < r_in2
            if use_excl and not excl_s[i, j] <= 0.0:
                inner = False
            member = inner and bed_s[i, j] > np.float32(0.25)
            state[i, j] = np.uint8(inner) | (np.uint8(member) << np.uint8(1))
            if first < 0 and member and img_s[i, j] > thr32:
                first = i
        t = max(first, 0)
        top[j] = t
        acc_e = np.float32(0.0)
        cnt_e = 0
        for i in range(t):  # empty drum above the interface
            if state[i, j] & 1 and img_s[i, j] <= thr32:
                acc_e += img_s[i, j]
                cnt_e += 1
        acc_b = np.float32(0.0)
        cnt_b = 0
        if first >= 0:
            for i in range(t, min(t + k, n_rows)):  # the bed just below it
                if state[i, j] & 2 and img_s[i, j] > thr32:
                    acc_b += img_s[i, j]
                    cnt_b += 1
        ne[j], nb[j], se[j], sb[j] = cnt_e, cnt_b, acc_e, acc_b
    return state, top, ne, nb, se, sb

@numba.njit(cache=True, nogil=True)
def rescan(img_s, state, thr_u):  # pragma: no cover
    """First bed row per column under the per-column threshold, and whether the column
    has an interface point: bed there, the pixel above inside and not bed."""
    n_rows, n_cols = img_s.shape
    top = np.zeros(n_cols, np.int64)
    ok = np.zeros(n_cols, np.bool_)
    for j in range(n_cols):
        for i in range(n_rows):
            if state[i, j] & 2 and img_s[i, j] > thr_u[j]:
                top[j] = i
                ok[j] = i > 0 and (state[i - 1, j] & 1) != 0 and (state[i, j] & 1) != 0
                break
    return top, ok

@numba.njit(cache=True, nogil=True)
def otsu_hist(values, lo32, scale32, n_bins):  # pragma: no cover
    """:func:`_otsu`'s histogram: ``(values - lo) * scale`` in float32, truncated, clipped
    to the last bin, as the numpy path computes the bins. Four interleaved histograms, so
    that consecutive values in one bin do not wait on each other's increment."""
    h4 = np.zeros((4, n_bins), np.int64)
    for i in range(values.shape[0]):
        b = int((values[i] - lo32) * scale32)
        h4[i & 3, min(b, n_bins - 1)] += 1
    return h4[0] + h4[1] + h4[2] + h4[3]

@numba.njit(cache=True, nogil=True)
def otsu(values, lo, hi, n_bins):  # pragma: no cover
    """:func:`_otsu` (histogram and :func:`_otsu_from_hist`, the same operations)."""
    hist = otsu_hist(values, np.float32(lo), np.float32(n_bins / (hi - lo)), n_bins)
    w0 = np.empty(n_bins)
    m0 = np.empty(n_bins)
    acc_w = 0.0
    acc_m = 0.0
    for i in range(n_bins):  # cumulative sums, in order, as np.cumsum
        h = float(hist[i])
        acc_w += h
        acc_m += h * (lo + (i + 0.5) * (hi - lo) / n_bins)
        w0[i] = acc_w
        m0[i] = acc_m
    best, k = -1.0, 0
    for i in range(n_bins - 1):
        w1 = w0[n_bins - 1] - w0[i]
        mu0 = m0[i] / max(w0[i], 1e-12)
        mu1 = (m0[n_bins - 1] - m0[i]) / max(w1, 1e-12)
        d = mu0 - mu1
        between = w0[i] * w1 * (d * d)
        if between > best:  # the first maximum, as np.argmax
            best, k = between, i
    return lo + (k + 1) * (hi - lo) / n_bins

@numba.njit(cache=True, nogil=True)
def agreement(X, Y, n0, n1, c, inside, thr32):  # pragma: no cover
    """Pixels where "below the line" (``X n0 + Y n1 < -c``) and "bed" (``inside > thr``)
    agree."""
    k = 0
    for i in range(X.shape[0]):
        if (X[i] * n0 + Y[i] * n1 < -c) == (inside[i] > thr32):
            k += 1
    return k



@numba.njit(cache=True, nogil=True, inline="always")
def block(a, lo, n):  # pragma: no cover
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    m = n - n % 8
    i = 8
    while i < m:
        j = lo + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res

@numba.njit(cache=True, nogil=True)
def psum(a):  # pragma: no cover
    """numpy's pairwise sum; its recursion (halves, multiples of 8) on an explicit stack."""
    n = a.shape[0]
    if n <= 128:
        return block(a, 0, n)
    s_lo = np.empty(64, np.int64)
    s_n = np.empty(64, np.int64)
    s_st = np.empty(64, np.int64)
    vals = np.empty(64)
    top, nv = 0, 0
    s_lo[0], s_n[0], s_st[0] = 0, n, 0
    while top >= 0:
        lo, m, st = s_lo[top], s_n[top], s_st[top]
        if m <= 128:
            vals[nv] = block(a, lo, m)
            nv += 1
            top -= 1
            continue
        n2 = m // 2
        n2 -= n2 % 8
        if st == 0:  # the left half first
            s_st[top] = 1
            top += 1
            s_lo[top], s_n[top], s_st[top] = lo, n2, 0
        elif st == 1:  # then the right half
            s_st[top] = 2
            top += 1
            s_lo[top], s_n[top], s_st[top] = lo + n2, m - n2, 0
        else:  # left + right
            vals[nv - 2] = vals[nv - 2] + vals[nv - 1]
            nv -= 1
            top -= 1
    return vals[0]

@numba.njit(cache=True, nogil=True)
def ls_line(x, y, w, weighted):  # pragma: no cover
    """:func:`_ls_line`: ``(ok, a, b)``."""
    if not weighted:
        sw = float(len(x))
        if sw <= 0:
            return False, 0.0, 0.0
        xm, ym = psum(x) / sw, psum(y) / sw
        dx = x - xm
        sxx = psum(dx * dx)
        if sxx <= 0:
            return False, 0.0, 0.0
        b = psum(dx * (y - ym)) / sxx
        return True, ym - b * xm, b
    sw = psum(w)
    if sw <= 0:
        return False, 0.0, 0.0
    xm, ym = psum(w * x) / sw, psum(w * y) / sw
    dx = x - xm
    wdx = w * dx
    sxx = psum(wdx * dx)
    if sxx <= 0:
        return False, 0.0, 0.0
    b = psum(wdx * (y - ym)) / sxx
    return True, ym - b * xm, b

@numba.njit(cache=True, nogil=True)
def median(a):  # pragma: no cover
    return np.sort(a)[len(a) // 2]

@numba.njit(cache=True, nogil=True)
def tukey(r, c_tukey):  # pragma: no cover
    """:func:`_tukey`."""
    med = median(r)
    d = r - med
    scale = max(1.4826 * median(np.abs(d)), 0.3)
    u = d / (c_tukey * scale)
    w = np.zeros_like(u)
    for i in range(len(u)):
        uu = u[i] * u[i]
        if uu < 1:
            t = 1 - uu
            w[i] = t * t
    return w

@numba.njit(cache=True, nogil=True)
def robust_line(x, y, n_iter, c_tukey):  # pragma: no cover
    """:func:`_robust_line`: ``(ok, a, b, w)``."""
    w = np.ones_like(x)
    ok, a, b = ls_line(x, y, w, False)
    if not ok:
        return False, 0.0, 0.0, w
    for _ in range(n_iter):
        w = tukey(y - (a + b * x), c_tukey)
        ok, a, b = ls_line(x, y, w, True)
        if not ok:
            return False, 0.0, 0.0, w
    return True, a, b, w

@numba.njit(cache=True, nogil=True)
def upper_line(x, y, w, keep, a, b, n_iter):  # pragma: no cover
    """:func:`_upper_line`."""
    use = w > 0
    n_use = np.count_nonzero(use)
    if n_use < 6:
        return a, b
    for _ in range(n_iter):
        r = y - (a + b * x)
        ru = r[use]
        k = min(int(keep * len(ru)), len(ru) - 1)
        cut = np.sort(ru)[k]
        ok, a2, b2 = ls_line(x, y, (use & (r <= cut)).astype(np.float64), True)
        if not ok:
            break
        a, b = a2, b2
    return a, b



@numba.njit(cache=True, nogil=True)
def keep_regions(labels, n_lab, min_area):  # pragma: no cover
    """The bed regions of at least ``min(min_area, largest area)`` pixels, as a bool mask."""
    h, w = labels.shape
    area = np.zeros(n_lab, np.int64)
    for i in range(h):
        for j in range(w):
            area[labels[i, j]] += 1
    area[0] = 0
    keep = area >= min(min_area, area.max())
    out = np.empty((h, w), np.bool_)
    for i in range(h):
        for j in range(w):
            out[i, j] = keep[labels[i, j]]
    return out


@numba.njit(cache=True, nogil=True)
def first_points(bed, cols, top_w, bottom_w, excl):  # pragma: no cover
    """The top-most bed pixel of each working column that is free: below the column's first
    interior row + 1, above its last, and (with a mask) not under an excluded pixel."""
    n = cols.shape[0]
    out_c = np.empty(n, np.int64)
    out_t = np.empty(n, np.int64)
    use_excl = excl.shape[0] > 0
    m = 0
    for q in range(n):
        j = cols[q]
        top = -1
        for i in range(bed.shape[0]):
            if bed[i, j]:
                top = i
                break
        if top < 0 or not (top > top_w[j] + 1 and top < bottom_w[j]):
            continue
        if use_excl and excl[max(top - 1, 0), j]:
            continue
        out_c[m] = j
        out_t[m] = top
        m += 1
    return out_c[:m], out_t[:m]


@numba.njit(cache=True, nogil=True)
def top_peaks(img_s, state, top, k):  # pragma: no cover
    """Per column, the highest level of the bed-member pixels (state bit 1) in rows ``top`` to
    ``top + k - 1`` (cut at the strip's foot), ``-inf`` where there is none: the k x 1
    dilation anchored at its top of the member pixels (``-inf`` elsewhere), read at ``top``
    (a maximum: exact in any order)."""
    n_rows, n_cols = img_s.shape
    peak = np.empty(n_cols, np.float32)
    for j in range(n_cols):
        best = np.float32(-np.inf)
        for i in range(top[j], min(top[j] + k, n_rows)):
            if state[i, j] & 2 and img_s[i, j] > best:
                best = img_s[i, j]
        peak[j] = best
    return peak


@numba.njit(cache=True, nogil=True)
def crossings(img_s, top, ok, thr_u, u, v0, step_v):  # pragma: no cover
    """The interface points ``(u, v)`` of the columns with one (``ok``): where the level
    crosses the column's threshold between the first bed row ``top`` and the row above, in
    the float32 steps of detect._crossing (the fraction) and its float64 ones (the height)."""
    n = 0
    for j in range(ok.shape[0]):
        if ok[j]:
            n += 1
    out_u = np.empty(n)
    out_v = np.empty(n)
    eps = np.float32(1e-9)  # np.maximum(x, 1e-9) on float32: the bound in float32
    q = 0
    for j in range(ok.shape[0]):
        if not ok[j]:
            continue
        t = top[j]
        above, at = img_s[t - 1, j], img_s[t, j]
        step = at - above
        den = eps if step < eps else step  # np.maximum (a NaN stays)
        frac = (at - thr_u[j]) / den
        if frac < np.float32(0.0):  # np.clip(frac, 0, 1)
            frac = np.float32(0.0)
        elif frac > np.float32(1.0):
            frac = np.float32(1.0)
        out_u[q] = u[j]
        out_v[q] = v0 - step_v * (np.float64(t) - np.float64(frac))
        q += 1
    return out_u, out_v


@numba.njit(cache=True, nogil=True)
def cubic_tukey(p, x, y, c_tukey):  # pragma: no cover
    """One reweighting of detect._roughness: the residuals ``y - _polyval3(p, x)`` (its Horner
    steps, in its order: no fused multiply-add without fastmath), their Tukey weights
    (:func:`tukey`) and how many are nonzero: ``(r, w, n_nonzero)``."""
    n = x.shape[0]
    r = np.empty(n)
    p0, p1, p2, p3 = p[0], p[1], p[2], p[3]
    for i in range(n):
        t = p0 * x[i] + p1
        t = t * x[i]
        t = t + p2
        t = t * x[i]
        t = t + p3
        r[i] = y[i] - t
    w = tukey(r, c_tukey)
    m = 0
    for i in range(n):
        if w[i] != 0:
            m += 1
    return r, w, m


@numba.njit(cache=True, nogil=True)
def rough_tail(r, w, upper, envelope):  # pragma: no cover
    """The end of detect._roughness on the kept residuals ``r[w > 0]``: ``(ok, rms, offset)``,
    the rms about their mean (:func:`psum`'s sums, as np.add.reduce) and the envelope offset
    (the partitions' order statistics: the same values); not ok with a NaN (np.partition's
    NaN order is numpy's to keep)."""
    rk = r[w > 0]
    n = rk.shape[0]
    for i in range(n):
        if np.isnan(rk[i]):
            return False, 0.0, 0.0
    d = rk - psum(rk) / n
    rms = np.sqrt(psum(d * d) / n)
    k_up = min(int(upper * n), n - 1)
    top = rk[rk <= np.partition(rk, k_up)[k_up]]
    k_env = int(envelope * (n - 1))
    return True, rms, np.partition(rk, k_env)[k_env] - psum(top) / top.shape[0]
