"""The drum rim on a time-averaged image: centre, radius (or ellipse) and their uncertainty.

Takes a mean image (:func:`drumpiv.camera.video.mean_image`), the drum's inner diameter and,
optionally, a user's mask; gives a :class:`RimFit` and a
:class:`~drumpiv.camera.drum_frame.DrumFrame` (:func:`detect_drum`).

* :func:`find_rim` -- candidates from a Hough transform on a reduced image, then per-ray edge
  hypotheses on the polar unwrap (lit, dark, thin, moat-like rims; the bed's edge against the
  wall told apart from the wall itself), a robust circle and, for a tilted camera, an ellipse.
* :func:`detect_drum` -- the rim plus the scale from the given drum diameter.
* :func:`wall_behind_ribs` -- the wall found again on the extreme image where ribs turning
  with the drum vanish (in the mean image they blur into a ring of their own), in a narrow
  band around the mean image's rim, when something turns at the wall.

A new rim style is a new ray classification in :func:`_ray_classes` / :func:`_choose_wall`
(see ``docs/architecture.md``), checked by ``tests/test_rim.py`` on drawn rims of every style.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.errors import InputError

__all__ = [
    "RimFit",
    "find_rim",
    "detect_drum",
    "wall_behind_ribs",
]

def _normalise(img: np.ndarray, clip: bool = True) -> np.ndarray:
    """Float32 image scaled so that its 1st..99.5th percentiles span 0..1 (dtype-free).

    ``clip=False`` keeps the levels beyond them (the true floor of a thin dark ring).
    """
    a = np.asarray(img, dtype=np.float32)
    lo, hi = np.percentile(a[:: max(1, a.shape[0] // 256), :: max(1, a.shape[1] // 256)], (1, 99.5))
    if not hi > lo:
        return np.zeros_like(a)
    out = (a - lo) / (hi - lo)
    return np.clip(out, 0.0, 1.0) if clip else out


def _hough_candidates(img01: np.ndarray, r_min: float, r_max: float, max_side: int = 480):
    """Circle candidates ``(x, y, r)`` in full-resolution pixels, best first (OpenCV Hough)."""
    h, w = img01.shape
    scale = min(1.0, max_side / max(h, w))
    small = cv2.resize(img01, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    small8 = cv2.GaussianBlur((small * 255).astype(np.uint8), (0, 0), 1.5)
    found = []
    # HOUGH_GRADIENT_ALT first; where it finds nothing (a partial arc only: no ring, the empty
    # drum as dark as the background, the bed's contact with the wall the only edge) the
    # classic accumulator still votes for it
    tries = [(cv2.HOUGH_GRADIENT_ALT, p) for p in (0.85, 0.7, 0.5)]
    tries += [(cv2.HOUGH_GRADIENT, p) for p in (60, 40)]
    for method, param2 in tries:
        circles = cv2.HoughCircles(
            small8,
            method,
            dp=1.5,
            minDist=max(4.0, 0.05 * min(small.shape)),
            param1=60,
            param2=param2,
            minRadius=max(3, int(r_min * scale)),
            maxRadius=int(np.ceil(r_max * scale)),
        )
        if circles is not None:
            found = [tuple(np.asarray(c, float) / scale) for c in circles[0][:6]]
            break
    return found


def _polar(img_s: np.ndarray, cx: float, cy: float, rho: np.ndarray, n_angles: int):
    """Sample ``img_s`` on rays from ``(cx, cy)``: rows are angles, columns radii (NaN outside)."""
    phi = np.linspace(0, 2 * np.pi, n_angles, endpoint=False, dtype=np.float32)
    map_x = (cx + rho[None, :] * np.cos(phi)[:, None]).astype(np.float32)
    map_y = (cy + rho[None, :] * np.sin(phi)[:, None]).astype(np.float32)
    polar = cv2.remap(
        img_s, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan
    )
    return polar, phi


def _rim_edge_points(
    img_s: np.ndarray,
    cx: float,
    cy: float,
    r_lo: float,
    r_hi: float,
    n_angles: int,
    pick: str,
):
    """Peaks of the absolute radial derivative on rays from ``(cx, cy)``, ``r_lo < rho < r_hi``.

    Returns ``(x, y, angle_index)`` of the sub-pixel peaks (a parabola through each): with
    ``pick="all"`` every strong local maximum of each ray, with ``"strongest"`` or
    ``"outermost"`` one per ray (above the image's noise level).
    """
    d_rho = 0.25
    rho = np.arange(max(r_lo, 1.0), r_hi, d_rho, dtype=np.float32)
    polar, phi = _polar(img_s, cx, cy, rho, n_angles)
    g = np.nan_to_num(np.abs(np.gradient(polar, axis=1)), nan=0.0) / d_rho  # per pixel
    gmax = g.max(axis=1)
    if pick != "all":
        # one edge per ray: keep faint but real ones (a dark ring over a dark empty drum)
        # (the median step between neighbouring pixels of the image measures its noise)
        thr = 2.0 * float(np.median(np.abs(img_s[::2, 2:] - img_s[::2, :-2])))
    else:
        thr = 0.3 * np.percentile(gmax, 75)
    core = g[:, 1:-1]
    peak = (core > g[:, :-2]) & (core >= g[:, 2:]) & (core > thr)
    if pick == "strongest":
        # the strongest *peak* of the ray (a flank rising to an edge beyond the band is none)
        best = np.where(peak, core, -np.inf).max(axis=1)
        peak &= core >= best[:, None]
    elif pick == "outermost":
        last = peak.shape[1] - 1 - np.argmax(peak[:, ::-1], axis=1)
        keep = np.zeros_like(peak)
        keep[np.arange(peak.shape[0]), last] = True
        peak &= keep
    ia, ir = np.nonzero(peak)
    ir = ir + 1
    g0, g1, g2 = g[ia, ir - 1], g[ia, ir], g[ia, ir + 1]
    den = g0 - 2 * g1 + g2
    safe = np.where(den < 0, den, -1.0)
    frac = np.where(den < 0, 0.5 * (g0 - g2) / safe, 0.0)
    rr = rho[0] + (ir + np.clip(frac, -0.5, 0.5)) * d_rho
    return cx + rr * np.cos(phi[ia]), cy + rr * np.sin(phi[ia]), ia


def _fit_circle_geometric(x: np.ndarray, y: np.ndarray, c0, r0, n_iter: int = 10):
    """Gauss-Newton geometric circle fit (minimises the orthogonal distances)."""
    cx, cy, r = float(c0[0]), float(c0[1]), float(r0)
    for _ in range(n_iter):
        dx, dy = x - cx, y - cy
        d = np.hypot(dx, dy)
        d = np.where(d > 0, d, 1e-9)
        res = d - r
        J = np.column_stack([-dx / d, -dy / d, -np.ones_like(d)])
        step, *_ = np.linalg.lstsq(J, -res, rcond=None)
        cx, cy, r = cx + step[0], cy + step[1], r + step[2]
        if np.abs(step).max() < 1e-4:
            break
    return cx, cy, r, float(np.sqrt(np.mean((np.hypot(x - cx, y - cy) - r) ** 2)))


def _fit_circle_offset(x, y, shifted, c0, r0, n_iter=10):
    """Geometric circle fit in which the ``shifted`` points lie at ``r + delta``.

    Returns ``(cx, cy, r, rms, delta)``: one centre, the radius of the other points.
    """
    cx, cy, r, dl = float(c0[0]), float(c0[1]), float(r0), 0.0
    sh = np.asarray(shifted, float)
    for _ in range(n_iter):
        dx, dy = x - cx, y - cy
        d = np.maximum(np.hypot(dx, dy), 1e-9)
        res = d - r - dl * sh
        J = np.column_stack([-dx / d, -dy / d, -np.ones_like(d), -sh])
        step, *_ = np.linalg.lstsq(J, -res, rcond=None)
        cx, cy, r, dl = cx + step[0], cy + step[1], r + step[2], dl + step[3]
        if np.abs(step).max() < 1e-4:
            break
    res = np.hypot(x - cx, y - cy) - r - dl * sh
    return cx, cy, r, float(np.sqrt(np.mean(res**2))), dl


def _ransac_circle(x, y, tol, rng, max_trials=300):
    """Inlier mask of the best-supported circle through the points (None if hopeless).

    RANSAC over circles through 3 points, the trials vectorised in batches: skimage's
    ``ransac`` with ``CircleModel`` scores one trial at a time, and its residual sum
    (``ndarray.dot`` on ~10^4 points) goes through a threaded BLAS call that, on a loaded
    2-core machine, took 8 ms per trial (a 720p bed arc with no ring: 33 s of 41 s in it).
    The best sample's circle (most points within ``tol``) is refitted algebraically on its
    inliers, which are then counted again.
    """
    n = len(x)
    if n < 10:
        return None
    xf = np.asarray(x, np.float64)
    yf = np.asarray(y, np.float64)
    x0, y0 = float(xf.mean()), float(yf.mean())  # centred: float32 keeps sub-pixel detail
    xs = (xf - x0).astype(np.float32)
    ys = (yf - y0).astype(np.float32)
    # trials are scored on at most 3000 of the points (the inlier fraction is then known to
    # ~1 %), and stop once a better circle is unlikely (99.9 % for the fraction found so far)
    sub = rng.choice(n, 3000, replace=False) if n > 3000 else np.arange(n)
    xsub, ysub = xs[sub], ys[sub]
    idx = rng.integers(0, n, size=(max_trials, 3))
    best_n, best_c = 0, None
    batch = 64
    for b0 in range(0, max_trials, batch):
        i = idx[b0 : b0 + batch]
        px, py = xs[i], ys[i]  # (batch, 3)
        ax, ay = px[:, 1] - px[:, 0], py[:, 1] - py[:, 0]
        bx, by = px[:, 2] - px[:, 0], py[:, 2] - py[:, 0]
        d = 2.0 * (ax * by - ay * bx)
        ok = np.abs(d) > 1e-6
        d = np.where(ok, d, 1.0)
        a2, b2 = ax * ax + ay * ay, bx * bx + by * by
        ux, uy = (by * a2 - ay * b2) / d, (ax * b2 - bx * a2) / d
        ccx, ccy, rr = px[:, 0] + ux, py[:, 0] + uy, np.hypot(ux, uy)
        res = np.abs(
            np.hypot(xsub[None, :] - ccx[:, None], ysub[None, :] - ccy[:, None]) - rr[:, None]
        )
        cnt = np.where(ok, (res < tol).sum(axis=1), 0)
        # the batch's leaders on the subset are counted on every point (the subset's count
        # is too noisy to rank near-equal circles by)
        for k in np.argsort(cnt)[::-1][:4]:
            if cnt[k] == 0:
                break
            full = int((np.abs(np.hypot(xs - ccx[k], ys - ccy[k]) - rr[k]) < tol).sum())
            if full > best_n:
                best_n, best_c = full, (ccx[k], ccy[k], rr[k])
        w3 = (best_n / n) ** 3
        if 0 < w3 < 1 and b0 + batch >= math.log(1e-3) / math.log1p(-w3):
            break
    if best_c is None:
        return None
    best = np.abs(np.hypot(xs - best_c[0], ys - best_c[1]) - best_c[2]) < tol
    best_n = int(best.sum())
    if best is None or best_n < 10:
        return None
    # refit on the inliers (algebraic, Kasa) and count again: the sample's circle is rough
    xi, yi = xs[best].astype(float), ys[best].astype(float)
    A = np.column_stack([xi, yi, np.ones_like(xi)])
    sol, *_ = np.linalg.lstsq(A, xi * xi + yi * yi, rcond=None)
    ccx, ccy = 0.5 * sol[0], 0.5 * sol[1]
    r2 = sol[2] + ccx * ccx + ccy * ccy
    if r2 > 0:
        again = np.abs(np.hypot(xs - ccx, ys - ccy) - np.sqrt(r2)) < tol
        if again.sum() >= best_n:
            best = again
    return best if best.sum() >= 10 else None


def _visible_rays(cx, cy, r, shape, n_angles):
    h, w = shape
    phi = np.linspace(0, 2 * np.pi, n_angles, endpoint=False)
    xs, ys = cx + r * np.cos(phi), cy + r * np.sin(phi)
    return int(((xs >= 0) & (xs <= w - 1) & (ys >= 0) & (ys <= h - 1)).sum())


def _refine_circle(img_s, cx, cy, r_lo, r_hi, n_angles, rng, pick="strongest", n_iter=2, rays=None):
    """Circle through one edge per ray in ``r_lo..r_hi`` (see :func:`_rim_edge_points`),
    iterated from the new centre; ``(cx, cy, r, rms, support, n_points)`` or None.

    ``rays`` (bool per ray) restricts the fit to some rays; the support is counted on all.
    """
    rms = np.inf
    r = 0.5 * (r_lo + r_hi)
    tol = max(0.5, 0.003 * r)
    for _ in range(n_iter):
        x, y, ia = _rim_edge_points(img_s, cx, cy, r_lo, r_hi, n_angles, pick)
        use = np.ones(len(x), bool) if rays is None else rays[ia]
        inl = _ransac_circle(x[use], y[use], tol, rng)
        if inl is None:
            return None
        xf, yf = x[use][inl], y[use][inl]
        cx, cy, r, rms = _fit_circle_geometric(xf, yf, (cx, cy), r)
    near = np.abs(np.hypot(x - cx, y - cy) - r) < tol
    support = len(np.unique(ia[near])) / max(1, _visible_rays(cx, cy, r, img_s.shape, n_angles))
    return float(cx), float(cy), float(r), float(rms), float(support), int(len(xf))


def _ellipse_radius(phi, a_px, b_px, psi_img):
    """Distance from an ellipse's centre to its edge along image-frame directions ``phi``."""
    c, s = np.cos(phi - psi_img), np.sin(phi - psi_img)
    return 1.0 / np.sqrt((c / a_px) ** 2 + (s / b_px) ** 2)


@dataclass(frozen=True)
class _RimModel:
    """Current estimate of the rim: an ellipse in image pixels (``psi_img`` clockwise on screen,
    i.e. from +x towards +y down, as the image rows read)."""

    cx: float
    cy: float
    a_px: float
    b_px: float
    psi_img: float = 0.0

    def radius_along(self, phi):
        if self.a_px == self.b_px:
            return np.full(np.shape(phi), self.a_px, dtype=float)
        return _ellipse_radius(phi, self.a_px, self.b_px, self.psi_img)


def _ray_edges(
    img_s, model: _RimModel, n_angles, u_lo, u_hi, d_rho=0.25, min_step=0.015, img_levels=None
):
    """Polar profiles from the model's centre and every step edge on them.

    ``img_levels`` (``img_s`` unclipped, if given) is where each step's halfway crossing is
    measured: a dark ring covering less than 1 % of the frame (5 mm, 2 % of a 640x360 frame,
    blurred) has its floor below the 1st percentile, and clipping it there raises the step's
    outer level and moves the crossing inward (0.75 px, 0.5 % of R = 151 px).

    Returns ``(polar, rho, phi, edges)``; ``edges`` is a dict of flat arrays: ``ray`` (index),
    ``rho`` (sub-pixel radius of the gradient peak, a parabola through it), ``u`` (that radius
    over the model's radius along the ray) and ``g`` (signed gradient, grey per px).
    """
    rho_m = model.radius_along(np.linspace(0, 2 * np.pi, n_angles, endpoint=False))
    rho = np.arange(u_lo * rho_m.min(), u_hi * rho_m.max(), d_rho, dtype=np.float32)
    polar, phi = _polar(img_s, model.cx, model.cy, rho, n_angles)
    gs = np.gradient(polar, axis=1) / d_rho
    g = np.nan_to_num(np.abs(gs), nan=0.0)
    # the noise of the image sets the least step that counts (a faint dark ring over a dark
    # empty drum must count; grain texture is sorted out by concentricity, not by strength)
    noise = float(np.median(np.abs(img_s[::2, 2:] - img_s[::2, :-2])))
    thr = max(3.0 * noise, 0.004)
    core = g[:, 1:-1]
    peak = (core > g[:, :-2]) & (core >= g[:, 2:]) & (core > thr)
    ia, ir = np.nonzero(peak)
    ir = ir + 1
    g0, g1, g2 = g[ia, ir - 1], g[ia, ir], g[ia, ir + 1]
    den = g0 - 2 * g1 + g2
    frac = np.where(den < 0, 0.5 * (g0 - g2) / np.where(den < 0, den, -1.0), 0.0)
    rr = rho[0] + (ir + np.clip(frac, -0.5, 0.5)) * d_rho
    levels = (
        polar if img_levels is None else _polar(img_levels, model.cx, model.cy, rho, n_angles)[0]
    )
    rr = _halfway(levels, rho, ia, ir, gs[ia, ir], rr, d_rho)
    u = rr / rho_m[ia]
    # a step, not a ripple: the level changes by a few per cent of the image's range across
    # +-1.5 px (a faint dark ring over a dark empty drum is ~8 %; noise bumps are not steps)
    k = int(round(1.5 / d_rho))  # within a narrow ring (3-4 px): its other edge stays out
    jp, jm = np.clip(ir + k, 0, len(rho) - 1), np.clip(ir - k, 0, len(rho) - 1)
    step = np.nan_to_num(polar[ia, jp] - polar[ia, jm], nan=0.0)
    ok = (
        (u > u_lo)
        & (u < u_hi)
        & (np.abs(step) >= min_step)
        & (np.sign(step) == np.sign(gs[ia, ir]))
    )
    # how sharp the step is: its change across +-1 % of R over the range within +-4 % of R
    # (+-1.5 and +-6 px at least). The wall is a step (blurred by a pixel or two at 640x360:
    # 0.6-1); a glare spot's flank is a slope as wide as the spot (tens of px: ~0.25). The
    # scale goes with R, as blur and spots do with the resolution: in pixels, a 4K wall blurred
    # over ~5 px read 0.27-0.32 and was passed over (no rim found at all)
    r_scale = float(np.median(rho_m))
    ks = max(k, int(round(0.01 * r_scale / d_rho)))
    kw = max(int(round(6.0 / d_rho)), int(round(0.04 * r_scale / d_rho)))
    n_rho = len(rho) - 1
    ja, jr = ia[ok], ir[ok]
    sharp_step = polar[ja, np.clip(jr + ks, 0, n_rho)] - polar[ja, np.clip(jr - ks, 0, n_rho)]
    win = polar[ja[:, None], np.clip(jr[:, None] + np.arange(-kw, kw + 1)[None, :], 0, n_rho)]
    with np.errstate(all="ignore"):
        span = np.nanmax(win, axis=1) - np.nanmin(win, axis=1)
        sharp = np.where(span > 0, np.abs(np.nan_to_num(sharp_step, nan=0.0)) / span, 1.0)
    edges = {"ray": ja, "rho": rr[ok], "u": u[ok], "g": gs[ja, jr], "sharp": sharp}
    return polar, rho, phi, rho_m, edges


def _halfway(polar, rho, ia, ir, g, rr, d_rho):
    """Sub-pixel step positions: where the profile crosses halfway between its two levels.

    The inner level is the median over 1.5..4 px inside the gradient peak; the outer one the
    extreme reached within 2.5 px outside (a ring 3 px wide has no plateau, and the tail of its
    other edge would pull a gradient peak inward). Where no crossing lies within 1.5 px of the
    peak, the peak (``rr``) is kept.
    """
    n = polar.shape[1]
    k_in = np.arange(int(round(1.5 / d_rho)), int(round(4.0 / d_rho)) + 1)
    k_out = np.arange(0, int(round(2.5 / d_rho)) + 1)
    inner = np.nanmedian(polar[ia[:, None], np.clip(ir[:, None] - k_in[None, :], 0, n - 1)], axis=1)
    outs = polar[ia[:, None], np.clip(ir[:, None] + k_out[None, :], 0, n - 1)]
    rising = g > 0
    with np.errstate(all="ignore"):
        outer = np.where(rising, np.nanmax(outs, axis=1), np.nanmin(outs, axis=1))
    mid = 0.5 * (inner + outer)
    w = int(round(1.5 / d_rho))
    ks = np.arange(-w, w)
    j0 = np.clip(ir[:, None] + ks[None, :], 0, n - 2)
    a = polar[ia[:, None], j0] - mid[:, None]
    b = polar[ia[:, None], j0 + 1] - mid[:, None]
    cross = np.where(rising[:, None], (a <= 0) & (b > 0), (a >= 0) & (b < 0))
    dist = np.where(cross, np.abs(ks[None, :] + 0.5), np.inf)
    best = np.argmin(dist, axis=1)
    found = np.isfinite(dist[np.arange(len(ia)), best])
    aa = a[np.arange(len(ia)), best]
    bb = b[np.arange(len(ia)), best]
    with np.errstate(all="ignore"):
        t = np.clip(aa / (aa - bb), 0.0, 1.0)
    pos = rho[0] + (j0[np.arange(len(ia)), best] + t) * d_rho
    return np.where(found & np.isfinite(pos), pos, rr)


@dataclass
class _Hyp:
    """A concentric edge (same ``u`` on many rays): ring edges, the wall, a frame, a moat."""

    u: float
    rays: np.ndarray  # bool per ray: an edge within tolerance of u
    ray_u: np.ndarray | None = None  # per ray, that edge's own u (NaN where none)
    rising: float = float("nan")  # fraction of its edges that rise outward (sign consistency)
    sharp: float = 1.0  # median sharpness of its edges (see _ray_edges: a step ~1, a slope less)


def _hypotheses(edges, n_angles, visible, sigma_u, tol_u, min_support=0.08):
    """Concentric edges: peaks of the histogram of ``u`` (one vote per ray and bin)."""
    from scipy.ndimage import gaussian_filter1d

    bw = max(sigma_u / 3.0, 2e-4)
    lo, hi = 0.7, 1.3
    nb = int((hi - lo) / bw) + 1
    b = np.clip(((edges["u"] - lo) / bw).astype(int), 0, nb - 1)
    pairs = np.unique(edges["ray"] * nb + b)
    hist = np.bincount(pairs % nb, minlength=nb).astype(float)
    hs = gaussian_filter1d(hist, sigma_u / bw)
    n_vis = max(1, int(visible.sum()))
    out = []
    for i in np.nonzero((hs[1:-1] > hs[:-2]) & (hs[1:-1] >= hs[2:]))[0] + 1:
        u0 = lo + (i + 0.5) * bw
        near = np.abs(edges["u"] - u0) < tol_u
        rays = np.zeros(n_angles, bool)
        rays[edges["ray"][near]] = True
        rays &= visible
        if rays.sum() >= min_support * n_vis:
            ray_u = np.full(n_angles, np.nan)
            idx = np.nonzero(near)[0]
            idx = idx[np.argsort(-np.abs(edges["u"][idx] - u0))]  # the nearest written last
            ray_u[edges["ray"][idx]] = edges["u"][idx]
            rising = float(np.mean(edges["g"][near] > 0))
            sharp = float(np.median(edges["sharp"][near]))
            out.append(_Hyp(float(np.median(edges["u"][near])), rays, ray_u, rising, sharp))
    return sorted(out, key=lambda h: h.u)


def _ray_classes(polar, rho, rho_m, phi, visible):
    """Empty and bed rays from the level just inside the rim; ``(empty, bed, L_e, L_b)``.

    The empty part is the one above the bed (its rays point up on screen; a camera roll of a
    few degrees does not change that).
    """
    U = rho[None, :] / rho_m[:, None]
    sel = (U > 0.8) & (U < 0.92)
    level = np.array(
        [
            np.nanmedian(p[s]) if np.isfinite(p[s]).any() else np.nan
            for p, s in zip(polar, sel, strict=True)
        ]
    )
    okr = visible & np.isfinite(level)
    none = np.zeros(len(phi), bool)
    if okr.sum() < 20:
        return none, none, np.nan, np.nan
    # (the 95th: a bed seen on a short arc, 82 deg, fills the 0.8-0.92 band on 10 % of the
    # rays only; at the 90th it would count as no bed)
    lo, hi = np.percentile(level[okr], (10, 95))
    if not hi - lo > 0.08:
        return none, none, np.nan, np.nan
    a = okr & (level < 0.5 * (lo + hi))
    b = okr & ~a
    if a.sum() < 10 or b.sum() < 10:
        return none, none, np.nan, np.nan
    # image y is down: the empty part's rays have the smaller mean sin(phi)
    if np.sin(phi[a]).mean() > np.sin(phi[b]).mean():
        a, b = b, a
    return a, b, float(np.median(level[a])), float(np.median(level[b]))


def _level_between(polar, rho, rho_m, rays, u_a, u_b):
    """Median level over ``rays`` between ``u_a`` and ``u_b`` (scalars or one per ray)."""
    U = rho[None, :] / rho_m[:, None]
    u_a = np.broadcast_to(np.asarray(u_a, float), rho_m.shape)[:, None]
    u_b = np.broadcast_to(np.asarray(u_b, float), rho_m.shape)[:, None]
    sel = (U > u_a) & (U < u_b) & rays[:, None]
    vals = polar[sel]
    vals = vals[np.isfinite(vals)]
    return float(np.median(vals)) if len(vals) else np.nan


#: Widest dark gap between the bed and the wall taken for a moat (grains keeping off the wall,
#: about a grain radius; 3.9 % of R for 8 px grains in a 105 px drum), as a fraction of R.
#: A wider gap on the bed rays, up to a step seen all round, means a ring-less wall inside a
#: frame.
_MOAT_MAX = 0.045

#: Least median sharpness (:func:`_ray_edges`) of a concentric step with edges of both signs
#: taken for the wall over the empty arc: glare spots' flanks 0.19-0.31 (random scene 1103),
#: walls 0.96-0.99, and 0.49 for a thin drawn ring whose two edges fall in one step (the DEM
#: renderer's: at 0.5 its drums had no rim at all).
MIN_SHARP = 0.4

#: Fraction of the visible rays on which a concentric step counts as a complete circle.
COMPLETE_SUPPORT = 0.9
#: Least fraction of a concentric step's edges of one sign for it to be a step that goes one
#: way round (the wall's: 93-100 % in the random scenes; texture and glare: 33-67 %).
ONE_WAY = 0.85


def _choose_wall(hyps, empty, bed, L_e, L_b, polar, rho, rho_m, r_px, tol_u, visible=None,
                 min_sharp=0.0):
    """The inner wall among the concentric edges: the innermost step where the interior ends.

    * Over the empty arc nothing lies inside the wall: its innermost concentric step is the
      wall (a ring's outer edge, a frame or bolts lie further out; a dark moat left by grains
      keeping off the wall is on bed rays only).
    * Ribs on the wall: tips and base are two concentric steps less than 3 % apart carried by
      *different* rays; the wall is the base.
    * A step seen on every ray (a complete circle) bounds the wall from inside: partial steps
      more than 3 % inside it are texture in front of the wall, unless on bed rays alone,
      going one way round (the same sign on :data:`ONE_WAY` of their edges) or ribs (tips and
      base on complementary rays).
    * No ring (the empty drum as dark as the background): the empty arc has no step of its own
      (or only a frame far out); the wall is where the bed ends, i.e. the concentric step on the
      bed rays beyond which the image looks like the empty drum (grain layers along the wall
      are followed by more grains).
    * Over the empty arc, a step softer than ``min_sharp`` (median sharpness of its edges,
      :func:`_ray_edges`) whose edges go both ways is a slope, not a wall: the flank of a
      glare spot by the wall.
    """
    if not hyps:
        return None

    def sup(h, mask):
        return (h.rays & mask).sum() / max(1, mask.sum())

    def bed_ends(h):
        # beyond the edge (each ray's own: the model may still be off) the bed rays look like the
        # empty drum; texture inside the bed does not (a quarter of the bed/empty contrast)
        gap = max(2.0 / r_px, 0.006)
        u0 = np.where(np.isfinite(h.ray_u), h.ray_u, h.u)  # each ray's own edge
        lev = _level_between(polar, rho, rho_m, h.rays & bed, u0 + gap, u0 + gap + 0.015)
        return np.isfinite(lev) and abs(lev - L_e) < 0.25 * abs(L_b - L_e)

    have_classes = empty.sum() >= 20 and bed.sum() >= 10
    if visible is not None:
        # a step on (nearly) every visible ray is a complete circle: the wall, or a ring's or a
        # frame's outer edge. A partial step more than 3 % (the ribs' reach) inside the
        # innermost one is then a wall only if it goes one way round on all its rays
        # (interior to ring: a faint dark ring, 93 % falling in random scene 026), is ribs'
        # tips or base, or lies on the bed rays alone (the bed's end, a moat). The soft slopes
        # of glare spots put steps of either sign (33-66 % rising) on 43 % of the empty rays at
        # every radius inside the wall (random scene 004: 0.78 R chosen, radius -30 %), and
        # glare that the level classes took for the empty arc carried one on all its rays,
        # 55-66 % rising (scene 027: -42 %)
        n_vis = max(1, int(visible.sum()))
        complete = [h for h in hyps if h.rays.sum() >= COMPLETE_SUPPORT * n_vis]
        if complete:
            u_c = complete[0].u

            def ribs(h):
                # ribs' tips and base: two steps within 3 % on complementary rays that
                # together close the circle (their edges on the bed arc go both ways; two
                # texture steps on ~45 % of the rays each overlap at random, cover ~70 %)
                return any(
                    abs(o.u - h.u) <= 0.03
                    and (o.rays | h.rays).sum() >= COMPLETE_SUPPORT * n_vis
                    and (o.rays & h.rays).sum() < 0.6 * min(o.rays.sum(), h.rays.sum())
                    for o in hyps
                    if o is not h
                )

            hyps = [
                h
                for h in hyps
                if h.u >= u_c - 0.03
                or (have_classes and sup(h, empty) < 0.1)
                or abs(h.rising - 0.5) >= ONE_WAY - 0.5
                or ribs(h)
            ]
    wall = None
    if have_classes:
        # a wall is a step going one way round; the flank of a glare spot a slope as wide as
        # the spot, with edges of either sign (random scene 1103: two spots of 0.07-0.1 R by
        # the wall, their flanks at 0.974-0.99 R on 78-91 % of the rays the level classes took
        # for the empty arc, sharpness 0.14-0.27 and 21-37 % rising, against the wall's
        # 0.86-0.90 and 91-100 %; the innermost was chosen, radius -3.8 %). Turning ribs
        # average into a band R - h..R whose two steps lie within the sharpness window
        # (0.43-0.46, random scene 1008) but go one way (93-100 % rising)
        on_empty = [h for h in hyps if sup(h, empty) >= 0.3
                    and (h.sharp >= min_sharp or abs(h.rising - 0.5) >= ONE_WAY - 0.5)]
        # a step seen all round the empty arc is a complete wall: a partial one just inside it
        # on the same rays is ripple or texture in front of it (MJPEG's ringing, 8x8 blocks
        # along the step), not ribs (whose tips hide the base: different rays)
        full = next((h for h in on_empty if sup(h, empty) >= 0.9), None)
        if full is not None:
            on_empty = [
                h
                for h in on_empty
                if h.u >= full.u
                or full.u - h.u > 0.03
                or (h.rays & full.rays & empty).sum() < 0.6 * (h.rays & empty).sum()
            ]
        if on_empty:
            wall = on_empty[0]
            for h in on_empty[1:]:
                if h.u - wall.u > 0.03 or wall is full:
                    break
                both = (h.rays & wall.rays & empty).sum()
                if both < 0.6 * min((h.rays & empty).sum(), (wall.rays & empty).sum()):
                    wall = h  # ribs: their base
        # the empty arc's step may be a frame beyond a ring-less wall: then just inside it the
        # bed rays show background (like the empty drum), not grains touching a wall (a moat
        # left by grains keeping off the wall is narrower than _MOAT_MAX, looked past here)
        if wall is not None:
            lev = _level_between(
                polar, rho, rho_m, bed, wall.u - _MOAT_MAX - 0.015, wall.u - _MOAT_MAX
            )
            frame_like = np.isfinite(lev) and abs(lev - L_e) < abs(lev - L_b)
        # "on the bed rays only": fewer empty rays than texture puts on them anyway (JPEG's
        # blocks and ringing put a step on 9 % of the empty rays at every radius: the bed's
        # end at 10.1 % was taken for an empty-arc step, and ringing outside it chosen, +1.5 %)
        partial = [sup(h, empty) for h in hyps if h.rays.sum() < COMPLETE_SUPPORT * bed.size]
        off_empty = max(0.1, 2.0 * float(np.median(partial))) if partial else 0.1
        inner = [
            h
            for h in hyps
            if (wall is None or (frame_like and h.u < wall.u - _MOAT_MAX))
            and sup(h, bed) >= 0.3
            and sup(h, empty) < off_empty
            and bed_ends(h)
        ]
        if inner:
            # the outermost well-supported one: grain layers lie inside the bed's end, and
            # ringing outside it is carried by part of the bed rays only (38 % against 100 %)
            best = max(sup(h, bed) for h in inner)
            wall = [h for h in inner if sup(h, bed) >= 0.6 * best][-1]
    if wall is None and have_classes:
        return None  # nothing concentric where the bed ends: the caller looks ray by ray
    if wall is None:
        best = max(h.rays.sum() for h in hyps)
        wall = next(h for h in hyps if h.rays.sum() >= 0.45 * best)
    return wall


def _bed_end_points(polar, rho, edges, bed, L_e, L_b, model, phi, rng):
    """Circle through the points where the bed ends, ray by ray (no ring, model still off).

    On each bed ray, the innermost step beyond which the image looks like the empty drum for
    3 px while it looked like the bed just inside. RANSAC drops the surface's own ends.
    Returns a :class:`_RimModel` or None.
    """
    d_rho = float(rho[1] - rho[0])
    n = polar.shape[1]
    j = np.clip(np.round((edges["rho"] - rho[0]) / d_rho).astype(int), 0, n - 1)
    ia = edges["ray"]
    k2, k5 = int(round(2.0 / d_rho)), int(round(5.0 / d_rho))
    out = polar[ia[:, None], np.clip(j[:, None] + np.arange(k2, k5)[None, :], 0, n - 1)]
    inn = polar[ia[:, None], np.clip(j[:, None] - np.arange(k2, k5)[None, :], 0, n - 1)]
    contrast = abs(L_b - L_e)
    with np.errstate(all="ignore"):
        ok = (
            bed[ia]
            & (np.nanmax(np.abs(out - L_e), axis=1) < 0.25 * contrast)
            & (np.abs(np.nanmedian(inn, axis=1) - L_e) > 0.5 * contrast)
        )
    if ok.sum() < 20:
        return None
    idx = np.nonzero(ok)[0]
    idx = idx[np.lexsort((edges["rho"][idx], ia[idx]))]
    first = idx[np.r_[True, ia[idx][1:] != ia[idx][:-1]]]
    x = model.cx + edges["rho"][first] * np.cos(phi[ia[first]])
    y = model.cy + edges["rho"][first] * np.sin(phi[ia[first]])
    inl = _ransac_circle(x, y, max(0.75, 0.004 * model.a_px), rng, max_trials=500)
    if inl is None:
        return None
    cx, cy, r, _ = _fit_circle_geometric(x[inl], y[inl], (model.cx, model.cy), model.a_px)
    return _RimModel(cx, cy, r, r)


def _shape_of_complete_step(hyps, edges, model, phi, visible, u_wall, tol_u, rng):
    """``(axis_ratio, psi_img)`` of the best-supported concentric step outside the wall when
    it closes the circle (an ellipse through 60 % of the visible rays, all round) and
    is clearly an ellipse (fits better than a circle, ratio below :data:`ROUND_AXIS_RATIO`);
    None otherwise.

    Its edges are picked within 2 % of R at least, and a RANSAC ellipse keeps those on it:
    against the wall's circle (1.2 px off-centre on a drawn 0.9925 rim under JPEG at q = 40,
    the wall seen on the bed arc only) the outer edge strayed beyond 1 % on an arc of 86 deg.
    """
    out = [h for h in hyps if h.u > u_wall + tol_u and h.rays.sum() >= 0.5 * visible.sum()]
    if not out:
        return None
    h = max(out, key=lambda o: o.rays.sum())
    pick = _nearest_per_ray(edges, np.full(len(phi), h.u), max(tol_u, 0.02), visible)
    x = model.cx + edges["rho"][pick] * np.cos(phi[edges["ray"][pick]])
    y = model.cy + edges["rho"][pick] * np.sin(phi[edges["ray"][pick]])
    inl = _ransac_ellipse(x, y, max(0.5, 0.003 * model.a_px), rng)
    if inl is None or inl.sum() < 0.6 * visible.sum():
        return None
    x, y = x[inl], y[inl]
    # it closes the circle: no gap wider than 20 deg between its points
    t = np.sort(np.arctan2(y - model.cy, x - model.cx))
    if np.diff(np.r_[t, t[0] + 2 * np.pi]).max() > np.radians(20.0):
        return None
    ell = _fit_ellipse(x, y)
    if ell is None:
        return None
    circ = _fit_circle_geometric(x, y, (model.cx, model.cy), h.u * model.a_px)
    res_c = np.hypot(x - circ[0], y - circ[1]) - circ[2]
    q = ell[3] / ell[2]
    if 0.8 < q < ROUND_AXIS_RATIO and np.median(np.abs(_ellipse_residuals(x, y, ell))) <= (
        0.7 * np.median(np.abs(res_c))
    ):
        return q, ell[4]
    return None


def _fit_circle_in_shape(x, y, q, psi_img, c0, r0):
    """Centre and major semi-axis of the ellipse of axis ratio ``q`` and direction
    ``psi_img`` through the points: a circle fit once that shape is undone (rotated to the
    axes, the minor one stretched by ``1/q``)."""
    c, s = math.cos(psi_img), math.sin(psi_img)
    u, v = c * x + s * y, (-s * x + c * y) / q
    u0, v0 = c * c0[0] + s * c0[1], (-s * c0[0] + c * c0[1]) / q
    uc, vc, a, _ = _fit_circle_geometric(u, v, (u0, v0), r0)
    vc = vc * q
    return float(c * uc - s * vc), float(s * uc + c * vc), float(a)


def _nearest_per_ray(edges, ref_u, tol, rays):
    """Per ray in ``rays``: the index of the edge nearest ``ref_u[ray]``, if within ``tol``."""
    d = np.abs(edges["u"] - ref_u[edges["ray"]])
    order = np.lexsort((d, edges["ray"]))
    first = order[np.r_[True, edges["ray"][order][1:] != edges["ray"][order][:-1]]]
    return first[(d[first] < tol) & rays[edges["ray"][first]]]


def _ellipse_residuals(x, y, ell):
    """Radial distances of the points to the ellipse ``(cx, cy, a, b, psi_img)``."""
    return np.hypot(x - ell[0], y - ell[1]) - _ellipse_radius(
        np.arctan2(y - ell[1], x - ell[0]), ell[2], ell[3], ell[4]
    )


def _ransac_ellipse(x, y, tol, rng, max_trials=400):
    """Inlier mask of the best-supported ellipse through the points (None if hopeless).

    Samples of 6 points, each fitted by ``cv2.fitEllipseDirect``; the inliers are the points
    within ``tol`` (radially) of it. 400 samples find an ellipse carrying half the points with
    a probability of 1 - 2e-3 (``(1 - 0.5**6)**400``), in ~0.1 s.
    """
    n = len(x)
    if n < 20:
        return None
    best, best_n = None, 0
    for _ in range(max_trials):
        i = rng.choice(n, 6, replace=False)
        ell = _fit_ellipse(x[i], y[i])
        if ell is None or not ell[3] > 0.8 * ell[2]:
            continue
        inl = np.abs(_ellipse_residuals(x, y, ell)) < tol
        k = int(inl.sum())
        if k > best_n:
            best, best_n = inl, k
    return best if best_n >= 10 else None


def _fit_ellipse(x, y):
    """Least-squares ellipse (``cv2.fitEllipseDirect``) -> ``(cx, cy, a, b, psi_img)``, ``a >= b``.

    ``psi_img`` is the major axis' direction in image coordinates (from +x towards +y down).
    """
    x0, y0 = float(np.mean(x)), float(np.mean(y))  # centred: float32 keeps sub-pixel detail
    pts = np.column_stack([x - x0, y - y0]).astype(np.float32)
    if len(pts) < 6:
        return None
    (ex, ey), (w, h), ang = cv2.fitEllipseDirect(pts)
    if not (np.isfinite([ex, ey, w, h, ang]).all() and w > 0 and h > 0):
        return None
    a, b, psi = (0.5 * w, 0.5 * h, ang) if w >= h else (0.5 * h, 0.5 * w, ang + 90.0)
    return x0 + float(ex), y0 + float(ey), float(a), float(b), math.radians(psi % 180.0)


def _circle_sigmas(x, y, cx, cy, r, rms):
    """1-sigma of centre (largest axis) and radius of a geometric circle fit on these points."""
    dx, dy = x - cx, y - cy
    d = np.maximum(np.hypot(dx, dy), 1e-9)
    J = np.column_stack([-dx / d, -dy / d, -np.ones_like(d)])
    try:
        cov = np.linalg.inv(J.T @ J) * max(rms, 0.1) ** 2
    except np.linalg.LinAlgError:
        return np.inf, np.inf
    return float(np.sqrt(np.linalg.eigvalsh(cov[:2, :2]).max())), float(np.sqrt(cov[2, 2]))


def _jackknife_rim(xs, ys, center, refit, n_sections: int = 8):
    """Delete-one-section jackknife of the rim's centre and radius over arc sections.

    Parameters
    ----------
    xs, ys : 1-D arrays
        The edge points of the final fit.
    center : (float, float)
        The fitted centre (the points' angles are taken about it).
    refit : callable
        ``refit(mask) -> (cx, cy, radius)``: the final fit redone on ``xs[mask], ys[mask]``.
    n_sections : int
        Equal-angle sections of the arc the points cover.

    Returns
    -------
    (float, float)
        1-sigma of the centre (largest axis of its jackknife covariance) and of the radius,
        px: ``sqrt((n-1)/n sum (c_i - c_mean)^2)`` over the ``n`` refits. Infinite when fewer
        than three sections could be left out.

    Notes
    -----
    The fit's own sigma (:func:`_circle_sigmas`) treats the points as independent; grains
    at the wall pull its step inward by an amount shared along tens of degrees of arc, so
    that sigma is several times too small on a short arc (random scene 1105: 0.076 px, the
    centre 0.48 px off). Leaving whole sections out lets that shared error show.
    """
    ang = np.arctan2(ys - center[1], xs - center[0])
    order = np.sort(ang)
    gaps = np.diff(np.r_[order, order[0] + 2 * np.pi])
    start = order[(int(np.argmax(gaps)) + 1) % len(order)]  # the arc begins after its gap
    t = np.mod(ang - start, 2 * np.pi)
    span = max(float(t.max()), 1e-9)
    section = np.minimum((t / span * n_sections).astype(int), n_sections - 1)
    fits = []
    for k in range(n_sections):
        keep = section != k
        if keep.all() or keep.sum() < 20:
            continue  # an empty section changes nothing; too few points left fit nothing
        f = refit(keep)
        if f is not None and np.all(np.isfinite(f[:3])):
            fits.append(f[:3])
    n = len(fits)
    if n < 3:
        return math.inf, math.inf
    f = np.asarray(fits, float)
    dev = f - f.mean(axis=0)
    cov = (n - 1) / n * (dev[:, :2].T @ dev[:, :2])
    return (float(np.sqrt(np.linalg.eigvalsh(cov).max())),
            float(np.sqrt((n - 1) / n * np.sum(dev[:, 2] ** 2))))


#: The design's bar on the rim (centre and radius), fraction of R.
RIM_BAR = 0.003
#: ``rim_uncertain`` is warned when the arc-section jackknife 1-sigma of the centre or the
#: radius exceeds this fraction of R: a third of :data:`RIM_BAR`, so that a 3-sigma error
#: could cross the bar.
RIM_UNCERTAIN = RIM_BAR / 3


def rim_uncertain_warning(radius_px, center_jackknife_px, radius_jackknife_px, arc_deg):
    """The ``rim_uncertain`` warning ({code, message}) of a detected rim, or None.

    Parameters
    ----------
    radius_px : float
        The rim's radius (major semi-axis).
    center_jackknife_px, radius_jackknife_px : float or None
        Arc-section jackknife 1-sigma of the centre and radius (:class:`RimFit`); None: not
        measured (geometry given, an old calibration), no warning.
    arc_deg : float or None
        Angular extent of the wall's edge points.
    """
    if center_jackknife_px is None or radius_jackknife_px is None:
        return None
    bound = RIM_UNCERTAIN * radius_px
    if max(center_jackknife_px, radius_jackknife_px) <= bound:
        return None
    # the span outside the largest gap: the wall may be seen on only part of it
    arc = "" if arc_deg is None else f" within an arc of {arc_deg:.0f} deg"
    return {
        "code": "rim_uncertain",
        "message": (
            f"rim uncertain: the wall was seen{arc}, and refitting it with each eighth of "
            f"that arc left out moves the centre by +/- {center_jackknife_px:.2f} px "
            f"({center_jackknife_px / radius_px:.2%} of R) and the radius by +/- "
            f"{radius_jackknife_px:.2f} px ({radius_jackknife_px / radius_px:.2%}), more "
            f"than {RIM_UNCERTAIN:.2%} of R: the edge found is not the same circle all along "
            "(where only the bed shows the wall, its grains pull the edge in unevenly); "
            "light the drum's inside or its ring, take a longer clip, or give "
            "--center-px X,Y --radius-px R measured on a calibration image"
        ),
    }


@dataclass(frozen=True)
class RimFit:
    """Diagnostics of the rim detection (the DrumFrame is the result; this is the why).

    ``radius_px`` is the major semi-axis when the rim is an ellipse; ``axis_ratio`` the minor
    over the major one (1.0 when within 0.2 % of a circle) and ``ellipse_angle_deg`` the major
    axis' direction, counter-clockwise on screen from image +x (DrumFrame's conventions).
    """

    center_px: tuple[float, float]
    radius_px: float
    rms_px: float  # RMS distance of the edge points to the fitted rim
    support: float  # fraction of the rays (inside the image) with an edge on the rim
    n_points: int
    strongest_radius_px: float  # the best-supported circle (maybe the ring's outer edge)
    spread_drop: float = 0.0  # kept for old callers (the spread criterion is gone)
    axis_ratio: float = 1.0
    ellipse_angle_deg: float = 0.0
    arc_deg: float = 360.0  # angular extent of the rays carrying the rim
    center_sigma_px: float = 0.0  # 1-sigma of the centre from the fit
    radius_sigma_px: float = 0.0
    # 1-sigma of the centre and radius by a jackknife over 8 arc sections (_jackknife_rim):
    # the error shared along the arc that the fit's sigma misses
    center_jackknife_px: float = 0.0
    radius_jackknife_px: float = 0.0


GIVE_GEOMETRY = "give the geometry by hand: --center-px X,Y --radius-px R (with --drum-diameter)"

#: A rim closer to a circle than this (minor/major) is stored as a circle.
ROUND_AXIS_RATIO = 0.998


def find_rim(
    mean_image: np.ndarray,
    *,
    min_radius_px: float | None = None,
    max_radius_px: float | None = None,
    n_angles: int = 720,
    min_support: float = 0.25,
    max_rel_sigma: float = 0.001,
    seed: int = 0,
) -> RimFit:
    """Inner wall of the drum (its step edge: centre, radius, ellipse) on a time-averaged image.

    Parameters
    ----------
    mean_image : 2-D array
        Time-averaged frame (any dtype): moving grains are blurred, the rim is sharp.
    min_radius_px, max_radius_px : float, optional
        Search range of the rim radius; default 15 % .. 55 % of the smaller image side.
    n_angles : int
        Rays used to collect edge points around the circumference.
    min_support : float
        Least fraction of rays (bed arc or empty arc) that must carry the wall.
    max_rel_sigma : float
        Refuse when the fit pins the centre or the radius less well than this fraction of R
        (1-sigma; 0.1 % keeps 3-sigma within the 0.3 % bar): a wall seen on a short arc only.
    seed : int
        Seed of the RANSAC sampling of the first stage (the result is deterministic).

    Returns
    -------
    RimFit

    Raises
    ------
    drumpiv.errors.InputError
        No rim found, or too little of it seen to pin it; the message names
        ``--center-px X,Y --radius-px R``.

    Notes
    -----
    1. ``cv2.HoughCircles`` on a downscaled copy proposes circles; RANSAC
       (:func:`_ransac_circle`, vectorised) on the radial-derivative peaks near them keeps the
       best-supported one. It may be a ring's outer edge or a frame: only its centre is used.
    2. From that centre, rays sample the full-resolution image (smoothed by 0.5 px); every
       peak of the radial derivative above three times the image's noise is a step edge, its
       position where the profile crosses halfway between the step's two levels.
    3. Concentric edges (the same radius, relative to the current rim model, on many rays) are
       the histogram peaks of those radii; the wall is chosen among them by what it is
       physically (:func:`_choose_wall`: the innermost step of the empty arc, the base of ribs,
       where the bed ends when the drum has no ring), not by the number of rays; a step that
       closes the circle bounds it from inside (partial steps well inside it, of either sign,
       are glare and texture).
    4. The wall's edge points (one per ray, near the level of the wall on the empty rays and,
       apart, on the bed rays) are fitted by a geometric circle and an ellipse
       (``cv2.fitEllipseDirect``); the empty arc alone when it pins the rim by itself (grains
       at the wall pull its step inward unevenly). The model is updated and steps 2-4
       repeated from its centre. An ellipse closer than ``ROUND_AXIS_RATIO`` to a circle is
       reported as the circle. A wall seen on part of the circumference only takes the shape
       (axis ratio, direction) of the complete step around it when that is an ellipse.
    5. The rim is refused when the fit's 1-sigma of the centre or the radius (from the
       points' scatter about the fitted rim) exceeds ``max_rel_sigma`` R: a wall seen on too
       short an arc (no ring, the bed touching the wall over 82 deg: sigma 0.11 px at
       R = 345 px, accepted; a 30-50 deg arc: 2-12 px, refused).

    Measured on independently drawn drums (tests/test_rim.py, 640x480, R = 201 px): bright,
    dark and no ring, ribs, frame and bolts, lighting gradient and glare: centre and radius
    within 0.15 px.
    """
    img01 = _normalise(mean_image)
    h, w = img01.shape
    r_min = 0.15 * min(h, w) if min_radius_px is None else float(min_radius_px)
    r_max = 0.55 * min(h, w) if max_radius_px is None else float(max_radius_px)
    cands = _hough_candidates(img01, r_min, r_max)
    if not cands:
        raise InputError(
            f"no drum rim found: no circle of plausible size in the image; {GIVE_GEOMETRY}"
        )
    img_c = cv2.GaussianBlur(img01, (0, 0), 0.5)
    rng = np.random.default_rng(seed)

    best = None
    for cx0, cy0, r0 in cands[:3]:
        if best is not None and best[3] >= 0.8:
            break  # a well-supported circle already: the other proposals are not needed
        x, y, ia = _rim_edge_points(img_c, cx0, cy0, 0.8 * r0, 1.2 * r0, n_angles, "all")
        keep = np.ones(len(x), bool)
        for _ in range(4):
            sub = np.nonzero(keep)[0]
            inl = _ransac_circle(x[sub], y[sub], max(0.75, 0.004 * r0), rng, max_trials=1000)
            if inl is None:
                break
            idx = sub[inl]
            keep[idx] = False
            cx, cy, r, _ = _fit_circle_geometric(x[idx], y[idx], (cx0, cy0), r0)
            if not (r_min <= r <= 1.05 * r_max and np.hypot(cx - cx0, cy - cy0) < 0.1 * r0):
                continue
            support = len(np.unique(ia[idx])) / max(1, _visible_rays(cx, cy, r, (h, w), n_angles))
            if best is None or support > best[3]:
                best = (cx, cy, r, support)
    if best is None or best[3] < 0.5 * min_support:
        raise InputError(
            "no drum rim found: no circle has edges on enough of its circumference; "
            + GIVE_GEOMETRY
        )
    r_strong = float(best[2])

    img_s = cv2.GaussianBlur(img01, (0, 0), 0.5)
    # the halfway crossings on the unclipped levels (they need the step's true floor)
    img_u = cv2.GaussianBlur(_normalise(mean_image, clip=False), (0, 0), 0.5)
    model = _RimModel(best[0], best[1], r_strong, r_strong)
    fit = None
    rel_rms = 1.0  # RMS of the last fit over R: how far the model still is from the edge
    for it in range(4):
        # histogram width and pick tolerance (fractions of R) narrow as the model improves
        # (wide first: a coarse centre, an ellipse fitted by a circle)
        if it == 0 or rel_rms > 0.003:
            sigma_u, tol_u = 0.012, 0.03
        elif it == 1:
            sigma_u, tol_u = 0.004, 0.01
        else:
            sigma_u, tol_u = 0.0015, max(1.0 / model.a_px, 0.004)
        polar, rho, phi, rho_m, edges = _ray_edges(
            img_s, model, n_angles, 0.75, 1.2, img_levels=img_u
        )
        visible = np.isfinite(polar[:, np.searchsorted(rho, min(rho_m.max(), rho[-1] - 1))])
        every_step = hyps = _hypotheses(edges, n_angles, visible, sigma_u, tol_u)
        empty, bed, L_e, L_b = _ray_classes(polar, rho, rho_m, phi, visible)
        if fit is not None and empty.sum() >= 20:
            # the model was fitted to a step seen on the empty arc: looking again refines it
            # within the first look's tolerance, or moves to where the bed ends (a ring-less
            # wall inside it: steps on the bed rays alone). Random scene 1004, a barrel-bent
            # rim: at the second look the wall, at 1.00, was on 83 % of the rays only, and a
            # glare step at 0.79 of either sign taken for it: radius -53 %. A complete step
            # inside it is kept too: the inner wall of a ring whose outer edge the first look
            # took (the 1080p lab case: the wall at 0.921, on 100 % of the empty rays, the
            # ring's outer edge at 1.00; dropped, radius +8.6 %); 1004's glare covered 32 %
            hyps = [h for h in hyps
                    if abs(h.u - 1.0) <= 0.03 or (h.rays & empty).sum() < 0.1 * empty.sum()
                    or (h.u < 1.0 and (h.rays & empty).sum() >= COMPLETE_SUPPORT * empty.sum())]
        # steps too soft for a wall are passed over once the model is near the rim (its first
        # look, around a circle that may miss an ellipse by 2 %, mixes wall, ring and texture
        # edges in one histogram peak: a 4 % ellipse drawn with a ring came out +6.8 %)
        wall = _choose_wall(hyps, empty, bed, L_e, L_b, polar, rho, rho_m, model.a_px, tol_u,
                            visible, min_sharp=MIN_SHARP if it else 0.0)
        seen_on_empty = wall is not None and (wall.rays & empty).sum() >= 0.1 * empty.sum()
        if it == 0 and empty.sum() >= 20 and not seen_on_empty:
            # a concentric step carried by most of the empty arc is a wall there (a ring):
            # the innermost such step, not the bed-end search (which follows a dark moat
            # between bed and wall: a round 960x720 synth rim came out an ellipse, q = 0.975)
            ringed = [h for h in hyps if (h.rays & empty).sum() >= 0.5 * empty.sum()]
            if ringed:
                wall, seen_on_empty = ringed[0], True
        if it == 0 and empty.sum() >= 20 and not seen_on_empty:
            # no wall over the empty arc (no ring): the first stage's circle is then a guess
            # from grain texture (tens of px off on a short bed arc), and the step "chosen"
            # from it a piece of the wall's arc at best; look ray by ray where the bed ends
            found = _bed_end_points(polar, rho, edges, bed, L_e, L_b, model, phi, rng)
            if found is not None:
                model, rel_rms = found, 0.0  # look again from there (concentric now)
                continue
        if wall is None:
            raise InputError(f"no drum rim found: no concentric step edge; {GIVE_GEOMETRY}")
        # one edge per ray: the one nearest the wall, within tolerance. The wall's step sits at a
        # different u on the empty arc (the clean step) and on the bed arc (where grains end,
        # up to a grain's shading inside it): each class is picked around its own level, or a
        # window centred on the blend of the two (the histogram peak) cuts the empty arc's
        # outer half off, and the fit follows the bed inward.
        tol = tol_u
        ref = np.full(n_angles, wall.u)
        for cls in (empty, bed):
            sel = _nearest_per_ray(edges, ref, 2 * tol, visible & cls)
            if len(sel) >= 20:
                ref[cls] = float(np.median(edges["u"][sel]))
        pick = _nearest_per_ray(edges, ref, tol, visible & (wall.rays | empty | bed))
        # Over the empty drum the wall is a clean step; where grains touch it, their shading
        # (dark rims of lit spheres, gaps between grains) pulls the step inward by a fraction
        # of a pixel to a pixel or two, and unevenly along the arc (so no single offset takes
        # it out). Fit on the empty arc alone whenever that arc pins the centre and radius by
        # itself within the refusal bound (1-sigma; measured on R = 100 px drums with a dark
        # 6 px ring: a 145 deg empty arc gives 0.08 px and the centre within 0.1 px, while
        # adding the bed arc shrinks the statistical sigma to 0.02 px but moves the centre by
        # 0.2-0.6 px).
        on_empty = empty[edges["ray"][pick]]
        if it and on_empty.sum() >= 40:
            pe = pick[on_empty]
            xe = model.cx + edges["rho"][pe] * np.cos(phi[edges["ray"][pe]])
            ye = model.cy + edges["rho"][pe] * np.sin(phi[edges["ray"][pe]])
            ce = _fit_circle_geometric(xe, ye, (model.cx, model.cy), model.a_px)
            if max(_circle_sigmas(xe, ye, *ce)) <= max_rel_sigma * ce[2]:
                pick, on_empty = pe, on_empty[on_empty]
        if len(pick) < 20:
            raise InputError(f"no drum rim found: too few edge points on the wall; {GIVE_GEOMETRY}")
        x = model.cx + edges["rho"][pick] * np.cos(phi[edges["ray"][pick]])
        y = model.cy + edges["rho"][pick] * np.sin(phi[edges["ray"][pick]])
        bed_pts = ~on_empty if (it and on_empty.sum() >= 20 and (~on_empty).sum() >= 20) else None
        if bed_pts is not None:
            # a short empty arc: the centre from every ray, the radius from the empty arc (the
            # bed's points get their own radius offset)
            circ = _fit_circle_offset(x, y, bed_pts, (model.cx, model.cy), model.a_px)
        else:
            circ = _fit_circle_geometric(x, y, (model.cx, model.cy), model.a_px)
        ell = _fit_ellipse(x, y) if len(pick) >= 40 and bed_pts is None else None
        if ell is not None and it == 0 and circ[3] > 0.003 * circ[2] and empty.sum() >= 40:
            # the first picks around a circle that misses an ellipse (a 4 % one, the first
            # stage's circle ~10 px off) mix the wall with the ring's edge where the circle
            # crosses between them, and the algebraic fit bends to them. Over the empty arc
            # the wall is each ray's innermost step: the best-supported ellipse through those
            sel = np.nonzero(empty[edges["ray"]] & (edges["u"] > 0.85))[0]
            sel = sel[np.lexsort((edges["rho"][sel], edges["ray"][sel]))]
            sel = sel[np.r_[True, edges["ray"][sel][1:] != edges["ray"][sel][:-1]]]
            xi = model.cx + edges["rho"][sel] * np.cos(phi[edges["ray"][sel]])
            yi = model.cy + edges["rho"][sel] * np.sin(phi[edges["ray"][sel]])
            inl = _ransac_ellipse(xi, yi, max(0.75, 0.004 * circ[2]), rng)
            if inl is not None and inl.sum() >= 0.5 * len(sel):
                # this iteration's rim is then fitted on those points alone, unless they lie
                # well inside the chosen wall: glare taken for the empty arc by the level
                # classes has inner steps of its own (random scene 1000: 0.93 of the wall),
                # while a missed ellipse's wall lies at or beyond the blend (a 4 % one: 1.07)
                c_in = _fit_circle_geometric(xi[inl], yi[inl], (model.cx, model.cy), model.a_px)
                if c_in[2] >= 0.97 * wall.u * model.a_px:
                    x, y, on_empty = xi[inl], yi[inl], np.ones(int(inl.sum()), bool)
                    circ = c_in
                    ell = _fit_ellipse(x, y) or ell
        if ell is not None:
            # an ellipse only where it fits clearly better than the circle (the algebraic fit
            # bends to a few outliers on a partial arc)
            res_e = np.hypot(x - ell[0], y - ell[1]) - _ellipse_radius(
                np.arctan2(y - ell[1], x - ell[0]), ell[2], ell[3], ell[4]
            )
            res_c = np.hypot(x - circ[0], y - circ[1]) - circ[2]
            if np.median(np.abs(res_e)) > 0.7 * np.median(np.abs(res_c)):
                ell = None
        if ell is not None and ell[3] / ell[2] < ROUND_AXIS_RATIO and ell[3] / ell[2] > 0.8:
            # residuals to the ellipse: drop outliers (3 MAD) and refit
            res = np.hypot(x - ell[0], y - ell[1]) - _ellipse_radius(
                np.arctan2(y - ell[1], x - ell[0]), ell[2], ell[3], ell[4]
            )
            mad = np.median(np.abs(res - np.median(res))) * 1.4826
            keep = np.abs(res - np.median(res)) < max(3 * mad, 0.3)
            ell = _fit_ellipse(x[keep], y[keep]) or ell
            model = _RimModel(*ell)
            rms = float(np.sqrt(np.mean(res[keep] ** 2)))
            xs, ys = x[keep], y[keep]
            circ = _fit_circle_geometric(xs, ys, (ell[0], ell[1]), ell[2])

            # in the ellipse's shape: a free ellipse on part of an arc swings its axes (random
            # scene 1103, 219 deg: the centre by 27 % of R with an eighth left out)
            def refit(m, xs=xs, ys=ys, shape=(model.b_px / model.a_px, model.psi_img),
                      c0=(model.cx, model.cy), a0=model.a_px):
                return _fit_circle_in_shape(xs[m], ys[m], *shape, c0, a0)
        else:
            res = np.hypot(x - circ[0], y - circ[1]) - circ[2]
            if bed_pts is not None:
                res = res - np.where(bed_pts, circ[4], 0.0)
            mad = np.median(np.abs(res - np.median(res))) * 1.4826
            keep = np.abs(res - np.median(res)) < max(3 * mad, 0.3)
            xs, ys = x[keep], y[keep]
            if bed_pts is not None:
                circ = _fit_circle_offset(xs, ys, bed_pts[keep], circ[:2], circ[2])
            else:
                circ = _fit_circle_geometric(xs, ys, circ[:2], circ[2])

            def refit(m, xs=xs, ys=ys, bp=None if bed_pts is None else bed_pts[keep],
                      c0=circ[:2], r0=circ[2], dl=circ[4] if bed_pts is not None else 0.0):
                if bp is None or not bp[m].any():
                    return _fit_circle_geometric(xs[m], ys[m], c0, r0)
                if bp[m].all():  # the bed's points only: their radius less the bed's offset
                    f = _fit_circle_geometric(xs[m], ys[m], c0, r0 + dl)
                    return f[0], f[1], f[2] - dl
                return _fit_circle_offset(xs[m], ys[m], bp[m], c0, r0)
            model = _RimModel(circ[0], circ[1], circ[2], circ[2])
            rms = circ[3]
        fit = (model, rms, xs, ys, wall, visible, circ, refit)
        # what is left for a wider search: the ellipse the circle misses (a cos 2 phi pattern
        # of the residuals), not the scatter of ribs or grains
        t = np.arctan2(ys - model.cy, xs - model.cx)
        res = np.hypot(xs - model.cx, ys - model.cy) - model.radius_along(t)
        A = np.column_stack([np.cos(2 * t), np.sin(2 * t), np.ones_like(t)])
        coef, *_ = np.linalg.lstsq(A, res, rcond=None)
        rel_rms = float(np.hypot(coef[0], coef[1])) / model.a_px
    model, rms, xs, ys, wall, visible, circ, refit = fit
    if model.a_px == model.b_px and wall.rays.sum() < COMPLETE_SUPPORT * visible.sum():
        # the wall seen on part of the circumference (no ring: where the bed ends) fits a
        # circle as well as an ellipse; a complete step around it (the ring's outer edge, a
        # frame) lies in the same plane and has the same shape (random scene 010: q = 0.9925,
        # the wall's circle the mean of the axes, -0.42 % of the major one)
        shape = _shape_of_complete_step(every_step, edges, model, phi, visible, wall.u, tol_u, rng)
        if shape is not None:
            cx, cy, a = _fit_circle_in_shape(xs, ys, *shape, (model.cx, model.cy), model.a_px)

            def refit(m, c0=(cx, cy), a0=a):
                return _fit_circle_in_shape(xs[m], ys[m], *shape, c0, a0)
            model = _RimModel(cx, cy, a, a * shape[0], shape[1])
            rms = float(np.sqrt(np.mean(_ellipse_residuals(xs, ys, (cx, cy, a, a * shape[0],
                                                                    shape[1])) ** 2)))
    ang = np.sort(np.arctan2(ys - model.cy, xs - model.cx))
    gaps = np.diff(np.r_[ang, ang[0] + 2 * np.pi])
    arc_deg = float(np.degrees(2 * np.pi - gaps.max()))
    # the scatter about the fitted rim (the ellipse's when it is one: a circle's RMS on an
    # ellipse is its shape, not the points' noise)
    sig_c, sig_r = _circle_sigmas(xs, ys, model.cx, model.cy, model.a_px, rms)
    jk_c, jk_r = _jackknife_rim(xs, ys, (model.cx, model.cy), refit)
    # rays with a step within 1 % (at least 1.5 px) of the fitted rim, over the visible ones
    # (the bed's lattice of grains leaves rays where the wall's own step is blurred)
    band = max(1.5 / model.a_px, 0.01)
    near = np.zeros(len(visible), bool)
    near[edges["ray"][np.abs(edges["u"] - wall.u) < band]] = True
    support = float((near & visible).sum() / max(1, visible.sum()))
    r = model.a_px
    if support < 0.5 * min_support or max(sig_c, sig_r) > max_rel_sigma * r:
        raise InputError(
            f"rim not pinned: the wall (r = {r:.1f} px) is seen on an arc of {arc_deg:.0f} deg "
            f"only ({support:.0%} of the circumference), centre +/- {sig_c:.2f} px, radius "
            f"+/- {sig_r:.2f} px, more than {max_rel_sigma:.1%} of R; {GIVE_GEOMETRY}"
        )
    q = model.b_px / model.a_px
    return RimFit(
        center_px=(float(model.cx), float(model.cy)),
        radius_px=float(r),
        rms_px=float(rms),
        support=support,
        n_points=int(len(xs)),
        strongest_radius_px=r_strong,
        axis_ratio=1.0 if q >= ROUND_AXIS_RATIO else float(q),
        # image psi is clockwise on screen (y down); DrumFrame's angle is counter-clockwise
        ellipse_angle_deg=0.0
        if q >= ROUND_AXIS_RATIO
        else float((-np.degrees(model.psi_img) + 90.0) % 180.0 - 90.0),
        arc_deg=arc_deg,
        center_sigma_px=sig_c,
        radius_sigma_px=sig_r,
        center_jackknife_px=jk_c,
        radius_jackknife_px=jk_r,
    )


def detect_drum(
    mean_image: np.ndarray,
    *,
    drum_diameter_m: float,
    fit: RimFit | None = None,
    **find_rim_kw,
) -> DrumFrame:
    """Drum frame (centre, inner radius, scale) from a time-averaged image.

    Parameters
    ----------
    mean_image : 2-D array
        Time-averaged frame, e.g. :func:`drumpiv.camera.video.mean_image`.
    drum_diameter_m : float
        Known inner diameter of the drum (0.28 m for the paper's drum); sets ``m_per_px``.
    fit : RimFit, optional
        The rim already found on this image (:func:`find_rim` is then not run again).
    **find_rim_kw
        Passed to :func:`find_rim` (radius search range, rays, support).

    Returns
    -------
    DrumFrame
        ``m_per_px = drum_diameter_m / (2 radius_px)``.
    """
    if not (np.isfinite(drum_diameter_m) and drum_diameter_m > 0):
        raise InputError(f"drum diameter must be a positive length in m, got {drum_diameter_m!r}")
    rim = find_rim(mean_image, **find_rim_kw) if fit is None else fit
    return DrumFrame(
        center_px=rim.center_px,
        radius_px=rim.radius_px,
        m_per_px=float(drum_diameter_m) / (2.0 * rim.radius_px),
        axis_ratio=rim.axis_ratio,
        ellipse_angle_deg=rim.ellipse_angle_deg,
    )


#: The wall found on the extreme image replaces the mean image's when it lies between these
#: fractions of R further out (ribs only ever hide the wall behind them: a wall found inside
#: is the mean image's or noise), with its centre within :data:`RIBS_CENTRE_TOL` R. The lower
#: bound is above the extreme image's own bias on rib-less drums with a dark ring (the wall's
#: step found 0.12-0.15 % further out on the per-pixel maximum: random scenes 002, 004, 005),
#: and below the least gain of ribs worth finding (0.8 mm ribs in a 280 mm drum: 0.29 %;
#: lower ones leave the mean image's rim within 0.2 %).
RIBS_GAIN = (0.002, 0.02)
#: The centre may move by up to 0.5 % R: on a tilted camera the mean image's ellipse through
#: the ribs' band was 0.36 % R off-centre (random scene 000; on the extreme image 0.01 %).
RIBS_CENTRE_TOL = 0.005
#: Least motion at the wall (:func:`_motion_at_wall`) for ribs to be looked for behind it.
RIBS_MOTION = 0.15


def _ring_levels(img: np.ndarray, drum: DrumFrame) -> tuple[float, float]:
    """Median level just inside the wall (0.90-0.96 R) and just outside it (1.02-1.06 R)."""
    cx, cy = drum.center_px
    R = drum.radius_px
    ang = np.linspace(0.0, 2.0 * np.pi, 720, endpoint=False)

    def level(a, b):
        rr = np.linspace(a, b, 5)[:, None] * R
        x = np.clip(np.rint(cx + rr * np.cos(ang)).astype(int), 0, img.shape[1] - 1)
        y = np.clip(np.rint(cy + rr * np.sin(ang)).astype(int), 0, img.shape[0] - 1)
        return float(np.median(img[y, x]))

    return level(0.90, 0.96), level(1.02, 1.06)


def _motion_at_wall(extremes: dict, drum: DrumFrame, contrast: float, band_px: float = 2.0,
                    n_angles: int = 720) -> float:
    """How much more the image changes over time just inside the wall than beside it, over
    the wall's contrast (the median over the rays of the excess of the temporal range,
    max - min, in the ``band_px`` inside the wall over the larger of its values at 0.93-0.95 R
    and 1.03-1.05 R).

    Ribs turning with the drum come and go at every pixel of that band (random scenes with
    ribs 0.8-2 mm high: 0.44-0.60); a static wall's band changes no more than the static
    interior and ring beside it (noise, flicker; rib-less scenes: 0.00-0.02), whereas the
    extreme image's own bias on a plain wall moves its step 0.12-0.21 % outward (random scenes
    002, 004, 005, 009), close to what the lowest ribs gain (0.29 %).
    """
    rng_img = np.asarray(extremes["max"], np.float32) - np.asarray(extremes["min"], np.float32)
    phi = np.linspace(0.0, 2.0 * np.pi, n_angles, endpoint=False)
    a = drum.radius_px
    r_phi = (_ellipse_radius(phi, a, a * drum.axis_ratio, math.radians(-drum.ellipse_angle_deg))
             if drum.axis_ratio < 1.0 else np.full(n_angles, a))
    cx, cy = drum.center_px
    h, w = rng_img.shape

    def at(r):
        x = np.clip(np.rint(cx + r * np.cos(phi)).astype(int), 0, w - 1)
        y = np.clip(np.rint(cy + r * np.sin(phi)).astype(int), 0, h - 1)
        return rng_img[y, x]

    band = np.max([at(r_phi - d) for d in np.arange(0.0, band_px + 0.01, 0.25)], axis=0)
    beside = np.maximum(np.median([at(u * r_phi) for u in (0.93, 0.94, 0.95)], axis=0),
                        np.median([at(u * r_phi) for u in (1.03, 1.04, 1.05)], axis=0))
    return float(np.median(band - beside)) / max(abs(contrast), 1e-6)


def _wall_near(img, drum: DrumFrame, *, falling: bool, band, n_angles: int = 720, seed: int = 0):
    """The wall found again near a known rim: on each ray the strongest step of the wall's
    sign within ``band`` (fractions of the rim's radius along the ray), a RANSAC circle (or,
    for an elliptic rim, an ellipse) through them. Returns a DrumFrame or None.

    A search from scratch on the extreme image (Hough, concentric steps, ray classes) is
    misled by what is left of the bed there (the per-pixel maximum of a back-lit bed is
    dotted with dark grains: random scene 029 came out 0.8 % small and 1.5 % off-centre,
    while its wall's step is plain on every ray).
    """
    img01 = _normalise(img)
    img_s = cv2.GaussianBlur(img01, (0, 0), 0.5)
    img_u = cv2.GaussianBlur(_normalise(img, clip=False), (0, 0), 0.5)
    a = drum.radius_px
    b = a * drum.axis_ratio
    model = _RimModel(drum.center_px[0], drum.center_px[1], a, b,
                      math.radians(-drum.ellipse_angle_deg))
    _, _, phi, _, edges = _ray_edges(img_s, model, n_angles, band[0], band[1], img_levels=img_u)
    sel = np.nonzero((edges["g"] < 0) if falling else (edges["g"] > 0))[0]
    if len(sel) < 40:
        return None
    # the strongest step of the sign on each ray
    order = sel[np.lexsort((-np.abs(edges["g"][sel]), edges["ray"][sel]))]
    first = order[np.r_[True, edges["ray"][order][1:] != edges["ray"][order][:-1]]]
    x = model.cx + edges["rho"][first] * np.cos(phi[edges["ray"][first]])
    y = model.cy + edges["rho"][first] * np.sin(phi[edges["ray"][first]])
    rng = np.random.default_rng(seed)
    tol = max(0.5, 0.003 * a)
    if drum.axis_ratio < 1.0:
        inl = _ransac_ellipse(x, y, tol, rng)
        ok = inl is not None and inl.sum() >= max(40, 0.5 * len(x))
        ell = _fit_ellipse(x[inl], y[inl]) if ok else None
        if ell is None:
            return None
        q = ell[3] / ell[2]
        return replace(drum, center_px=(ell[0], ell[1]), radius_px=ell[2],
                       axis_ratio=1.0 if q >= ROUND_AXIS_RATIO else float(q),
                       ellipse_angle_deg=float((-np.degrees(ell[4]) + 90.0) % 180.0 - 90.0))
    inl = _ransac_circle(x, y, tol, rng)
    if inl is None or inl.sum() < 0.5 * len(x):
        return None
    cx, cy, r, _ = _fit_circle_geometric(x[inl], y[inl], drum.center_px, a)
    return replace(drum, center_px=(float(cx), float(cy)), radius_px=float(r))


def wall_behind_ribs(
    drum: DrumFrame,
    mean_image: np.ndarray,
    extremes: dict | None,
    *,
    drum_diameter_m: float,
) -> tuple[DrumFrame, bool]:
    """The drum's wall behind ribs (teeth, lifters) that turn with the drum.

    In the mean image the ribs blur into a ring of intermediate level between their tips and
    their base, and the wall's step is found part way up them (-0.3 % of R for 1 mm teeth in
    a 280 mm drum, -0.6 % for 2 mm). Over the span of the mean image every gap between two
    ribs passes every pixel of that ring: on the extreme image on the interior's side (the
    per-pixel minimum when the ring outside the wall is brighter than the interior, else the
    maximum; :func:`drumpiv.camera.video.mean_image`'s ``extremes``) the ribs vanish, and so
    does the bed, and the wall is a plain step at the ribs' base.

    Ribs are looked for only where something turns at the wall (:func:`_motion_at_wall` at
    least :data:`RIBS_MOTION`), and the wall is found again in a narrow band around the mean
    image's rim (:func:`_wall_near`), not searched for afresh.

    Parameters
    ----------
    drum : DrumFrame
        The rim found on the mean image (:func:`detect_drum`).
    mean_image : 2-D array
    extremes : dict or None
        ``{"min", "max"}`` images of the same frames; None returns ``drum`` unchanged.
    drum_diameter_m : float
        The drum's inner diameter (the wall's, at the ribs' base).

    Returns
    -------
    (DrumFrame, bool)
        The rim, and whether it was found behind ribs (something turns at the wall, and it
        lies :data:`RIBS_GAIN` further out than the mean image's with its centre within
        :data:`RIBS_CENTRE_TOL`: otherwise ``drum`` is kept, and a drum without ribs is
        unchanged).
    """
    if not extremes or "min" not in extremes:
        return drum, False
    inner, ring = _ring_levels(np.asarray(mean_image), drum)
    if "max" not in extremes or _motion_at_wall(extremes, drum, ring - inner) < RIBS_MOTION:
        return drum, False  # nothing turns at the wall
    ext = extremes["min"] if ring > inner else extremes["max"]
    R = drum.radius_px
    lo, hi = RIBS_GAIN
    behind = _wall_near(ext, drum, falling=ring < inner, band=(1.0 - 0.01, 1.0 + hi + 0.01))
    if behind is None:
        return drum, False
    behind = replace(behind, m_per_px=float(drum_diameter_m) / (2.0 * behind.radius_px))
    shift = math.hypot(behind.center_px[0] - drum.center_px[0],
                       behind.center_px[1] - drum.center_px[1])
    if not (lo * R < behind.radius_px - R <= hi * R and shift <= RIBS_CENTRE_TOL * R):
        return drum, False
    return behind, True
