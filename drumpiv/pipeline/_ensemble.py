"""Step 2 of ``analyze``, ensemble mode: the correlation maps summed over the pairs.

Two predictor passes over the first :data:`ENSEMBLE_PILOT_PAIRS` pairs, then every pair, each
pass a chunked run of :func:`_run_ensemble_chunk` on the workers (the pair mode's chunks, ring
and pool), the accumulators merged in chunk order (:mod:`drumpiv.piv.ensemble`). See
``docs/ensemble.md``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.errors import InputError
from drumpiv.pipeline._excluded import _read_excluded, _union_excluded
from drumpiv.pipeline._pairs import (
    _chunk_frames,
    _chunk_pairs,
    _ChunkResult,
    _ChunkTask,
    _pair_surface,
)
from drumpiv.pipeline.pool import _run_pass

#: Pairs from the start of the selection the predictor passes of ensemble mode sum over (the
#: last pass sums over every pair, with the predictor they give).
ENSEMBLE_PILOT_PAIRS = 60
#: Band height of the ensemble profile, grain diameters (the issue's "row band of 0.1 d").
ENSEMBLE_BAND_D = 0.1


@dataclass
class _EnsemblePass:
    """One pass of ensemble mode: the strip grid, the predictor, the search (strip px)."""

    geometry: object  # drumpiv.piv.ensemble.EnsembleStrip
    predictor: object  # drumpiv.piv.ensemble.RowPredictor, or None (the first pass)
    search_px: tuple
    auto: bool  # sum the autocorrelation too (the fluctuations; the last pass only)


def _frame_height_m(s, drum: DrumFrame) -> float:
    """The local bed height at Sigma of one frame's surface (the chord's where not found)."""
    return float(s.H_sigma_m) if math.isfinite(s.H_sigma_m) else drum.radius_m - float(s.c_m)


def _run_ensemble_chunk(task: _ChunkTask, ring) -> _ChunkResult:
    """Surface per frame and the pairs' correlation maps summed over one chunk (a worker).

    The frames are read as in :func:`_run_chunk`; every pair whose two frames have a surface
    and do not repeat is added to one :class:`~drumpiv.piv.ensemble.EnsembleAccumulator`, which is
    the chunk's result (merged in chunk order by the caller).
    """
    import cv2

    from drumpiv.piv.ensemble import EnsembleAccumulator, extract_ensemble_strips

    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    ens = task.ensemble
    excluded = _union_excluded(_read_excluded(task.mask_path, task.source.shape),
                               task.auto_excluded)
    acc = EnsembleAccumulator(ens.geometry, ens.predictor, ens.search_px, auto=ens.auto)
    stage = dict.fromkeys(("repeat_check_s", "surface_s", "strip_s", "correlation_s"), 0.0)
    rows = []
    counts = {"duplicate": 0, "skipped": 0}
    n_pairs = n_outside = 0
    sample_frame = sample_surface = None
    for _, _, frame_a, frame_b, sa, sb in _chunk_pairs(task, ring, excluded, stage, rows, counts):
        surface = _pair_surface(sa, sb)
        t3 = time.thread_time()
        try:
            strips = extract_ensemble_strips(
                frame_a, frame_b, ens.geometry, surface[0], task.rotation,
                (_frame_height_m(sa, task.drum), _frame_height_m(sb, task.drum)),
                excluded, predictor=acc.predictor,
            )
        except InputError:  # the surface rose above the video's strip grid
            n_outside += 1
            continue
        t4 = time.thread_time()
        acc.add(*strips)
        stage["strip_s"] += t4 - t3
        stage["correlation_s"] += time.thread_time() - t4
        n_pairs += 1
        if task.keep_sample and sample_frame is None:
            sample_frame, sample_surface = frame_a.copy(), surface
    return _ChunkResult(
        task.index, acc, rows, n_pairs, counts["skipped"] + n_outside, 0, 0, [],
        None, sample_frame, sample_surface, time.perf_counter() - t0,
        n_pairs_duplicate=counts["duplicate"], stage_s=stage,
        corrupt_frames=counts.get("corrupt_frames", []), n_pairs_corrupt=counts.get("corrupt", 0),
        theta_outliers=counts.get("theta_outliers", []),
    )


def _ensemble_passes(tasks, source, samples, drum, settings, frame_range, jobs, executor,
                     parallel, collect):
    """The passes of ensemble mode; returns ``(timings of the passes, ensemble record)``.

    Two predictor passes sum the first :data:`ENSEMBLE_PILOT_PAIRS` pairs (a wide search,
    then +-4 px about the first one's field), and the last pass sums every pair about the
    second one's field, with the autocorrelation for the fluctuations; its chunks are the
    video's results (``collect``). The record holds the final
    :class:`~drumpiv.piv.ensemble.EnsembleField` under ``"field"`` and the passes' numbers.
    """
    from dataclasses import replace

    from drumpiv.piv.ensemble import ensemble_result, ensemble_strip_geometry, first_pass_search

    if not getattr(source, "regular_timing", True):
        raise InputError(
            f"{source.path}: the frame intervals are irregular; ensemble correlation sums "
            "displacements over pairs of one interval: use --mode pairs"
        )
    d_m = settings.grain_diameter_m
    heights = [_frame_height_m(s, drum) for s in samples if s.ok]
    H_max = max(heights) + 1.0 * d_m  # the grid's top; a pair above it is counted, not used
    geom = ensemble_strip_geometry(drum, d_m, settings.slice_width_d * d_m, H_max,
                                   settings.piv_settings())
    dt_s = settings.pair_gap / source.fps
    band_px = max(1, int(round(ENSEMBLE_BAND_D * geom.d_px)))
    pilot_stop = tasks[0].first_pair + ENSEMBLE_PILOT_PAIRS * settings.pair_stride
    pilot = [replace(t, stop_pair=min(t.stop_pair, pilot_stop), keep_sample=False,
                     report_stop=t.first_pair) for t in tasks if t.first_pair < pilot_stop]
    passes = [("pilot", first_pass_search(geom.d_px), False), ("pilot", (4, 4), False),
              ("final", (4, 4), True)]
    predictor = None
    timings = {}
    record = {"band_px": band_px, "band_d": ENSEMBLE_BAND_D, "passes": []}
    merged = {}

    def _merge_final(res):  # in chunk order: memory stays one accumulator, whatever the length
        if res.accumulator is not None:
            if "acc" in merged:
                merged["acc"].merge(res.accumulator)
            else:
                merged["acc"] = res.accumulator
            res.accumulator = None
        collect(res)

    for k, (kind, search, auto) in enumerate(passes):
        ens = _EnsemblePass(geom, predictor, tuple(search), auto)
        todo = [replace(t, ensemble=ens) for t in (pilot if kind == "pilot" else tasks)]
        got = []
        stop = max(_chunk_frames(t)[1] for t in todo) + 1
        info = _run_pass(todo, source, frame_range[0], stop, jobs, executor, parallel,
                         _merge_final if kind == "final" else got.append, _run_ensemble_chunk)
        for key, val in info.items():
            timings[key] = timings.get(key, 0) + val if key.endswith("_s") else val
        chunks = sorted(got, key=lambda r: r.index) if kind == "pilot" else None
        if chunks is not None:
            acc = chunks[0].accumulator
            for r in chunks[1:]:
                acc.merge(r.accumulator)
            n = acc.n_pairs
            if n == 0:
                raise InputError(f"{source.path}: no pair for the ensemble predictor")
            field_k = ensemble_result(acc, band_px, dt_s, fluctuations=False)
            predictor = field_k.predictor()
            record["passes"].append({"pass": k + 1, "pairs": int(n), "search_px": list(search)})
    record["dt_s"] = dt_s
    record["acc"] = merged.get("acc")
    return timings, record


def _ensemble_finish(record: dict) -> dict:
    """Find the peaks of the last pass's merged maps: ``record`` gains the field (``"field"``)
    and its fine bands (``"bands"``, :meth:`EnsembleField.per_z`)."""
    from drumpiv.piv.ensemble import ensemble_result

    acc = record.pop("acc")  # the last pass's chunks, merged in order as they came
    t0 = time.perf_counter()
    field = ensemble_result(acc, record["band_px"], record["dt_s"], fluctuations=True)
    record["peak_fit_s"] = time.perf_counter() - t0
    record["passes"].append({"pass": len(record["passes"]) + 1, "pairs": int(acc.n_pairs),
                             "search_px": list(acc.search_px)})
    record["field"] = field
    record["bands"] = field.per_z()
    return record
