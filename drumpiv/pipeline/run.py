"""The whole ``analyze`` chain: videos of one condition -> an :class:`AnalyzeResult`.

:func:`analyze` runs :func:`~drumpiv.pipeline.locate.locate_drum`,
:func:`~drumpiv.pipeline.measure.measure_video` for each video,
:func:`~drumpiv.pipeline.combine.combine_runs` and
:func:`~drumpiv.pipeline.combine.fit_condition`, and records the timings; nothing is written
(that is :func:`drumpiv.pipeline.outputs.write_outputs`).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from drumpiv.errors import InputError
from drumpiv.pipeline.combine import ConditionResult, combine_runs, fit_condition
from drumpiv.pipeline.measure import measure_video
from drumpiv.pipeline.pool import _n_jobs, process_pool
from drumpiv.pipeline.settings import AnalyzeSettings

__all__ = [
    "analyze",
]



@dataclass
class AnalyzeResult:
    settings: AnalyzeSettings
    condition: ConditionResult
    fit: object
    timings: dict
    inputs: list[dict]
    # what the videos said of the settings: Omega measured, the grain diameter estimated
    # (:func:`resolve_measured`; run.json)
    measured: dict = field(default_factory=dict)


def analyze(
    videos: Sequence[str | os.PathLike],
    settings: AnalyzeSettings,
    *,
    progress: Callable[[str, int, int], None] | None = None,
    checksums: bool = True,
    executor=None,
    startup_s: float | None = None,
) -> AnalyzeResult:
    """Run the chain on the repeats of one condition; nothing is written (see write_outputs).

    ``executor``: a worker pool (:func:`process_pool`) to use and leave open, e.g. for the
    figures of :func:`write_outputs` and the next condition; by default one is made for the
    run (``settings.jobs`` > 1) and shut down at its end. ``startup_s``: what the caller
    spent before (the CLI: from the process start, :func:`drumpiv.pipeline.timing.process_age_s`),
    recorded in the timings.
    """
    from drumpiv.io import file_sha256

    if not videos:
        raise InputError("no video given")
    for v in videos:
        if not Path(v).exists():
            raise InputError(f"{v}: no such file or folder")
    t0 = time.perf_counter()
    runs = []
    jobs = _n_jobs(settings.jobs)
    own = executor is None and jobs > 1
    ex = process_pool(jobs) if own else executor
    given = settings
    try:
        for v in videos:
            cb = (lambda done, total, _v=str(v): progress(_v, done, total)) if progress else None
            runs.append(measure_video(v, settings, progress=cb, executor=ex))
            if settings.grain_diameter_m is None:
                # the repeats share the first video's estimate: their z bins must match
                settings = replace(settings, grain_diameter_m=runs[0].grain_diameter_m)
    finally:
        if own:
            ex.shutdown(cancel_futures=True)
    t_measure = time.perf_counter() - t0
    pass_s = sum(r.pass_s for r in runs)
    settings, measured = resolve_measured(given, runs)
    cond = combine_runs(runs, settings)
    t1 = time.perf_counter()
    fit = fit_condition(cond, settings)
    t_fit = time.perf_counter() - t1
    inputs = []
    for r in runs:
        if checksums:
            r.sha256 = file_sha256(r.path)
        inputs.append(
            {
                "path": r.path,
                "sha256": r.sha256,
                "fps": r.fps,
                "shape": list(r.shape),
                "n_frames": int(len(r.surface)),
                "n_pairs": r.n_pairs,
                "seconds": r.seconds,
                **r.frames_info,
            }
        )
    n_pairs = sum(r.n_pairs for r in runs)
    timings = {
        "measure_s": t_measure,
        "fit_s": t_fit,
        "pairs": n_pairs,
        "pairs_per_s": n_pairs / t_measure if t_measure > 0 else float("nan"),
        # the streaming pass alone: what a long video runs at, once the workers have started
        # and the drum has been found
        "pass_s": pass_s,
        "pass_pairs_per_s": n_pairs / pass_s if pass_s > 0 else float("nan"),
        "jobs": jobs,
        "startup_s": startup_s,  # from the process start, when a command line gives it
        "stages": _stage_timings(runs),
    }
    return AnalyzeResult(settings, cond, fit, timings, inputs, measured)


def resolve_measured(settings: AnalyzeSettings, runs) -> tuple[AnalyzeSettings, dict]:
    """The condition's settings once its videos are measured, and what was measured.

    Omega: the given one, or the mean of the videos' measured ones (its standard error from
    theirs; refused, InputError, when they differ by more than 3 %: not one condition). The
    grain diameter: the given one, or the first video's estimate (every video used it).
    ``measured`` is run.json's record: ``omega_rpm_measured`` and its error (the mean over
    the videos measured), ``omega_source`` (``given`` or ``measured``), each video's
    measurement, and the grain diameter's estimate (or None).
    """
    from drumpiv.pipeline.unknowns import OMEGA_MISMATCH
    from drumpiv.units import rad_s_to_rpm

    speeds = [r.drum_speed for r in runs if r.drum_speed is not None]
    om = float(np.mean([s.omega_rad_s for s in speeds])) if speeds else float("nan")
    if settings.omega_rad_s is None and speeds and (
            max(s.omega_rad_s for s in speeds) - min(s.omega_rad_s for s in speeds)
            > OMEGA_MISMATCH * om):
        each = ", ".join(f"{rad_s_to_rpm(r.drum_speed.omega_rad_s):.4g} rpm in {r.path}"
                         for r in runs if r.drum_speed is not None)
        raise InputError(f"the repeats turn at different speeds ({each}): not one condition")
    # the videos' errors are mostly the method's own (SYSTEMATIC_REL, common to the repeats):
    # their RMS, not divided down by the number of repeats
    err = (float(np.sqrt(np.mean([s.omega_err_rad_s ** 2 for s in speeds])))
           if speeds else float("nan"))
    measured = {
        "omega_rpm_measured": rad_s_to_rpm(om) if speeds else None,
        "omega_rpm_measured_err": rad_s_to_rpm(err) if speeds else None,
        "omega_source": "given" if settings.omega_rad_s is not None else "measured",
        "omega_measured_per_video": [
            {"path": r.path, **(r.drum_speed.to_dict() if r.drum_speed is not None else {})}
            for r in runs
        ],
        "grain_diameter_estimate": (runs[0].grain_size.to_dict()
                                    if settings.grain_diameter_m is None else None),
    }
    sources = dict(settings.sources)
    if settings.omega_rad_s is None:
        settings = replace(settings, omega_rad_s=om)
        sources["omega_rad_s"] = "measured"
    if settings.grain_diameter_m is None:
        settings = replace(settings, grain_diameter_m=runs[0].grain_diameter_m)
        sources["grain_diameter_m"] = "estimated"
    return replace(settings, sources=sources), measured


def _stage_timings(runs) -> dict:
    """Seconds per stage over the videos (:data:`drumpiv.pipeline.timing.STAGE_DOC` says what each
    is).

    ``transfer_s`` is what the pass lost to moving work and results between processes and to
    idle workers: the workers' wall time available (``jobs`` x the pass) minus what their chunks
    took.
    """
    keys = ("open_s", "drum_s", "sampling_s", "omega_s", "pass_s", "decode_s", "repeat_check_s",
            "surface_s", "strip_s", "correlation_s", "validation_s", "accumulate_s")
    out = {k: float(sum(r.timings.get(k, 0.0) for r in runs)) for k in keys}
    out["transfer_s"] = float(sum(max(0.0, r.timings.get("workers", 1) * r.timings["pass_s"]
                                      - r.timings.get("chunk_s", 0.0)) for r in runs
                                  if "pass_s" in r.timings))
    return out
