"""``drumpiv.simulate``, ``drumpiv.render`` and ``drumpiv.batch``: the commands whose work is a
folder of files (DEM states, a video, a campaign's cache), as results a notebook can use.

Without ``out`` the folder is a temporary one that lives as long as the result (nothing is
left on disk); :meth:`FolderResult.write` copies it where it should stay.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import weakref
from pathlib import Path

from drumpiv.api._repr import html_summary, text_summary
from drumpiv.api._warn import emit
from drumpiv.errors import DrumpivError, InputError

__all__ = ["simulate", "render", "batch", "run_campaign", "FolderResult", "Simulation",
           "Rendering", "BatchRun"]


class FolderResult:
    """A result whose files are in ``folder`` (a temporary folder without ``out``)."""

    kind = "result"

    def __init__(self, folder, *, temporary: bool):
        self.folder = Path(folder)
        self.temporary = temporary
        if temporary:  # removed with the result (or at exit)
            self._cleanup = weakref.finalize(self, shutil.rmtree, str(self.folder), True)

    @property
    def files(self) -> list[str]:
        """The files of the result, relative to :attr:`folder`."""
        return sorted(str(p.relative_to(self.folder)) for p in self.folder.rglob("*")
                      if p.is_file())

    def write(self, out) -> Path:
        """Copy the result's files into the folder ``out``; returns it."""
        out = Path(out)
        if out.exists() and not out.is_dir():
            raise InputError(f"{out} exists and is not a folder")
        shutil.copytree(self.folder, out, dirs_exist_ok=True)
        return out

    def _rows(self) -> list[tuple[str, str]]:
        return [("folder", str(self.folder) + (" (temporary)" if self.temporary else ""))]

    def __repr__(self) -> str:
        return text_summary(type(self).__name__, self._rows())

    def _repr_html_(self) -> str:
        return html_summary(f"drumpiv {self.kind}", self._rows())


def _folder(out, prefix: str) -> tuple[Path, bool]:
    if out is not None:
        return Path(out), False
    return Path(tempfile.mkdtemp(prefix=prefix)), True


# -- simulate ------------------------------------------------------------------------------------

class Simulation(FolderResult):
    """What ``drumpiv.simulate`` gives: the run's summary and profiles in Sigma, its states.

    Attributes
    ----------
    summary : dict
        ``summary.json`` (``n_grains, n_steps, dt_s, wall_s, theta_deg, phi_s, z_s_m, H_m, R_m``,
        the DEM-mode fit ``vx_fit_*`` with ``vx_fit_status`` ...).
    profiles : pandas.DataFrame or None
        ``profiles.csv``: ``z_m, phi, vx_m_s, sigma_zz_N_m, sigma_xz_N_m`` ... (None without
        the analysis).
    """

    kind = "simulation"

    def __init__(self, folder, summary, *, temporary):
        super().__init__(folder, temporary=temporary)
        self.summary = summary

    @property
    def profiles(self):
        import pandas as pd

        p = self.folder / "profiles.csv"
        return pd.read_csv(p) if p.exists() else None

    def states(self):
        """The saved states (``dem.nc``) as an :class:`xarray.Dataset` (opened lazily)."""
        from drumpiv.dem.states import read_states

        path = self.folder / "dem.nc"
        if not path.exists():
            raise InputError(f"{self.folder} holds no dem.nc (the run was made without its "
                             "states: no_states / --no-states)")
        return read_states(path)

    def plot(self, ax=None):
        """v_x(z) in Sigma (and the fitted model when there is one) on ``ax``; returns it."""
        if ax is None:
            import matplotlib.pyplot as plt

            ax = plt.gca()
        p = self.profiles
        if p is None:
            raise InputError("the run was made without its analysis: no profile to plot")
        H = self.summary["H_m"]
        ax.plot(p["vx_m_s"], p["z_m"] / H, "o", ms=3, color="k", label="DEM, Sigma")
        if "vx_model_m_s" in p:
            ax.plot(p["vx_model_m_s"], p["z_m"] / H, "-", color="tab:red",
                    label=f"model ({self.summary.get('vx_fit_status', '')})")
        ax.set_xlabel("$v_x$ (m/s), positive downhill")
        ax.set_ylabel("$z/H$")
        ax.legend(loc="upper left", fontsize=8, frameon=False)
        return ax

    def _rows(self):
        s = self.summary
        rows = [("grains, steps", f"{s.get('n_grains')}, {s.get('n_steps')}")]
        if s.get("theta_deg") is not None:
            rows.append(("θ", f"{s['theta_deg']:.2f}°"))
        if "vx_fit_status" in s:
            rows.append(("DEM-mode fit", str(s["vx_fit_status"])))
        return rows + super()._rows()


def simulate(*, eta, omega_rpm, out=None, drum_radius_grains=40.0, revolutions=1.0, seed=0,
             fill=0.5, rotation="cw", save_fps=60.0, grain_radius_m=2e-3, restitution=0.3,
             steps_per_period=50.0, dt_s=None, duration_s=None, checkpoint_every_s=60.0,
             resume=False, no_analysis=False, threads=None, progress=None,
             fill_method="rain", no_states=False) -> Simulation:
    """Run the 2D DEM rotating drum (the function behind ``drumpiv simulate``, one run).

    Parameters are the command's, with underscores and its defaults (``omega_rpm`` in rpm,
    lengths in m). ``out`` keeps the run's folder (``dem.nc``, ``summary.json``,
    ``profiles.csv``, figures); without it the folder is temporary. ``no_states`` writes no
    ``dem.nc``: the analysis is made as the run goes and kept in its checkpoint (a long run
    goes on from ``checkpoint.npz`` alone, see ``docs/dem.md``). ``progress(phase, info)``
    is called as the run goes. For sweeps over several (eta, Omega), use the command's
    ``--shape-sweep`` or :func:`drumpiv.campaign.simulate.simulate_sweep`.

    Returns
    -------
    Simulation
        ``.summary``, ``.profiles``, ``.states()``, ``.plot(ax)``, ``.write(out)``.
    """
    from drumpiv.campaign.simulate import simulate_to_folder
    from drumpiv.dem.solver import DemConfig, validate_config
    from drumpiv.units import rpm_to_rad_s

    if save_fps <= 0:
        raise InputError(f"save_fps must be > 0, got {save_fps}")
    cfg = DemConfig(eta=eta, omega_rad_s=rpm_to_rad_s(omega_rpm), rotation=rotation,
                    drum_radius_grains=drum_radius_grains, r_mean_m=grain_radius_m, fill=fill,
                    revolutions=revolutions, duration_s=duration_s, restitution=restitution,
                    steps_per_period=steps_per_period, dt_s=dt_s, save_every_s=1.0 / save_fps,
                    seed=seed, fill_method=fill_method)
    validate_config(cfg)
    folder, temporary = _folder(out, "drumpiv-simulate-")
    try:
        summary, _ = simulate_to_folder(cfg, folder, progress=progress,
                                        checkpoint_every_s=checkpoint_every_s, resume=resume,
                                        analyze=not no_analysis, threads=threads,
                                        save_states=not no_states)
    except BaseException:
        if temporary:
            shutil.rmtree(folder, ignore_errors=True)
        raise
    result = Simulation(folder, summary, temporary=temporary)
    status = summary.get("vx_fit_status")
    if status and status != "ok":
        emit([{"code": "dem_fit", "message": f"the DEM-mode fit: {status}"}])
    return result


# -- render --------------------------------------------------------------------------------------

class Rendering(FolderResult):
    """What ``drumpiv.render`` gives: the video, its exact calibration and its truth.

    Attributes
    ----------
    video : pathlib.Path
        The film (in :attr:`folder`).
    truth : dict
        ``truth.json`` (theta, H, R, Omega, rotation, scale, the true v_x(z) in Sigma, and the
        ``analyze_command`` that measures it).
    """

    kind = "rendering"

    def __init__(self, folder, video, truth, *, temporary):
        super().__init__(folder, temporary=temporary)
        self.video = Path(video)
        self.truth = truth

    def _rows(self):
        t = self.truth
        return [("video", self.video.name), ("frames", f"{t['n_frames']} at {t['fps']:g} fps"),
                ("θ, H", f"{t['theta_deg']:.2f}°, {t['H_m']:.4g} m")] + super()._rows()


def render(run_dir, *, out=None, width=640, height=480, fps=None, px_per_m=None, noise=0.02,
           blur=0.7, seed=0, rim="lit", start_s=None, duration_s=None, slice_width_d=6.0,
           bin_d=0.5, progress=None) -> Rendering:
    """Film a DEM run as a camera would see it (the function behind ``drumpiv render``).

    ``out`` is the video to write (``.mp4``, ``.avi``; no suffix: PNG frames), with its
    calibration and ``truth.json`` beside it; without it, a temporary ``video.mp4``. The other
    options are the command's.

    Returns
    -------
    Rendering
        ``.video``, ``.truth``, ``.write(folder)``.
    """
    from drumpiv.dem.render import RenderSettings, render_run

    settings = RenderSettings(width=width, height=height, fps=fps, px_per_m=px_per_m,
                              noise=noise, blur_px=blur, seed=seed, rim=rim, start_s=start_s,
                              duration_s=duration_s, slice_width_d=slice_width_d, bin_d=bin_d)
    if out is None:
        folder, temporary = _folder(None, "drumpiv-render-")
        video = folder / "video.mp4"
    else:
        video, temporary = Path(out), False
        folder = video.parent
    try:
        truth = render_run(run_dir, video, settings, progress=progress)
    except BaseException:
        if temporary:
            shutil.rmtree(folder, ignore_errors=True)
        raise
    return Rendering(folder, video, truth, temporary=temporary)


# -- batch ---------------------------------------------------------------------------------------

class BatchRun(FolderResult):
    """What ``drumpiv.batch`` gives: the campaign's tables and its global k.

    Attributes
    ----------
    results : pandas.DataFrame
        ``results.csv``: one row per (eta, Omega) (``theta_deg, k, z_s_m, lambda_m, z0_over_H,
        lambda_over_H, rmse_m_s, regime`` ...).
    failed : pandas.DataFrame
        ``failed.csv``: the runs that could not be fitted, and why.
    global_fit : dict
        ``global_fit.json``: k, its interval and the residual curve.
    exit_code : int
        The command's (0 all fitted, 3 some failed, 1 none).
    """

    kind = "campaign"

    def __init__(self, folder, batch_result, exit_code, *, temporary):
        super().__init__(folder, temporary=temporary)
        self.result = batch_result
        self.exit_code = exit_code
        self.written: dict = {}

    def summary(self) -> dict:
        """The campaign in one dict (``batch --json``): k, the conditions' results, the runs
        that failed or were excluded and why, the files written."""
        r = self.result
        return {"out": str(self.folder), "exit_code": self.exit_code, "k": r.k,
                "k_source": r.k_source, "global_fit": self.global_fit,
                "results": r.results.to_dict(orient="records"),
                "failed": r.failed.to_dict(orient="records"),
                "excluded": r.excluded.to_dict(orient="records"),
                "outputs": sorted(str(k) for k in self.written)}

    def _table(self, name):
        import pandas as pd

        p = self.folder / name
        try:
            return pd.read_csv(p)
        except (FileNotFoundError, pd.errors.EmptyDataError):
            return pd.DataFrame()

    @property
    def results(self):
        return self._table("results.csv")

    @property
    def failed(self):
        return self._table("failed.csv")

    @property
    def global_fit(self) -> dict:
        p = self.folder / "global_fit.json"
        return json.loads(p.read_text()) if p.exists() else {}

    def _rows(self):
        g = self.global_fit
        k = g.get("k")
        return [("conditions", str(len(self.results))), ("failed runs", str(len(self.failed))),
                ("global k", "—" if k is None else f"{k:.3g}"),
                ("exit code", str(self.exit_code))] + super()._rows()


def batch(manifest, *, out=None, jobs=1, scheduler=None, k=None, include_non_rolling=False,
          no_figures=False, weighted=False, config=None, setup=None,
          progress=None) -> BatchRun:
    """Analyse a campaign (the function behind ``drumpiv batch``): every video once (cached),
    repeats combined, k fitted once over all conditions, then z_s and lambda per condition.

    Parameters
    ----------
    manifest : path-like
        The campaign's CSV (``video, eta, repeat`` [, ``omega_rpm`` ...]; see
        ``docs/tutorial.md``).
    out : path-like, optional
        The campaign's folder (``results.csv``, ``global_fit.json``, ``failed.csv``, the cache
        and the figures); without it, a temporary one.
    jobs, scheduler : int, str
        Local worker processes, or a dask.distributed scheduler's address.
    k : float, optional
        Impose k instead of fitting it over the campaign.
    include_non_rolling, no_figures, weighted : bool
        As the command's flags.
    config : path-like or dict, optional
        Batch-level settings (the batch TOML).
    setup : path-like, optional
        The set-up file (default: ``drumpiv.toml`` in the manifest's folder or a parent, then
        the current folder); the config and the manifest override it.
    progress : callable, optional
        ``progress(record, done, total)`` after each run.

    Returns
    -------
    BatchRun
        ``.results``, ``.failed`` (DataFrames), ``.global_fit``, ``.exit_code``,
        ``.write(out)``.
    """
    if not Path(manifest).is_file():
        raise InputError(f"{manifest}: no such file")
    try:
        run = run_campaign(manifest, out=out, jobs=jobs, scheduler=scheduler, k=k,
                           include_non_rolling=include_non_rolling, no_figures=no_figures,
                           weighted=weighted, config=config, setup=setup, progress=progress)
    except DrumpivError as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(str(exc)) from None
    failed = run.failed
    if len(failed):
        emit([{"code": "runs_failed", "message": f"{len(failed)} run(s) could not be fitted "
               f"(failed.csv)"}])
    return run


def run_campaign(manifest, *, out=None, jobs=1, scheduler=None, k=None,
                 include_non_rolling=False, no_figures=False, weighted=False, config=None,
                 setup=None, progress=None) -> BatchRun:
    """:func:`batch` without its conversion of usage errors (the command's path: they keep
    their exit code 2)."""
    from drumpiv.campaign import batch as B
    from drumpiv.campaign.executors import make_executor

    folder, temporary = _folder(out, "drumpiv-batch-")
    try:
        B.load_campaign(manifest, config, setup=setup)  # a bad manifest before any worker
        with make_executor(jobs=jobs, scheduler=scheduler) as ex:
            res, written = B.run_batch(manifest, folder, config=config, executor=ex, k=k,
                                       include_non_rolling=include_non_rolling,
                                       progress=progress, figures=not no_figures,
                                       setup=setup, weighted=weighted)
    except BaseException:
        if temporary:
            shutil.rmtree(folder, ignore_errors=True)
        raise
    run = BatchRun(folder, res, B.exit_code(res), temporary=temporary)
    run.written = written
    return run
