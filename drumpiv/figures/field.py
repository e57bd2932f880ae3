"""Figures of the whole-bed field and of the user's mask.

* ``full_field.png`` — the flow picture (the mean of the measured pairs' first frames: grains
  blur where they move, as a long exposure) with the time-averaged vectors on top, coloured by
  speed: the paper's Fig. 3c.
"""

from __future__ import annotations

import numpy as np

from drumpiv.figures.base import new_figure, save_figure

__all__ = ["draw_mask", "plot_full_field"]


def draw_mask(ax, excluded, *, color="magenta") -> None:
    """Outline and hatch the user's excluded regions on an image axis."""
    from matplotlib.patches import Polygon

    from drumpiv.camera.mask import mask_outline

    for i, xy in enumerate(mask_outline(np.asarray(excluded, dtype=bool))):
        ax.add_patch(
            Polygon(xy, closed=True, fill=False, hatch="///", edgecolor=color, lw=1.0,
                    label="excluded (--mask)" if i == 0 else None)
        )


def plot_full_field(ff, drum, *, path, excluded=None, omega_rad_s=None, rotation=None,
                    max_arrows_across: int = 40):
    """The mean frame with the time-averaged full field drawn as arrows (image frame).

    Parameters
    ----------
    ff : drumpiv.piv.full_field.FullFieldResult
    drum : DrumFrame
        Drum-frame vectors are drawn through ``drum.to_image`` (a rolled camera draws right).
    path : path-like
    excluded : 2-D bool array, optional
        The user's mask, outlined.
    omega_rad_s, rotation : float, str, optional
        For the title (the wall speed ``Omega R`` the arrows compare with).
    max_arrows_across : int
        Nodes are thinned to at most this many arrows across the drum.
    """
    g = ff.grid
    um, vm = ff.mean.mean()
    n = ff.mean.n
    frame = ff.mean.mean_frame
    fig, ax = new_figure(figsize=(6.4, 6.4 if frame is None else 6.4 * frame.shape[0] /
                                    frame.shape[1]))
    if frame is not None:
        lo, hi = np.percentile(frame, (0.5, 99.5))
        ax.imshow(frame, cmap="gray", vmin=lo, vmax=max(hi, lo + 1e-9), interpolation="nearest")
    t = np.linspace(0, 2 * np.pi, 400)
    rx, ry = drum.to_image(drum.radius_m * np.cos(t), drum.radius_m * np.sin(t))
    ax.plot(rx, ry, color="tab:cyan", lw=0.8)
    step = max(1, int(np.ceil(len(g.x_m) / max_arrows_across)))
    # at least half of the pairs saw a valid vector there: the bed, not the surface's reach
    keep = (n >= max(1, 0.5 * max(int(n.max()), 1))) & np.isfinite(um) & np.isfinite(vm)
    sel = np.zeros_like(keep)
    sel[::step, ::step] = True
    keep &= sel
    if keep.any():
        X = np.broadcast_to(g.x_m[None, :], keep.shape)[keep]
        Y = np.broadcast_to(g.y_m[:, None], keep.shape)[keep]
        u, v = um[keep], vm[keep]
        speed = np.hypot(u, v)
        # arrows as image displacements: the drum-frame vector over tau, through to_image
        tau = 1.0 / max(float(speed.max()), 1e-12) * g.m_per_px  # 1 px for the fastest
        x0, y0 = drum.to_image(X, Y)
        x1, y1 = drum.to_image(X + u * tau, Y + v * tau)
        # the fastest arrow as long as 1.6 node spacings
        spacing = step * (g.x_m[1] - g.x_m[0]) / g.m_per_px if len(g.x_m) > 1 else 10.0
        q = ax.quiver(x0, y0, x1 - x0, y1 - y0, speed, cmap="plasma", angles="xy",
                      scale_units="xy", scale=1.0 / (1.6 * spacing), width=0.0035)
        fig.colorbar(q, ax=ax, fraction=0.035, pad=0.02, label="|v| (m/s), time-averaged")
    if excluded is not None:
        draw_mask(ax, excluded)
        ax.legend(loc="lower right", fontsize=7, framealpha=0.6)
    if frame is not None:
        ax.set_xlim(-0.5, frame.shape[1] - 0.5)
        ax.set_ylim(frame.shape[0] - 0.5, -0.5)
    else:
        ax.invert_yaxis()
        ax.set_aspect("equal")
    ax.set_axis_off()
    title = f"mean field of {ff.n_pairs} pairs (every {ff.every})"
    if omega_rad_s:
        title += f"; wall speed {omega_rad_s * drum.radius_m:.3g} m/s"
        if rotation:
            title += f", {rotation}"
    ax.set_title(title, fontsize=8)
    return save_figure(fig, path)
