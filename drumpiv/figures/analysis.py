"""Figures of an `analyze` run: the ones people would rather look at than read.

* ``profile.png`` — v_x(z) in Sigma with its uncertainty, the fitted model and the drum's solid-body
  line (the paper's Fig. exp_2).
* ``theta.png`` — theta(t) with its histogram (the paper's Fig. exp_angle inset).
* ``frame_overlay.png`` — one frame with the rim, the free surface, Sigma and a few vectors.
* ``vector_field.png`` — the vector field of one pair in Sigma, in the surface frame.
* ``profile_bands.png`` — ``--mode ensemble``: v_x(z) in the fine bands with the 0.5 d profile
  and the model, and the fluctuation RMS v_x', v_z' against z/H.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from drumpiv.camera.drum_frame import drum_coordinates, surface_basis
from drumpiv.figures.base import new_figure, save_figure

__all__ = [
    "save_figure",
    "plot_profile",
    "draw_profile",
    "plot_profile_fit",
    "profile_fit_figure",
    "plot_frame_overlay",
    "plot_vector_field",
    "plot_profile_bands",
]


def plot_profile(z_m, vx_m_s, vx_err_m_s, *, path, **kwargs) -> Path:
    """v_x(z) with error bars, the model and the solid-body line; z/H up, v_x across.

    The keywords are :func:`draw_profile`'s (``H_m``, ``omega_rad_s``, ``R_m`` and the optional
    model line, its label, the title); the PNG is written at ``path``.
    """
    fig, ax = new_figure(figsize=(5.0, 5.2))
    draw_profile(ax, z_m, vx_m_s, vx_err_m_s, **kwargs)
    return save_figure(fig, path)


def draw_profile(
    ax,
    z_m,
    vx_m_s,
    vx_err_m_s,
    *,
    H_m,
    omega_rad_s,
    R_m,
    model_z_m=None,
    model_vx_m_s=None,
    fit_label="model",
    title="",
):
    """v_x(z) with error bars, the model and the solid-body line on the given matplotlib axes
    (a notebook's, or :func:`plot_profile`'s); returns them."""
    z = np.asarray(z_m)
    zz = np.linspace(0, H_m, 200)
    ax.plot(
        -omega_rad_s * (R_m - zz),
        zz / H_m,
        "--",
        color="tab:blue",
        lw=1.2,
        label="drum (solid body)",
    )
    ax.errorbar(
        vx_m_s,
        z / H_m,
        xerr=vx_err_m_s,
        fmt="o",
        ms=3.5,
        color="k",
        ecolor="0.6",
        elinewidth=0.8,
        capsize=0,
        label="measured (PIV in $\\Sigma$)",
    )
    if model_z_m is not None:
        ax.plot(
            model_vx_m_s, np.asarray(model_z_m) / H_m, "-", color="tab:red", lw=1.8, label=fit_label
        )
    ax.axvline(0, color="0.85", lw=0.8, zorder=0)
    ax.set_xlabel("$v_x$ (m/s), positive downhill")
    ax.set_ylabel("$z/H$ (height above the wall)")
    ax.set_ylim(0, 1.05)
    ax.legend(loc="upper left", fontsize=8, frameon=False)
    if title:
        ax.set_title(title, fontsize=9)
    return ax


def plot_profile_fit(fit, path, *, title: str = "") -> Path:
    """The profile a :class:`drumpiv.model.fit.ProfileFit` was fitted to, with the model and drum
    line.

    Parameters
    ----------
    fit : ProfileFit
        Carries the fitted points (``z_m``, ``vx_m_s``, ``sem_m_s``) and the parameters.
    path : path-like
        PNG written (atomically).
    title : str
        Figure title.

    Returns
    -------
    pathlib.Path
    """
    return plot_profile(**profile_fit_figure(fit), title=title, path=path)


def profile_fit_figure(fit) -> dict:
    """The keyword arguments of :func:`draw_profile` for a
    :class:`drumpiv.model.fit.ProfileFit`: its points, its model line and its legend."""
    zz = np.linspace(0.0, fit.H_m, 300)
    label = (f"model: $z_0/H$={fit.z0_over_H:.2f}, $\\lambda/H$={fit.lambda_over_H:.2f}"
             f" (k={fit.k:.3g}, $\\xi$={fit.xi:.3g})")
    if fit.quality != "ok":
        label += f"\nquality: {fit.quality}"
    return dict(z_m=fit.z_m, vx_m_s=fit.vx_m_s, vx_err_m_s=fit.sem_m_s, H_m=fit.H_m,
                omega_rad_s=fit.omega_rad_s, R_m=fit.R_m, model_z_m=zz,
                model_vx_m_s=fit.predict(zz), fit_label=label)


def _to_image(drum, x_s, z, theta, rotation):
    X, Y = drum_coordinates(x_s, z, theta, rotation, drum.radius_m)
    return drum.to_image(X, Y)


def plot_frame_overlay(
    frame, drum, *, theta_rad, c_m, rotation, slice_width_m, field=None, n_arrows=400, path,
    excluded=None,
) -> Path:
    """A frame with the rim, the free surface, the slice Sigma and a few PIV vectors drawn on it."""
    R = drum.radius_m
    H = R - c_m
    fig, ax = new_figure(figsize=(6.4, 6.4 * frame.shape[0] / frame.shape[1]))
    # the figure is ~1000 px wide: a 1080p or 4K frame is shown decimated (drawing it whole
    # cost a worker 200 MB), on the same pixel coordinates as the overlays
    step = max(1, math.ceil(frame.shape[1] / 1000))
    ny, nx = frame.shape[:2]
    ax.imshow(frame[::step, ::step], cmap="gray", interpolation="nearest",
              extent=(-0.5, nx - 0.5, ny - 0.5, -0.5))
    t = np.linspace(0, 2 * np.pi, 400)
    ax.plot(
        drum.center_px[0] + drum.radius_px * np.cos(t),
        drum.center_px[1] + drum.radius_px * np.sin(t),
        color="tab:cyan",
        lw=1,
    )
    half_chord = math.sqrt(max(R**2 - c_m**2, 0.0))
    xs = np.array([-half_chord, half_chord])
    x, y = _to_image(drum, xs, np.full(2, H), theta_rad, rotation)
    ax.plot(x, y, color="tab:orange", lw=1.2, label="free surface")
    w = 0.5 * slice_width_m
    corners_s = np.array([[-w, 0], [w, 0], [w, H], [-w, H], [-w, 0]])
    x, y = _to_image(drum, corners_s[:, 0], corners_s[:, 1], theta_rad, rotation)
    ax.plot(x, y, color="tab:red", lw=1.2, label="$\\Sigma$")
    if excluded is not None:  # the user's --mask
        from drumpiv.figures.field import draw_mask

        draw_mask(ax, excluded)
    if field is not None and len(field.x_s_m):
        ok = np.flatnonzero(np.asarray(field.valid))
        if ok.size:
            sel = ok[np.linspace(0, ok.size - 1, min(n_arrows, ok.size)).astype(int)]
            e_x, e_z = surface_basis(theta_rad, rotation)
            x, y = _to_image(drum, field.x_s_m[sel], field.z_m[sel], theta_rad, rotation)
            vX = field.vx_m_s[sel] * e_x[0] + field.vz_m_s[sel] * e_z[0]
            vY = field.vx_m_s[sel] * e_x[1] + field.vz_m_s[sel] * e_z[1]
            # the fastest vector as long as half of Sigma's width, in image pixels
            speed = float(np.nanmax(np.hypot(vX, vY)))
            scale = speed / (0.5 * slice_width_m / drum.m_per_px) if speed > 0 else 1.0
            ax.quiver(
                x,
                y,
                vX,
                -vY,
                color="yellow",
                angles="xy",
                scale_units="xy",
                scale=scale,
                width=0.003,
            )
    ax.set_axis_off()
    ax.legend(loc="lower right", fontsize=7, framealpha=0.6)
    return save_figure(fig, path)


def plot_vector_field(field, *, H_m, d_m, path) -> Path:
    """One pair's vectors in Sigma, in the surface frame (x_s downhill, z up), coloured by v_x."""
    fig, ax = new_figure(figsize=(4.2, 5.2))
    v = np.asarray(field.valid, dtype=bool)
    if v.any():
        q = ax.quiver(
            field.x_s_m[v] / d_m,
            field.z_m[v] / H_m,
            field.vx_m_s[v],
            field.vz_m_s[v],
            field.vx_m_s[v],
            cmap="coolwarm",
            angles="uv",
        )
        fig.colorbar(q, ax=ax, label="$v_x$ (m/s)")
    if (~v).any():
        ax.plot(
            field.x_s_m[~v] / d_m, field.z_m[~v] / H_m, "x", color="0.6", ms=3, label="rejected"
        )
        ax.legend(loc="lower right", fontsize=7)
    ax.set_xlabel("$x_s / d$ (along the surface, downhill)")
    ax.set_ylabel("$z/H$")
    ax.set_ylim(0, 1.05)
    return save_figure(fig, path)


def plot_profile_bands(
    bands,
    *,
    z_m,
    vx_m_s,
    H_m,
    omega_rad_s,
    R_m,
    vx_std_m_s=None,
    model_z_m=None,
    model_vx_m_s=None,
    fit_label="model",
    title="",
    path,
) -> Path:
    """The ensemble profile in its fine bands, and their fluctuation RMS, against z/H.

    Parameters
    ----------
    bands : list of dict
        One per video (repeat): the fine bands of
        :meth:`drumpiv.piv.ensemble.EnsembleField.per_z` (``z_m, vx_m_s, vx_rms_m_s,
        vz_rms_m_s, valid``), with an optional ``label``.
    z_m, vx_m_s : arrays
        The profile on the pipeline's 0.5 d bins (``profile.csv``).
    vx_std_m_s : array, optional
        Its ``vx_std_m_s`` (in ensemble mode the bands' mean v_x fluctuation RMS), drawn as a
        line beside the bands' RMS.
    H_m, omega_rad_s, R_m : float
        Bed height (z/H), drum speed and radius (the solid-body line).
    model_z_m, model_vx_m_s : arrays, optional
        The fitted model.
    path : path-like
        PNG written (atomically).

    Returns
    -------
    pathlib.Path
    """
    fig, (ax, ax2) = new_figure(1, 2, figsize=(8.6, 5.2), sharey=True,
                                gridspec_kw={"width_ratios": [1.4, 1.0]})
    zz = np.linspace(0, H_m, 200)
    ax.plot(-omega_rad_s * (R_m - zz), zz / H_m, "--", color="tab:blue", lw=1.2,
            label="drum (solid body)")
    colours = ["0.45", "tab:green", "tab:purple", "tab:brown", "tab:pink"]
    for i, b in enumerate(bands):
        ok = np.asarray(b["valid"], dtype=bool)
        z = np.asarray(b["z_m"], dtype=float)
        c = colours[i % len(colours)]
        name = b.get("label") or "0.1 d bands"
        ax.plot(np.asarray(b["vx_m_s"])[ok], z[ok] / H_m, ".", ms=2.5, color=c, label=name)
        ax2.plot(np.asarray(b["vx_rms_m_s"])[ok], z[ok] / H_m, ".", ms=2.5, color=c,
                 label="$v_x'$" if i == 0 else None)
        ax2.plot(np.asarray(b["vz_rms_m_s"])[ok], z[ok] / H_m, "x", ms=2.5, color="tab:orange",
                 alpha=0.8, label="$v_z'$" if i == 0 else None)
    ax.plot(vx_m_s, np.asarray(z_m) / H_m, "o", ms=4.5, mfc="none", color="k",
            label="0.5 d bins (profile.csv)")
    if vx_std_m_s is not None:
        ax2.plot(vx_std_m_s, np.asarray(z_m) / H_m, "-o", ms=3, color="k", lw=1.2,
                 label="$v_x'$, 0.5 d bins")
    if model_z_m is not None:
        ax.plot(model_vx_m_s, np.asarray(model_z_m) / H_m, "-", color="tab:red", lw=1.6,
                label=fit_label)
    ax.axvline(0, color="0.85", lw=0.8, zorder=0)
    ax.set_xlabel("$v_x$ (m/s), positive downhill")
    ax.set_ylabel("$z/H$ (height above the wall)")
    ax.set_ylim(0, 1.05)
    ax.legend(loc="lower right", fontsize=7, frameon=False)
    ax2.set_xlabel("fluctuation RMS (m/s)")
    ax2.set_xlim(left=0)
    ax2.legend(loc="upper right", fontsize=7, framealpha=0.9)
    ax2.set_title("ensemble fluctuation RMS", fontsize=9)
    if title:
        ax.set_title(title, fontsize=9)
    return save_figure(fig, path)


