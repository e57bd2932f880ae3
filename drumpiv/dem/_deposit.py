"""Random sequential placement of grains in layers from the bottom of the drum (numba).

Used by the ``"layers"`` filling of :func:`drumpiv.dem.solver.fill_drum`: instead of raining
loose batches from a lattice of circumscribed circles (0.165 grains per r̄², when a settled
bed of η = 0.9 crosses holds 0.586), every grain is placed at once, without overlap of its
true shape (two capsules), in horizontal layers from the wall up; the deposit then has only a
short fall to make. The random numbers come from the caller (numpy's Generator), so the
placement is a pure function of the seed.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["place_in_layers"]


@njit(cache=True, inline="always")
def _seg_point_d2(px, py, qx, qy, ux, uy, a):  # pragma: no cover - compiled
    """Squared distance from point p to the segment q + t u, |t| <= a (u a unit vector)."""
    t = (px - qx) * ux + (py - qy) * uy
    if t < -a:
        t = -a
    elif t > a:
        t = a
    dx = px - (qx + t * ux)
    dy = py - (qy + t * uy)
    return dx * dx + dy * dy


@njit(cache=True, inline="always")
def _seg_seg_d2(xi, yi, uix, uiy, ai, xj, yj, ujx, ujy, aj):  # pragma: no cover - compiled
    """Squared distance between two segments centred at i and j (0 when they cross)."""
    # they cross if each one's end points lie on both sides of the other's line
    pix = xi + ai * uix - xj
    piy = yi + ai * uiy - yj
    mix = xi - ai * uix - xj
    miy = yi - ai * uiy - yj
    s1 = ujx * piy - ujy * pix
    s2 = ujx * miy - ujy * mix
    pjx = xj + aj * ujx - xi
    pjy = yj + aj * ujy - yi
    mjx = xj - aj * ujx - xi
    mjy = yj - aj * ujy - yi
    s3 = uix * pjy - uiy * pjx
    s4 = uix * mjy - uiy * mjx
    if s1 * s2 < 0.0 and s3 * s4 < 0.0:
        return 0.0
    d = _seg_point_d2(xi + ai * uix, yi + ai * uiy, xj, yj, ujx, ujy, aj)
    d = min(d, _seg_point_d2(xi - ai * uix, yi - ai * uiy, xj, yj, ujx, ujy, aj))
    d = min(d, _seg_point_d2(xj + aj * ujx, yj + aj * ujy, xi, yi, uix, uiy, ai))
    d = min(d, _seg_point_d2(xj - aj * ujx, yj - aj * ujy, xi, yi, uix, uiy, ai))
    return d


@njit(cache=True)
def _overlaps(x, y, th, r, r0, a, n_arms, px, py, pth, pr, pr0, pa, head, nxt, box_min,
              cell, gap):  # pragma: no cover - compiled
    """True if the grain (x, y, th) would overlap a placed one (shapes grown by ``gap``)."""
    nc = head.shape[0]
    ci = int((x - box_min) / cell)
    cj = int((y - box_min) / cell)
    for di in range(-1, 2):
        for dj in range(-1, 2):
            ii = ci + di
            jj = cj + dj
            if ii < 0 or jj < 0 or ii >= nc or jj >= nc:
                continue
            k = head[ii, jj]
            while k >= 0:
                dx = x - px[k]
                dy = y - py[k]
                d2 = dx * dx + dy * dy
                reach = (r + pr[k]) * gap
                if d2 < reach * reach:
                    if n_arms == 1:
                        return True
                    rc = (r0 + pr0[k]) * gap
                    for s in range(2):
                        t1 = th + 0.5 * math.pi * s
                        for q in range(2):
                            t2 = pth[k] + 0.5 * math.pi * q
                            if _seg_seg_d2(x, y, math.cos(t1), math.sin(t1), a, px[k], py[k],
                                           math.cos(t2), math.sin(t2), pa[k]) < rc * rc:
                                return True
                k = nxt[k]
    return False


@njit(cache=True)
def _place(R, rad, r0, a, th, n_arms, layer_h, max_fail, gap, u, start, px, py, head, nxt,
           box_min, cell, state):  # pragma: no cover - compiled
    """Place grains ``state[0]..`` with the uniforms ``u[start:]``; ``state`` = [next grain,
    consumed uniforms, layer floor index, failures in a row]. Stops when the grains or the
    uniforms run out."""
    n = rad.shape[0]
    k = start
    nu = u.shape[0]
    nc = head.shape[0]
    while state[0] < n and k + 1 < nu:
        i = state[0]
        y_floor = -R + state[2] * 0.5 * layer_h
        if y_floor > R:
            break
        # x within the widest chord of the band, so a band holds a fair share of tries
        y_near = 0.0 if y_floor < 0.0 < y_floor + layer_h else min(abs(y_floor),
                                                                  abs(y_floor + layer_h))
        half_w = math.sqrt(max(R * R - y_near * y_near, 0.0))
        x = (2.0 * u[k] - 1.0) * half_w
        y = y_floor + u[k + 1] * layer_h
        k += 2
        if x * x + y * y >= (R - gap * rad[i]) ** 2 or _overlaps(
                x, y, th[i], rad[i], r0[i], a[i], n_arms, px, py, th, rad, r0, a, head, nxt,
                box_min, cell, gap):
            # outside the drum counts as a failure too: a band above the top has no room
            state[3] += 1
            if state[3] >= max_fail:  # this layer is full: the next, half a layer up
                state[2] += 1
                state[3] = 0
            continue
        px[i] = x
        py[i] = y
        ci = int((x - box_min) / cell)
        cj = int((y - box_min) / cell)
        if 0 <= ci < nc and 0 <= cj < nc:
            nxt[i] = head[ci, cj]
            head[ci, cj] = i
        state[0] += 1
        state[3] = 0
    state[1] = k
    return k


def place_in_layers(R_m, radius_m, angle_rad, eta, rng, *, layer_h_m=None, max_fail=400,
                    gap=1.02, existing=None):
    """Place grains without overlap, layer by layer from the bottom of a drum of radius ``R_m``.

    Parameters
    ----------
    R_m : float
        Drum radius (m); the drum's centre is the origin, Y up.
    radius_m, angle_rad : arrays
        Circumscribed radii (m) and orientations (rad) of the grains, placed in this order.
    eta : float
        Concavity: 0 for disks, else crosses of two capsules (arm half-thickness
        ``(1 - eta) r``, core half-length ``eta r``).
    rng : numpy.random.Generator
        Source of the positions (so the placement follows the run's seed).
    layer_h_m : float, optional
        Height of the band a grain is tried in (default two of the largest radii); the band
        moves up by half its height after ``max_fail`` failed tries in a row.
    gap : float
        The shapes are grown by this factor in the overlap test, so no contact starts
        overlapped.

    existing : tuple of arrays, optional
        ``(x_m, y_m, radius_m, angle_rad)`` of grains already in the drum, to keep clear of.

    Returns
    -------
    x_m, y_m : arrays
        Centres; a grain that found no room below the top of the drum is NaN.
    """
    n_old = 0
    if existing is not None:
        ex, ey, er, eth = (np.asarray(v, dtype=float) for v in existing)
        n_old = ex.size
        radius_m = np.concatenate([er, np.asarray(radius_m, dtype=float)])
        angle_rad = np.concatenate([eth, np.asarray(angle_rad, dtype=float)])
    radius_m = np.asarray(radius_m, dtype=float)
    n = radius_m.size
    th = np.asarray(angle_rad, dtype=float)
    r0 = (1.0 - eta) * radius_m
    a = eta * radius_m
    n_arms = 1 if eta == 0.0 else 2
    r_max = float(radius_m.max())
    h = 2.0 * r_max if layer_h_m is None else float(layer_h_m)
    cell = 2.0 * r_max * gap
    box_min = -R_m - cell
    nc = int(math.ceil(2.0 * (R_m + cell) / cell)) + 1
    head = np.full((nc, nc), -1, np.int64)
    nxt = np.full(n, -1, np.int64)
    px = np.full(n, np.nan)
    py = np.full(n, np.nan)
    state = np.zeros(4, np.int64)
    if n_old:
        px[:n_old] = ex
        py[:n_old] = ey
        ci = ((ex - box_min) / cell).astype(np.int64)
        cj = ((ey - box_min) / cell).astype(np.int64)
        for i in range(n_old):  # into the grid (the same linked lists as a placed grain's)
            nxt[i] = head[ci[i], cj[i]]
            head[ci[i], cj[i]] = i
        state[0] = n_old
    while state[0] < n and -R_m + state[2] * 0.5 * h <= R_m:
        u = rng.random(2 * max(1024, 50 * (n - int(state[0]))))
        _place(R_m, radius_m, r0, a, th, n_arms, h, max_fail, gap, u, 0, px, py, head, nxt,
               box_min, cell, state)
    return px[n_old:], py[n_old:]
