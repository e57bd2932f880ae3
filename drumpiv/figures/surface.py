"""Figures of the free surface: theta(t) with its histogram, and the calibration overlay.

* :func:`plot_theta` -- theta(t) with the histogram of theta at its side (the paper's Fig.
  exp_angle inset: the distribution of the surface angle over a run).
* :func:`plot_calibration_overlay` -- a frame with the detected rim, the free surface and the
  slice Sigma, plus full-resolution zoomed crops around the rim, to check a calibration by eye.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from drumpiv.camera.drum_frame import DrumFrame, drum_coordinates
from drumpiv.figures.base import new_figure, save_figure
from drumpiv.surface.detect import SurfaceLine

if TYPE_CHECKING:  # a worker drawing a figure needs no pandas
    import pandas as pd

__all__ = ["plot_theta", "plot_calibration_overlay"]


def plot_theta(series: pd.DataFrame, path, *, title: str = "", regime=None) -> Path:
    """theta(t) and, at its side, the histogram of theta (ok frames only).

    Parameters
    ----------
    series : DataFrame or mapping of arrays
        Columns ``time_s, theta_deg, ok`` (:func:`drumpiv.surface.series.surface_series`); several
        runs concatenated are fine (each keeps its own times).
    path : path-like
        PNG written (atomically).
    title : str
        Figure title.
    regime : RegimeVerdict, optional
        Its verdict is written on the figure.

    Returns
    -------
    pathlib.Path
    """
    ok = np.asarray(series["ok"], bool) & np.isfinite(np.asarray(series["theta_deg"], float))
    t = np.asarray(series["time_s"], float)
    th = np.asarray(series["theta_deg"], float)
    fig, (ax, axh) = new_figure(
        1, 2, figsize=(7.2, 3.2), sharey=True, gridspec_kw={"width_ratios": [4, 1], "wspace": 0.04}
    )
    ax.plot(t[ok], th[ok], "-", color="k", lw=0.7)
    if (~ok).any():
        ax.plot(
            t[~ok],
            np.full((~ok).sum(), np.nanmean(th[ok]) if ok.any() else 0),
            "|",
            color="tab:red",
            ms=6,
            label="no surface",
        )
        ax.legend(loc="lower right", fontsize=7, frameon=False)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$\theta$ (deg)")
    if ok.any():
        mean, std = float(np.mean(th[ok])), float(np.std(th[ok]))
        ax.axhline(mean, color="tab:blue", lw=1, ls="--")
        text = rf"$\langle\theta\rangle$ = {mean:.2f}° ± {std:.2f}°"
        if regime is not None:
            text += f"  ({regime.regime})"
        ax.text(0.01, 0.97, text, transform=ax.transAxes, va="top", fontsize=8)
        n_bins = int(np.clip(np.sqrt(ok.sum()), 5, 40))
        axh.hist(th[ok], bins=n_bins, orientation="horizontal", color="0.5")
        axh.axhline(mean, color="tab:blue", lw=1, ls="--")
    axh.set_xlabel("frames")
    axh.tick_params(labelleft=False)
    if title:
        ax.set_title(title, fontsize=9)
    return save_figure(fig, path)


def _rim_xy(drum: DrumFrame, n: int = 2000):
    """Image points of the fitted inner wall (the drum's circle through DrumFrame: ellipse and
    roll included)."""
    a = np.linspace(0, 2 * np.pi, n)
    return drum.to_image(drum.radius_m * np.cos(a), drum.radius_m * np.sin(a))


def plot_calibration_overlay(
    frame: np.ndarray,
    drum: DrumFrame,
    line: SurfaceLine | None,
    path,
    *,
    slice_width_m: float | None = None,
    title: str = "",
    n_crops: int = 8,
    crop_half_px: int = 24,
    excluded=None,
) -> Path:
    """The whole frame with the rim, the surface and Sigma, and zoomed crops of the rim.

    Left: the frame with the fitted inner wall, the free surface and the slice Sigma. Right:
    ``n_crops`` crops around the circumference (every ``360 / n_crops`` degrees, starting at
    the top), each ``2 crop_half_px + 1`` pixels square at full resolution, drawn magnified
    with nearest-neighbour pixels and the fitted wall as a thin line, so whether the line sits
    on the step edge can be judged to a fraction of a pixel in one look.

    The chord line (theta, H) is drawn across the drum; where the local surface at Sigma was
    found, a short segment at ``H_sigma`` with the local angle ``theta_sigma`` is drawn on
    Sigma's axis, and Sigma's box stops at it (the PIV mask does).

    Parameters
    ----------
    frame : 2-D array
    drum : DrumFrame
    line : SurfaceLine or None
        The surface found on that frame (not drawn if None or not ok).
    path : path-like
    slice_width_m : float, optional
        Width of Sigma (6 grain diameters by default in ``analyze``); without it only Sigma's
        axis (the perpendicular from the centre to the surface) is drawn.
    title : str
    n_crops, crop_half_px : int
        Number and half-size (pixels) of the zoomed rim crops.
    excluded : 2-D bool array, optional
        The user's mask (True = excluded), hatched and outlined.
    """
    img = np.asarray(frame, dtype=float)
    h, w = img.shape[:2]
    lo, hi = np.percentile(img, (0.5, 99.5))
    hi = max(hi, lo + 1e-9)
    n_cols = 2 if n_crops > 4 else 1
    n_rows = int(math.ceil(n_crops / n_cols))
    # the frame on the left, the crops in a grid on the right (sizes in inches)
    main_w = 7.0
    main_h = main_w * h / w
    cell = 1.75
    fig_w, fig_h = main_w + n_cols * cell + 0.2, max(main_h, n_rows * cell) + 0.3
    from matplotlib.figure import Figure

    fig = Figure(figsize=(fig_w, fig_h))  # backend-free, as drumpiv.figures.base
    ax = fig.add_axes((0.0, (fig_h - 0.3 - main_h) / fig_h, main_w / fig_w, main_h / fig_h))
    ax.imshow(img, cmap="gray", vmin=lo, vmax=hi, interpolation="nearest")
    xr, yr = _rim_xy(drum)
    cx, cy = drum.center_px
    label = f"rim: R = {drum.radius_px:.2f} px"
    if drum.axis_ratio != 1.0:
        label += f", axis ratio {drum.axis_ratio:.4f}"
    if drum.roll_deg:
        label += f", roll {drum.roll_deg:+.2f}°"
    ax.plot(xr, yr, color="tab:cyan", lw=0.6, label=label)
    ax.plot([cx], [cy], "+", color="tab:cyan", ms=8)
    if drum.roll_deg:
        # the true horizontal through the centre
        X = np.array([-drum.radius_m, drum.radius_m])
        xh, yh = drum.to_image(X, np.zeros(2))
        ax.plot(xh, yh, color="tab:green", lw=0.6, ls="--", label="true horizontal")
    if excluded is not None:
        from drumpiv.figures.field import draw_mask

        draw_mask(ax, excluded)
    if line is not None and np.isfinite(line.theta_rad):
        R = drum.radius_m
        H = line.H_m
        rot = line.rotation
        half = math.sqrt(max(R * R - line.c_m**2, 0.0))
        X, Y = drum_coordinates(np.array([-half, half]), np.array([H, H]), line.theta_rad, rot, R)
        x, y = drum.to_image(X, Y)
        ax.plot(
            x,
            y,
            color="tab:orange",
            lw=1.2,
            label=rf"surface: $\theta$ = {line.theta_deg:.1f}°, {rot}"
            + ("" if line.ok else " (not ok)"),
        )
        wd = 0.5 * slice_width_m if slice_width_m else 0.0
        H_s = line.H_sigma_m if np.isfinite(line.H_sigma_m) else H
        if np.isfinite(line.H_sigma_m):
            # in the chord's surface frame: a steeper local surface drops faster downhill
            half_seg = wd if wd else 0.1 * R
            slope = math.tan(line.theta_sigma_rad - line.theta_rad)
            xs_l = np.array([-half_seg, half_seg])
            X, Y = drum_coordinates(xs_l, H_s - slope * xs_l, line.theta_rad, rot, R)
            x, y = drum.to_image(X, Y)
            ax.plot(
                x,
                y,
                color="tab:green",
                lw=1.6,
                label=rf"local at $\Sigma$: $\theta_\Sigma$ = {line.theta_sigma_deg:.1f}°, "
                rf"$H_\Sigma - H$ = {(H_s - H) * 1e3:+.2g} mm",
            )
        xs = np.array([-wd, wd, wd, -wd, -wd]) if wd else np.array([0.0, 0.0])
        zs = np.array([0.0, 0.0, H_s, H_s, 0.0]) if wd else np.array([0.0, H_s])
        X, Y = drum_coordinates(xs, zs, line.theta_rad, rot, R)
        x, y = drum.to_image(X, Y)
        ax.plot(x, y, color="tab:red", lw=1.0, label=r"$\Sigma$")
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_axis_off()
    ax.legend(loc="lower right", fontsize=7, framealpha=0.6)
    if title:
        ax.set_title(title, fontsize=8)
    # zoomed crops at full resolution around the rim
    k = crop_half_px
    for i in range(n_crops):
        a = math.pi / 2 - 2 * math.pi * i / n_crops  # from the top, clockwise on screen
        px, py = drum.to_image(drum.radius_m * math.cos(a), drum.radius_m * math.sin(a))
        px, py = float(px), float(py)
        col, row = i // n_rows, i % n_rows
        axc = fig.add_axes(
            (
                (main_w + 0.2 + col * cell) / fig_w,
                (fig_h - 0.3 - (row + 1) * cell + 0.15) / fig_h,
                (cell - 0.15) / fig_w,
                (cell - 0.3) / fig_h,
            )
        )
        x0, y0 = int(round(px)) - k, int(round(py)) - k
        crop = np.full((2 * k + 1, 2 * k + 1), np.nan)
        ys0, ys1 = max(y0, 0), min(y0 + 2 * k + 1, h)
        xs0, xs1 = max(x0, 0), min(x0 + 2 * k + 1, w)
        if ys1 > ys0 and xs1 > xs0:
            crop[ys0 - y0 : ys1 - y0, xs0 - x0 : xs1 - x0] = img[ys0:ys1, xs0:xs1]
        finite = crop[np.isfinite(crop)]
        clo, chi = np.percentile(finite, (1, 99)) if finite.size else (lo, hi)
        axc.imshow(
            crop,
            cmap="gray",
            vmin=clo,
            vmax=max(chi, clo + 1e-9),
            interpolation="nearest",
            extent=(x0 - 0.5, x0 + 2 * k + 0.5, y0 + 2 * k + 0.5, y0 - 0.5),
        )
        near = (np.abs(xr - px) <= k + 1) & (np.abs(yr - py) <= k + 1)
        axc.plot(xr[near], yr[near], color="tab:cyan", lw=0.5)
        axc.set_xlim(x0 - 0.5, x0 + 2 * k + 0.5)
        axc.set_ylim(y0 + 2 * k + 0.5, y0 - 0.5)
        axc.set_xticks([])
        axc.set_yticks([])
        axc.set_title(f"{math.degrees(a) % 360:.0f}° ({px:.0f}, {py:.0f})", fontsize=6)
    # enough dots that the frame itself is drawn near 1:1
    return save_figure(fig, path, dpi=int(np.clip(w / main_w, 130, 320)))
