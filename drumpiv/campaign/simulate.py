"""``drumpiv simulate``: DEM runs into folders, one or a sweep, with their analysis and figures.

Takes a :class:`~drumpiv.dem.solver.DemConfig` (or several) and a folder; gives ``dem.nc`` (the
states, unless ``save_states=False``), ``checkpoint.npz`` and ``states.csv`` (the run's own
analysis as it goes: :mod:`drumpiv.dem.online`), ``summary.json``, ``profiles.csv`` (phi,
v_x, sigma_zz, sigma_xz in Sigma) and the figures of :mod:`drumpiv.figures.dem`
(:func:`simulate_to_folder`); a sweep runs one folder per configuration on an executor
(:mod:`drumpiv.campaign.executors`, local or dask.distributed), each resuming from its
checkpoint, and writes ``sweep.csv`` (:func:`simulate_sweep`). The science (solver, states,
Section III analysis) is :mod:`drumpiv.dem`; this module only runs it and writes what it
gives.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from drumpiv.dem.solver import DemConfig, quick_theta_deg, run_drum, validate_config
from drumpiv.errors import DrumpivError, InputError
from drumpiv.units import rad_s_to_rpm

__all__ = [
    "simulate_to_folder",
    "simulate_sweep",
    "SweepFailed",
]


PROFILE_COLUMNS = ["z_m", "phi", "vx_m_s", "sigma_zz_N_m", "sigma_xz_N_m"]


def _fallback_theta(states_path, cfg: DemConfig) -> float:
    from drumpiv.dem.states import read_states

    with read_states(states_path) as ds:
        t = ds["time_s"].values
        period = 2 * math.pi / cfg.omega_rad_s if cfg.omega_rad_s > 0 else t[-1] / 2
        sel = np.nonzero(t >= min(period, 0.5 * t[-1]))[0]
        th = [quick_theta_deg(ds["x_m"][k].values, ds["y_m"][k].values, cfg.R_m,
                              cfg.r_mean_m) for k in sel]
    return float(np.nanmean(th)) if th else float("nan")


def simulate_to_folder(
    cfg: DemConfig,
    out_dir,
    *,
    progress: Callable[[str, dict], None] | None = None,
    checkpoint_every_s: float = 60.0,
    resume: bool = False,
    analyze: bool = True,
    figures: bool = True,
    threads: int | None = None,
    save_states: bool = True,
):
    """:func:`run_drum`, then the Section III analysis; writes ``summary.json``, ``profiles.csv``.

    Returns ``(summary dict, analysis or None)``. The analysis is made as the run goes
    (:class:`drumpiv.dem.online.OnlineAnalysis`, kept in the checkpoint: the numbers of
    :func:`drumpiv.dem.analysis.analyze_states` on ``dem.nc``), so ``save_states=False``
    (no ``dem.nc``) loses nothing but the renders; a run resumed from a checkpoint without
    those sums (older code) is analysed from ``dem.nc``. If the states cannot be analysed
    (e.g. a drum too small for the slice) the summary says why under ``analysis_error`` and
    ``theta_deg`` comes from :func:`quick_theta_deg`.

    Raises
    ------
    InputError
        ``save_states=False`` without ``analyze``: the run would keep nothing.
    """
    from pathlib import Path

    import pandas as pd

    from drumpiv.io import write_csv, write_json

    if not save_states and not analyze:
        raise InputError("a run without its states needs its analysis: it would keep "
                         "nothing but its checkpoint")
    out = Path(out_dir)
    info = run_drum(cfg, out, progress=progress, checkpoint_every_s=checkpoint_every_s,
                    resume=resume, threads=threads, save_states=save_states,
                    online_analysis=analyze)
    summary: dict = {
        "n_grains": info.n_grains, "n_steps": info.n_steps, "n_fill_steps": info.n_fill_steps,
        "n_rebuilds": info.n_rebuilds, "n_states": info.n_states, "dt_s": info.dt_s,
        "kn_N_m": info.kn_N_m, "wall_s": info.wall_s, "fill_wall_s": info.fill_wall_s,
        "rotation_wall_s": info.rotation_wall_s,
        "particle_steps_per_s": info.particle_steps_per_s,
        "theta_deg": float("nan"), "phi_s": float("nan"), "z_s_m": float("nan"),
        "H_m": float("nan"), "R_m": cfg.R_m, "d_m": cfg.d_m, "omega_rad_s": cfg.omega_rad_s,
        "omega_rpm": rad_s_to_rpm(cfg.omega_rad_s), "eta": cfg.eta,
        "rotation": cfg.rotation, "revolutions": cfg.revolutions, "seed": cfg.seed,
        "fill": cfg.fill, "resumed": info.resumed, "n_threads": info.n_threads,
        "force_chunks": info.n_chunks, "states_saved": info.states_saved,
    }
    analysis = None
    profiles = pd.DataFrame(columns=PROFILE_COLUMNS)
    if analyze:
        online = info.analysis
        try:
            if online is not None:
                analysis = online.result()
                summary["analysis_from"] = "the run's own sums (checkpoint.npz)"
                summary["analysis_wall_s"] = info.analysis_wall_s
            elif info.states_saved:
                from drumpiv.dem.analysis import analyze_states
                from drumpiv.dem.states import read_states

                with read_states(info.states_path) as ds:
                    analysis = analyze_states(ds)
                summary["analysis_from"] = "dem.nc"
            else:
                raise InputError("the run kept neither its states nor its analysis")
            run_keys = set(summary) - {"theta_deg", "phi_s", "z_s_m", "H_m"}
            summary.update({k: v for k, v in analysis.summary.items() if k not in run_keys})
            profiles = analysis.profiles
        except (DrumpivError, ValueError, ImportError) as exc:
            summary["analysis_error"] = str(exc)
            summary["theta_deg"] = (online.fallback_theta_deg() if online is not None
                                    else _fallback_theta(info.states_path, cfg))
            summary["theta_method"] = "quick_theta_deg (top grain per column)"
    summary["config"] = cfg.to_dict()
    write_csv(out / "profiles.csv", profiles)
    write_json(out / "summary.json", summary)
    if analysis is not None and figures:
        try:
            from drumpiv.figures.dem import write_run_figures

            (out / "figures").mkdir(exist_ok=True)
            write_run_figures(analysis, out / "figures")
        except Exception as exc:  # figures must never lose the results
            summary["figures_error"] = str(exc)
            write_json(out / "summary.json", summary)
    return summary, analysis


def sweep_folder_name(cfg: DemConfig) -> str:
    rpm = rad_s_to_rpm(cfg.omega_rad_s)
    return f"eta{cfg.eta:.2f}_rpm{rpm:g}"


class SweepFailed(DrumpivError):
    """Some runs of a sweep failed (the others are in ``sweep.csv``); message lists them."""

    exit_code = 3


def _sweep_task(job: dict):
    """One run of a sweep, as an executor task (picklable, module level).

    Runs given to an executor always resume from their checkpoint: a task restarted after
    its worker was lost continues where the checkpoint left it (and a finished run is not
    run again).
    """
    cfg = DemConfig(**job["config"])
    summary, analysis = simulate_to_folder(
        cfg, job["out_dir"], checkpoint_every_s=job["checkpoint_every_s"],
        resume=job["resume"], analyze=job["analyze"], threads=job["threads"],
        figures=job["analyze"], save_states=job.get("save_states", True))
    return summary, analysis


def _write_sweep_k(out, names) -> None:
    """``k_fit.csv``: one k over the sweep's runs (Section III: k once over all runs, then xi
    and lambda per run; :func:`drumpiv.dem.analysis.fit_sweep_k`), from each run's
    ``summary.json`` and ``profiles.csv``. A fit that cannot be made is said in
    ``k_fit.json`` (``error``), not raised: the sweep's table stays."""
    import json

    import pandas as pd

    from drumpiv.dem.analysis import fit_sweep_k, read_profiles_csv
    from drumpiv.io import write_csv, write_json

    runs = []
    for name in names:
        folder = out / name
        if (folder / "summary.json").is_file() and (folder / "profiles.csv").is_file():
            runs.append((name, json.loads((folder / "summary.json").read_text()),
                         read_profiles_csv(folder / "profiles.csv")))
    if len(runs) < 2:
        return
    try:
        table, fits = fit_sweep_k(runs)
    except (ValueError, RuntimeError, KeyError) as exc:
        write_json(out / "k_fit.json", {"error": f"{type(exc).__name__}: {exc}",
                                        "runs": [r[0] for r in runs]})
        return
    write_csv(out / "k_fit.csv", pd.DataFrame(table))
    fx, ff = fits["xi_fixed"], fits["xi_free"]
    write_json(out / "k_fit.json", {
        "k": fx.k, "k_ci": list(fx.k_ci), "confidence": fx.confidence, "xi_fixed": fx.xi_fixed,
        "well_constrained": fx.well_constrained, "k_xi_free": ff.k, "k_ci_xi_free": list(ff.k_ci),
        "runs": [r[0] for r in runs], "notes": list(fx.notes)})


def simulate_sweep(cfgs, out_dir, *, progress=None, checkpoint_every_s: float = 60.0,
                   resume: bool = False, analyze: bool = True, executor=None,
                   threads: int | None = None, on_done=None, save_states: bool = True):
    """Several runs (one sub-folder each), ``sweep.csv`` of their summaries, sweep figures.

    Every configuration is validated before the first one runs.

    Parameters
    ----------
    executor : drumpiv.campaign.executors.Executor, optional
        Where the runs go (one task per (eta, Omega) run), e.g. a
        :class:`~drumpiv.campaign.executors.DaskExecutor` for ``--scheduler``. Then every run
        resumes
        from its own ``checkpoint.npz`` when there is one, so a run whose worker was lost
        continues from its last checkpoint when dask starts it again, and a sweep started
        again skips the finished runs. The workers must see ``out_dir`` (a shared disk).
        Default: one after the other in this process (``resume`` as given).
    threads : int, optional
        Threads per run (see :func:`run_drum`).
    save_states : bool
        Write each run's ``dem.nc`` (see :func:`simulate_to_folder`).
    on_done : callable, optional
        ``on_done(folder, summary_or_None, error_or_None)`` as each run ends.

    Raises
    ------
    SweepFailed
        When some runs failed; the others are in ``sweep.csv``.
    """
    from pathlib import Path

    from drumpiv.io import write_csv

    cfgs = list(cfgs)
    for c in cfgs:
        validate_config(c)
    out = Path(out_dir)
    rows, analyses, failed = [], [], []
    if executor is None:
        outcomes = []
        for c in cfgs:
            try:
                outcomes.append((c, simulate_to_folder(
                    c, out / sweep_folder_name(c), progress=progress,
                    checkpoint_every_s=checkpoint_every_s, resume=resume, analyze=analyze,
                    threads=threads, save_states=save_states), None))
            except (DrumpivError, ValueError) as exc:
                outcomes.append((c, None, exc))
            if on_done is not None:
                c_, res, err = outcomes[-1]
                on_done(sweep_folder_name(c_), None if res is None else res[0], err)
    else:
        out.mkdir(parents=True, exist_ok=True)
        jobs = [{"config": c.to_dict(), "out_dir": str(out / sweep_folder_name(c)),
                 "checkpoint_every_s": checkpoint_every_s, "resume": True,
                 "analyze": analyze, "threads": threads, "save_states": save_states}
                for c in cfgs]
        outcomes = [None] * len(cfgs)
        for o in executor.map_unordered(_sweep_task, jobs):
            outcomes[o.index] = (cfgs[o.index], o.result, o.error)
            if on_done is not None:
                on_done(sweep_folder_name(cfgs[o.index]),
                        None if o.result is None else o.result[0], o.error)
    for c, res, err in outcomes:
        if err is not None:
            failed.append(f"{sweep_folder_name(c)}: {err}")
            continue
        summ, an = res
        rows.append({k: v for k, v in summ.items() if np.isscalar(v) or v is None})
        if an is not None:
            analyses.append(an)
    import pandas as pd

    if rows:
        table = pd.DataFrame(rows).sort_values(["eta", "omega_rad_s"]).reset_index(drop=True)
        write_csv(out / "sweep.csv", table)
    else:
        table = pd.DataFrame()
    if analyze and len(rows) >= 2:
        _write_sweep_k(out, [sweep_folder_name(c) for c, res, err in outcomes if err is None])
    if analyses:
        try:
            from drumpiv.figures.dem import write_sweep_figures

            (out / "figures").mkdir(exist_ok=True)
            write_sweep_figures(analyses, out / "figures")
        except Exception:  # noqa: BLE001  figures must never lose the table
            pass
    if failed:
        raise SweepFailed(f"{len(failed)} of {len(cfgs)} runs failed "
                          f"({len(rows)} in {out / 'sweep.csv'}): " + "; ".join(failed))
    return table
