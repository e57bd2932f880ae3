"""`analyze`: from one or several videos of one condition to the profile, the fit and the outputs.

The pipeline is a chain of plain steps (trackpy-like), each a function of the previous result:

1. :func:`locate_drum` -- the drum rim and scale (a calibration file, or detection on a mean
   image).
2. :func:`measure_video` -- one streaming pass over the frames: the free surface in every frame,
   PIV in the slice Sigma for every frame pair (in that pair's surface frame), and a streaming
   per-bin accumulator. The pass is cut into chunks of frame pairs; each worker opens the video
   and seeks to its own chunk, and the chunk accumulators are merged in chunk order, so a parallel
   run gives the serial result (the same chunks, merged in the same order).
3. :func:`combine_runs` -- repeats of one condition combined (the paper's three repeats).
4. :func:`fit_condition` -- the model fitted with xi and k fixed.
5. :func:`write_outputs` -- the files of the design's contract, written only once everything
   succeeded.

Only this module, ``batch``, ``io`` and ``cli`` touch files.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import os
import platform
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from drumpiv import __version__
from drumpiv.errors import InputError
from drumpiv.geometry import DrumFrame

__all__ = [
    "AnalyzeSettings",
    "VideoResult",
    "ConditionResult",
    "locate_drum",
    "measure_video",
    "combine_runs",
    "fit_condition",
    "analyze",
    "write_outputs",
    "run_warnings",
]


#: How the profile is measured (AnalyzeSettings.mode).
MODES = ("pairs", "ensemble")


@dataclass(frozen=True)
class AnalyzeSettings:
    """Every setting of an `analyze` run (all recorded in ``run.json``).

    Parameters
    ----------
    grain_diameter_m : float
        Grain diameter d (circumscribed sphere), metres.
    omega_rad_s : float
        Drum speed magnitude Omega, rad/s (>= 0).
    drum_diameter_m : float, optional
        Inner drum diameter; needed when no calibration file is given.
    calibration : str, optional
        Calibration TOML (``drumpiv calibrate``); skips rim detection.
    k, xi : float
        The model's universal parameters, fixed in the per-run fit.
    rotation : {"auto", "cw", "ccw"}
        Rotation sense; ``auto`` reads it from the surface tilt.
    slice_width_d : float
        Width of the slice Sigma in grain diameters.
    bin_d : float
        Height of the z bins in grain diameters.
    pair_gap : int
        Frames between the two images of a PIV pair (1 = consecutive frames).
    pair_stride : int
        A PIV pair starts every ``pair_stride`` frames.
    start_s, duration_s : float
        Time range of the video to analyse.
    fps : float, optional
        Override of the frame rate (required for image folders without metadata).
    allow_truncated : bool
        Analyse a truncated video up to its last good frame (with a warning).
    jobs : int
        Worker processes; 0 = all cores.
    fit_z_min_h, fit_z_max_h : float
        Part of the profile the model is fitted on, as fractions of H.
    include_non_rolling : bool
        Analyse a run even when its regime is not rolling (otherwise it is refused).
    mode : {"pairs", "ensemble"}
        ``pairs``: PIV pair by pair, the vectors binned and averaged (per-pair statistics, the
        time series). ``ensemble``: the correlation maps of every pair summed per strip row and
        the peak found once (:mod:`drumpiv.ensemble`): the time-averaged profile in bands of
        0.1 d, and the fluctuation RMS from the peak's width; for steady flows.
    mask : str, optional
        PNG of the frames' size whose non-zero pixels are excluded (glare, a bolt, a label):
        never bed for the surface detector, never correlated by the PIV (:mod:`drumpiv.mask`).
    full_field_every : int
        Measure the whole bed on every Nth PIV pair (0 = off; :mod:`drumpiv.full_field`).
    piv : dict
        Overrides of :class:`drumpiv.piv.PIVSettings` fields.
    center_px, radius_px : optional
        The rim given by hand (pixels, with ``drum_diameter_m``): no detection.
    roll_deg : float, optional
        Camera roll (deg, > 0: horizon turned CCW on screen); overrides the calibration's.
    max_ellipse : float
        Largest ``1 - axis_ratio`` of a detected rim accepted.
        The ``[piv]`` table: overrides of :class:`drumpiv.piv.PIVSettings`, with OpenPIV's names
        or drumpiv's (:mod:`drumpiv.piv_config`); over the calibration file's own ``[piv]``.
    """

    grain_diameter_m: float
    omega_rad_s: float
    drum_diameter_m: float | None = None
    calibration: str | None = None
    k: float = 1.0
    xi: float = 2.0
    rotation: str = "auto"
    slice_width_d: float = 6.0
    bin_d: float = 0.5
    pair_gap: int = 1
    pair_stride: int = 1
    start_s: float = 0.0
    duration_s: float | None = None
    fps: float | None = None
    allow_truncated: bool = False
    jobs: int = 0
    fit_z_min_h: float = 0.0
    fit_z_max_h: float = 0.95
    include_non_rolling: bool = False
    piv: dict = field(default_factory=dict)
    center_px: tuple[float, float] | None = None
    radius_px: float | None = None
    roll_deg: float | None = None
    max_ellipse: float = 0.03
    mask: str | None = None
    full_field_every: int = 0
    mode: str = "pairs"

    def __post_init__(self):
        problems = []
        if not (self.grain_diameter_m > 0 and math.isfinite(self.grain_diameter_m)):
            problems.append(f"grain diameter must be > 0 m, got {self.grain_diameter_m}")
        if not (self.omega_rad_s >= 0 and math.isfinite(self.omega_rad_s)):
            problems.append(f"drum speed must be >= 0, got {self.omega_rad_s} rad/s")
        if self.drum_diameter_m is not None and not self.drum_diameter_m > 0:
            problems.append(f"drum diameter must be > 0 m, got {self.drum_diameter_m}")
        if self.drum_diameter_m is None and self.calibration is None:
            problems.append(
                "give the drum's inner diameter (--drum-diameter) or a calibration file"
            )
        if self.rotation not in ("auto", "cw", "ccw"):
            problems.append(f"rotation must be auto, cw or ccw, got {self.rotation!r}")
        if self.pair_gap < 1 or self.pair_stride < 1:
            problems.append("pair gap and pair stride must be >= 1 frame")
        if not self.slice_width_d > 0 or not self.bin_d > 0:
            problems.append("slice width and bin height must be > 0 grain diameters")
        if not 0 <= self.fit_z_min_h < self.fit_z_max_h <= 1.0:
            problems.append("the fitted range must satisfy 0 <= z_min/H < z_max/H <= 1")
        if not (self.k > 0 and self.xi > 0):
            problems.append("k and xi must be > 0")
        if (self.center_px is None) != (self.radius_px is None):
            problems.append("give both --center-px X,Y and --radius-px R, or neither")
        if self.center_px is not None and self.calibration is not None:
            problems.append("--center-px/--radius-px and --calibration both give the rim")
        if self.center_px is not None and self.drum_diameter_m is None:
            problems.append("--center-px/--radius-px need --drum-diameter (the scale)")
        if self.radius_px is not None and not self.radius_px > 0:
            problems.append(f"--radius-px must be > 0, got {self.radius_px}")
        if self.roll_deg is not None and not abs(self.roll_deg) <= 45:
            problems.append(f"the camera roll must be within +-45 deg, got {self.roll_deg}")
        problems += _piv_problems(self.piv, self.calibration)
        if self.mask is not None and not Path(self.mask).is_file():
            problems.append(f"--mask {self.mask}: no such file")
        if self.mode not in MODES:
            problems.append(f"--mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        elif self.mode == "ensemble" and self.full_field_every:
            problems.append("--full-field needs --mode pairs (the whole bed is measured per pair)")
        if not (isinstance(self.full_field_every, int) and self.full_field_every >= 0):
            problems.append(f"--full-field-every must be >= 1, got {self.full_field_every}")
        if problems:
            raise InputError("; ".join(problems))

    def piv_settings(self):
        """The PIV settings: the calibration's ``[piv]`` table, then ``piv`` over it."""
        from drumpiv.piv_config import calibration_piv_table, piv_settings_from_table

        return piv_settings_from_table(
            {**calibration_piv_table(self.calibration), **_normalized_piv(self.piv)}
        )


def _normalized_piv(table: dict) -> dict:
    from drumpiv.piv_config import normalize_piv_table

    return normalize_piv_table(table)


def _piv_problems(table: dict, calibration: str | None) -> list[str]:
    """The ``[piv]`` tables' problems (the calibration's and this run's), checked up front with
    the other settings."""
    from drumpiv.piv_config import calibration_piv_table, piv_settings_from_table

    try:
        piv_settings_from_table({**calibration_piv_table(calibration), **_normalized_piv(table)})
    except InputError as exc:
        return [str(exc)]
    return []


# --------------------------------------------------------------------------------------------
# Step 1: the drum
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DrumLocation:
    """Where the drum is in the image, and where that came from."""

    drum: DrumFrame
    source: str  # "calibration:<file>" or "detected"
    nominal_radius_m: float  # half the drum diameter the user or the calibration gave
    rotation: str | None = None  # from the calibration, when it says
    warnings: tuple = ()  # {"code", "message"} dicts: level_unknown, rim_ellipse


def rim_from_video(settings: AnalyzeSettings) -> bool:
    """True when the rim is found on the video's mean image (no calibration, no rim by hand)."""
    return not settings.calibration and settings.center_px is None


def locate_drum(
    source, settings: AnalyzeSettings, *, threads: int = 1, keep: dict | None = None
) -> DrumLocation:
    """The drum rim and scale: from the calibration file, given by hand, or detected.

    Detection runs on the mean of a few frames spread over the analysed range, where the moving
    grains blur out and the rim stays. ``settings.roll_deg`` overrides the calibration's roll;
    an unknown roll (and a rim ellipse beyond 1 %) is reported in ``warnings``. The frames of
    the mean image are decoded on ``threads`` threads; ``keep`` is passed to
    :func:`drumpiv.video.mean_image` (frames wanted later, kept when it decodes them).
    """
    from dataclasses import replace

    from drumpiv import calibration as calib
    from drumpiv.geometry import detect_drum
    from drumpiv.video import mean_image

    roll = settings.roll_deg
    if settings.calibration:
        cal = calib.read_calibration(settings.calibration)
        drum = cal.drum
        cal.check_frame_shape(source.shape, what=str(source.path))
        if settings.drum_diameter_m is not None:
            d_cal = 2 * drum.radius_m
            if abs(d_cal - settings.drum_diameter_m) > 0.01 * settings.drum_diameter_m:
                raise InputError(
                    f"--drum-diameter {settings.drum_diameter_m} m disagrees with the calibration: "
                    f"{d_cal:.4g} m ({settings.calibration})"
                )
        rot = cal.rotation if cal.rotation in ("cw", "ccw") else None
        where, nominal = f"calibration:{settings.calibration}", 0.5 * cal.drum_diameter_m
        roll = cal.roll_deg if roll is None else roll
    elif settings.center_px is not None:
        rim = calib.given_rim(settings.center_px, settings.radius_px, source.shape)
        mpp = settings.drum_diameter_m / (2 * rim.radius_px)
        drum = DrumFrame(rim.center_px, rim.radius_px, mpp)
        rot, where, nominal = None, "given", 0.5 * settings.drum_diameter_m
    else:
        img = mean_image(source, max_span_s=mean_span_s(settings), threads=threads, keep=keep)
        release_freed_memory()  # the decoder threads' buffers, before the rim search's
        if settings.mask:  # glare edges under the mask must not pass for the rim
            from drumpiv.mask import fill_excluded, read_mask

            img = fill_excluded(img, read_mask(settings.mask, img.shape))
        drum = detect_drum(img, drum_diameter_m=settings.drum_diameter_m)
        calib.check_ellipse(drum.axis_ratio, settings.max_ellipse, str(source.path))
        rot, where, nominal = None, "detected", 0.5 * settings.drum_diameter_m
    warnings = []
    if roll is None:
        warnings.append({"code": "level_unknown", "message": calib.LEVEL_UNKNOWN})
    else:
        drum = replace(drum, roll_deg=float(roll))
    if 1.0 - drum.axis_ratio > calib.WARN_ELLIPSE:
        warnings.append(
            {
                "code": "rim_ellipse",
                "message": f"the rim is an ellipse (axis ratio {drum.axis_ratio:.4f}): the camera "
                "is not square to the drum; corrected, but square it up if you can",
            }
        )
    return DrumLocation(drum, where, nominal, rot, tuple(warnings))


# --------------------------------------------------------------------------------------------
# Step 2: one streaming pass over a video
# --------------------------------------------------------------------------------------------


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
    full_field: object = None  # drumpiv.full_field.FullFieldTask, or None
    omega_rad_s: float = 0.0  # for the solid-body check of each pair (0: no check)
    ensemble: object = None  # _EnsemblePass (--mode ensemble), or None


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
    full_field: object = None  # drumpiv.full_field.ChunkPart, or None
    n_pairs_duplicate: int = 0  # pairs skipped: a frame of the pair repeats the one before it
    n_pairs_fast: int = 0  # pairs set aside: their bed moves ~(gap+1)/gap x what Omega predicts
    fast_accumulator: object = None  # those pairs' vectors, merged back if they are the rule
    motion_ratios: list = field(default_factory=list)  # measured / solid-body motion per pair
    stage_s: dict = field(default_factory=dict)  # seconds per stage in this chunk (run.json)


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


def _pair_H_sigma(sa, sb) -> float:
    """The local bed height at Sigma of a pair: the mean of its frames' ``H_sigma`` (those
    found), or NaN (then the Sigma mask falls back to the chord's height)."""
    h = [s.H_sigma_m for s in (sa, sb) if math.isfinite(s.H_sigma_m)]
    return float(np.mean(h)) if h else float("nan")


#: A rolling surface is visible in every frame; below this fraction of frames with one, the
#: detector struggles with the footage (contrast, light, grains in the way) and the frames it
#: kept may be a biased subset of the flow (the calm moments): a warning, not a refusal (the
#: regime check refuses below 50 %).
FEW_SURFACES_FRACTION = 0.9
#: |H_sigma - H_chord| beyond this many grain diameters (mean over the frames): the surface is
#: curved enough at Sigma for the chord's height to mislead, so z/H uses the local one.
CURVED_SURFACE_D = 0.5


def surface_warnings(surface: pd.DataFrame, d_m: float) -> list[dict]:
    """Warnings about the free surface of one video, each ``{"code", "message"}``.

    ``few_surfaces`` when fewer than :data:`FEW_SURFACES_FRACTION` of the frames had an ok
    surface; ``surface_curved`` when the local height at Sigma differs from the chord's by
    more than :data:`CURVED_SURFACE_D` grain diameters on average.
    """
    out = []
    n = len(surface)
    ok = surface["ok"].to_numpy(bool) if n else np.zeros(0, bool)
    frac = float(ok.mean()) if n else 0.0
    if n and frac < FEW_SURFACES_FRACTION:
        out.append(
            {
                "code": "few_surfaces",
                "message": f"a free surface was found in {ok.sum()} of {n} frames ({frac:.0%}, "
                f"below {FEW_SURFACES_FRACTION:.0%}): check the calibration (centre, radius) "
                "and the bed's contrast; the frames kept may not represent the flow",
            }
        )
    if "H_sigma_m" in surface and ok.any():
        dH = (surface["H_sigma_m"] - surface["H_m"]).to_numpy(float)[ok]
        dH = dH[np.isfinite(dH)]
        if len(dH) and abs(float(dH.mean())) > CURVED_SURFACE_D * d_m:
            m = float(dH.mean())
            out.append(
                {
                    "code": "surface_curved",
                    "message": f"the surface is curved: at Sigma it lies {abs(m) / d_m:.1f} d "
                    f"({abs(m) * 1e3:.3g} mm) {'above' if m > 0 else 'below'} the chord line; "
                    "H, z/H and the Sigma mask use the local height H_sigma, theta is the "
                    "chord's",
                }
            )
    return out


def _finite_mean(x) -> float:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(x.mean()) if len(x) else float("nan")


def _surface_means(runs) -> dict:
    """The local surface at Sigma (means over the ok frames, then over the repeats), its
    spread (over the frames of one video, between repeats for several) and the fraction of
    frames with a surface."""
    th, H, frac, H_frames = [], [], [], []
    for r in runs:
        s = r.surface
        ok = s["ok"].to_numpy(bool)
        frac.append(float(ok.mean()) if len(ok) else 0.0)
        if "H_sigma_m" in s:
            th.append(_finite_mean(s["theta_sigma_deg"].to_numpy(float)[ok]))
            H_frames = s["H_sigma_m"].to_numpy(float)[ok]
            H.append(_finite_mean(H_frames))
    spread = np.asarray(H if len(runs) > 1 else H_frames, dtype=float)
    spread = spread[np.isfinite(spread)]
    return {
        "theta_sigma_deg": _finite_mean(th),
        "H_sigma_m": _finite_mean(H),
        "H_sigma_std_m": float(spread.std(ddof=1)) if len(spread) > 1 else float("nan"),
        "surface_fraction": float(np.mean(frac)) if frac else float("nan"),
    }


def _read_excluded(mask_path, shape):
    if not mask_path:
        return None
    p = Path(mask_path)
    return _read_mask_cached(str(p.resolve()), p.stat().st_mtime_ns, tuple(shape)[:2])


@functools.lru_cache(maxsize=4)
def _read_mask_cached(path: str, mtime_ns: int, shape: tuple):
    """A worker reads the --mask PNG once per pass, not once per chunk (keyed on its mtime, so
    an edited file is read again)."""
    from drumpiv.mask import read_mask

    m = read_mask(path, shape)
    m.flags.writeable = False
    return m


def _chunk_frames(task: _ChunkTask) -> tuple[int, int]:
    """The frames a chunk reads, ``(first, last)`` inclusive: its pairs' frames, and the frame
    before its first one (to tell whether that one repeats it)."""
    lo = max(task.first_pair - 1, task.source.frame_indices.start)
    return lo, min(task.stop_pair - 1 + task.pair_gap, task.last_frame)


def _chunk_pairs(task: _ChunkTask, ring, excluded, stage: dict, rows: list, counts: dict):
    """Walk a chunk's frames: the surface of each, and every complete pair that can be measured.

    Per frame: the repeat check and the free surface (timed in ``stage``), its surface row
    (appended to ``rows``). Per pair starting in the chunk, once its second frame is read:
    pairs that span a repeated frame or lack a surface in either frame are counted in
    ``counts`` (``"duplicate"``, ``"skipped"``); the others are yielded as
    ``(a, b, frame_a, frame_b, surface_a, surface_b)``. Both chunk runners (pairs and
    ensemble) measure what this yields.
    """
    from drumpiv.surface import detect_surface, series_row

    repeats: set[int] = set()  # frames that repeat the frame before them
    frames: dict[int, np.ndarray] = {}
    surfaces: dict[int, object] = {}
    lo, last = _chunk_frames(task)
    starts = set(range(task.first_pair, task.stop_pair, task.pair_stride))
    needed = starts | {s + task.pair_gap for s in starts}
    prev = ring.frame(lo) if lo < task.first_pair else None
    for idx in range(task.first_pair, last + 1):
        frame = ring.frame(idx)
        t1 = time.thread_time()
        if _repeats_previous(prev, frame):
            repeats.add(idx)
        prev = frame
        t2 = time.thread_time()
        surf = detect_surface(frame, task.drum, grain_diameter_m=task.d_m, mask=excluded)
        stage["repeat_check_s"] += t2 - t1
        stage["surface_s"] += time.thread_time() - t2
        if idx < task.report_stop:
            rows.append(series_row(idx, task.source.time_s(idx), surf))
        if idx in needed:
            frames[idx] = frame
            surfaces[idx] = surf
        a = idx - task.pair_gap
        if a in starts:
            sa, sb = surfaces[a], surf
            if any(i in repeats for i in range(a + 1, idx + 1)):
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
    :class:`drumpiv.frame_ring.FrameRing`, or its :class:`~drumpiv.frame_ring.RingRef` in a
    worker process.
    """
    import cv2

    from drumpiv.piv import extract_strip, measure_strip
    from drumpiv.profile import ProfileAccumulator

    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    excluded = _union_excluded(_read_excluded(task.mask_path, task.source.shape),
                               task.auto_excluded)
    ff = None
    if task.full_field is not None:
        from drumpiv.full_field import ChunkWriter

        ff = ChunkWriter(task.full_field, task.index)
    acc = ProfileAccumulator(task.z_edges_m, 0.5 * task.slice_width_m)
    acc_fast = ProfileAccumulator(task.z_edges_m, 0.5 * task.slice_width_m)
    n_fast = 0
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
            frame_a,
            frame_b,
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
        n_fast += fast
        (acc_fast if fast else acc).add(fld)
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
        n_pairs_fast=n_fast,
        fast_accumulator=acc_fast if n_fast else None,
        motion_ratios=ratios,
        stage_s=stage,
    )


# --------------------------------------------------------------------------------------------
# --mode ensemble: the correlation maps summed over the pairs (drumpiv.ensemble)
# --------------------------------------------------------------------------------------------

#: Pairs from the start of the selection the predictor passes of ensemble mode sum over (the
#: last pass sums over every pair, with the predictor they give).
ENSEMBLE_PILOT_PAIRS = 60
#: Band height of the ensemble profile, grain diameters (the issue's "row band of 0.1 d").
ENSEMBLE_BAND_D = 0.1


@dataclass
class _EnsemblePass:
    """One pass of ensemble mode: the strip grid, the predictor, the search (strip px)."""

    geometry: object  # drumpiv.ensemble.EnsembleStrip
    predictor: object  # drumpiv.ensemble.RowPredictor, or None (the first pass)
    search_px: tuple
    auto: bool  # sum the autocorrelation too (the fluctuations; the last pass only)


def release_freed_memory() -> None:
    """Give the memory freed so far back to the system (glibc's ``malloc_trim``; a no-op
    elsewhere).

    The decoder threads and the rim search free hundreds of MB of large temporaries at 1080p,
    which glibc keeps in its per-thread arenas: the process would carry them through the whole
    pass as resident memory it does not use.
    """
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.malloc_trim(0)
    except (OSError, AttributeError):
        pass


def _frame_height_m(s, drum: DrumFrame) -> float:
    """The local bed height at Sigma of one frame's surface (the chord's where not found)."""
    return float(s.H_sigma_m) if math.isfinite(s.H_sigma_m) else drum.radius_m - float(s.c_m)


def _run_ensemble_chunk(task: _ChunkTask, ring) -> _ChunkResult:
    """Surface per frame and the pairs' correlation maps summed over one chunk (a worker).

    The frames are read as in :func:`_run_chunk`; every pair whose two frames have a surface
    and do not repeat is added to one :class:`~drumpiv.ensemble.EnsembleAccumulator`, which is
    the chunk's result (merged in chunk order by the caller).
    """
    import cv2

    from drumpiv.ensemble import EnsembleAccumulator, extract_ensemble_strips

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
    )


def _ensemble_passes(tasks, source, samples, drum, settings, frame_range, jobs, executor,
                     parallel, collect):
    """The passes of ensemble mode; returns ``(timings of the passes, ensemble record)``.

    Two predictor passes sum the first :data:`ENSEMBLE_PILOT_PAIRS` pairs (a wide search,
    then +-4 px about the first one's field), and the last pass sums every pair about the
    second one's field, with the autocorrelation for the fluctuations; its chunks are the
    video's results (``collect``). The record holds the final
    :class:`~drumpiv.ensemble.EnsembleField` under ``"field"`` and the passes' numbers.
    """
    from dataclasses import replace

    from drumpiv.ensemble import ensemble_result, ensemble_strip_geometry, first_pass_search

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
    from drumpiv.ensemble import ensemble_result

    acc = record.pop("acc")  # the last pass's chunks, merged in order as they came
    t0 = time.perf_counter()
    field = ensemble_result(acc, record["band_px"], record["dt_s"], fluctuations=True)
    record["peak_fit_s"] = time.perf_counter() - t0
    record["passes"].append({"pass": len(record["passes"]) + 1, "pairs": int(acc.n_pairs),
                             "search_px": list(acc.search_px)})
    record["field"] = field
    record["bands"] = field.per_z()
    return record


@dataclass
class VideoResult:
    """What one video gives: its profile, its surface series, its regime and its numbers."""

    path: str
    fps: float
    shape: tuple[int, int]
    drum: DrumLocation
    rotation: str
    rotation_source: str
    profile: object  # drumpiv.profile.Profile
    surface: pd.DataFrame
    regime: object
    n_pairs: int
    n_pairs_skipped: int
    rejected_fraction_mean: float
    rejected_fraction_max: float
    sample_field: object
    sample_frame: np.ndarray | None
    sample_surface: tuple | None
    seconds: float
    pass_s: float = float("nan")
    # seconds per stage of this video (open, drum, sampling, decode, surface, PIV, ...)
    timings: dict = field(default_factory=dict)
    # --mode ensemble: the passes and the fine bands (drumpiv.ensemble.EnsembleField.per_z)
    ensemble: dict | None = None
    sha256: str = ""
    # What the video could not show well, each {"code": short_name, "message": why}; listed in
    # run.json and the summary (a number the camera could not support is never silent).
    warnings: list = field(default_factory=list)
    full_field: object = None  # drumpiv.full_field.FullFieldResult with --full-field
    # the frames as read: source kind, timestamps, colour-to-grey weights (run.json "inputs")
    frames_info: dict = field(default_factory=dict)


#: Modules a worker needs, imported once by the fork server that the workers fork from. The
#: figures' (matplotlib) among them: imported there once, their pages are shared by the workers
#: (measured: peak RSS of the largest process 364 -> 327 MB at 720p, PSS of all 767 -> 650 MB,
#: figures 0.6 -> 0.25 s), where each worker importing it for its figure paid it again.
WORKER_MODULES = ["drumpiv.pipeline", "drumpiv.piv", "openpiv.pyprocess", "drumpiv.surface",
                  "drumpiv._surface_nb", "drumpiv.profile", "drumpiv.ensemble",
                  "drumpiv._preload", "drumpiv.figures.analysis"]


def process_pool(max_workers: int) -> ProcessPoolExecutor:
    """A process pool whose workers fork from a clean fork server, started at once.

    Forking a process that has already decoded video with OpenCV deadlocks the child at its
    first OpenCV call (the parent's thread-pool locks are copied held), so the workers are not
    forked from this process. They fork from multiprocessing's fork server, a fresh interpreter
    that has imported :data:`WORKER_MODULES` once and never decoded anything: the import is
    paid once per session, not once per worker, and forking a worker then takes milliseconds.
    Every worker is started here (:func:`_warm`), so that it starts while this process finds
    the drum, not when the first chunk waits for it.
    """
    import multiprocessing

    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(WORKER_MODULES)
    ex = ProcessPoolExecutor(max_workers=max_workers, mp_context=ctx)
    # One spawn per submit without an idle worker: start them all. A start waits for the fork
    # server to finish its imports, so it is done on a thread while this process goes on.
    threading.Thread(target=lambda: [ex.submit(_warm) for _ in range(max_workers)],
                     name="drumpiv-pool-start", daemon=True).start()
    return ex


@contextlib.contextmanager
def worker_pool(jobs: int):
    """:func:`process_pool` of ``jobs`` workers (0: one per core) for a ``with`` block, or None
    for one job; shut down at the end of the block."""
    n = _n_jobs(jobs)
    ex = process_pool(n) if n > 1 else None
    try:
        yield ex
    finally:
        if ex is not None:
            ex.shutdown(cancel_futures=True)


def _warm() -> int:
    """A no-op task: its only purpose is to make the pool start a worker."""
    return os.getpid()


#: Frame pairs per chunk of the pass, at most (fixed: serial and parallel runs measure the same
#: chunks); fewer for large frames, so that the frames in flight stay within RING_MB.
CHUNK_PAIRS = 24
#: Memory the frames of the chunks in flight may take (the ring), MB, for two workers.
RING_MB = 64.0


def chunk_pairs(source, pair_stride: int = 1) -> int:
    """Pairs per chunk for this video: :data:`CHUNK_PAIRS`, fewer where the frames are large.

    Two workers keep four chunks in flight and the decoder fills a fifth; those five chunks'
    frames must fit in :data:`RING_MB`. It depends on the frame size only, never on the number
    of workers (the serial and parallel results must be the same chunks).
    """
    per_chunk = RING_MB * 2**20 / (6 * ring_bytes(source) * max(int(pair_stride), 1))
    return int(max(4, min(CHUNK_PAIRS, per_chunk)))


def _run_pass(tasks, source, start, stop, jobs, executor, parallel, collect,
              runner=None) -> dict:
    """Run the chunks over frames decoded once into a :class:`~drumpiv.frame_ring.FrameRing`.

    Chunks go to the workers in order, at most ``2 * jobs`` at a time, and their results are
    collected in the same order; a chunk's frames stay in the ring until its result is back.
    Serially (``parallel`` False) the chunks run here, while the decoder thread reads ahead.
    Returns the pass's timings (decode, waits).
    """
    from collections import deque
    from dataclasses import replace

    from drumpiv.frame_ring import FrameRing

    runner = runner or _run_chunk
    spans = [_chunk_frames(t) for t in tasks]
    max_inflight = 2 * jobs if parallel else 1
    longest = max(hi - lo + 1 for lo, hi in spans)
    n_slots = (max_inflight + 1) * longest + 2
    own = parallel and executor is None
    ex = (executor or process_pool(jobs)) if parallel else None
    wait_s = 0.0
    pending: deque = deque()

    def _finish():
        nonlocal wait_s
        i, item = pending.popleft()
        t0 = time.perf_counter()
        res = item.result() if parallel else item
        wait_s += time.perf_counter() - t0
        collect(res)
        later = [spans[j][0] for j, _ in pending] + ([spans[i + 1][0]] if i + 1 < len(tasks)
                                                      else [stop])
        ring.release(min(later))

    ring = FrameRing(source, start, stop, n_slots, shared=parallel)
    try:
        for i, t in enumerate(tasks):
            lo, hi = spans[i]
            t0 = time.perf_counter()
            complete = ring.wait_for(hi)
            wait_s += time.perf_counter() - t0
            if not complete:  # a truncated file (allowed): this chunk runs on what decoded
                hi = ring.n_decoded - 1
                if hi < t.first_pair + t.pair_gap:
                    break
                t = replace(t, last_frame=hi, stop_pair=min(t.stop_pair, hi - t.pair_gap + 1),
                            report_stop=min(t.report_stop, hi + 1))
                spans[i] = (lo, hi)
            if parallel:
                pending.append((i, ex.submit(runner, t, ring.ref())))
            else:
                pending.append((i, runner(t, ring)))
            while len(pending) > (max_inflight - 1 if parallel else 0):
                _finish()
            if not complete:
                break
        while pending:
            _finish()
    finally:
        decode_s, decode_wait_s = ring.decode_s, ring.wait_s
        ring.close()
        if own:
            ex.shutdown(cancel_futures=True)
    return {"decode_s": decode_s, "decoder_waited_s": decode_wait_s, "collect_wait_s": wait_s,
            "n_slots": n_slots, "ring_mb": n_slots * ring_bytes(source) / 2**20}


def ring_bytes(source) -> int:
    """Bytes of one frame slot."""
    return int(np.prod(source.shape)) * np.dtype(source.dtype).itemsize


def _n_jobs(jobs: int) -> int:
    return max(1, os.cpu_count() or 1) if jobs <= 0 else jobs


#: Grain diameters the rim must travel during the mean image for the grains to blur out, and
#: the bounds of its span (seconds).
MEAN_TRAVEL_D = 10.0
MEAN_SPAN_S = (2.0, 10.0)


def mean_span_s(settings: AnalyzeSettings) -> float:
    """How many seconds of video the mean image of the rim detection averages.

    Long enough for the grains at the wall, which move with the drum at Omega R, to travel
    :data:`MEAN_TRAVEL_D` grain diameters (they then blur out; the rim does not move), within
    :data:`MEAN_SPAN_S`: 2.4 s for 14 mm grains at 4 rpm in a 0.28 m drum, where a fixed 10 s
    decoded four times as many frames for the same image.
    """
    lo, hi = MEAN_SPAN_S
    speed = settings.omega_rad_s * 0.5 * (settings.drum_diameter_m or 0.0)
    if not speed > 0:
        return hi
    return float(np.clip(MEAN_TRAVEL_D * settings.grain_diameter_m / speed, lo, hi))


def _sample_indices(source, settings: AnalyzeSettings, n_samples: int = 25,
                    min_step: int = 4) -> range:
    """The frames sampled before the pass: ``n_samples`` near the start, ``>= min_step`` apart.

    When the rim is found from the video they are frames the mean image decodes anyway
    (:func:`drumpiv.video.mean_image_frames`), so they are not decoded twice; otherwise every
    ``min_step``-th frame from the start.
    """
    sel = source.frame_indices
    if rim_from_video(settings):
        from drumpiv.video import mean_image_frames

        picked = mean_image_frames(source, max_span_s=mean_span_s(settings))
        k = max(1, math.ceil(min_step / max(picked.step, 1)))
        return picked[::k][:n_samples]
    return sel[: n_samples * min_step : min_step]


def _sample_surfaces(source, drum: DrumFrame, settings: AnalyzeSettings, at: range, *,
                     frames=None, executor=None):
    """The free surface on the frames ``at`` near the start of the selection (before the main
    pass), and the fixed glare those frames show (:func:`drumpiv.mask.static_glare`, or None).

    ``frames``: those frames already decoded (by the mean image); otherwise they are decoded
    in one forward sweep (seeking a compressed video costs a decode from the previous key
    frame, ~50 ms at 720p; a skipped frame about 1 ms). The glare is excluded as the user's
    ``--mask`` is, from these surfaces and from the main pass. With an ``executor`` the
    surfaces are found on its workers. Returns ``(surfaces, glare)``.
    """
    if frames is None:
        frames = [frame for _, frame in source.iter_range(at.start, at.stop, at.step)]
    glare = _glare_mask(frames, drum, settings)
    excluded = _union_excluded(_read_excluded(settings.mask, source.shape), glare)
    if executor is None:
        surfaces = _surfaces_of(frames, drum, settings.grain_diameter_m, excluded)
    else:  # the surface detector's compiled kernels stay out of this process (~120 MB)
        half = (len(frames) + 1) // 2
        parts = [executor.submit(_surfaces_of, part, drum, settings.grain_diameter_m, excluded)
                 for part in (frames[:half], frames[half:]) if part]
        surfaces = [srf for f in parts for srf in f.result()]
    return surfaces, glare


def _surfaces_of(frames, drum: DrumFrame, d_m: float, excluded) -> list:
    """The free surface of each frame (a task for a worker)."""
    from drumpiv.surface import detect_surface

    return [detect_surface(f, drum, grain_diameter_m=d_m, mask=excluded) for f in frames]


def _glare_mask(frames, drum: DrumFrame, settings: AnalyzeSettings):
    """Fixed, still, bright regions on the glass in the sampled frames (None if there are none)."""
    from drumpiv.mask import static_glare

    if not frames or np.asarray(frames[0]).ndim != 2:
        return None
    return static_glare(frames, drum, settings.grain_diameter_m * drum.px_per_m)


def _union_excluded(a, b):
    """The pixels excluded by either mask (each may be None)."""
    if a is None or b is None:
        return b if a is None else a
    return np.asarray(a, bool) | np.asarray(b, bool)


def glare_warning(glare, drum: DrumFrame) -> tuple[list[dict], dict | None]:
    """The ``glare`` warning and the run.json record of an automatic glare exclusion."""
    if glare is None:
        return [], None
    n = int(np.count_nonzero(glare))
    frac = n / (math.pi * drum.radius_px**2)
    info = {"n_px": n, "drum_fraction": round(float(frac), 4)}
    msg = (
        f"fixed glare on the glass: {100 * frac:.1f} % of the drum is bright and still in every "
        "sampled frame and was excluded from the surface detection and the PIV (as a --mask "
        "would be); no surface or vector is measured there"
    )
    return [{"code": "glare", "message": msg}], info


def _rotation_sense(source, samples, settings: AnalyzeSettings, cal_rotation):
    """The rotation sense: forced, from the calibration, or read from the tilt of sampled frames."""
    if settings.rotation != "auto":
        return settings.rotation, "forced"
    if cal_rotation in ("cw", "ccw"):
        return cal_rotation, "calibration"
    votes = []
    for s in samples:
        if s.ok:
            votes.append(bool(s.rises_to_the_right))
    if not votes:
        raise InputError(f"{source.path}: no free surface found in any sampled frame")
    right = sum(votes)
    if 0.2 < right / len(votes) < 0.8:
        raise InputError(
            f"{source.path}: the surface tilt changes side between frames ({right} of {len(votes)} "
            "rise to the right): not a steady rolling flow; force --rotation if you are sure"
        )
    return ("ccw" if right > len(votes) / 2 else "cw"), "tilt"


def measure_video(
    path: str | os.PathLike,
    settings: AnalyzeSettings,
    *,
    progress: Callable[[int, int], None] | None = None,
    executor=None,
) -> VideoResult:
    """One streaming pass over a video: surface per frame, PIV per pair, per-bin accumulation.

    Parameters
    ----------
    path : path-like
        A video file or a folder of images.
    settings : AnalyzeSettings
    progress : callable, optional
        Called as ``progress(pairs_done, pairs_total)`` after each chunk.
    executor : concurrent.futures.Executor, optional
        Where chunks run; by default a process pool of ``settings.jobs`` workers (serial for 1).

    Returns
    -------
    VideoResult
    """
    from drumpiv.profile import ProfileAccumulator
    from drumpiv.surface import classify_regime, series_frame
    from drumpiv.video import open_frames

    t0 = time.perf_counter()
    source = open_frames(
        path,
        fps=settings.fps,
        start_s=settings.start_s,
        duration_s=settings.duration_s,
        allow_truncated=settings.allow_truncated,
    )
    n_frames = len(source)
    if n_frames < settings.pair_gap + 1:
        raise InputError(f"{path}: {n_frames} frame(s) is too few for a PIV pair")
    _read_excluded(settings.mask, source.shape)  # a mask of the wrong size: said at once
    t_open = time.perf_counter()
    sample_at = _sample_indices(source, settings)
    kept = {"wanted": set(sample_at)}
    loc = locate_drum(source, settings, threads=_n_jobs(settings.jobs), keep=kept)
    release_freed_memory()  # the rim search's images (~150 MB at 1080p) before the ring's
    t_drum = time.perf_counter()
    drum = loc.drum
    decoded = [kept[i] for i in sample_at if i in kept]
    samples, glare = _sample_surfaces(source, drum, settings, sample_at,
                                      frames=decoded if len(decoded) == len(sample_at) else None,
                                      executor=executor)
    del decoded, kept
    release_freed_memory()
    t_sample = time.perf_counter()
    if not any(s.ok for s in samples):
        raise InputError(
            f"{path}: no free surface found in any of {len(samples)} frames sampled across the "
            "video (is the drum detected right? is there a bed of grains?)"
        )
    rotation, rotation_source = _rotation_sense(source, samples, settings, loc.rotation)
    d_m = settings.grain_diameter_m
    if d_m * drum.px_per_m < 3:
        raise InputError(
            f"grains of {d_m} m are {d_m * drum.px_per_m:.1f} px in this video: too small for PIV "
            "(check --grain-diameter and the drum diameter/calibration)"
        )
    bin_m = settings.bin_d * d_m
    # Bins from the wall across the whole drum diameter: z is measured from the wall, so the
    # edges do not move with H, and repeats of one drum share them bin for bin. Empty bins above
    # the surface are trimmed once the repeats are combined.
    z_edges = np.arange(0.0, 2 * loc.nominal_radius_m + bin_m, bin_m)
    n_pair_starts = len(range(0, n_frames - settings.pair_gap, settings.pair_stride))
    jobs = _n_jobs(settings.jobs)
    # Chunks of a fixed number of pairs, whatever the number of workers: a serial run and a
    # parallel one measure the same chunks and merge them in the same order, so they agree to
    # the last bit. Small chunks keep both workers busy to the end of a short clip and keep the
    # frames in flight (the ring below) few.
    n_chunks = max(1, math.ceil(n_pair_starts / chunk_pairs(source, settings.pair_stride)))
    bounds = np.linspace(0, n_pair_starts, n_chunks + 1).round().astype(int)
    piv_settings = settings.piv_settings()
    ff_task = None
    if settings.full_field_every:
        from drumpiv.full_field import FullFieldTask

        ff_task = FullFieldTask.for_video(
            drum, source.shape, piv_settings, d_m, settings.full_field_every,
            origin=source.frame_indices.start, stride=settings.pair_stride,
        )
    tasks = []
    offset = source.frame_indices.start  # positions in the selection -> file frame numbers
    for i in range(n_chunks):
        first = int(bounds[i]) * settings.pair_stride
        stop = int(bounds[i + 1]) * settings.pair_stride
        report_stop = stop if i < n_chunks - 1 else n_frames
        first, stop, report_stop = offset + first, offset + stop, offset + report_stop
        tasks.append(
            _ChunkTask(
                i,
                source,
                drum,
                rotation,
                first,
                min(stop, offset + n_frames - settings.pair_gap),
                report_stop,
                offset + n_frames - 1,
                settings.pair_gap,
                settings.pair_stride,
                settings.pair_gap / source.fps,
                d_m,
                settings.slice_width_d * d_m,
                z_edges,
                piv_settings,
                keep_sample=(i == n_chunks // 2),
                mask_path=settings.mask,
                auto_excluded=glare,
                full_field=ff_task,
                omega_rad_s=settings.omega_rad_s,
            )
        )
    results: list[_ChunkResult] = []
    done = 0

    def _collect(res):
        nonlocal done
        results.append(res)
        done += res.n_pairs + res.n_pairs_skipped + res.n_pairs_duplicate
        if progress:
            progress(done, n_pair_starts)

    if progress:
        progress(0, n_pair_starts)
    t_pass = time.perf_counter()
    parallel = executor is not None or jobs > 1
    if parallel:  # from here on this process mostly waits for the workers
        _preload_output_modules()
    ensemble = None
    if settings.mode == "ensemble":
        ring_info, ensemble = _ensemble_passes(
            tasks, source, samples, drum, settings, (offset, offset + n_frames), jobs, executor,
            parallel, _collect,
        )
    else:
        ring_info = _run_pass(tasks, source, offset, offset + n_frames, jobs, executor,
                              parallel, _collect)
    pass_s = time.perf_counter() - t_pass  # the streaming pass alone (set-up excluded)
    results.sort(key=lambda r: r.index)
    acc = ProfileAccumulator(z_edges, 0.5 * settings.slice_width_d * d_m)
    if ensemble is None:
        for r in results:
            acc.merge(r.accumulator)
    elif ensemble.get("acc") is not None:
        ensemble = _ensemble_finish(ensemble)
    frame_warnings, n_excluded = _frame_warnings(source, results, acc, settings)
    rows = [row for r in results for row in r.surface_rows]
    surface = series_frame(rows)
    n_pairs = sum(r.n_pairs for r in results) - n_excluded
    n_skipped = sum(r.n_pairs_skipped for r in results)
    rej = [f for r in results for f in r.rejected_fraction]
    if n_pairs == 0:
        raise InputError(
            f"{path}: no frame pair had a free surface in both images; nothing measured"
        )
    regime = classify_regime(
        surface["theta_deg"].to_numpy(),
        surface["time_s"].to_numpy(),
        ok=surface["ok"].to_numpy(),
        curvature_1_m=surface["curvature_1_m"].to_numpy(),
        R_m=drum.radius_m,
        omega_rad_s=settings.omega_rad_s,
    )
    sample = next((r for r in results if r.sample_frame is not None), None)
    if ensemble is None:
        profile = acc.result()
    else:
        from drumpiv.ensemble import to_profile

        profile = to_profile(ensemble.pop("field"), z_edges)
    full = None
    if ff_task is not None:
        from drumpiv.full_field import merge_parts

        full = merge_parts(ff_task, [r.full_field for r in results])
    return VideoResult(
        path=str(path),
        fps=float(source.fps),
        shape=tuple(source.shape),
        drum=loc,
        rotation=rotation,
        rotation_source=rotation_source,
        profile=profile,
        surface=surface,
        regime=regime,
        n_pairs=n_pairs,
        n_pairs_skipped=n_skipped,
        rejected_fraction_mean=float(np.mean(rej)) if rej else float("nan"),
        rejected_fraction_max=float(np.max(rej)) if rej else float("nan"),
        sample_field=sample.sample_field if sample else None,
        sample_frame=sample.sample_frame if sample else None,
        sample_surface=sample.sample_surface if sample else None,
        seconds=time.perf_counter() - t0,
        pass_s=pass_s,
        ensemble=ensemble,
        timings={
            "open_s": t_open - t0,
            "drum_s": t_drum - t_open,
            "sampling_s": t_sample - t_drum,
            "pass_s": pass_s,
            **ring_info,
            **{k: sum(r.stage_s.get(k, 0.0) for r in results)
               for k in sorted({k for r in results for k in r.stage_s})},
            "chunk_s": sum(r.seconds for r in results),
            "n_chunks": len(results),
            "workers": jobs if parallel else 1,
        },
        full_field=full,
        warnings=[dict(w) for w in loc.warnings] + frame_warnings + surface_warnings(surface, d_m)
        + glare_warning(glare, drum)[0],
        frames_info={**_frames_info(source, results, n_excluded),
                     "glare": glare_warning(glare, drum)[1]},
    )


def _frame_warnings(source, results, acc, settings: AnalyzeSettings) -> tuple[list, int]:
    """Warnings on the frames themselves (timing, repeats, colour) and the pairs excluded.

    Pairs whose lower bed moved ~(gap + 1) / gap times what Omega predicts were kept apart:
    a few of them are frames the camera dropped in a constant-rate file, and stay excluded;
    when they are the rule (over 10 % of the pairs) the fault is more likely Omega itself,
    so they are merged back and the warning says so. Returns ``(warnings, n_excluded)``.
    """
    out = list(source.timing_warnings())
    n_dup = sum(r.n_pairs_duplicate for r in results)
    if n_dup:
        out.append(
            {
                "code": "duplicate_frames",
                "message": (
                    f"{n_dup} pair(s) skipped: a frame repeats the one before it (the camera "
                    "duplicated it), so the pair does not span its nominal time"
                ),
            }
        )
    n_fast = sum(r.n_pairs_fast for r in results)
    n_measured = sum(r.n_pairs for r in results)
    excluded = 0
    if n_fast and n_fast <= 0.1 * n_measured:
        excluded = n_fast
        out.append(
            {
                "code": "dropped_frames",
                "message": (
                    f"{n_fast} pair(s) of {n_measured} excluded: the bed near the wall moved "
                    f"~{(settings.pair_gap + 1) / settings.pair_gap:g}x what the drum speed "
                    "predicts, as when the camera dropped a frame in a constant-rate file"
                ),
            }
        )
    elif n_fast:
        for r in results:
            if r.fast_accumulator is not None:
                acc.merge(r.fast_accumulator)
        ratios = np.array([x for r in results for x in r.motion_ratios], dtype=float)
        med = float(np.nanmedian(ratios)) if np.isfinite(ratios).any() else float("nan")
        out.append(
            {
                "code": "omega_mismatch",
                "message": (
                    f"in {n_fast} of {n_measured} pairs the bed near the wall moves faster than "
                    f"the drum speed predicts (median ratio {med:.2f} over all pairs): check "
                    "--omega-rpm and the frame rate"
                ),
            }
        )
    col = source.colour
    if col is not None and col.get("method") != "luma":
        out.append(
            {
                "code": "colour_converted",
                "message": (
                    "colour video: grey = {:.3f} B + {:.3f} G + {:.3f} R + {:.1f}, chosen once "
                    "for the video because the luma alone keeps {:.2g} of the grain texture "
                    "({:.1f} of {:.1f} grey levels)".format(
                        *col["weights_bgr"],
                        col["offset"],
                        col["contrast_luma"] / col["contrast"],
                        col["contrast_luma"],
                        col["contrast"],
                    )
                ),
            }
        )
    return out, excluded


def _frames_info(source, results, n_excluded: int) -> dict:
    """What run.json records about the frames: timing, colour mapping, pairs set aside."""
    col = source.colour
    return {
        "kind": source.kind,
        "timing": {k: v for k, v in source.timing.items()},
        "colour": None if col is None else {k: v for k, v in col.items() if k != "matrix"},
        "n_pairs_duplicate": int(sum(r.n_pairs_duplicate for r in results)),
        "n_pairs_dropped": int(n_excluded),
    }


# --------------------------------------------------------------------------------------------
# Step 3: repeats of one condition
# --------------------------------------------------------------------------------------------


@dataclass
class ConditionResult:
    """Repeats of one condition, combined; the input of the fit."""

    runs: list[VideoResult]
    profile: object  # combined Profile
    theta_deg: float
    theta_std_deg: float
    H_m: float
    H_std_m: float
    R_m: float
    rotation: str
    regime: str
    # the local surface at Sigma (means over the ok frames) and the fraction of frames with a
    # surface; theta_deg/H_m above are the chord's
    theta_sigma_deg: float = float("nan")
    H_sigma_m: float = float("nan")
    H_sigma_std_m: float = float("nan")
    surface_fraction: float = float("nan")

    @property
    def H_fit_m(self) -> float:
        """The bed height the model is fitted with: the local one at Sigma where measured."""
        return self.H_sigma_m if math.isfinite(self.H_sigma_m) else self.H_m


def _regime_name(regime) -> str:
    return getattr(regime, "regime", str(regime))


def combine_runs(runs: Sequence[VideoResult], settings: AnalyzeSettings) -> ConditionResult:
    """Combine repeats: the profile is their mean, its uncertainty the spread between repeats.

    With one video the profile is that video's, with its own per-bin standard errors. Repeats must
    share the frame rate, the rotation sense and the drum (radius within 1 %).
    """
    from drumpiv.profile import combine_repeats, trim_empty_bins

    if not runs:
        raise InputError("no video to combine")
    ref = runs[0]
    for r in runs[1:]:
        if abs(r.fps - ref.fps) > 1e-6 * ref.fps:
            raise InputError(
                f"repeats have different frame rates: {ref.path} {ref.fps:g} fps, "
                f"{r.path} {r.fps:g} fps"
            )
        if r.rotation != ref.rotation:
            raise InputError(
                f"repeats rotate in different senses: {ref.path} {ref.rotation}, "
                f"{r.path} {r.rotation}"
            )
        Ra, Rb = ref.drum.drum.radius_m, r.drum.drum.radius_m
        if abs(Ra - Rb) > 0.01 * Ra:
            raise InputError(
                f"repeats see different drums: radius {Ra:.4g} m in {ref.path}, "
                f"{Rb:.4g} m in {r.path}"
            )
    non_rolling = [
        (r.path, _regime_name(r.regime)) for r in runs if _regime_name(r.regime) != "rolling"
    ]
    if non_rolling and not settings.include_non_rolling:
        msg = ", ".join(f"{p}: {g}" for p, g in non_rolling)
        raise InputError(
            f"not in the rolling regime ({msg}); the model describes rolling flows only "
            "(--include-non-rolling to analyse anyway)"
        )
    thetas = np.array([r.surface.loc[r.surface["ok"], "theta_deg"].mean() for r in runs])
    Hs = np.array([r.surface.loc[r.surface["ok"], "H_m"].mean() for r in runs])
    if len(runs) == 1:
        s = runs[0].surface.loc[runs[0].surface["ok"]]
        theta_std, H_std = float(s["theta_deg"].std(ddof=1)), float(s["H_m"].std(ddof=1))
        profile = runs[0].profile
    else:
        theta_std, H_std = float(thetas.std(ddof=1)), float(Hs.std(ddof=1))
        profile = combine_repeats([r.profile for r in runs])
    profile = trim_empty_bins(profile)
    regimes = {_regime_name(r.regime) for r in runs}
    return ConditionResult(
        runs=list(runs),
        profile=profile,
        theta_deg=float(thetas.mean()),
        theta_std_deg=theta_std,
        H_m=float(Hs.mean()),
        H_std_m=H_std,
        R_m=float(np.mean([r.drum.drum.radius_m for r in runs])),
        rotation=ref.rotation,
        regime=regimes.pop() if len(regimes) == 1 else "mixed",
        **_surface_means(runs),
    )


# --------------------------------------------------------------------------------------------
# Step 4: the fit
# --------------------------------------------------------------------------------------------


def fit_condition(cond: ConditionResult, settings: AnalyzeSettings):
    """Fit z_s and lambda (xi and k fixed) on the part of the profile the model covers."""
    from drumpiv.fit import fit_profile
    from drumpiv.profile import check_profile

    prof = cond.profile
    check_profile(prof)
    z = np.asarray(prof.z_m)
    keep = np.isfinite(prof.vx_m_s) & (prof.n > 0)
    H = cond.H_fit_m  # z/H with the local height at Sigma (the chord's theta stays the model's)
    keep &= (z >= settings.fit_z_min_h * H) & (z <= settings.fit_z_max_h * H)
    sem = np.asarray(prof.vx_sem_m_s)[keep]
    sem = sem if np.all(np.isfinite(sem) & (sem > 0)) else None
    repeats = None
    if len(cond.runs) > 1:
        repeats = []
        for r in cond.runs:
            ok = np.isfinite(r.profile.vx_m_s)
            repeats.append(np.interp(z[keep], r.profile.z_m[ok], r.profile.vx_m_s[ok]))
    return fit_profile(
        z[keep],
        np.asarray(prof.vx_m_s)[keep],
        theta_rad=math.radians(cond.theta_deg),
        H_m=H,
        R_m=cond.R_m,
        d_m=settings.grain_diameter_m,
        omega_rad_s=settings.omega_rad_s,
        k=settings.k,
        xi=settings.xi,
        sem_m_s=sem,
        repeats=repeats,
    )


# --------------------------------------------------------------------------------------------
# The whole chain
# --------------------------------------------------------------------------------------------


@dataclass
class AnalyzeResult:
    settings: AnalyzeSettings
    condition: ConditionResult
    fit: object
    timings: dict
    inputs: list[dict]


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
    spent before (the CLI: from the process start, :func:`drumpiv.timing.process_age_s`),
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
    try:
        for v in videos:
            cb = (lambda done, total, _v=str(v): progress(_v, done, total)) if progress else None
            runs.append(measure_video(v, settings, progress=cb, executor=ex))
    finally:
        if own:
            ex.shutdown(cancel_futures=True)
    t_measure = time.perf_counter() - t0
    pass_s = sum(r.pass_s for r in runs)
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
    return AnalyzeResult(settings, cond, fit, timings, inputs)


#: What the fit (scipy.stats, 0.5 s) and writing
#: analysis.nc import: over a second, most of it xarray asking whether dask is installed (it
#: imports dask.array, and dask the distributed scheduler where installed, to know).
OUTPUT_MODULES = ("drumpiv.fit", "xarray", "h5netcdf", "dask.array",
                  "distributed")


def _preload_output_modules() -> None:
    """Import :data:`OUTPUT_MODULES` on a thread while the workers measure (once).

    With workers, this process mostly waits for their results during the pass; the imports
    the outputs need then cost no wall time instead of a second at the end. Started earlier,
    the thread's imports held the GIL against the drum detection (measured: 1.0 -> 2-3 s).
    """
    import importlib
    import sys

    if all(name in sys.modules for name in OUTPUT_MODULES):
        return

    def _load():
        for name in OUTPUT_MODULES:
            try:
                importlib.import_module(name)
            except ImportError:
                pass

    threading.Thread(target=_load, name="drumpiv-preload", daemon=True).start()


def _stage_timings(runs) -> dict:
    """Seconds per stage over the videos (:data:`drumpiv.timing.STAGE_DOC` says what each is).

    ``transfer_s`` is what the pass lost to moving work and results between processes and to
    idle workers: the workers' wall time available (``jobs`` x the pass) minus what their chunks
    took.
    """
    keys = ("open_s", "drum_s", "sampling_s", "pass_s", "decode_s", "repeat_check_s",
            "surface_s", "strip_s", "correlation_s", "validation_s", "accumulate_s")
    out = {k: float(sum(r.timings.get(k, 0.0) for r in runs)) for k in keys}
    out["transfer_s"] = float(sum(max(0.0, r.timings.get("workers", 1) * r.timings["pass_s"]
                                      - r.timings.get("chunk_s", 0.0)) for r in runs
                                  if "pass_s" in r.timings))
    return out


def run_warnings(res: AnalyzeResult) -> list[dict]:
    """Every warning of every video, each ``{"code", "message", "video"}``, in video order."""
    return [{**w, "video": r.path} for r in res.condition.runs for w in r.warnings]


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
    return {k: v for k, v in e.items() if k not in ("bands", "field")}


def _surface_table(cond: ConditionResult) -> pd.DataFrame:
    parts = []
    for i, r in enumerate(cond.runs):
        cols = ["frame", "time_s", "theta_deg", "H_m", "ok"]
        cols += [c for c in ("theta_sigma_deg", "H_sigma_m") if c in r.surface]
        s = r.surface[cols].copy()
        if len(cond.runs) > 1:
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
    from drumpiv.model import drum_velocity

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
    from drumpiv.full_field import add_mean_fields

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
    from drumpiv.figures import plan as plots
    from drumpiv.io import atomic_path, to_jsonable, write_csv, write_json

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
    with atomic_path(out / "analysis.nc") as tmp:
        ds.to_netcdf(tmp, engine="h5netcdf", encoding=_netcdf_encoding(ds))
    written["analysis.nc"] = out / "analysis.nc"
    t0 = time.perf_counter()
    t_tables = t0 - t_start
    if drawing is not None:
        written.update({name: fut.result() for name, fut in drawing.items()})
    elif figures:
        from drumpiv.figures.analysis import analysis_figures

        written.update(analysis_figures(res, out / "figures"))
    t_fig = time.perf_counter() - t0  # beyond the tables' time when the workers drew them
    from drumpiv.full_field import summary as full_field_summary
    from drumpiv.full_field import write_full_field_outputs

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
    run = {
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
        "timings": {**res.timings, "outputs_s": t_tables, "figures_s": t_fig},
        "full_field": full_field_summary([r.full_field for r in cond.runs]),
        "mode": res.settings.mode,
        "ensemble": [_ensemble_summary(r) for r in cond.runs] if res.settings.mode == "ensemble"
        else None,
        "warnings": run_warnings(res),
        "outputs": names,
    }
    # fit.json last but one, run.json last: their presence means the run completed.
    written["fit.json"] = write_json(out / "fit.json", _fit_json(res))
    written["run.json"] = write_json(out / "run.json", run)
    log.info("wrote %d files in %s", len(written), out)
    return written
