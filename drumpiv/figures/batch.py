"""Figures of a campaign (`drumpiv batch`), after the paper's Section IV.

* ``exp_angle.png`` — <theta> vs eta, one series per Omega (error bars: spread between repeats),
  with the histogram of the per-frame angles of the fastest Omega on the side (Fig. exp_angle).
* ``exp_2.png`` — v_x(z) measured (points) and the fitted model (lines) for each eta, one panel per
  Omega, with the drum's solid-body line dashed (Fig. exp_2).
* ``exp_3.png`` — lambda/H (a) and z0/H (b) vs eta, one series per Omega (Fig. exp_3).
* ``global_k.png`` — the summed residual of the global fit against k, its minimum and interval.

Every function takes tables and arrays (no files but the PNG it writes).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from drumpiv.figures.base import colormap, new_figure, save_figure

__all__ = [
    "plot_angle_vs_eta",
    "plot_profiles_per_omega",
    "plot_lengths_vs_eta",
    "plot_global_k",
    "batch_figures",
]


def _omega_colors(omegas):
    cmap = colormap("viridis")
    n = max(len(omegas) - 1, 1)
    return {w: cmap(0.85 * i / n) for i, w in enumerate(sorted(omegas))}


def plot_angle_vs_eta(results: pd.DataFrame, theta_samples: pd.DataFrame | None, *, path) -> Path:
    """<theta> vs eta per Omega, and the distribution of theta at the fastest Omega (exp_angle).

    Parameters
    ----------
    results : pandas.DataFrame
        ``eta, omega_rpm, theta_deg, theta_std_deg`` per condition.
    theta_samples : pandas.DataFrame or None
        ``eta, omega_rpm, theta_deg`` per frame (the histogram); None for no histogram.
    path : path-like
    """
    fig, (ax, axh) = new_figure(
        1, 2, figsize=(6.8, 4.2), sharey=True, gridspec_kw={"width_ratios": [4, 1], "wspace": 0.05}
    )
    colors = _omega_colors(results["omega_rpm"].unique())
    for w, grp in results.sort_values("eta").groupby("omega_rpm"):
        ax.errorbar(
            grp["eta"],
            grp["theta_deg"],
            yerr=grp["theta_std_deg"].fillna(0),
            fmt="o-",
            color=colors[w],
            ms=5,
            capsize=3,
            label=f"$\\Omega$ = {w:g} rpm",
        )
    ax.set_xlabel("$\\eta$ (concavity)")
    ax.set_ylabel("$\\langle\\theta\\rangle$ (deg)")
    ax.legend(fontsize=8, frameon=False)
    if theta_samples is not None and len(theta_samples):
        w_max = theta_samples["omega_rpm"].max()
        fast = theta_samples[theta_samples["omega_rpm"] == w_max]
        s = fast["theta_deg"].to_numpy()
        s = s[np.isfinite(s)]
        if s.size:
            # bins of 0.1 deg (the design's angle accuracy is 0.3 deg), at most 150 of them
            n_bins = int(np.clip(np.ceil((s.max() - s.min()) / 0.1), 5, 150))
            edges = np.linspace(s.min(), s.max() + 1e-9, n_bins + 1)
            etas = sorted(fast["eta"].unique())
            cmap = colormap("plasma")
            for i, eta in enumerate(etas):
                v = fast.loc[fast["eta"] == eta, "theta_deg"].to_numpy()
                axh.hist(
                    v[np.isfinite(v)],
                    bins=edges,
                    orientation="horizontal",
                    alpha=0.8,
                    color=cmap(0.85 * i / max(len(etas) - 1, 1)),
                    label=f"$\\eta$={eta:g}",
                )
            axh.set_title(f"$\\theta$ per frame, {w_max:g} rpm", fontsize=8)
    axh.set_xlabel("frames")
    axh.tick_params(labelleft=False)
    return save_figure(fig, path)


def plot_profiles_per_omega(profiles: list[dict], *, path) -> Path:
    """Measured v_x(z) (points) and the model (lines) per eta; one panel per Omega (Fig. exp_2).

    Parameters
    ----------
    profiles : list of dict
        One per condition: ``eta, omega_rpm, H_m, z_m, vx_m_s, vx_err_m_s, model_z_m,
        model_vx_m_s, drum_vx_m_s`` (the solid-body line on ``model_z_m``).
    path : path-like
    """
    omegas = sorted({p["omega_rpm"] for p in profiles})
    etas = sorted({p["eta"] for p in profiles})
    cmap = colormap("plasma")
    ecol = {e: cmap(0.85 * i / max(len(etas) - 1, 1)) for i, e in enumerate(etas)}
    fig, axes = new_figure(
        1, len(omegas), figsize=(4.2 * len(omegas), 4.6), squeeze=False, sharey=True
    )
    for ax, w in zip(axes[0], omegas, strict=True):
        drum_done = False
        for p in sorted((p for p in profiles if p["omega_rpm"] == w), key=lambda p: p["eta"]):
            H = p["H_m"]
            c = ecol[p["eta"]]
            ax.errorbar(
                p["vx_m_s"],
                np.asarray(p["z_m"]) / H,
                xerr=p["vx_err_m_s"],
                fmt="o",
                ms=3,
                color=c,
                elinewidth=0.6,
                label=f"$\\eta$ = {p['eta']:g}",
            )
            ax.plot(p["model_vx_m_s"], np.asarray(p["model_z_m"]) / H, "-", color=c, lw=1.4)
            if not drum_done:
                ax.plot(
                    p["drum_vx_m_s"],
                    np.asarray(p["model_z_m"]) / H,
                    "--",
                    color="tab:blue",
                    lw=1.0,
                    label="drum",
                )
                drum_done = True
        ax.axvline(0, color="0.85", lw=0.8, zorder=0)
        ax.set_title(f"$\\Omega$ = {w:g} rpm", fontsize=9)
        ax.set_xlabel("$v_x$ (m/s), positive downhill")
        ax.set_ylim(0, 1.05)
        ax.legend(fontsize=7, frameon=False, loc="upper left")
    axes[0][0].set_ylabel("$z/H$")
    return save_figure(fig, path)


def plot_lengths_vs_eta(results: pd.DataFrame, *, path) -> Path:
    """lambda/H (a) and z0/H (b) vs eta per Omega (Fig. exp_3); error bars from the fits."""
    fig, (a, b) = new_figure(1, 2, figsize=(8.4, 3.8))
    colors = _omega_colors(results["omega_rpm"].unique())
    for w, grp in results.sort_values("eta").groupby("omega_rpm"):
        kw = dict(fmt="o-", color=colors[w], ms=5, capsize=3, label=f"$\\Omega$ = {w:g} rpm")
        a.errorbar(
            grp["eta"],
            grp["lambda_over_H"],
            yerr=grp.get("lambda_over_H_err", pd.Series(0, index=grp.index)).fillna(0),
            **kw,
        )
        b.errorbar(
            grp["eta"],
            grp["z0_over_H"],
            yerr=grp.get("z0_over_H_err", pd.Series(0, index=grp.index)).fillna(0),
            **kw,
        )
    a.set_ylabel("$\\lambda/H$")
    b.set_ylabel("$z_0/H$")
    for ax, lab in ((a, "(a)"), (b, "(b)")):
        ax.set_xlabel("$\\eta$ (concavity)")
        ax.set_title(lab, fontsize=9, loc="left")
    a.legend(fontsize=8, frameon=False)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_global_k(k_grid, chi2, *, k_best, k_ci=None, threshold=None, path) -> Path:
    """The summed residual of all conditions against k (log k), its minimum and interval."""
    k_grid = np.asarray(k_grid, dtype=float)
    chi2 = np.asarray(chi2, dtype=float)
    fig, ax = new_figure(figsize=(5.0, 3.6))
    ax.plot(k_grid, chi2, "o-", ms=3, color="k", lw=1.0)
    ax.axvline(k_best, color="tab:red", lw=1.2, label=f"k = {k_best:.3g}")
    if k_ci is not None and all(v is not None and np.isfinite(v) for v in k_ci):
        ax.axvspan(k_ci[0], k_ci[1], color="tab:red", alpha=0.15, label="interval")
    if threshold is not None and np.isfinite(threshold):
        ax.axhline(threshold, color="0.5", ls=":", lw=1.0, label="threshold")
    ax.set_xscale("log")
    ax.set_yscale("log")
    from matplotlib.ticker import FormatStrFormatter, NullFormatter

    ax.xaxis.set_major_formatter(FormatStrFormatter("%g"))
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("k")
    ax.set_ylabel("summed residual $\\chi^2$ over all conditions\n(squared, weighted if asked)")
    ax.legend(fontsize=8, frameon=False)
    return save_figure(fig, path)


def batch_figures(res, fig_dir) -> dict:
    """All campaign figures of a :class:`~drumpiv.campaign.batch.BatchResult`; name -> path."""
    from drumpiv.model.equations import drum_velocity

    fig_dir = Path(fig_dir)
    out = {}
    tab = res.results
    out["figures/exp_angle.png"] = plot_angle_vs_eta(
        tab, res.theta_samples, path=fig_dir / "exp_angle.png"
    )
    profiles = []
    for key, f in sorted(res.fits.items()):
        cond = res.conditions[key]
        p = cond.profile
        z = np.asarray(p.z_m, dtype=float)
        keep = np.isfinite(np.asarray(p.vx_m_s, dtype=float)) & (np.asarray(p.n) > 0)
        keep &= z <= cond.H_fit_m
        zz = np.linspace(0.0, cond.H_fit_m, 200)
        profiles.append(
            {
                "eta": key[0],
                "omega_rpm": key[1],
                "H_m": cond.H_fit_m,
                "z_m": z[keep],
                "vx_m_s": np.asarray(p.vx_m_s)[keep],
                "vx_err_m_s": np.asarray(p.vx_sem_m_s)[keep],
                "model_z_m": zz,
                "model_vx_m_s": f.predict(zz),
                "drum_vx_m_s": drum_velocity(zz, f.omega_rad_s, cond.R_m),
            }
        )
    out["figures/exp_2.png"] = plot_profiles_per_omega(profiles, path=fig_dir / "exp_2.png")
    out["figures/exp_3.png"] = plot_lengths_vs_eta(tab, path=fig_dir / "exp_3.png")
    g = res.global_fit
    if g is not None:
        out["figures/global_k.png"] = plot_global_k(
            g.k_grid,
            g.chi2_curve,
            k_best=g.k,
            k_ci=g.k_ci,
            threshold=getattr(g, "chi2_threshold", None),
            path=fig_dir / "global_k.png",
        )
    return out
