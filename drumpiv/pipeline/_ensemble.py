"""Step 2 of ``analyze``, ensemble mode: the correlation maps summed over the pairs.

Two predictor passes over the first :data:`ENSEMBLE_PILOT_PAIRS` pairs, then every pair, each
pass a chunked run of :func:`_run_ensemble_chunk` on the workers (the pair mode's chunks, ring
and pool), the accumulators merged in chunk order (:mod:`drumpiv.piv.ensemble`). The second
pass also measures the fluctuations' widths, which set the last pass's search and RMS kernel
(:func:`~drumpiv.piv.ensemble.final_pass_plan`), and every pass gets a strip grid whose
margins hold its predictor plus its search (:func:`~drumpiv.piv.ensemble.fit_geometry`). See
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
#: Extra pilot passes at most that widen the last pass's search while the RMS fit of the
#: pilot pairs sits at its bound (``final_pass_plan``).
ENSEMBLE_PLAN_PASSES = 3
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

    from drumpiv.piv.ensemble import (
        ensemble_result,
        ensemble_strip_geometry,
        final_pass_plan,
        first_pass_search,
        fit_geometry,
    )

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
    # the second pass sums the autocorrelation too: its widths plan the last pass
    passes = [("pilot", first_pass_search(geom.d_px), False), ("pilot", (4, 4), True)]
    predictor = None
    timings = {}
    record = {"band_px": band_px, "band_d": ENSEMBLE_BAND_D, "passes": [], "d_px": geom.d_px,
              "geometry_px": [geom.row_pad_px, geom.margin_px]}
    merged = {}

    def _merge_final(res):  # in chunk order: memory stays one accumulator, whatever the length
        if res.accumulator is not None:
            if "acc" in merged:
                merged["acc"].merge(res.accumulator)
            else:
                merged["acc"] = res.accumulator
            res.accumulator = None
        collect(res)

    def _pass(kind, search, auto, predictor, geom):
        """One pass; for a pilot, its merged accumulator (the last pass's go to collect)."""
        ens = _EnsemblePass(geom, predictor, tuple(search), auto)
        todo = [replace(t, ensemble=ens) for t in (pilot if kind == "pilot" else tasks)]
        got = []
        stop = max(_chunk_frames(t)[1] for t in todo) + 1
        info = _run_pass(todo, source, frame_range[0], stop, jobs, executor, parallel,
                         _merge_final if kind == "final" else got.append, _run_ensemble_chunk)
        for key, val in info.items():
            timings[key] = timings.get(key, 0) + val if key.endswith("_s") else val
        if kind != "pilot":
            return None
        chunks = sorted(got, key=lambda r: r.index)
        acc = chunks[0].accumulator
        for r in chunks[1:]:
            acc.merge(r.accumulator)
        if acc.n_pairs == 0:
            raise InputError(f"{source.path}: no pair for the ensemble predictor")
        return acc

    def _record(acc, geom, **extra):
        record["passes"].append({"pass": len(record["passes"]) + 1, "pairs": int(acc.n_pairs),
                                 "search_px": list(acc.search_px),
                                 "margins_px": [geom.row_pad_px, geom.margin_px], **extra})

    for kind, search, auto in passes[:2]:
        # the predictor can be faster than the grid first allowed (the top bands pass 1
        # missed, found by pass 2 up to its search further): margins that hold it
        geom, predictor = fit_geometry(geom, predictor, search)
        acc = _pass(kind, search, auto, predictor, geom)
        field_k = ensemble_result(acc, band_px, dt_s, fluctuations=auto)
        predictor = field_k.predictor()
        _record(acc, geom)
    # the last pass's search and RMS kernel: from pass 2's widths, then, while the pilot
    # pairs' fit sits at its bound, from a pilot pass with the wider plan (the map bounds
    # what a pass can see, so a censored field only says "wider")
    plan = final_pass_plan(field_k, geom.d_px)
    planned = ((4, 4), (2, 2))
    for _ in range(ENSEMBLE_PLAN_PASSES):
        if (plan["search_px"], plan["rms_taps"]) == planned or not any(plan["censored"]):
            break
        planned = (plan["search_px"], plan["rms_taps"])
        g_k, p_k = fit_geometry(geom, predictor, plan["search_px"])
        acc = _pass("pilot", plan["search_px"], True, p_k, g_k)
        field_p = ensemble_result(acc, band_px, dt_s, rms_taps=plan["rms_taps"])
        _record(acc, g_k, rms_taps=list(plan["rms_taps"]), plan_only=True)
        nxt = final_pass_plan(field_p, geom.d_px)
        # keep the widest plan seen: the pilot's 60 pairs scatter
        plan = {**nxt, **{k: tuple(max(a, b) for a, b in zip(nxt[k], plan[k], strict=True))
                          for k in ("search_px", "rms_taps", "width_var_px2")}}
    record["plan"] = {"search_px": list(plan["search_px"]), "rms_taps": list(plan["rms_taps"]),
                      "width_var_px2": [round(v, 4) for v in plan["width_var_px2"]],
                      "capped": list(plan["capped"])}
    geom, predictor = fit_geometry(geom, predictor, plan["search_px"])
    _pass("final", plan["search_px"], True, predictor, geom)
    record["dt_s"] = dt_s
    record["acc"] = merged.get("acc")
    return timings, record


def _ensemble_finish(record: dict) -> dict:
    """Find the peaks of the last pass's merged maps: ``record`` gains the field (``"field"``)
    and its fine bands (``"bands"``, :meth:`EnsembleField.per_z`)."""
    from drumpiv.piv.ensemble import ensemble_result

    acc = record.pop("acc")  # the last pass's chunks, merged in order as they came
    t0 = time.perf_counter()
    field = ensemble_result(acc, record["band_px"], record["dt_s"], fluctuations=True,
                            rms_taps=tuple(record["plan"]["rms_taps"]))
    record["peak_fit_s"] = time.perf_counter() - t0
    g = acc.geometry
    record["passes"].append({"pass": len(record["passes"]) + 1, "pairs": int(acc.n_pairs),
                             "search_px": list(acc.search_px),
                             "margins_px": [g.row_pad_px, g.margin_px]})
    record["field"] = field
    record["bands"] = field.per_z()
    record["warnings"] = _censored_warnings(field, record)
    return record


def _censored_warnings(field, record: dict) -> list[dict]:
    """The ``ensemble_rms_censored`` warning: bands whose fluctuation RMS fit sat at its
    bound (the RMS is NaN there and in the bins that hold them, not a value at the bound)."""
    from drumpiv.piv.ensemble import RMS_SEARCH_MAX_PX

    out = []
    plan = record["plan"]
    px_m_s = field.m_per_px / field.dt_s
    for axis, name, cens, bound in (
        (1, "v_x", field._censored("u"), field.rms_bound_px[1]),
        (0, "v_z", field._censored("v"), field.rms_bound_px[0]),
    ):
        n = int(cens.sum())
        if n == 0:
            continue
        z = field.z_m[cens]
        why = (f"the last pass searched +-{field.search_px[axis]} px with a kernel bound of "
               f"{bound:.2g} px per pair ({bound * px_m_s:.3g} m/s)")
        if plan["capped"][axis]:
            why += (f", the widest the plan allows ({RMS_SEARCH_MAX_PX} px; the pilot pairs "
                    f"asked for a variance of {plan['width_var_px2'][axis]:.3g} px^2)")
        out.append({
            "code": "ensemble_rms_censored",
            "message": f"the {name} fluctuation RMS of {n} of {int(field.valid.sum())} bands "
            f"(z = {z.min():.4g}-{z.max():.4g} m) reached the RMS fit's bound: {why}; the "
            "fluctuation there is at least that, and those bands' RMS and their bins' "
            f"{'vx' if axis == 1 else 'vz'}_std_m_s are NaN, not measured. A higher frame "
            "rate (smaller displacements per pair) measures them; --mode pairs gives the std "
            "of the window vectors",
        })
    return out
