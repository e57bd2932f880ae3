"""A quick free-surface angle of DEM states, from the top grain of each column.

Takes grain centres; gives the angle in degrees (:func:`quick_theta_deg`). For progress
lines, tests and the per-state table of a run (:mod:`drumpiv.dem.online`); the analysis of
Section III uses the surface line of :mod:`drumpiv.dem.analysis`. Its own module so that the
solver and the online analysis, which the solver drives, both import it without a cycle.
"""

from __future__ import annotations

import numpy as np

__all__ = ["quick_theta_deg"]


def quick_theta_deg(x_m, y_m, R_m: float, r_mean_m: float, chord_fraction: float = 0.6) -> float:
    """Free-surface angle (degrees, magnitude) from the top grain centre per column.

    Columns of width ``2 r̄`` over the central ``chord_fraction`` of the chord; a least-squares
    line through the highest centre of each column. For tests and progress only.
    """
    x = np.asarray(x_m, dtype=float)
    y = np.asarray(y_m, dtype=float)
    half = chord_fraction * R_m * 0.8
    edges = np.arange(-half, half + 1e-12, 2.0 * r_mean_m)
    idx = np.digitize(x, edges) - 1
    xs, ys = [], []
    for k in range(edges.size - 1):
        sel = idx == k
        if np.any(sel):
            j = np.argmax(np.where(sel, y, -np.inf))
            xs.append(x[j])
            ys.append(y[j])
    if len(xs) < 3:
        return float("nan")
    slope = np.polyfit(xs, ys, 1)[0]
    return float(np.degrees(np.arctan(abs(slope))))
