"""numba kernels of the 2D DEM: neighbour lists, contacts and forces, time integration.

Everything here works on flat arrays (structure of arrays) and runs on one core, in a fixed
order, so a run is bit-for-bit reproducible for a seed (no parallel force reduction).

Grains
    Disks (``n_arms == 1``) or crosses (``n_arms == 2``): arm ``k`` of grain ``i`` is the
    segment through the centre along ``angle_i + k π/2`` of half-length ``a_i``, swept by a
    disk of radius ``r0_i``. Its end points (the cap centres) are tip ``k`` (``+a``) and tip
    ``k + 2`` (``-a``).

Contacts between two arms (capsule–capsule)
    In 2D two non-crossing segments are closest at an end point of one of them. Every end
    point that projects inside the other segment gives one end-to-segment contact; so two
    parallel arms lying side by side get two contacts (the two ends of their overlap), as the
    paper does for line-to-line contacts, and an arm resting on another at an angle gets one.
    When no end point projects inside the other segment the contact is cap-to-cap (the
    nearest pair of end points).

Contact law
    Linear spring–dashpot in the normal direction, ``F_n = k_n δ − γ_n v_n`` with
    ``γ_n = 2 ζ sqrt(m_eff k_n)``, ``ζ = −ln e / sqrt(π² + ln² e)`` so that an isolated
    collision has restitution ``e``; ``m_eff`` is the effective mass along the normal at the
    contact point, ``1/m_eff = Σ (1/m + (r × n)²/I)``, so arm-tip impacts also get ``e``.
    Tangential spring ``k_t`` with history (Cundall–Strack) and dashpot ``γ_t``, capped by
    Coulomb ``|F_t| <= μ max(F_n, 0)`` (LAMMPS ``gran/hooke/history`` rule for the capped
    spring). In 2D the tangent is one direction ``t = (−n_y, n_x)``, so the history is one
    scalar per contact slot.

Contact slots (history kept per grain pair)
    Pair ``(i, j)``, ``i < j``: slot ``tip_i * n_arms + arm_j`` for a tip of ``i`` on an arm of
    ``j`` (cap-to-cap contacts use the slot of the tip of ``i``), and
    ``2 n_arms² + tip_j * n_arms + arm_i`` for a tip of ``j`` on an arm of ``i``. Disks use
    one slot. Grain–wall: one slot per tip. A slot not in contact at a step is reset to 0.

Integration
    Velocity Verlet (kick–drift–kick) for positions and for the scalar 2D rotation; the
    dashpots see the half-step velocities (as LAMMPS). The neighbour list (pairs whose
    circumscribed circles are closer than ``skin``) is rebuilt from a cell list when a grain
    could have moved more than ``skin / 2`` since the last build; the check is made before a
    step moves anything, so a failed rebuild (list too small) leaves the state untouched.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# OpenMP's wait policy is libgomp's own (spin a while, then sleep): a step of ~1 000 grains
# is 50-80 us with four parallel regions, and threads that sleep at once (PASSIVE, the
# setting here until 2026-12-25) wait for a wake-up at every one. Measured on this 2-core
# machine, idle, 1 015 disks on 2 threads: PASSIVE 3.3e6 particle-steps/s (slower than one
# thread, 1.2e7), libgomp's default 2.0e7, ACTIVE 1.7e7; 1 048 crosses 2.3e6 / 6.1e6 / 4.1e6.
# On a machine loaded by two other busy processes the default is the slower (disks 2.2e6
# against 6.3e6 PASSIVE, 1 thread 1.2e7), and ACTIVE far worse (7.6 ms/step at load 14): on a
# shared machine run on one thread, or set OMP_WAIT_POLICY=PASSIVE yourself (read when
# numba first starts its OpenMP pool). Long runs are made alone.

__all__ = [
    "damping_ratio",
    "build_pairs",
    "compute_forces",
    "advance",
    "STATUS_OK",
    "STATUS_PAIRS_FULL",
]

STATUS_OK = 0
STATUS_PAIRS_FULL = 1


def damping_ratio(restitution: float) -> float:
    """Damping ratio ζ of a linear spring–dashpot giving restitution ``e`` (0 < e <= 1)."""
    if restitution >= 1.0:
        return 0.0
    le = math.log(restitution)
    return -le / math.sqrt(math.pi**2 + le * le)


@njit(cache=True)
def build_pairs(
    x, y, rad, skin, box_min, cell_size, pair_i, pair_j, head, nxt, jbuf
):  # pragma: no cover - compiled
    """Pairs ``i < j`` whose circumscribed circles are within ``skin``, sorted by ``(i, j)``.

    Returns the number of pairs, or ``-1`` if ``pair_i`` is too small (nothing else changed
    in the caller's state).
    """
    n = x.shape[0]
    nc = head.shape[0]
    ncell = nc * nc
    flat = head.reshape(ncell)
    for c in range(ncell):
        flat[c] = -1
    # insert in reverse so each cell's list runs in increasing grain index
    for i in range(n - 1, -1, -1):
        cx = int((x[i] - box_min) / cell_size)
        cy = int((y[i] - box_min) / cell_size)
        cx = min(max(cx, 0), nc - 1)
        cy = min(max(cy, 0), nc - 1)
        c = cy * nc + cx
        nxt[i] = flat[c]
        flat[c] = i
    cap = pair_i.shape[0]
    npairs = 0
    for i in range(n):
        cx = int((x[i] - box_min) / cell_size)
        cy = int((y[i] - box_min) / cell_size)
        cx = min(max(cx, 0), nc - 1)
        cy = min(max(cy, 0), nc - 1)
        nb = 0
        for oy in range(-1, 2):
            yy = cy + oy
            if yy < 0 or yy >= nc:
                continue
            for ox in range(-1, 2):
                xx = cx + ox
                if xx < 0 or xx >= nc:
                    continue
                j = flat[yy * nc + xx]
                while j >= 0:
                    if j > i:
                        dx = x[j] - x[i]
                        dy = y[j] - y[i]
                        lim = rad[i] + rad[j] + skin
                        if dx * dx + dy * dy < lim * lim:
                            if nb < jbuf.shape[0]:
                                jbuf[nb] = j
                            nb += 1
                    j = nxt[j]
        if nb > jbuf.shape[0] or npairs + nb > cap:
            return -1
        # insertion sort: the list must be ordered to carry history across rebuilds
        for a in range(1, nb):
            v = jbuf[a]
            b = a - 1
            while b >= 0 and jbuf[b] > v:
                jbuf[b + 1] = jbuf[b]
                b -= 1
            jbuf[b + 1] = v
        for a in range(nb):
            pair_i[npairs] = i
            pair_j[npairs] = jbuf[a]
            npairs += 1
    return npairs


@njit(cache=True, inline="always")
def _apply_contact(
    i, j, cxp, cyp, nx, ny, delta, hist, p, slot, kn, kt, zeta, gt_ratio, mu, dt,
    x, y, vx, vy, w, inv_m, inv_I, fx, fy, tq, rec, M, ncont, acc,
):  # pragma: no cover - compiled
    """Force of one grain–grain contact on ``i`` (along +n, n from j to i) and ``j``.

    ``hist[p, slot]`` is the contact's tangential spring; it is updated in place.
    """
    rix = cxp - x[i]
    riy = cyp - y[i]
    rjx = cxp - x[j]
    rjy = cyp - y[j]
    # relative velocity of i with respect to j at the contact point
    vrx = (vx[i] - w[i] * riy) - (vx[j] - w[j] * rjy)
    vry = (vy[i] + w[i] * rix) - (vy[j] + w[j] * rjx)
    vn = vrx * nx + vry * ny
    tx = -ny
    ty = nx
    vt = vrx * tx + vry * ty
    cni = rix * ny - riy * nx
    cnj = rjx * ny - rjy * nx
    inv_meff = inv_m[i] + inv_I[i] * cni * cni + inv_m[j] + inv_I[j] * cnj * cnj
    # Spring-dashpot normal force and Coulomb-capped tangential spring; the wall contacts in
    # compute_forces repeat these lines (kept inline for speed): change both together.
    gn = 2.0 * zeta * math.sqrt(kn / inv_meff)
    fn = kn * delta - gn * vn
    gt = gt_ratio * gn
    s = hist[p, slot] + vt * dt
    ft = -kt * s - gt * vt
    fmax = mu * max(fn, 0.0)
    aft = abs(ft)
    if aft > fmax:
        if aft > 0.0:
            ratio = fmax / aft
            s = ratio * (s + gt * vt / kt) - gt * vt / kt
            ft = ft * ratio
        else:
            s = 0.0
    hist[p, slot] = s
    Fx = fn * nx + ft * tx
    Fy = fn * ny + ft * ty
    fx[i] += Fx
    fy[i] += Fy
    tq[i] += rix * Fy - riy * Fx
    fx[j] -= Fx
    fy[j] -= Fy
    tq[j] -= rjx * Fy - rjy * Fx
    if rec:
        M[i, 0] += Fx * rix
        M[i, 1] += Fx * riy
        M[i, 2] += Fy * rix
        M[i, 3] += Fy * riy
        M[j, 0] -= Fx * rjx
        M[j, 1] -= Fx * rjy
        M[j, 2] -= Fy * rjx
        M[j, 3] -= Fy * rjy
        ncont[i] += 1
        ncont[j] += 1
        acc[0] += 0.5 * kn * delta * delta + 0.5 * kt * s * s


@njit(cache=True, inline="always")
def _point_segment(px, py, qx, qy, ux, uy, a):
    """Parameter (clamped to ``[-a, a]``) of the point of segment ``q + t u`` nearest ``p``."""
    t = (px - qx) * ux + (py - qy) * uy
    inside = (t > -a) and (t < a)
    if t < -a:
        t = -a
    elif t > a:
        t = a
    return t, inside


@njit(cache=True, inline="always")
def _arm_pair_contacts(xi, yi, uix, uiy, ai, r0i, si, xj, yj, ujx, ujy, aj, r0j, sj, half,
                       cand):  # pragma: no cover - compiled
    """Contacts between arm ``si`` of grain i and arm ``sj`` of grain j, into ``cand``.

    Rows of ``cand``: contact point x, y; normal x, y (from j to i); overlap; slot;
    abscissa along arm i; kind (0 end-to-segment, 1 cap-to-cap). Returns the count.

    An end point projecting strictly inside the other arm gives an end-to-segment contact.
    An end point ``P`` of i clamped to the end ``Q`` of j gives a cap-to-cap contact only if
    ``Q`` is clamped back to ``P`` (the pair is then a true local minimum of the distance),
    so each cap-to-cap contact is counted once, and it turns continuously into an
    end-to-segment contact when one end starts projecting inside the other arm.
    """
    rc = r0i + r0j
    nc = 0
    for e in range(2):
        sg = 1.0 - 2.0 * e
        px = xi + sg * ai * uix
        py = yi + sg * ai * uiy
        t, inside = _point_segment(px, py, xj, yj, ujx, ujy, aj)
        if not inside:
            # clamped to the end f of arm j: keep it only if that end clamps back to P
            qx = xj + t * ujx
            qy = yj + t * ujy
            tb, inb = _point_segment(qx, qy, xi, yi, uix, uiy, ai)
            if inb or tb * sg <= 0.0 and ai > 0.0:
                continue
        qx = xj + t * ujx
        qy = yj + t * ujy
        ddx = px - qx
        ddy = py - qy
        dd2 = ddx * ddx + ddy * ddy
        if dd2 >= rc * rc:
            continue
        dd = math.sqrt(dd2)
        if dd > 0.0:
            nx = ddx / dd
            ny = ddy / dd
        else:
            nx = -ujy
            ny = ujx
        delta = rc - dd
        cand[nc, 0] = qx + nx * (r0j - 0.5 * delta)
        cand[nc, 1] = qy + ny * (r0j - 0.5 * delta)
        cand[nc, 2] = nx
        cand[nc, 3] = ny
        cand[nc, 4] = delta
        cand[nc, 5] = (si + 2 * e) * 2 + sj
        cand[nc, 6] = sg * ai
        cand[nc, 7] = 0.0 if inside else 1.0
        nc += 1
    for e in range(2):
        sg = 1.0 - 2.0 * e
        px = xj + sg * aj * ujx
        py = yj + sg * aj * ujy
        t, inside = _point_segment(px, py, xi, yi, uix, uiy, ai)
        if not inside:
            continue  # cap-to-cap pairs are counted from grain i's side
        qx = xi + t * uix
        qy = yi + t * uiy
        ddx = qx - px
        ddy = qy - py
        dd2 = ddx * ddx + ddy * ddy
        if dd2 >= rc * rc:
            continue
        dd = math.sqrt(dd2)
        if dd > 0.0:
            nx = ddx / dd
            ny = ddy / dd
        else:
            nx = -uiy
            ny = uix
        delta = rc - dd
        cand[nc, 0] = px + nx * (r0j - 0.5 * delta)
        cand[nc, 1] = py + ny * (r0j - 0.5 * delta)
        cand[nc, 2] = nx
        cand[nc, 3] = ny
        cand[nc, 4] = delta
        cand[nc, 5] = half + (sj + 2 * e) * 2 + si
        cand[nc, 6] = t
        cand[nc, 7] = 0.0
        nc += 1
    return nc


@njit(cache=True, error_model="numpy")
def _pair_forces_range(
    p0, p1, x, y, ct, st, vx, vy, w, rad, r0, a, inv_m, inv_I, n_arms,
    pair_i, pair_j, hist, kn, kt, zeta, gt_ratio, mu_gg, dt,
    fx, fy, tq, rec, M, ncont, acc, cand,
):  # pragma: no cover - compiled
    """Grain–grain forces of the pairs ``p0 <= p < p1``, added in order into ``fx, fy, tq``.

    ``fx, fy, tq`` (and ``M, ncont, acc`` when ``rec``) are the caller's accumulators: the
    whole arrays in one chunk, or one chunk's private rows (see :func:`compute_forces`).
    ``hist`` rows ``p0:p1`` are updated in place (each pair belongs to one chunk only).
    """
    S = hist.shape[1]
    half = 2 * n_arms * n_arms
    for p in range(p0, p1):
        i = pair_i[p]
        j = pair_j[p]
        dx = x[i] - x[j]
        dy = y[i] - y[j]
        d2 = dx * dx + dy * dy
        lim = rad[i] + rad[j]
        if d2 >= lim * lim:
            for s in range(S):
                hist[p, s] = 0.0
            continue
        if n_arms == 1:
            d = math.sqrt(d2)
            delta = lim - d
            if d > 0.0:
                nx = dx / d
                ny = dy / d
            else:
                nx = 0.0
                ny = 1.0
            # contact point in the middle of the overlap
            cxp = x[j] + nx * (rad[j] - 0.5 * delta)
            cyp = y[j] + ny * (rad[j] - 0.5 * delta)
            _apply_contact(i, j, cxp, cyp, nx, ny, delta, hist, p, 0, kn, kt, zeta,
                           gt_ratio, mu_gg, dt, x, y, vx, vy, w, inv_m, inv_I, fx, fy, tq,
                           rec, M, ncont, acc)
            continue
        touched = 0
        rc = r0[i] + r0[j]
        # Separating axes, to skip arm pairs out of reach before _arm_pair_contacts: along an
        # arm and along its normal (the other arm of the same cross), the two arms' shadows
        # must come within rc. A pure rejection test (it never drops a pair closer than rc),
        # so the forces are those of the full test, only sooner.
        Dx = x[j] - x[i]
        Dy = y[j] - y[i]
        pi0 = ct[i] * Dx + st[i] * Dy
        pi1 = -st[i] * Dx + ct[i] * Dy
        pj0 = ct[j] * Dx + st[j] * Dy
        pj1 = -st[j] * Dx + ct[j] * Dy
        gc = abs(ct[i] * ct[j] + st[i] * st[j])  # |u_i0 . u_j0| = |u_i1 . u_j1|
        gs = abs(st[i] * ct[j] - ct[i] * st[j])  # |u_i0 . u_j1| = |u_i1 . u_j0|
        for si in range(2):
            # arm 1 along (cos, sin), arm 2 along (-sin, cos)
            uix = ct[i] if si == 0 else -st[i]
            uiy = st[i] if si == 0 else ct[i]
            pa = abs(pi0) if si == 0 else abs(pi1)  # shadow of D along arm si of i
            pn = abs(pi1) if si == 0 else abs(pi0)  # ... and along its normal
            for sj in range(2):
                g_par = gc if si == sj else gs  # |u_i,si . u_j,sj|
                g_perp = gs if si == sj else gc  # |n_i,si . u_j,sj| = |u_i,si . n_j,sj|
                if pn - a[j] * g_perp >= rc or pa - a[j] * g_par - a[i] >= rc:
                    continue
                qa = abs(pj0) if sj == 0 else abs(pj1)
                qn = abs(pj1) if sj == 0 else abs(pj0)
                if qn - a[i] * g_perp >= rc or qa - a[i] * g_par - a[j] >= rc:
                    continue
                ujx = ct[j] if sj == 0 else -st[j]
                ujy = st[j] if sj == 0 else ct[j]
                nc = _arm_pair_contacts(x[i], y[i], uix, uiy, a[i], r0[i], si,
                                        x[j], y[j], ujx, ujy, a[j], r0[j], sj, half, cand)
                if nc == 0:
                    continue
                # two end-to-segment contacts of (nearly) parallel arms: weight them so the
                # force is continuous with the single cap-to-cap contact when their overlap
                # length L shrinks to 0 (weight 1/2 each), and full (1 each) for L >= r0i+r0j
                wgt = 1.0
                if nc == 2 and cand[0, 7] == 0.0 and cand[1, 7] == 0.0:
                    L = abs(cand[0, 6] - cand[1, 6])
                    wgt = 0.5 + 0.5 * min(1.0, L / rc)
                for c in range(nc):
                    slot = int(cand[c, 5])
                    touched |= 1 << slot
                    _apply_contact(i, j, cand[c, 0], cand[c, 1], cand[c, 2], cand[c, 3],
                                   cand[c, 4], hist, p, slot, wgt * kn, wgt * kt, zeta,
                                   gt_ratio, mu_gg, dt, x, y, vx, vy, w, inv_m, inv_I,
                                   fx, fy, tq, rec, M, ncont, acc)
        for s in range(S):
            if not (touched >> s) & 1:
                hist[p, s] = 0.0


@njit(cache=True, error_model="numpy")
def _wall_forces_range(
    i0, i1, x, y, ct, st, vx, vy, w, rad, r0, a, inv_m, inv_I, n_arms, whist,
    kn, kt, zeta, gt_ratio, mu_gw, R, omega_wall, dt, fx, fy, tq, rec, M, ncont, acc,
):  # pragma: no cover - compiled
    """Grain–wall forces of grains ``i0 <= i < i1`` (the farthest points of an arm are its tips)."""
    ntips = 1 if n_arms == 1 else 4
    for i in range(i0, i1):
        ri = math.sqrt(x[i] * x[i] + y[i] * y[i])
        if ri + rad[i] <= R:
            for k in range(ntips):
                whist[i, k] = 0.0
            continue
        for k in range(ntips):
            if n_arms == 1:
                px = x[i]
                py = y[i]
            else:
                # tip k along angle + k pi/2: (c, s), (-s, c), (-c, -s), (s, -c)
                sg = 1.0 if k < 2 else -1.0
                ux = ct[i] if k % 2 == 0 else -st[i]
                uy = st[i] if k % 2 == 0 else ct[i]
                px = x[i] + sg * a[i] * ux
                py = y[i] + sg * a[i] * uy
            rho = math.sqrt(px * px + py * py)
            delta = rho + r0[i] - R
            if delta <= 0.0 or rho == 0.0:
                whist[i, k] = 0.0
                continue
            nx = -px / rho
            ny = -py / rho
            cxp = -nx * (R + 0.5 * delta)
            cyp = -ny * (R + 0.5 * delta)
            rix = cxp - x[i]
            riy = cyp - y[i]
            vrx = (vx[i] - w[i] * riy) - (-omega_wall * cyp)
            vry = (vy[i] + w[i] * rix) - (omega_wall * cxp)
            vn = vrx * nx + vry * ny
            tx = -ny
            ty = nx
            vt = vrx * tx + vry * ty
            cni = rix * ny - riy * nx
            inv_meff = inv_m[i] + inv_I[i] * cni * cni
            # The same contact law as in _apply_contact, written out again on purpose: a shared
            # inlined helper returning (fn, ft, spring) measured 25 % slower (1.32e7 -> 1.04e7
            # particle-steps/s, bench_dem.py). Change both together.
            gn = 2.0 * zeta * math.sqrt(kn / inv_meff)
            fn = kn * delta - gn * vn
            gt = gt_ratio * gn
            s = whist[i, k] + vt * dt
            ft = -kt * s - gt * vt
            fmax = mu_gw * max(fn, 0.0)
            aft = abs(ft)
            if aft > fmax:
                if aft > 0.0:
                    ratio = fmax / aft
                    s = ratio * (s + gt * vt / kt) - gt * vt / kt
                    ft = ft * ratio
                else:
                    s = 0.0
            whist[i, k] = s
            Fx = fn * nx + ft * tx
            Fy = fn * ny + ft * ty
            fx[i] += Fx
            fy[i] += Fy
            tq[i] += rix * Fy - riy * Fx
            if rec:
                M[i, 0] += Fx * rix
                M[i, 1] += Fx * riy
                M[i, 2] += Fy * rix
                M[i, 3] += Fy * riy
                ncont[i] += 1
                acc[0] += 0.5 * kn * delta * delta + 0.5 * kt * s * s
                acc[1] -= Fx
                acc[2] -= Fy
                acc[3] -= cxp * Fy - cyp * Fx


@njit(cache=True, error_model="numpy")
def _chunk_forces(
    c, npairs, x, y, ct, st, vx, vy, w, rad, r0, a, inv_m, inv_I, n_arms,
    pair_i, pair_j, hist, kn, kt, zeta, gt_ratio, mu_gg, g, dt, work, rec, cM, cnc, cacc,
):  # pragma: no cover - compiled
    """Chunk ``c`` of the pair list into its private rows ``work[c, 0:3]`` (fx, fy, torque).

    Chunk 0 starts from gravity, so with one chunk the additions are in the serial order
    (gravity, then the pairs in order).
    """
    n = x.shape[0]
    n_chunks = work.shape[0]
    cfx = work[c, 0]
    cfy = work[c, 1]
    ctq = work[c, 2]
    for i in range(n):
        cfx[i] = 0.0
        cfy[i] = -g / inv_m[i] if c == 0 else 0.0
        ctq[i] = 0.0
    cand = np.zeros((8, 8))
    p0 = (npairs * c) // n_chunks
    p1 = (npairs * (c + 1)) // n_chunks
    _pair_forces_range(p0, p1, x, y, ct, st, vx, vy, w, rad, r0, a, inv_m, inv_I, n_arms,
                       pair_i, pair_j, hist, kn, kt, zeta, gt_ratio, mu_gg, dt,
                       cfx, cfy, ctq, rec, cM[c], cnc[c], cacc[c], cand)


@njit(cache=True, error_model="numpy")
def _gather(i0, i1, work, fx, fy, tq):  # pragma: no cover - compiled
    """``f[i] = Σ_c work[c, :, i]`` in chunk order, for grains ``i0 <= i < i1``."""
    n_chunks = work.shape[0]
    for i in range(i0, i1):
        sx = work[0, 0, i]
        sy = work[0, 1, i]
        sq = work[0, 2, i]
        for c in range(1, n_chunks):
            sx += work[c, 0, i]
            sy += work[c, 1, i]
            sq += work[c, 2, i]
        fx[i] = sx
        fy[i] = sy
        tq[i] = sq


@njit(cache=True, error_model="numpy")
def _reduce_recorded(cM, cnc, cacc, M, ncont, acc):  # pragma: no cover - compiled
    """Moment tensors, contact counts and ``acc`` of a recorded step, summed in chunk order."""
    n_chunks = cM.shape[0]
    for k in range(4):
        acc[k] = 0.0
        for c in range(n_chunks):
            acc[k] += cacc[c, k]
    for i in range(cM.shape[1]):
        for k in range(4):
            s = 0.0
            for c in range(n_chunks):
                s += cM[c, i, k]
            M[i, k] = s
        m = 0
        for c in range(n_chunks):
            m += cnc[c, i]
        ncont[i] = m


@njit(cache=True, parallel=True, error_model="numpy")
def compute_forces(
    x, y, th, vx, vy, w, rad, r0, a, inv_m, inv_I, n_arms,
    pair_i, pair_j, npairs, hist, whist,
    kn, kt, zeta, gt_ratio, mu_gg, mu_gw, g, R, omega_wall, dt,
    fx, fy, tq, rec, M, ncont, acc, work,
):  # pragma: no cover - compiled
    """All contact and gravity forces and torques at the current positions.

    ``rec`` switches on the per-grain contact moment tensor ``M`` (columns xx, xy, yx, yy
    of ``Σ_c F_i r_j``), the contact counts, and ``acc`` = [elastic energy, wall force x,
    wall force y, torque of the grains on the wall about the drum centre].

    Parallel and deterministic: ``work`` has shape ``(n_chunks, 5, n)``. The pair list is
    cut into ``n_chunks`` contiguous ranges; each range adds its forces in pair order into
    its own rows ``work[c, 0:3]`` (chunk 0 starts from gravity), and the rows are then summed
    per grain in chunk order, then the wall forces added. No two threads write the same
    number and every sum has a fixed order, so the result depends on ``n_chunks`` only, not
    on the threads that ran the chunks nor their timing; ``n_chunks = 1`` is the serial
    order. ``work[0, 3:5]`` receives cos, sin of the grain angles (crosses).
    """
    n = x.shape[0]
    nck = work.shape[0]
    ct = work[0, 3]
    st = work[0, 4]
    if n_arms == 2:
        for i in prange(n):
            ct[i] = math.cos(th[i])
            st[i] = math.sin(th[i])
    nrec = n if rec else 0
    cM = np.zeros((nck, nrec, 4))
    cnc = np.zeros((nck, nrec), np.int64)
    cacc = np.zeros((nck, 4))
    for c in prange(nck):
        _chunk_forces(c, npairs, x, y, ct, st, vx, vy, w, rad, r0, a, inv_m, inv_I, n_arms,
                      pair_i, pair_j, hist, kn, kt, zeta, gt_ratio, mu_gg, g, dt, work, rec,
                      cM, cnc, cacc)
    if rec:
        _reduce_recorded(cM, cnc, cacc, M, ncont, acc)
    for b in prange(nck):
        i0 = (n * b) // nck
        i1 = (n * (b + 1)) // nck
        _gather(i0, i1, work, fx, fy, tq)
        if not rec:
            _wall_forces_range(i0, i1, x, y, ct, st, vx, vy, w, rad, r0, a, inv_m, inv_I,
                               n_arms, whist, kn, kt, zeta, gt_ratio, mu_gw, R, omega_wall,
                               dt, fx, fy, tq, rec, M, ncont, acc)
    if rec:  # the wall terms of acc are summed in grain order, on one thread
        _wall_forces_range(0, n, x, y, ct, st, vx, vy, w, rad, r0, a, inv_m, inv_I, n_arms,
                           whist, kn, kt, zeta, gt_ratio, mu_gw, R, omega_wall, dt, fx, fy,
                           tq, rec, M, ncont, acc)


@njit(cache=True, error_model="numpy")
def _kick_drift(i0, i1, kick2, drift, n_arms, x, y, th, vx, vy, w, fx, fy, tq, inv_m, inv_I,
                dt, xref, yref, ct, st):  # pragma: no cover - compiled
    """Velocity Verlet on grains ``i0 <= i < i1``: the closing half kick of a step
    (``kick2``), then the opening half kick and drift of the next (``drift``).

    Returns the largest squared displacement from the neighbour-list positions after the
    drift (0 without drift). The two half kicks are added separately, as two steps do.
    """
    hdt = 0.5 * dt
    d2max = 0.0
    for i in range(i0, i1):
        if kick2:
            vx[i] += hdt * fx[i] * inv_m[i]
            vy[i] += hdt * fy[i] * inv_m[i]
            w[i] += hdt * tq[i] * inv_I[i]
        if drift:
            vx[i] += hdt * fx[i] * inv_m[i]
            vy[i] += hdt * fy[i] * inv_m[i]
            w[i] += hdt * tq[i] * inv_I[i]
            x[i] += vx[i] * dt
            y[i] += vy[i] * dt
            th[i] += w[i] * dt
            if n_arms == 2:
                ct[i] = math.cos(th[i])
                st[i] = math.sin(th[i])
            d2max = max(d2max, (x[i] - xref[i]) ** 2 + (y[i] - yref[i]) ** 2)
    return d2max


@njit(cache=True)
def _carry_history(old_i, old_j, n_old, old_hist, new_i, new_j, n_new, new_hist):
    """Copy each surviving pair's tangential history into the new (sorted) pair list."""
    S = old_hist.shape[1]
    q = 0
    for p in range(n_new):
        while q < n_old and (old_i[q] < new_i[p] or (old_i[q] == new_i[p]
                                                    and old_j[q] < new_j[p])):
            q += 1
        if q < n_old and old_i[q] == new_i[p] and old_j[q] == new_j[p]:
            for s in range(S):
                new_hist[p, s] = old_hist[q, s]
        else:
            for s in range(S):
                new_hist[p, s] = 0.0


@njit(cache=True, parallel=True, error_model="numpy")
def advance(
    n_steps, rec_last,
    x, y, th, vx, vy, w, fx, fy, tq, rad, r0, a, inv_m, inv_I, n_arms,
    pair_i, pair_j, npairs_arr, hist, whist, xref, yref,
    tmp_i, tmp_j, tmp_hist, head, nxt, jbuf,
    skin, box_min, cell_size,
    kn, kt, zeta, gt_ratio, mu_gg, mu_gw, g, R, omega_wall, dt,
    M, ncont, acc, counters, work,
):  # pragma: no cover - compiled
    """Advance ``n_steps`` velocity-Verlet steps; record ``M`` etc. on the last if asked.

    ``npairs_arr[0]`` is the current pair count; ``counters`` = [steps done, rebuilds,
    pending]. ``fx, fy, tq`` must hold the forces at the current state on entry (they do on
    exit). Returns ``STATUS_OK`` or ``STATUS_PAIRS_FULL``: the pair arrays must grow, the
    step in progress is left drifted with ``counters[2] = 1``, and the call must be repeated
    (it then rebuilds the list and finishes that step: the same numbers as without the stop).

    Two parallel regions per step (a thread barrier each, which is what costs on a loaded
    machine): the pair chunks (:func:`compute_forces`), then one pass per grain block that
    sums the chunk rows, adds the wall, closes the step's kick and opens the next one's kick
    and drift. The list is rebuilt after a drift that took a grain more than ``skin/2`` from
    where the list was built (so every pair closer than the sum of radii is in it); the
    forces do not depend on when the list was rebuilt, only on the grains in contact.
    """
    n = x.shape[0]
    nck = work.shape[0]
    half_skin2 = (0.5 * skin) ** 2
    ct = work[0, 3]
    st = work[0, 4]
    S = hist.shape[1]
    if counters[2] == 0:
        d2 = 0.0
        for b in prange(nck):
            d2 = max(d2, _kick_drift((n * b) // nck, (n * (b + 1)) // nck, False, True, n_arms,
                                     x, y, th, vx, vy, w, fx, fy, tq, inv_m, inv_I, dt, xref,
                                     yref, ct, st))
    else:  # a step left drifted by a full pair list: its trig rows may be new, rebuild now
        if n_arms == 2:
            for i in prange(n):
                ct[i] = math.cos(th[i])
                st[i] = math.sin(th[i])
        d2 = math.inf
    for step in range(n_steps):
        if d2 > half_skin2:
            np_new = build_pairs(x, y, rad, skin, box_min, cell_size, tmp_i, tmp_j, head, nxt,
                                 jbuf)
            if np_new < 0:
                counters[2] = 1
                return STATUS_PAIRS_FULL
            _carry_history(pair_i, pair_j, npairs_arr[0], hist, tmp_i, tmp_j, np_new, tmp_hist)
            for p in prange(np_new):
                pair_i[p] = tmp_i[p]
                pair_j[p] = tmp_j[p]
                for s in range(S):
                    hist[p, s] = tmp_hist[p, s]
            npairs_arr[0] = np_new
            for i in prange(n):
                xref[i] = x[i]
                yref[i] = y[i]
            counters[1] += 1
        counters[2] = 0
        last = step == n_steps - 1
        rec = rec_last and last
        nrec = n if rec else 0
        cM = np.zeros((nck, nrec, 4))
        cnc = np.zeros((nck, nrec), np.int64)
        cacc = np.zeros((nck, 4))
        npairs = npairs_arr[0]
        for c in prange(nck):
            _chunk_forces(c, npairs, x, y, ct, st, vx, vy, w, rad, r0, a, inv_m, inv_I,
                          n_arms, pair_i, pair_j, hist, kn, kt, zeta, gt_ratio, mu_gg, g, dt,
                          work, rec, cM, cnc, cacc)
        d2 = 0.0
        if rec:  # the last step only: the wall terms of acc summed in grain order
            _reduce_recorded(cM, cnc, cacc, M, ncont, acc)
            for b in prange(nck):
                _gather((n * b) // nck, (n * (b + 1)) // nck, work, fx, fy, tq)
            _wall_forces_range(0, n, x, y, ct, st, vx, vy, w, rad, r0, a, inv_m, inv_I,
                               n_arms, whist, kn, kt, zeta, gt_ratio, mu_gw, R, omega_wall,
                               dt, fx, fy, tq, rec, M, ncont, acc)
            for b in prange(nck):
                _kick_drift((n * b) // nck, (n * (b + 1)) // nck, True, False, n_arms, x, y,
                            th, vx, vy, w, fx, fy, tq, inv_m, inv_I, dt, xref, yref, ct, st)
        else:
            for b in prange(nck):
                i0 = (n * b) // nck
                i1 = (n * (b + 1)) // nck
                _gather(i0, i1, work, fx, fy, tq)
                _wall_forces_range(i0, i1, x, y, ct, st, vx, vy, w, rad, r0, a, inv_m,
                                   inv_I, n_arms, whist, kn, kt, zeta, gt_ratio, mu_gw, R,
                                   omega_wall, dt, fx, fy, tq, False, M, ncont, acc)
                d2 = max(d2, _kick_drift(i0, i1, True, not last, n_arms, x, y, th, vx, vy, w,
                                         fx, fy, tq, inv_m, inv_I, dt, xref, yref, ct, st))
        counters[0] += 1
    return STATUS_OK
