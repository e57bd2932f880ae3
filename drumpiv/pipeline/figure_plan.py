"""Which figures an `analyze` result gets, with their data: a plan that needs no matplotlib.

The main process builds the plan (:func:`figure_jobs`) and hands each figure to an idle worker
(:func:`submit_figures`), which imports the drawing code; the main process itself never imports
matplotlib, a second of start-up for a short clip.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["analysis_figures", "figure_jobs", "submit_figures", "draw"]


def draw(fn_name: str, kwargs: dict):
    """Draw one figure: ``fn_name`` of :mod:`drumpiv.figures.analysis` or ``.surface``."""
    from drumpiv.figures import analysis, surface

    fn = getattr(analysis, fn_name, None) or getattr(surface, fn_name)
    return fn(**kwargs)


def submit_figures(res, fig_dir, executor) -> dict:
    """Start drawing every figure on ``executor``; returns ``{name: future of its path}``."""
    Path(fig_dir).mkdir(parents=True, exist_ok=True)
    return {name: executor.submit(draw, fn, kw)
            for name, (fn, kw) in figure_jobs(res, fig_dir).items()}


def model_label(res) -> str:
    """The legend of the fitted model's line: z0/H, lambda/H and the fixed k, xi."""
    fitd = res.fit.to_dict()
    return (f"model: $z_0/H$={fitd['z0_over_H']:.2f}, $\\lambda/H$={fitd['lambda_over_H']:.2f}"
            f" (k={res.settings.k:g}, $\\xi$={res.settings.xi:g})")


def profile_figure(res) -> dict:
    """The keyword arguments of :func:`drumpiv.figures.analysis.draw_profile` for an
    ``analyze`` result: the combined profile, the model to H_Sigma, the solid-body line."""
    cond, s = res.condition, res.settings
    prof = cond.profile
    zz = np.linspace(0, cond.H_fit_m, 300)
    return dict(
        z_m=prof.z_m, vx_m_s=prof.vx_m_s, vx_err_m_s=prof.vx_sem_m_s, H_m=cond.H_fit_m,
        omega_rad_s=s.omega_rad_s, R_m=cond.R_m, model_z_m=zz,
        model_vx_m_s=res.fit.predict(zz), fit_label=model_label(res),
        title=(f"$\\theta$ = {cond.theta_deg:.1f}°, $H_\\Sigma$ = {cond.H_fit_m:.3g} m, "
               f"{len(cond.runs)} run(s)"),
    )


def figure_jobs(res, fig_dir) -> dict:
    """The figures of a result as ``{name: (function name, keyword arguments)}``."""
    import pandas as pd

    fig_dir = Path(fig_dir)
    cond = res.condition
    s = res.settings
    prof = cond.profile
    zz = np.linspace(0, cond.H_fit_m, 300)
    label = model_label(res)
    jobs = {}
    jobs["figures/profile.png"] = ("plot_profile", dict(**profile_figure(res),
                                                        path=fig_dir / "profile.png"))
    series = pd.concat([r.surface for r in cond.runs], ignore_index=True)
    # its columns as arrays: unpickling a DataFrame would import pandas in the worker
    series = {k: series[k].to_numpy() for k in ("time_s", "theta_deg", "ok")}
    jobs["figures/theta.png"] = ("plot_theta", dict(series=series, path=fig_dir / "theta.png"))
    # pair mode keeps one pair's vectors; ensemble mode has no per-pair field, only the frame
    run = next((r for r in cond.runs if r.sample_frame is not None), None)
    if run is not None:
        theta, c = run.sample_surface
        jobs["figures/frame_overlay.png"] = ("plot_frame_overlay", dict(
            frame=run.sample_frame,
            drum=run.drum.drum,
            theta_rad=theta,
            c_m=c,
            rotation=run.rotation,
            slice_width_m=s.slice_width_d * s.grain_diameter_m,
            field=run.sample_field,
            path=fig_dir / "frame_overlay.png",
            excluded=_excluded(s),
        ))
    # --mode ensemble: the fine bands and their fluctuation RMS
    ens = [(i, r) for i, r in enumerate(cond.runs) if r.ensemble and "bands" in r.ensemble]
    if ens:
        bands = [{k: np.asarray(r.ensemble["bands"][k]) for k in
                  ("z_m", "vx_m_s", "vx_rms_m_s", "vz_rms_m_s", "valid")}
                 | ({"label": f"repeat {i}: 0.1 d bands"} if len(cond.runs) > 1 else {})
                 for i, r in ens]
        jobs["figures/profile_bands.png"] = ("plot_profile_bands", dict(
            bands=bands,
            z_m=prof.z_m,
            vx_m_s=prof.vx_m_s,
            H_m=cond.H_fit_m,
            omega_rad_s=s.omega_rad_s,
            R_m=cond.R_m,
            vx_std_m_s=prof.vx_std_m_s,
            model_z_m=zz,
            model_vx_m_s=res.fit.predict(zz),
            fit_label=label,
            title=f"ensemble: {ens[0][1].ensemble.get('band_d', 0.1):g} d bands, "
                  f"{sum(int(r.n_pairs) for _, r in ens)} pairs",
            path=fig_dir / "profile_bands.png",
        ))
    if run is not None and run.sample_field is not None:
        jobs["figures/vector_field.png"] = ("plot_vector_field", dict(
            field=run.sample_field,
            H_m=cond.H_fit_m,
            d_m=s.grain_diameter_m,
            path=fig_dir / "vector_field.png",
        ))
    return jobs


def _excluded(settings):
    if not getattr(settings, "mask", None):
        return None
    from drumpiv.camera.mask import read_mask

    return read_mask(settings.mask)


def analysis_figures(res, fig_dir, *, executor=None) -> dict:
    """Every figure of an `analyze` result (see :mod:`drumpiv.pipeline`); name -> path.

    With an ``executor`` (the run's worker pool, idle by then) the figures are drawn in
    parallel (:func:`submit_figures`); each is the same file either way.
    """
    if executor is None:
        jobs = figure_jobs(res, fig_dir)
        return {name: draw(fn, kw) for name, (fn, kw) in jobs.items()}
    return {name: f.result() for name, f in submit_figures(res, fig_dir, executor).items()}
