"""Step 5 of ``analyze``: the files of the design's contract, written once everything succeeded.

Takes an :class:`~drumpiv.pipeline.run.AnalyzeResult`; writes ``profile.csv``,
``surface.csv``, ``fit.json``, ``run.json``, ``analysis.nc`` (CF-1.10, :func:`to_xarray`),
``full_field.nc`` with ``--full-field``, and the figures (:mod:`drumpiv.pipeline.figure_plan`),
each file written whole or not at all (:func:`drumpiv.io.atomic_path`: a temporary beside it,
renamed into place), and an earlier run's files that this run does not replace removed, so
that a folder never mixes two runs.
"""

from __future__ import annotations

import logging
import os
import platform
import shutil
import time
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from drumpiv import __version__
from drumpiv.errors import InputError
from drumpiv.pipeline.combine import ConditionResult, fit_warnings
from drumpiv.pipeline.measure import VideoResult
from drumpiv.pipeline.run import AnalyzeResult

if TYPE_CHECKING:  # pandas in the functions: the CLI imports this module at its start, and
    # pandas (0.2-0.3 s of CPU) is then imported on the outputs' thread during the pass
    import pandas as pd

__all__ = [
    "write_outputs",
    "run_warnings",
    "run_record",
    "to_xarray",
]

def run_warnings(res: AnalyzeResult) -> list[dict]:
    """Every warning of every video, each ``{"code", "message", "video"}``, in video order, then
    the fit's (``video`` None: the condition's, see
    :func:`drumpiv.pipeline.combine.fit_warnings`)."""
    runs = res.condition.runs
    out = [{**w, "video": r.path} for r in runs for w in r.warnings]
    return out + [{**w, "video": None} for w in fit_warnings(res.fit)]


def measured_record(res: AnalyzeResult) -> dict:
    """run.json's record of what the videos said of the settings, and where each setting came
    from: ``omega_rpm_measured`` (and ``_err``), ``omega_source``, the per-video measurements,
    ``grain_diameter_estimate`` and ``settings_sources`` (docs/outputs.md)."""
    sources = dict(res.settings.sources)
    sources.update({k: "default" for k in asdict(res.settings)
                    if k not in sources and k != "sources"})
    return {**res.measured, "settings_sources": sources}


def _fit_json(res: AnalyzeResult) -> dict:
    cond = res.condition
    out = dict(res.fit.to_dict())
    vz = np.asarray(getattr(cond.profile, "vz_m_s", np.array([np.nan])), dtype=float)
    out.update(
        {
            "theta_deg": cond.theta_deg,
            "theta_std_deg": cond.theta_std_deg,
            "H_m": cond.H_m,
            "H_std_m": cond.H_std_m,
            "theta_sigma_deg": cond.theta_sigma_deg,
            "H_sigma_m": cond.H_sigma_m,
            "H_sigma_std_m": cond.H_sigma_std_m,
            "H_fit_m": cond.H_fit_m,  # z0/H, lambda/H and the fit's z range use this H
            "surface_fraction": cond.surface_fraction,
            "R_m": cond.R_m,
            "d_m": res.settings.grain_diameter_m,
            "omega_rad_s": res.settings.omega_rad_s,
            "rotation": cond.rotation,
            "regime": cond.regime,
            "n_repeats": len(cond.runs),
            "vz_mean_abs_m_s": float(np.nanmean(np.abs(vz))) if vz.size else float("nan"),
            "rejected_fraction_mean": float(np.mean([r.rejected_fraction_mean for r in cond.runs])),
        }
    )
    return out


def _bands_table(cond: ConditionResult) -> pd.DataFrame | None:
    """The ensemble profile in its fine bands (every repeat, ``repeat`` column for several), or
    None in pair mode."""
    import pandas as pd

    parts = []
    for i, r in enumerate(cond.runs):
        if not r.ensemble or "bands" not in r.ensemble:
            continue
        t = pd.DataFrame(r.ensemble["bands"])
        if len(cond.runs) > 1:
            t["repeat"] = i
            t["video"] = Path(r.path).name
        parts.append(t)
    return pd.concat(parts, ignore_index=True) if parts else None


def _ensemble_summary(r: VideoResult) -> dict:
    """run.json's record of one video's ensemble passes (the bands are in profile_bands.csv)."""
    e = r.ensemble or {}
    return {k: v for k, v in e.items() if k not in ("bands", "field", "warnings")}


def _surface_table(cond: ConditionResult) -> pd.DataFrame:
    return _surface_table_of(cond.runs)


def _surface_table_of(runs) -> pd.DataFrame:
    import pandas as pd

    parts = []
    for i, r in enumerate(runs):
        cols = ["frame", "time_s", "theta_deg", "H_m", "ok"]
        cols += [c for c in ("theta_sigma_deg", "H_sigma_m") if c in r.surface]
        s = r.surface[cols].copy()
        if len(runs) > 1:
            s["repeat"] = i
            s["video"] = Path(r.path).name
        parts.append(s)
    return pd.concat(parts, ignore_index=True)


log = logging.getLogger(__name__)

#: long names of the fit.json values written as variables of analysis.nc and results.nc
FIT_LONG_NAMES = {
    "theta_deg": "mean free-surface angle <theta> (chord of the central 80 %), against gravity",
    "theta_std_deg": "standard deviation of the per-frame surface angle",
    "theta_sigma_deg": "uncertainty of the mean surface angle",
    "H_m": "bed height H in the slice Sigma (from the drum wall to the free surface)",
    "H_std_m": "standard deviation of the per-frame bed height",
    "H_sigma_m": "uncertainty of the bed height",
    "R_m": "drum radius R",
    "d_m": "grain diameter d",
    "omega_rad_s": "drum angular speed Omega (magnitude)",
    "k": "model constant k (fixed)",
    "xi": "model constant xi (fixed)",
    "z_s_m": "fitted z_s (top of the solid-like layer), height above the wall",
    "lambda_m": "fitted lambda (width of the flowing layer's transition)",
    "z0_m": "z0 = z_s + lambda, height above the wall",
    "l_m": "l = lambda / (xi sqrt 8)",
    "lambda_over_H": "lambda / H",
    "z0_over_H": "z0 / H",
    "rmse_m_s": "root-mean-square residual of the fit",
    "r2": "coefficient of determination of the fit",
    "chi2": "chi-square of the fit",
    "reduced_chi2": "reduced chi-square of the fit",
    "z_s_err_m": "standard error of z_s",
    "lambda_err_m": "standard error of lambda",
    "z0_err_m": "standard error of z0",
    "lambda_over_H_err": "standard error of lambda / H",
    "z0_over_H_err": "standard error of z0 / H",
    "corr_z_s_lambda": "correlation of the errors of z_s and lambda",
    "error_inflation": "factor of the standard errors for bins sharing PIV windows "
                       "(sqrt of the bins a window spans)",
    "n_points": "number of profile points fitted",
    "n_params": "number of fitted parameters",
    "n_repeats": "number of repeats (videos) combined",
    "vz_mean_abs_m_s": "mean |v_z| over the profile (should be about 0)",
    "rejected_fraction_mean": "mean fraction of PIV vectors rejected by validation",
    "g_m_s2": "gravity",
}

ANALYSIS_COMMENT = (
    "z is the height above the drum wall along e_z (0 at the wall, H at the free surface); "
    "v_x is positive downhill (along the surface flow); the solid-body line is "
    "v_d(z) = -Omega (R - z). Per-frame series are on (run, frame); a shorter run is padded "
    "with missing values. Scalars of fit.json are 0-d variables of the same names."
)


def to_xarray(res: AnalyzeResult):
    """The whole result as one CF-1.10 dataset (``analysis.nc``).

    Dimensions: ``z`` (profile bins), ``run`` (the repeats, with the ``video`` of each) and
    ``frame`` (per-frame surface series, padded with missing values where a run is shorter),
    ``bound`` (intervals). Every fit.json number is a 0-d variable with its units.
    """
    import xarray as xr

    from drumpiv import cf
    from drumpiv.model.equations import drum_velocity

    cond = res.condition
    prof = cond.profile
    z = np.asarray(prof.z_m)
    fitd = _fit_json(res)
    D = cf.describe
    ds = xr.Dataset(coords={"z": ("z", z, D("height above the drum wall along e_z in Sigma",
                                             "m", positive="up", axis="Z"))})
    ds["vx"] = ("z", np.asarray(prof.vx_m_s), D("mean downhill velocity v_x in Sigma", "m s-1"))
    ds["vx_std"] = ("z", np.asarray(prof.vx_std_m_s),
                    D("standard deviation of v_x (fluctuations)", "m s-1"))
    ds["vx_sem"] = ("z", np.asarray(prof.vx_sem_m_s), D("standard error of the mean v_x",
                                                         "m s-1"))
    ds["n"] = ("z", np.asarray(prof.n), D("number of valid PIV vectors in the bin", "1"))
    if hasattr(prof, "vz_m_s"):
        ds["vz"] = ("z", np.asarray(prof.vz_m_s),
                    D("mean velocity v_z normal to the surface (about 0)", "m s-1"))
    below = z <= cond.H_fit_m  # the model is defined up to the surface (local height at Sigma)
    vx_model = np.full(z.shape, np.nan)
    vx_model[below] = res.fit.predict(z[below])
    ds["vx_model"] = ("z", vx_model, D("fitted model v_x(z), eq:shear_rate integrated", "m s-1"))
    ds["vx_drum"] = ("z", drum_velocity(z, res.settings.omega_rad_s, cond.R_m),
                     D("solid-body rotation of the drum, -Omega (R - z)", "m s-1"))
    n_frames = max((len(r.surface) for r in cond.runs), default=0)
    n_runs = len(cond.runs)
    series = {k: np.full((n_runs, n_frames), np.nan) for k in ("theta_deg", "H_m", "time_s")}
    ok = np.full((n_runs, n_frames), np.nan)  # missing where a run is shorter
    for i, r in enumerate(cond.runs):
        s = r.surface
        m = len(s)
        for k in series:
            series[k][i, :m] = s[k].to_numpy(dtype=float)
        ok[i, :m] = s["ok"].to_numpy().astype(float)
    ds = ds.assign_coords(
        run=("run", np.arange(n_runs), D("repeat index (videos of one condition)", "1")),
        frame=("frame", np.arange(n_frames), D("frame index in the video", "1")),
        time=(("run", "frame"), series["time_s"], D("time since the first frame", "s")),
        video=("run", np.array([Path(r.path).name for r in cond.runs], dtype=object),
               D("video file of the repeat")),
    )
    ds["theta"] = (("run", "frame"), series["theta_deg"],
                   D("free-surface angle of the frame, against gravity", "degree"))
    ds["H"] = (("run", "frame"), series["H_m"], D("bed height of the frame in Sigma", "m"))
    ds["ok"] = (("run", "frame"), ok, D("the frame's surface line was trusted",
                                        flag_values=np.array([0, 1], np.int8),
                                        flag_meanings="not_trusted trusted"))
    from drumpiv.piv.full_field import add_mean_fields

    ds = add_mean_fields(ds, [r.full_field for r in cond.runs])
    cf.add_scalars(ds, fitd, FIT_LONG_NAMES)
    cf.finish(ds, title="drumpiv analyze: free surface, velocity profile in Sigma and model fit",
              comment=ANALYSIS_COMMENT)
    ds.attrs["history"] = f"drumpiv analyze of {n_runs} video(s)"
    for key, val in asdict(res.settings).items():  # provenance; run.json has them all
        if isinstance(val, bool):
            ds.attrs[f"setting_{key}"] = int(val)
        elif isinstance(val, int | float | str) and not isinstance(val, bool):
            ds.attrs[f"setting_{key}"] = val
    return ds


def _netcdf_encoding(ds) -> dict:
    from drumpiv import cf

    enc = cf.encoding(ds)
    if "ok" in enc:  # a 0/1 flag with missing padding: stored as int8 with a fill value
        enc["ok"].update(dtype="int8", _FillValue=np.int8(-1))
    return enc


def run_record(res: AnalyzeResult, *, outputs=(), timings_extra: dict | None = None) -> dict:
    """What ``run.json`` holds of a run: version, settings, inputs, drum, timings, warnings.

    Parameters
    ----------
    res : AnalyzeResult
        The run.
    outputs : sequence of str
        The files written (``run.json``'s ``outputs``; empty for a run not written).
    timings_extra : dict, optional
        Timings of the writing itself (``outputs_s``, ``figures_s``).
    """
    from drumpiv.io import to_jsonable
    from drumpiv.piv.full_field import summary as full_field_summary

    cond = res.condition
    return {
        "drumpiv_version": __version__,
        "created_unix_s": time.time(),
        "python": platform.python_version(),
        "machine": platform.machine(),
        "settings": asdict(res.settings),
        "piv_settings": res.settings.piv_settings().to_dict(
            grain_px=res.settings.grain_diameter_m / cond.runs[0].drum.drum.m_per_px
        ),
        "inputs": res.inputs,
        "drum": [
            {
                "path": r.path,
                "source": r.drum.source,
                "center_px": list(r.drum.drum.center_px),
                "radius_px": r.drum.drum.radius_px,
                "m_per_px": r.drum.drum.m_per_px,
                "rim_uncertainty": r.drum.rim_uncertainty,
                "rotation": r.rotation,
                "rotation_source": r.rotation_source,
                "regime": to_jsonable(r.regime),
                "n_pairs": r.n_pairs,
                "n_pairs_skipped": r.n_pairs_skipped,
                "surface_fraction": float(r.surface["ok"].mean()) if len(r.surface) else 0.0,
                "rejected_fraction_mean": r.rejected_fraction_mean,
                "rejected_fraction_max": r.rejected_fraction_max,
            }
            for r in cond.runs
        ],
        "timings": {**res.timings, **(timings_extra or {})},
        "full_field": full_field_summary([r.full_field for r in cond.runs]),
        "mode": res.settings.mode,
        "ensemble": [_ensemble_summary(r) for r in cond.runs] if res.settings.mode == "ensemble"
        else None,
        "warnings": run_warnings(res),
        "outputs": list(outputs),
        **measured_record(res),
    }


def write_surface_only(runs, out: str | os.PathLike) -> dict[str, Path]:
    """The surface series of runs whose profile was refused (not rolling): ``surface.csv``
    (every frame, as :func:`write_outputs` writes it) and ``regime.json`` (each video's
    regime verdict and warnings). Returns the files written."""
    from drumpiv.io import write_csv, write_json

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = {"surface.csv": write_csv(out / "surface.csv", _surface_table_of(runs))}
    verdicts = [{"video": r.path, "regime": asdict(r.regime), "warnings": r.warnings}
                for r in runs]
    written["regime.json"] = write_json(out / "regime.json", {"videos": verdicts})
    return written


def write_outputs(
    res: AnalyzeResult, out_dir: str | os.PathLike, *, figures: bool = True, executor=None
) -> dict:
    """Write the contract's files in ``out_dir``; each file atomically. Returns name -> path.

    The folder is locked for the duration (:func:`drumpiv.io.output_lock`): a second run into the
    same folder refuses instead of mixing its files with these. ``run.json`` and ``fit.json`` of
    an earlier run are removed first and written last, so the folder never looks finished while
    it is not; files an earlier run listed in its ``run.json`` and this run does not write are
    removed, so the folder holds one run, not a mix. If the folder vanishes while it is written,
    the run says so and marks nothing finished.
    """
    from drumpiv.io import output_lock

    with output_lock(out_dir):
        return _write_outputs(res, Path(out_dir), figures=figures, executor=executor)


def _previous_outputs(out: Path) -> list[str]:
    import json

    try:
        listed = json.loads((out / "run.json").read_text()).get("outputs", [])
    except (OSError, ValueError, AttributeError):
        return []
    return [n for n in listed if isinstance(n, str) and ".." not in Path(n).parts]


def _write_outputs(res: AnalyzeResult, out: Path, *, figures: bool, executor=None) -> dict:
    from drumpiv.io import write_csv, write_json, write_netcdf
    from drumpiv.pipeline import figure_plan as plots

    out.mkdir(parents=True, exist_ok=True)
    previous = _previous_outputs(out)
    for marker in ("run.json", "fit.json"):  # the folder is unfinished from here on
        (out / marker).unlink(missing_ok=True)
    cond = res.condition
    written = {}
    t_start = time.perf_counter()
    # the figures are drawn by the idle workers while this process writes the tables
    drawing = (plots.submit_figures(res, out / "figures", executor)
               if figures and executor is not None else None)
    table = cond.profile.to_frame()
    written["profile.csv"] = write_csv(out / "profile.csv", table)
    written["surface.csv"] = write_csv(out / "surface.csv", _surface_table(cond))
    bands = _bands_table(cond)
    if bands is not None:  # --mode ensemble: the profile in its fine bands
        written["profile_bands.csv"] = write_csv(out / "profile_bands.csv", bands)
    ds = to_xarray(res)
    written["analysis.nc"] = write_netcdf(ds, out / "analysis.nc", _netcdf_encoding(ds))
    t0 = time.perf_counter()
    t_tables = t0 - t_start
    if drawing is not None:
        written.update({name: fut.result() for name, fut in drawing.items()})
    elif figures:
        from drumpiv.pipeline.figure_plan import analysis_figures

        written.update(analysis_figures(res, out / "figures"))
    t_fig = time.perf_counter() - t0  # beyond the tables' time when the workers drew them

    written.update(write_full_field_outputs(res, out, figures=figures))
    names = sorted([*written, "fit.json", "run.json"])
    for name in set(previous) - set(names):  # an earlier run's file this run does not replace
        (out / name).unlink(missing_ok=True)
    lost = [name for name, p in written.items() if not Path(p).is_file()]
    if lost:
        raise InputError(
            f"{out}: {', '.join(lost)} disappeared while drumpiv wrote the results (was the "
            "folder moved or removed?); the run is not marked finished (no run.json). Run it "
            "again into a folder nothing else touches."
        )
    run = run_record(res, outputs=names, timings_extra={"outputs_s": t_tables, "figures_s": t_fig})
    # fit.json last but one, run.json last: their presence means the run completed.
    written["fit.json"] = write_json(out / "fit.json", _fit_json(res))
    written["run.json"] = write_json(out / "run.json", run)
    log.info("wrote %d files in %s", len(written), out)
    return written


def write_full_field_outputs(res, out_dir, *, figures: bool = True) -> dict:
    """``full_field.nc`` (one per video) and ``figures/full_field.png`` of an analyze result.

    Nothing is written when the run was made without ``--full-field``. Returns name -> path.
    """
    runs = res.condition.runs
    if not any(getattr(r, "full_field", None) is not None for r in runs):
        return {}
    out = Path(out_dir)
    written = {}
    from drumpiv.piv.full_field import _file_names, write_full_field

    for name, r in zip(_file_names(len(runs)), runs, strict=True):
        ff = r.full_field
        if ff is None:
            continue
        written[name] = write_full_field(ff, out / name, attrs={"video": str(r.path)})
        shutil.rmtree(ff.folder, ignore_errors=True)  # the chunk files are merged
    first = runs[0]
    if figures and first.full_field is not None and first.full_field.n_pairs:
        from drumpiv.figures.field import plot_full_field

        excluded = None
        if res.settings.mask:
            from drumpiv.camera.mask import read_mask

            excluded = read_mask(res.settings.mask)
        written["figures/full_field.png"] = plot_full_field(
            first.full_field, first.drum.drum, path=out / "figures" / "full_field.png",
            excluded=excluded, omega_rad_s=res.settings.omega_rad_s, rotation=first.rotation,
        )
    return written


def default_out_dir(videos, *, cwd=None) -> Path:
    """Where ``analyze`` writes without ``--out``: ``STEM.drumpiv/`` beside the first video.

    ``STEM`` is the video's name without its suffix; for several videos (repeats of one
    condition) the longest start their names share, stripped of trailing ``_-. `` (``run``
    for ``run_1.mp4, run_2.mp4``), or the first video's stem when they share none. When the
    video's folder cannot be written (a read-only share, a camera card), the same name in
    ``cwd`` (the current folder).
    """
    import os

    paths = [Path(v) for v in videos]
    stems = [p.stem if p.suffix else p.name for p in paths]
    stem = os.path.commonprefix(stems).rstrip("_-. ") if len(stems) > 1 else stems[0]
    name = f"{stem or stems[0]}.drumpiv"
    parent = paths[0].resolve().parent
    if os.access(parent, os.W_OK | os.X_OK):
        return parent / name
    return Path(cwd or os.getcwd()) / name
