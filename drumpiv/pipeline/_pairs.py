"""Step 2 of ``analyze``, pair mode, on a worker: one chunk of frame pairs.

A :class:`_ChunkTask` names a run of consecutive frames in the shared frame ring; the worker
finds the surface in each frame, measures every pair in the slice Sigma (PIV in the pair's
surface frame, :mod:`drumpiv.piv.strip`) and returns a :class:`_ChunkResult`: the surface rows,
the chunk's profile accumulator and its counts. Chunks are merged in order by
:mod:`drumpiv.pipeline.pool`, so a parallel run gives the serial result.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.pipeline._excluded import _read_excluded, _union_excluded


@dataclass
class _ChunkTask:
    index: int
    source: object  # a picklable FrameSource
    drum: DrumFrame
    rotation: str
    # Frame indices are the file's own frame numbers (a --start-s selection does not start at 0)
    first_pair: int  # index of the first pair's first image
    stop_pair: int  # pairs start in [first_pair, stop_pair)
    report_stop: int  # surface rows reported for frames in [first_pair, report_stop)
    last_frame: int  # last frame of the selection
    pair_gap: int
    pair_stride: int
    dt_s: float
    d_m: float
    slice_width_m: float
    z_edges_m: np.ndarray
    piv_settings: object
    keep_sample: bool
    mask_path: str | None = None  # the user's --mask, read once per chunk
    auto_excluded: np.ndarray | None = None  # fixed glare found on the sampled frames
    full_field: object = None  # drumpiv.piv.full_field.FullFieldTask, or None
    omega_rad_s: float = 0.0  # for the solid-body check of each pair (0: no check)
    ensemble: object = None  # _EnsemblePass (--mode ensemble), or None
    # drumpiv.camera.damage.StillReference: frames the decoder mangled are found and set aside
    still_ref: object = None
    # drumpiv.surface.background.StillBackground when the video's surface is found against
    # what does not move (the detector choice of the sampled frames), else None
    background: object = None
    refinements: tuple = ()  # what the pass tries after what moves alone (DetectorChoice)
    reference_theta_rad: float | None = None  # they are checked against too (DetectorChoice)
    # drumpiv.surface.series.ThetaGate from the sampled frames: an ok surface outside it is
    # set aside as misled (counted in ``n_frames_theta_outlier``), or None
    theta_gate: object = None
    # drumpiv.piv.prefilter.static_light of the sampled frames (the static_light setting),
    # subtracted from both frames of each pair before the strips; or None
    static_light: np.ndarray | None = None


@dataclass
class _ChunkResult:
    index: int
    accumulator: object
    surface_rows: list
    n_pairs: int
    n_pairs_skipped: int
    n_vectors: int
    n_rejected: int
    rejected_fraction: list
    sample_field: object = None
    sample_frame: np.ndarray | None = None
    sample_surface: object = None
    seconds: float = 0.0
    full_field: object = None  # drumpiv.piv.full_field.ChunkPart, or None
    n_pairs_duplicate: int = 0  # pairs skipped: a frame of the pair repeats the one before it
    n_pairs_fast: int = 0  # pairs set aside: their bed moves ~(gap+1)/gap x what Omega predicts
    fast_accumulator: object = None  # those pairs' vectors, merged back if they are the rule
    n_pairs_still: int = 0  # pairs set aside: their bed hardly moves (a repeated frame)
    still_accumulator: object = None  # those pairs' vectors, merged back if they are the rule
    motion_ratios: list = field(default_factory=list)  # measured / solid-body motion per pair
    stage_s: dict = field(default_factory=dict)  # seconds per stage in this chunk (run.json)
    corrupt_frames: list = field(default_factory=list)  # frames found damaged (file indices)
    n_pairs_corrupt: int = 0  # pairs not measured: one of their frames is damaged
    theta_outliers: list = field(default_factory=list)  # (frame, theta_deg) set aside


def _pair_surface(sa, sb):
    """The surface of a pair: the mean of its two frames' lines."""
    theta = 0.5 * (sa.theta_rad + sb.theta_rad)
    c = 0.5 * (sa.c_m + sb.c_m)
    return theta, c


def _pair_dt_s(task: _ChunkTask, a: int, b: int) -> float:
    """Time between the frames of a pair: the container's when the timestamps are irregular.

    With regular timestamps it is the constant ``pair_gap / fps`` (the same float for every
    pair, so a constant-rate file gives exactly the numbers it gave before).
    """
    if getattr(task.source, "regular_timing", True):
        return task.dt_s
    return float(task.source.time_s(b) - task.source.time_s(a))


def _repeats_previous(prev: np.ndarray | None, frame: np.ndarray) -> bool:
    """True when ``frame`` is a copy of ``prev`` (a camera that repeated a frame).

    Compares every fourth row (a quarter of the pixels, in whole rows: 7x cheaper than every
    other pixel of every other row, the same count): a repeated frame decodes identical (H.264
    codes it with skip blocks, MJPEG the same JPEG), up to a grey level or two on a handful of
    pixels, while consecutive frames of a turning drum differ over the whole moving bed. A frame
    is a repeat when fewer than 1 in 10^4 of the compared pixels differ by more than 3 grey
    levels.
    """
    if prev is None or prev.shape != frame.shape:
        return False
    import cv2

    thr = 3 * (257 if frame.dtype == np.uint16 else 1)
    d = cv2.absdiff(prev[::4], frame[::4])
    return int(np.count_nonzero(d > thr)) <= 1e-4 * d.size


def _solid_body_ratio(fld, task: _ChunkTask, c_m: float) -> float:
    """Measured / solid-body v_x in the lower bed (0.1 H < z < 0.35 H) of one pair, or NaN.

    There the grains move with the drum (v_d = -Omega (R - z)), so the ratio is ~1; a pair that
    spans one more frame interval than its timestamps say (a frame dropped in a constant-rate
    file) gives ~(gap + 1) / gap.
    """
    if not task.omega_rad_s > 0:
        return float("nan")
    R = task.drum.radius_m
    H = R - c_m
    z = np.asarray(fld.z_m)
    sel = np.asarray(fld.valid) & (z > 0.1 * H) & (z < 0.35 * H)
    if np.count_nonzero(sel) < 3:
        return float("nan")
    v_d = -task.omega_rad_s * (R - z[sel])
    return float(np.median(np.asarray(fld.vx_m_s)[sel] / v_d))


def _too_fast(ratio: float, pair_gap: int) -> bool:
    """A pair moving at least halfway to the (gap + 1) / gap of one dropped frame."""
    return bool(np.isfinite(ratio) and ratio > 1.0 + 0.5 / pair_gap)


def _too_still(ratio: float, pair_gap: int) -> bool:
    """A pair moving at most halfway to the (gap - 1) / gap of one repeated frame.

    A camera that repeats a frame (with fresh sensor noise, so :func:`_repeats_previous` does
    not see it; random scene 028: 3 repeats in 63 frames) gives a pair whose bed near the wall
    moves ~0 at gap 1 while its neighbours move ~1x what Omega predicts; averaged in, those
    pairs pull the whole profile towards zero (028: v_x RMS 8.1 % of max|v|, up to +14 %).
    """
    return bool(np.isfinite(ratio) and ratio < 1.0 - 0.5 / pair_gap)


def _pair_H_sigma(sa, sb) -> float:
    """The local bed height at Sigma of a pair: the mean of its frames' ``H_sigma`` (those
    found), or NaN (then the Sigma mask falls back to the chord's height)."""
    h = [s.H_sigma_m for s in (sa, sb) if math.isfinite(s.H_sigma_m)]
    return float(np.mean(h)) if h else float("nan")


def _chunk_frames(task: _ChunkTask) -> tuple[int, int]:
    """The frames a chunk reads, ``(first, last)`` inclusive: its pairs' frames, and the frame
    before its first one (to tell whether that one repeats it)."""
    lo = max(task.first_pair - 1, task.source.frame_indices.start)
    return lo, min(task.stop_pair - 1 + task.pair_gap, task.last_frame)


def _moving(detect_moving_surface, background, refinements, reference_theta_rad, frame, drum,
            **kw):
    return detect_moving_surface(frame, drum, background, refinements=refinements,
                                 reference_theta_rad=reference_theta_rad, **kw)


def _chunk_pairs(task: _ChunkTask, ring, excluded, stage: dict, rows: list, counts: dict):
    """Walk a chunk's frames: the surface of each, and every complete pair that can be measured.

    Per frame: the damage check (:mod:`drumpiv.camera.damage`: a damaged frame gets no surface
    and no row, its index goes to ``counts["corrupt_frames"]``), the repeat check and the free
    surface (timed in ``stage``), its surface row (appended to ``rows``). Per pair starting in
    the chunk, once its second frame is read: pairs with a damaged frame, that span a repeated
    frame or lack a surface in either frame are counted in ``counts`` (``"corrupt"``,
    ``"duplicate"``, ``"skipped"``); the others are yielded as
    ``(a, b, frame_a, frame_b, surface_a, surface_b)``. Both chunk runners (pairs and
    ensemble) measure what this yields.
    """
    from drumpiv.surface.detect import detect_surface
    from drumpiv.surface.series import series_row

    detect = detect_surface
    if task.background is not None:
        from functools import partial

        from drumpiv.surface.background import detect_moving_surface

        detect = partial(_moving, detect_moving_surface, task.background, task.refinements,
                         task.reference_theta_rad)

    gate = task.theta_gate
    outliers = counts.setdefault("theta_outliers", [])
    repeats: set[int] = set()  # frames that repeat the frame before them
    corrupt = counts.setdefault("corrupt_frames", [])
    counts.setdefault("corrupt", 0)
    frames: dict[int, np.ndarray] = {}
    surfaces: dict[int, object] = {}
    lo, last = _chunk_frames(task)
    starts = set(range(task.first_pair, task.stop_pair, task.pair_stride))
    needed = starts | {s + task.pair_gap for s in starts}
    prev = ring.frame(lo) if lo < task.first_pair else None
    for idx in range(task.first_pair, last + 1):
        frame = ring.frame(idx)
        t0 = time.thread_time()
        damaged = task.still_ref is not None and task.still_ref.damaged(frame)
        t1 = time.thread_time()
        stage["damage_check_s"] = stage.get("damage_check_s", 0.0) + t1 - t0
        if damaged:
            corrupt.append(idx)
        if _repeats_previous(prev, frame):
            repeats.add(idx)
        prev = frame
        t2 = time.thread_time()
        surf = None if damaged else detect(frame, task.drum, grain_diameter_m=task.d_m,
                                           mask=excluded)
        if surf is not None and surf.ok and gate is not None and not gate.admits(surf):
            if idx < task.report_stop:
                outliers.append((idx, surf.theta_deg))
            surf = replace(surf, ok=False)
        stage["repeat_check_s"] += t2 - t1
        stage["surface_s"] += time.thread_time() - t2
        if idx < task.report_stop and not damaged:
            rows.append(series_row(idx, task.source.time_s(idx), surf))
        if idx in needed:
            frames[idx] = frame
            surfaces[idx] = surf
        a = idx - task.pair_gap
        if a in starts:
            sa, sb = surfaces[a], surf
            if sa is None or sb is None:
                counts["corrupt"] += 1  # a damaged frame: its content is the decoder's guess
            elif any(i in repeats for i in range(a + 1, idx + 1)):
                counts["duplicate"] += 1  # the pair does not span the time its numbers say
            elif not (sa.ok and sb.ok):
                counts["skipped"] += 1
            else:
                yield a, idx, frames[a], frame, sa, sb
        for old in [i for i in frames if i <= a]:
            frames.pop(old, None)
            surfaces.pop(old, None)


def _run_chunk(task: _ChunkTask, ring) -> _ChunkResult:
    """Surface per frame and PIV per pair over one chunk of a video; runs in a worker process.

    ``ring`` gives the decoded frames by absolute index (``ring.frame(i)``): the pass's
    :class:`drumpiv.camera.frame_ring.FrameRing`, or its
    :class:`~drumpiv.camera.frame_ring.RingRef` in a
    worker process.
    """
    import cv2

    from drumpiv.piv.prefilter import remove_static
    from drumpiv.piv.profile import ProfileAccumulator
    from drumpiv.piv.strip import extract_strip, measure_strip

    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    excluded = _union_excluded(_read_excluded(task.mask_path, task.source.shape),
                               task.auto_excluded)
    ff = None
    if task.full_field is not None:
        from drumpiv.piv.full_field import ChunkWriter

        ff = ChunkWriter(task.full_field, task.index)
    acc = ProfileAccumulator(task.z_edges_m, 0.5 * task.slice_width_m)
    acc_fast = ProfileAccumulator(task.z_edges_m, 0.5 * task.slice_width_m)
    acc_still = ProfileAccumulator(task.z_edges_m, 0.5 * task.slice_width_m)
    n_fast = n_still = 0
    ratios = []
    rows = []
    counts = {"duplicate": 0, "skipped": 0}
    n_pairs = n_vec = n_rej = 0
    rej_frac = []
    sample = sample_frame = sample_surface = None
    stage = dict.fromkeys(("repeat_check_s", "surface_s", "strip_s", "correlation_s",
                           "validation_s", "accumulate_s"), 0.0)
    for a, b, frame_a, frame_b, sa, sb in _chunk_pairs(task, ring, excluded, stage, rows, counts):
        theta, c = _pair_surface(sa, sb)
        t4 = time.thread_time()
        strip = extract_strip(
            remove_static(frame_a, task.static_light),
            remove_static(frame_b, task.static_light),
            drum=task.drum,
            theta_rad=theta,
            rotation=task.rotation,
            c_m=c,
            d_m=task.d_m,
            dt_s=_pair_dt_s(task, a, b),
            slice_width_m=task.slice_width_m,
            settings=task.piv_settings,
            H_sigma_m=_pair_H_sigma(sa, sb),
            excluded=excluded,
        )
        stage["strip_s"] += time.thread_time() - t4
        fld = measure_strip(strip, timings=stage)
        t5 = time.thread_time()
        ratios.append(_solid_body_ratio(fld, task, c))
        fast = _too_fast(ratios[-1], task.pair_gap)
        still = _too_still(ratios[-1], task.pair_gap)
        n_fast += fast
        n_still += still
        (acc_fast if fast else acc_still if still else acc).add(fld)
        stage["accumulate_s"] += time.thread_time() - t5
        n_pairs += 1
        n_vec += int(fld.n_total)
        n_rej += int(fld.n_rejected)
        rej_frac.append(fld.n_rejected / max(fld.n_total, 1))
        if ff is not None and ff.task.wants(a):
            ff.measure(frame_a, frame_b, a, task.source.time_s(a), task.drum, theta,
                       task.rotation, c, _pair_dt_s(task, a, b), excluded)
        if task.keep_sample and sample is None:
            sample, sample_frame = fld, frame_a.copy()
            sample_surface = (theta, c)
    return _ChunkResult(
        task.index,
        acc,
        rows,
        n_pairs,
        counts["skipped"],
        n_vec,
        n_rej,
        rej_frac,
        sample,
        sample_frame,
        sample_surface,
        time.perf_counter() - t0,
        None if ff is None else ff.close(),
        n_pairs_duplicate=counts["duplicate"],
        corrupt_frames=counts["corrupt_frames"],
        n_pairs_corrupt=counts["corrupt"],
        theta_outliers=counts["theta_outliers"],
        n_pairs_fast=n_fast,
        fast_accumulator=acc_fast if n_fast else None,
        n_pairs_still=n_still,
        still_accumulator=acc_still if n_still else None,
        motion_ratios=ratios,
        stage_s=stage,
    )
