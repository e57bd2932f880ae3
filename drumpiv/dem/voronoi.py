"""Voronoi cells of grain centres, clipped to the drum and to the free surface.

The packing fraction and the stress of the paper's Section III (Eq_compacity_z, Eq_sigma_z,
Appendix D) divide by the area ``V_v^p`` of each grain's Voronoi cell. Cells at the edge of the
bed are unbounded or reach outside the drum; here they are clipped, exactly as convex polygons,
by

* the drum circle, approximated by a regular polygon of ``n_circle`` sides that has the circle's
  area (so that a full tessellation of the drum sums to pi R^2, to 1e-12 relative), and
* the half-plane below the free surface, ``n . p <= offset``, with ``n`` the unit normal of the
  surface line pointing out of the bed.

shapely is not a dependency: a Voronoi cell is convex, and so is its intersection with
half-planes, so a Sutherland-Hodgman clip against one half-plane at a time is exact. Only the
circle edges that face a cell are used, so the cost stays a few half-planes per cell.

Functions take and return arrays (metres, square metres).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import Voronoi

__all__ = [
    "polygon_area",
    "clip_polygon_halfplane",
    "clip_polygon_circle",
    "clipped_voronoi_areas",
    "equal_area_polygon_radius",
]


def polygon_area(vertices: np.ndarray) -> float:
    """Area of a simple polygon by the shoelace formula (m^2), whatever its orientation.

    Parameters
    ----------
    vertices : (n, 2) array
        Polygon vertices in order.

    Returns
    -------
    float
        The (unsigned) area; 0 for fewer than three vertices.
    """
    v = np.asarray(vertices, dtype=float)
    if len(v) < 3:
        return 0.0
    x, y = v[:, 0], v[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def clip_polygon_halfplane(vertices: np.ndarray, normal, offset: float) -> np.ndarray:
    """Keep the part of a convex polygon where ``normal . p <= offset`` (Sutherland-Hodgman).

    Parameters
    ----------
    vertices : (n, 2) array
        Convex polygon, vertices in order.
    normal : (2,) array_like
        Normal of the half-plane boundary (need not be unit).
    offset : float
        The half-plane is ``normal . p <= offset``.

    Returns
    -------
    (m, 2) array
        The clipped polygon (possibly empty, shape (0, 2)).
    """
    v = np.asarray(vertices, dtype=float)
    if len(v) == 0:
        return v.reshape(0, 2)
    d = v @ np.asarray(normal, dtype=float) - offset
    inside = d <= 0.0
    if inside.all():
        return v
    if not inside.any():
        return v[:0]
    out = []
    n = len(v)
    for i in range(n):
        j = (i + 1) % n
        if inside[i]:
            out.append(v[i])
        if inside[i] != inside[j]:
            t = d[i] / (d[i] - d[j])
            out.append(v[i] + t * (v[j] - v[i]))
    return np.array(out, dtype=float).reshape(-1, 2)


def equal_area_polygon_radius(R_m: float, n_sides: int) -> float:
    """Circumradius of the regular ``n_sides``-gon whose area is pi R^2."""
    return R_m * np.sqrt(2.0 * np.pi / (n_sides * np.sin(2.0 * np.pi / n_sides)))


def clip_polygon_circle(vertices: np.ndarray, R_m: float, n_circle: int = 720) -> np.ndarray:
    """Intersect a convex polygon with the drum disk (centre at the origin).

    The disk is the regular ``n_circle``-gon of the same area (see
    :func:`equal_area_polygon_radius`); only its edges facing the polygon are used.

    Parameters
    ----------
    vertices : (n, 2) array
        Convex polygon.
    R_m : float
        Drum radius.
    n_circle : int
        Number of sides of the polygonal drum.

    Returns
    -------
    (m, 2) array
        The clipped polygon.
    """
    v = np.asarray(vertices, dtype=float)
    if len(v) == 0:
        return v.reshape(0, 2)
    Rp = equal_area_polygon_radius(R_m, n_circle)
    apothem = Rp * np.cos(np.pi / n_circle)
    r = np.hypot(v[:, 0], v[:, 1])
    if r.max() <= apothem:
        return v
    # The edges of the polygonal circle that face the cell: its angular span around its
    # centroid direction, widened by one edge on each side.
    c = v.mean(axis=0)
    a0 = np.arctan2(c[1], c[0])
    da = np.angle(np.exp(1j * (np.arctan2(v[:, 1], v[:, 0]) - a0)))
    step = 2.0 * np.pi / n_circle
    if np.hypot(c[0], c[1]) < 1e-12 * max(R_m, 1.0) or np.ptp(da) > np.pi:
        k_range = range(n_circle)
    else:
        k0 = int(np.floor((a0 + da.min()) / step)) - 1
        k1 = int(np.floor((a0 + da.max()) / step)) + 1
        k_range = range(k0, k1 + 1)
    for k in k_range:
        # Edge k joins the vertices at angles k*step and (k+1)*step; its outward normal
        # points at the middle angle.
        mid = (k + 0.5) * step
        v = clip_polygon_halfplane(v, (np.cos(mid), np.sin(mid)), apothem)
        if len(v) == 0:
            break
    return v


def clipped_voronoi_areas(
    points_m: np.ndarray,
    R_m: float,
    *,
    surface_normal=None,
    surface_offset_m: float | np.ndarray | None = None,
    indices=None,
    n_circle: int = 720,
) -> np.ndarray:
    """Areas of the Voronoi cells of grain centres, clipped to the drum and the free surface.

    Parameters
    ----------
    points_m : (N, 2) array
        Grain centres in the drum frame (origin at the drum centre).
    R_m : float
        Drum radius.
    surface_normal : (2,) array_like, optional
        Unit normal of the free-surface line, pointing out of the bed (``e_z``).
    surface_offset_m : float or (N,) array, optional
        Cells are clipped to ``surface_normal . p <= surface_offset_m`` (one offset for all,
        or one per point). Both or neither of the surface arguments must be given.
    indices : array_like of int, optional
        Only these cells are computed (the others are NaN); all by default. The tessellation
        always uses every point, so a cell is the same whichever cells are asked for.
    n_circle : int
        Sides of the polygon standing for the drum circle.

    Returns
    -------
    (N,) array
        Cell areas in m^2; NaN for cells not asked for or that the clip leaves empty.

    Notes
    -----
    A ring of far "guard" points (radius 4 R) bounds every cell of a real grain, so no cell is
    infinite; the clip to the drum then removes everything beyond the wall. This is the
    tessellation of Appendix D (of grain centres, not a set-Voronoi of the grain shapes).
    """
    pts = np.asarray(points_m, dtype=float)
    n = len(pts)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError("points_m must have shape (N, 2)")
    if (surface_normal is None) != (surface_offset_m is None):
        raise ValueError("give both surface_normal and surface_offset_m, or neither")
    areas = np.full(n, np.nan)
    if n == 0:
        return areas
    n_guard = 64
    ang = np.linspace(0.0, 2.0 * np.pi, n_guard, endpoint=False)
    guard = 4.0 * R_m * np.column_stack([np.cos(ang), np.sin(ang)])
    vor = Voronoi(np.vstack([pts, guard]))
    idx = np.arange(n) if indices is None else np.asarray(indices, dtype=int)
    if len(idx) == 0:
        return areas
    offsets = None
    if surface_offset_m is not None:
        offsets = np.broadcast_to(np.asarray(surface_offset_m, dtype=float), (n,))
    # All the cells at once: flat vertex lists, sorted by angle about each cell's mean (Qhull
    # lists a 2D region in order, but sorting is cheap and exact for a convex cell); only the
    # cells that cross the wall or the surface go through the polygon clippers.
    all_regions, point_region = vor.regions, vor.point_region  # properties: read once
    regions = [all_regions[point_region[i]] for i in idx]
    lengths = np.array([len(r) for r in regions])
    flat = np.fromiter((v for r in regions for v in r), dtype=int, count=int(lengths.sum()))
    cell_of = np.repeat(np.arange(len(idx)), lengths)
    bad = np.zeros(len(idx), dtype=bool)
    bad[lengths == 0] = True
    bad[cell_of[flat < 0]] = True
    V = vor.vertices[np.where(flat < 0, 0, flat)]
    cnt = np.maximum(lengths, 1)
    cx = np.bincount(cell_of, weights=V[:, 0], minlength=len(idx)) / cnt
    cy = np.bincount(cell_of, weights=V[:, 1], minlength=len(idx)) / cnt
    ang = np.arctan2(V[:, 1] - cy[cell_of], V[:, 0] - cx[cell_of])
    order = np.lexsort((ang, cell_of))
    V = V[order]
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    nxt = np.arange(len(V)) + 1
    last = starts + lengths - 1
    nxt[last[lengths > 0]] = starts[lengths > 0]
    cross = V[:, 0] * V[nxt, 1] - V[nxt, 0] * V[:, 1]
    plain = 0.5 * np.abs(np.bincount(cell_of, weights=cross, minlength=len(idx)))
    apothem = equal_area_polygon_radius(R_m, n_circle) * np.cos(np.pi / n_circle)
    r_max = np.zeros(len(idx))
    np.maximum.at(r_max, cell_of, np.hypot(V[:, 0], V[:, 1]))
    needs = r_max > apothem
    if offsets is not None:
        h = V @ np.asarray(surface_normal, dtype=float) - offsets[idx][cell_of]
        h_max = np.full(len(idx), -np.inf)
        np.maximum.at(h_max, cell_of, h)
        needs |= h_max > 0
    ok = ~bad & ~needs & (plain > 0)
    areas[idx[ok]] = plain[ok]
    for j in np.flatnonzero(~bad & needs):
        cell = V[starts[j]:starts[j] + lengths[j]]
        if offsets is not None:
            cell = clip_polygon_halfplane(cell, surface_normal, offsets[idx[j]])
        cell = clip_polygon_circle(cell, R_m, n_circle)
        a = polygon_area(cell)
        if a > 0.0:
            areas[idx[j]] = a
    return areas
