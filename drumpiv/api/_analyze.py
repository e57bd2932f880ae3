"""``drumpiv.analyze``: videos of one condition -> an :class:`Analysis` a notebook can use."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from drumpiv.api._parse import numbers
from drumpiv.api._repr import html_summary, text_summary
from drumpiv.api._warn import emit
from drumpiv.errors import DrumpivError, InputError, NotRollingError

__all__ = ["analyze", "Analysis", "ANALYZE_DEFAULTS", "analyze_settings", "run_analysis"]

#: The options of ``analyze``: the command line's long names with underscores, in its units
#: (m, rpm, degrees, grain diameters). None: not given -- then the set-up file's value, else
#: the command's default (k 1, xi 2, rotation "auto", slice_width_d 6, bin_d 0.5, mode
#: "pairs"; Omega measured on the video, the grain diameter estimated).
ANALYZE_DEFAULTS = {
    "drum_diameter": None,
    "grain_diameter": None,
    "omega_rpm": None,
    "calibration": None,
    "k": None,
    "xi": None,
    "rotation": None,
    "slice_width_d": None,
    "bin_d": None,
    "mask": None,
    "mode": None,
    "piv_config": None,
    "roll_deg": None,
    "pair_gap": 1,
    "pair_stride": 1,
    "start_s": 0.0,
    "duration_s": None,
    "fps": None,
    "allow_truncated": False,
    "jobs": 0,
    "include_non_rolling": False,
    "no_figures": False,
    "center_px": None,
    "radius_px": None,
    "full_field": False,
    "full_field_every": None,
}
#: The options a set-up file may give (the others pass through as given).
_SETUP_OPTIONS = ("grain_diameter", "omega_rpm", "drum_diameter", "calibration", "k", "xi",
                  "rotation", "slice_width_d", "bin_d", "mask", "mode", "roll_deg")
_PASS_THROUGH = ("pair_gap", "pair_stride", "start_s", "duration_s", "fps", "allow_truncated",
                 "jobs", "include_non_rolling", "radius_px")


def _full_field_every(flag: bool, every) -> int:
    """0 (off), or N: ``full_field`` alone: every 10th pair; ``full_field_every`` implies it."""
    if every is None:
        return 10 if flag else 0
    if every < 1:
        raise InputError(f"--full-field-every must be >= 1, got {every}")
    return int(every)


def analyze_settings(videos=(), *, setup=None, **options):
    """The :class:`~drumpiv.pipeline.settings.AnalyzeSettings` of ``analyze``'s options, the
    set-up file found as the command finds it.

    Parameters
    ----------
    videos : sequence of path-like
        Where the set-up file ``drumpiv.toml`` is looked for (their folder, its parents, then
        the current folder; :func:`drumpiv.campaign.setup.find_setup`).
    setup : path-like, optional
        The set-up file to use instead.
    **options
        :data:`ANALYZE_DEFAULTS`' names, in the command line's units.

    Returns
    -------
    (AnalyzeSettings, pathlib.Path or None)
        The settings (``.sources`` says where each value came from) and the set-up file used.

    Raises
    ------
    InputError
        An unknown option, or values that contradict each other; the message names them.
    """
    from drumpiv.campaign.setup import analyze_settings as resolve
    from drumpiv.piv.config import read_piv_config

    unknown = sorted(set(options) - set(ANALYZE_DEFAULTS))
    if unknown:
        raise InputError(f"unknown option(s) {', '.join(unknown)}; analyze takes "
                         + ", ".join(ANALYZE_DEFAULTS))
    o = {**ANALYZE_DEFAULTS, **options}
    typed = {name: o[name] for name in _SETUP_OPTIONS}
    typed["piv"] = read_piv_config(o["piv_config"]) if o["piv_config"] else None
    return resolve(typed, videos=[os.fspath(v) for v in videos], setup=setup,
                   **{name: o[name] for name in _PASS_THROUGH},
                   center_px=numbers(o["center_px"], 2, "--center-px"),
                   full_field_every=_full_field_every(o["full_field"], o["full_field_every"]))


def keep_surface_series(exc, out) -> str:
    """Write the surface series of a run refused as not rolling (``exc``: its
    :class:`~drumpiv.errors.NotRollingError`) to ``out``; returns the surface file's path."""
    from drumpiv.pipeline.outputs import write_surface_only

    return str(write_surface_only(exc.runs, out)["surface.csv"])


def run_analysis(videos, settings, *, progress=None, executor=None, startup_s=None):
    """:class:`Analysis` of ``videos`` with settings already resolved (the command's path)."""
    from drumpiv.pipeline.run import analyze as run

    return Analysis(run([os.fspath(v) for v in videos], settings, progress=progress,
                        executor=executor, startup_s=startup_s))


def analyze(*videos, out=None, setup=None, progress: Callable[[str, int, int], None] | None = None,
            executor=None, **options) -> Analysis:
    """Analyse one or several videos of one condition: the surface, v_x(z) in Sigma, the fit.

    The function behind ``drumpiv analyze``, with the same options and defaults, and the same
    set-up file (``drumpiv.toml`` in the video's folder or a parent, then the current folder;
    ``docs/setup.md``).

    Parameters
    ----------
    *videos : path-like
        Video files or image folders: repeats of one condition.
    out : path-like, optional
        Write the command's files there (``profile.csv``, ``fit.json``, ``run.json``,
        ``analysis.nc``, figures). Nothing is written without it (see :meth:`Analysis.write`).
    setup : path-like, optional
        The set-up file to use instead of the one found.
    progress : callable, optional
        ``progress(video, pairs_done, pairs_total)``, called as the pass goes.
    executor : concurrent.futures.Executor, optional
        A worker pool to reuse across calls (:func:`drumpiv.pipeline.pool.worker_pool`); by
        default one is started for the call when ``jobs`` is not 1.
    **options
        The command line's options with underscores, in its units: ``grain_diameter`` (m;
        estimated from the images when neither given nor in the set-up file), ``omega_rpm``
        (measured on the video when not given), ``drum_diameter`` (m) or ``calibration`` (a
        TOML of ``drumpiv.calibrate``), ``k`` (1), ``xi`` (2), ``rotation`` ("auto"),
        ``roll_deg``, ``mask``, ``mode`` ("pairs" or "ensemble"), ``piv_config``, ``jobs``
        (0: all cores), ... (:data:`ANALYZE_DEFAULTS` lists them all).

    Returns
    -------
    Analysis
        ``.profile``, ``.surface`` (DataFrames), ``.fit``, ``.run`` (dicts), ``.to_xarray()``,
        ``.write(out)``, ``.plot(ax)``.

    Raises
    ------
    InputError
        A video or an option that cannot be analysed; the message says why. Warnings (with
        their codes) are issued as :class:`~drumpiv.api.DrumpivWarning` and kept in
        ``.warnings``.

    Examples
    --------
    >>> import drumpiv
    >>> a = drumpiv.analyze("sample_data/demo.mp4")  # its drumpiv.toml gives d and the drum
    >>> a.fit["z0_over_H"], a.profile.head()                        # doctest: +SKIP
    """
    from drumpiv.pipeline.pool import refuse_inside_worker, worker_pool

    refuse_inside_worker()
    if not videos:
        raise InputError("give at least one video")
    try:
        settings, _ = analyze_settings(videos, setup=setup, **options)
        figures = not options.get("no_figures", False)
        if executor is None:
            with worker_pool(settings.jobs) as pool:
                result = run_analysis(videos, settings, progress=progress, executor=pool)
                if out is not None:
                    result.write(out, figures=figures, executor=pool)
        else:
            result = run_analysis(videos, settings, progress=progress, executor=executor)
            if out is not None:
                result.write(out, figures=figures, executor=executor)
    except NotRollingError as exc:  # the gate is for the model, not for the surface
        if out is None:
            raise
        raise NotRollingError(f"{exc}; the surface of every frame is in "
                              f"{keep_surface_series(exc, out)}", exc.runs) from None
    except DrumpivError as exc:  # a usage error of the command line is bad input here
        if isinstance(exc, InputError):
            raise
        raise InputError(str(exc)) from None
    emit(result.warnings)
    return result


class Analysis:
    """What ``drumpiv.analyze`` gives: the tables, the fit, the run record, the Dataset.

    Attributes
    ----------
    profile : pandas.DataFrame
        ``profile.csv``: ``z_m, vx_m_s, vx_std_m_s, vx_sem_m_s, n`` (and ``vz_m_s``).
    surface : pandas.DataFrame
        ``surface.csv``: ``frame, time_s, theta_deg, H_m, ok`` (and the local surface at
        Sigma; ``repeat``, ``video`` for several videos).
    fit : dict
        ``fit.json``'s keys (``theta_deg, H_m, R_m, d_m, omega_rad_s, k, xi, z_s_m, lambda_m,
        z0_over_H, lambda_over_H, rmse_m_s, regime`` ...).
    run : dict
        ``run.json``'s content (settings, inputs, drum, timings, warnings with codes).
    warnings : list of dict
        ``{"code", "message", "video"}`` of every warning.
    result : drumpiv.pipeline.run.AnalyzeResult
        The pipeline's own result (for what the tables do not hold).
    """

    def __init__(self, result):
        from drumpiv.pipeline import outputs as O

        self.result = result
        self._outputs = O
        self.written: dict = {}
        self._run = O.run_record(result)

    @property
    def profile(self):
        return self.result.condition.profile.to_frame()

    @property
    def surface(self):
        return self._outputs._surface_table(self.result.condition)

    @property
    def fit(self) -> dict:
        from drumpiv.io import to_jsonable

        return to_jsonable(self._outputs._fit_json(self.result))

    @property
    def run(self) -> dict:
        from drumpiv.io import to_jsonable

        return to_jsonable(self._run)

    @property
    def warnings(self) -> list[dict]:
        return self._outputs.run_warnings(self.result)

    def to_xarray(self):
        """The CF-1.10 :class:`xarray.Dataset` that ``analysis.nc`` holds."""
        return self._outputs.to_xarray(self.result)

    def write(self, out, *, figures: bool = True, executor=None) -> dict:
        """Write the command's files in ``out`` (a folder); returns ``{name: path}``."""
        import json

        written = self._outputs.write_outputs(self.result, out, figures=figures,
                                              executor=executor)
        self._run = json.loads(Path(written["run.json"]).read_text())
        self.written = written
        return written

    def plot(self, ax=None):
        """v_x(z) with its error bars, the fitted model and the solid-body line, on ``ax``
        (the current axes of pyplot when None); returns the axes."""
        from drumpiv.figures.analysis import draw_profile
        from drumpiv.pipeline.figure_plan import profile_figure

        if ax is None:
            import matplotlib.pyplot as plt

            ax = plt.gca()
        return draw_profile(ax, **profile_figure(self.result))

    def _summary_rows(self) -> list[tuple[str, str]]:
        f = self.fit
        c = self.result.condition
        return [
            ("videos", ", ".join(Path(r.path).name for r in c.runs)),
            ("θ (chord), θ_Σ", f"{f['theta_deg']:.2f}°, {f['theta_sigma_deg']:.2f}°"),
            ("H_Σ, R", f"{f['H_sigma_m']:.4g} m, {f['R_m']:.4g} m"),
            ("rotation, regime", f"{f['rotation']}, {f['regime']}"),
            ("z0/H, λ/H", f"{f['z0_over_H']:.3f}, {f['lambda_over_H']:.3f}"),
            ("k, ξ", f"{f['k']:g}, {f['xi']:g}"),
            ("RMSE", f"{f['rmse_m_s']:.3g} m/s"),
            ("warnings", ", ".join(w["code"] for w in self.warnings) or "none"),
        ]

    def __repr__(self) -> str:
        return text_summary("Analysis", self._summary_rows())

    def _repr_html_(self) -> str:
        return html_summary("drumpiv analysis", self._summary_rows())
