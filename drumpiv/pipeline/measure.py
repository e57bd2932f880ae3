"""Step 2 of ``analyze``: one streaming pass over one video.

Takes an open frame source, the settings and the drum; gives a :class:`VideoResult` (the
per-frame surface table, the profile accumulator, the warnings with their codes, the frames
used and skipped, timings per stage). :func:`measure_video` samples surfaces across the video
(:mod:`drumpiv.pipeline.locate`), runs the pass of :mod:`drumpiv.pipeline._pairs` or
:mod:`drumpiv.pipeline._ensemble` on the pool, classifies the regime from the per-frame angle
and turns what the frames said into warnings (:func:`surface_warnings`: too few surfaces, a
curved surface).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from drumpiv.errors import InputError
from drumpiv.pipeline._damage import _corrupt_frames_warnings, _still_reference
from drumpiv.pipeline._ensemble import _ensemble_finish, _ensemble_passes
from drumpiv.pipeline._excluded import _read_excluded
from drumpiv.pipeline._output_imports import _preload_output_modules
from drumpiv.pipeline._pairs import _ChunkResult, _ChunkTask
from drumpiv.pipeline.locate import (
    DrumLocation,
    _omega_frames,
    _rotation_sense,
    _sample_indices,
    _sample_surfaces,
    glare_warning,
    locate_drum,
)
from drumpiv.pipeline.pool import (
    FFT_MODULES,
    _n_jobs,
    _run_pass,
    chunk_pairs,
    import_on_workers,
    release_freed_memory,
)
from drumpiv.pipeline.settings import AnalyzeSettings

if TYPE_CHECKING:  # only annotations here: pandas is imported where a table is made
    import pandas as pd

__all__ = [
    "VideoResult",
    "measure_video",
]

#: A rolling surface is visible in every frame; below this fraction of frames with one, the
#: detector struggles with the footage (contrast, light, grains in the way) and the frames it
#: kept may be a biased subset of the flow (the calm moments): a warning, not a refusal (the
#: regime check refuses below 50 %).
FEW_SURFACES_FRACTION = 0.9
#: |H_sigma - H_chord| beyond this many grain diameters (mean over the frames): the surface is
#: curved enough at Sigma for the chord's height to mislead, so z/H uses the local one.
CURVED_SURFACE_D = 0.5
#: Median roughness of the interface (its scatter about a smooth curve, ``roughness_px``) over
#: the ok frames beyond this many grain diameters: the interface has holes a grain deep where
#: top grains are not told from the back, and they tilt the chord. Measured with the plain
#: detector on 12 frames: a bed of touching grains shows 0.12 d (lab-camera ``clean``, and the
#: back-lit random scene 023), random scene 017 (its darkest grains 0.13 above a grey back,
#: H.264 at 0.6 Mbit/s, noise) 0.53 d median (0.73 d at the 90th percentile) with theta
#: +0.31 deg: the missing grains of the top row on its downhill half put the points there
#: 0.5-1 d lower. Not judged on a surface found curved (``surface_curved``): the steps of the
#: rows round a curve are roughness too (lab-camera curved-2: 0.34 d).
ROUGH_SURFACE_D = 0.3
#: A frame whose interface stands above its chord line, left out of the fit, over at least
#: this many grain diameters (``above_px``: the raised end of a curve within a grain row) ...
RAISED_END_D = 0.5
#: ... in more than this fraction of the ok frames: the chord is a curve's, and the robust
#: line (which follows the middle) tilts from the least-squares chord by the curve's S. Random
#: scene 023: 7 of 12 frames (theta -1.2 deg), 020: 5 of 12 (+1.3 deg); the lab-camera clean,
#: light_gradient-2, colour-2, motion_blur-2, roll-2, rim_ribs-2, vfr-2 and curved-2 cases
#: and random scenes 007, 008, 010, 014, 016, 017, 021, 022: 0 of 12 (curved-2: 1).
RAISED_END_FRACTION = 0.25


def surface_warnings(surface: pd.DataFrame, d_m: float,
                     m_per_px: float | None = None) -> list[dict]:
    """Warnings about the free surface of one video, each ``{"code", "message"}``.

    ``few_surfaces`` when fewer than :data:`FEW_SURFACES_FRACTION` of the frames had an ok
    surface; ``surface_curved`` when the local height at Sigma differs from the chord's by
    more than :data:`CURVED_SURFACE_D` grain diameters on average, or when more than
    :data:`RAISED_END_FRACTION` of the frames show the bed above the chord line over
    :data:`RAISED_END_D` grain diameters (``above_px``); ``surface_rough`` when the interface's
    median roughness exceeds :data:`ROUGH_SURFACE_D` grain diameters on a surface not found
    curved. The last two tests need ``m_per_px``, the scale of the ``_px`` columns.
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
    curved = any(w["code"] == "surface_curved" for w in out)
    if m_per_px is not None and "above_px" in surface and ok.any() and not curved:
        from drumpiv.surface.detect import ABOVE_LINE_D

        above = surface["above_px"].to_numpy(float)[ok] * m_per_px
        raised = float(np.mean(np.nan_to_num(above) >= RAISED_END_D * d_m))
        if raised > RAISED_END_FRACTION:
            out.append(
                {
                    "code": "surface_curved",
                    "message": f"the surface is curved: in {raised:.0%} of the frames the bed "
                    f"stands more than {ABOVE_LINE_D} d above the chord line over at least "
                    f"{RAISED_END_D} d of its length (a raised end of an S or a bow within a "
                    "grain row); the line follows the middle of the surface, and theta may "
                    "differ from the least-squares chord by a degree",
                }
            )
    # on a curved surface the rows' steps round the curve are roughness too (lab-camera
    # curved-2: 0.34 d): the holes are judged on surfaces not found curved
    curved = any(w["code"] == "surface_curved" for w in out)
    if m_per_px is not None and "roughness_px" in surface and ok.any() and not curved:
        rough = surface["roughness_px"].to_numpy(float)[ok] * m_per_px
        rough = rough[np.isfinite(rough)]
        if len(rough) and float(np.median(rough)) > ROUGH_SURFACE_D * d_m:
            m = float(np.median(rough)) / d_m
            out.append(
                {
                    "code": "surface_rough",
                    "message": f"the surface is rough: the interface scatters by {m:.2f} d "
                    "about a smooth curve (median over the frames; touching grains give about "
                    f"0.1 d, the bar is {ROUGH_SURFACE_D} d): grains of the top are lost "
                    "against the back (grains barely brighter than it, compression, noise) "
                    "and the holes they leave can tilt theta by tenths of a degree; more "
                    "light on the grains, a darker back or a higher bitrate help",
                }
            )
    return out


def regime_warnings(regime, surface_warns: list[dict]) -> list[dict]:
    """``surface_warns`` with what the regime check saw in the surface series added.

    ``surface_jumps`` when ``theta`` changed between frames faster than grains can move
    (:func:`drumpiv.surface.regime.surface_jumps`: the detector stepped between lines, and
    the frames on the wrong one move theta's mean); ``surface_curved`` when the surface's
    curvature is that of an S-shaped or cascading rolling flow (the regime's ``curved``) and
    the surface tests did not flag it already. Returns a new list.
    """
    out = list(surface_warns)
    n_j = int(getattr(regime, "n_jumps", 0) or 0)
    if n_j:
        out.append({
            "code": "surface_jumps",
            "message": f"theta changes between consecutive frames {n_j} times by more than "
            f"grains can move in a frame (up to {regime.jump_max_deg:.1f} deg; the chord's "
            "end would outrun a grain falling freely): the detector stepped from one line to "
            "another (glare, marks or grains that hardly move at the surface), and the frames "
            "on the wrong one move theta's mean; they are kept (surface.csv), theta is not "
            "known better than the steps",
        })
    if getattr(regime, "curved", False) and not any(w["code"] == "surface_curved" for w in out):
        out.append({
            "code": "surface_curved",
            "message": f"the surface is curved: median |curvature| R = {regime.curvature_R:.2f} "
            f"at a Froude number {regime.froude:.2g}, an S-shaped or cascading rolling surface "
            "(grains are not thrown at such speeds); theta is the chord's",
        })
    return out


def theta_outlier_warning(outliers, gate, n_frames: int) -> list[dict]:
    """The ``surface_outliers`` warning: frames whose surface angle left the video's gate
    (:class:`~drumpiv.surface.series.ThetaGate`) and were set aside, or none."""
    if not outliers or gate is None:
        return []
    th = np.array([t for _, t in outliers])
    worst = float(th[np.argmax(np.abs(th - gate.theta_ref_deg))])
    return [{
        "code": "surface_outliers",
        "message": f"{len(outliers)} of {n_frames} frames have a surface more than "
        f"{gate.tol_deg:.1f} deg from the sampled frames' median {gate.theta_ref_deg:.2f} deg "
        f"(the worst {worst:.1f} deg) and were set aside as frames without one: glare, a "
        "reflection or a mark at the surface misleads the detector there (surface.csv: "
        "ok = false; run.json: theta_gate lists them)",
    }]


@dataclass
class VideoResult:
    """What one video gives: its profile, its surface series, its regime and its numbers."""

    path: str
    fps: float
    shape: tuple[int, int]
    drum: DrumLocation
    rotation: str
    rotation_source: str
    profile: object  # drumpiv.piv.profile.Profile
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
    # --mode ensemble: the passes and the fine bands (drumpiv.piv.ensemble.EnsembleField.per_z)
    ensemble: dict | None = None
    sha256: str = ""
    # What the video could not show well, each {"code": short_name, "message": why}; listed in
    # run.json and the summary (a number the camera could not support is never silent).
    warnings: list = field(default_factory=list)
    full_field: object = None  # drumpiv.piv.full_field.FullFieldResult with --full-field
    # the frames as read: source kind, timestamps, colour-to-grey weights (run.json "inputs")
    frames_info: dict = field(default_factory=dict)
    # Omega measured on the deep bed (drumpiv.piv.drum_speed.DrumSpeed, or None), the grain
    # diameter estimated when none was given (drumpiv.surface.grain_size.GrainSize, or None),
    # and the values this video's pass used
    drum_speed: object = None
    grain_size: object = None
    omega_rad_s: float = float("nan")
    grain_diameter_m: float = float("nan")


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
    from drumpiv.camera.video import open_frames
    from drumpiv.piv.profile import ProfileAccumulator
    from drumpiv.surface.regime import classify_regime
    from drumpiv.surface.series import series_frame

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
    omega_at = _omega_frames(source, settings)  # Omega's frames: decoded once, here
    kept = {"wanted": set(sample_at) | set(omega_at)}
    loc = locate_drum(source, settings, keep=kept)  # one forward sweep: see mean_image
    release_freed_memory()  # the rim search's images (~150 MB at 1080p) before the ring's
    t_drum = time.perf_counter()
    drum = loc.drum
    decoded = [kept[i] for i in sample_at if i in kept]
    settings, grain = _resolve_grain(source, drum, settings, sample_at, decoded)
    detector, glare = _sample_surfaces(source, drum, settings, sample_at,
                                       frames=decoded if len(decoded) == len(sample_at) else None,
                                       executor=executor)
    samples = detector.lines
    if executor is not None and _uses_circular_fft(settings, drum):
        # the workers import OpenPIV's correlation now, while this process goes on
        import_on_workers(executor, FFT_MODULES, _n_jobs(settings.jobs))
    static = _static_light(source, drum, settings, sample_at, decoded, glare)
    still_ref = _still_reference(source, sample_at, decoded,
                                 (settings.grain_diameter_m or 0.0) * drum.px_per_m)
    omega_frames = {i: kept[i] for i in omega_at if i in kept}
    del decoded, kept
    release_freed_memory()
    t_sample = time.perf_counter()
    if not any(s.ok for s in samples):
        from drumpiv.surface.detect import why_no_surface

        raise InputError(
            f"{path}: no free surface found in any of {len(samples)} frames sampled across the "
            f"video (the drum is in place, {_where(loc.source)}: centre "
            f"{drum.center_px[0]:.0f}, {drum.center_px[1]:.0f} px, radius "
            f"{drum.radius_px:.0f} px). Why: "
            + why_no_surface(samples, grain_px=settings.grain_diameter_m * drum.px_per_m)
            + _motion_words(detector)
        )
    rotation, rotation_source = _rotation_sense(source, samples, settings, loc.rotation)
    given_omega = settings.omega_rad_s
    settings, speed, t_omega = _resolve_omega(source, drum, settings, samples, rotation,
                                              omega_frames)
    del omega_frames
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
    from drumpiv.surface.series import theta_gate

    gate = theta_gate(samples)
    ff_task = None
    if settings.full_field_every:
        from drumpiv.piv.full_field import FullFieldTask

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
                still_ref=still_ref,
                background=detector.background,
                refinements=detector.refinements,
                reference_theta_rad=detector.reference_theta_rad,
                theta_gate=gate,
                static_light=static,
            )
        )
    results: list[_ChunkResult] = []
    done = 0

    def _collect(res):
        nonlocal done
        results.append(res)
        done += res.n_pairs + res.n_pairs_skipped + res.n_pairs_duplicate + res.n_pairs_corrupt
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
    corrupt_warnings, corrupt_info = _corrupt_frames_warnings(path, source, results, n_frames)
    frame_warnings, n_excluded = _frame_warnings(source, results, acc, settings)
    frame_warnings = corrupt_warnings + frame_warnings
    outliers = sorted(o for r in results for o in r.theta_outliers)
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
        H_m=surface["H_m"].to_numpy(),
    )
    sample = next((r for r in results if r.sample_frame is not None), None)
    if ensemble is None:
        profile = acc.result()
    else:
        from drumpiv.piv.ensemble import to_profile

        profile = to_profile(ensemble.pop("field"), z_edges)
    full = None
    if ff_task is not None:
        from drumpiv.piv.full_field import merge_parts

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
            "omega_s": t_omega,
            "pass_s": pass_s,
            **ring_info,
            **{k: sum(r.stage_s.get(k, 0.0) for r in results)
               for k in sorted({k for r in results for k in r.stage_s})},
            "chunk_s": sum(r.seconds for r in results),
            "n_chunks": len(results),
            "workers": jobs if parallel else 1,
        },
        full_field=full,
        warnings=[dict(w) for w in loc.warnings] + frame_warnings
        + regime_warnings(regime, surface_warnings(surface, d_m, drum.m_per_px))
        + theta_outlier_warning(outliers, gate, len(surface))
        + glare_warning(glare, drum)[0] + list(detector.warnings)
        + _unknowns_warnings(settings, given_omega, speed, grain)
        + list((ensemble or {}).get("warnings", [])),
        frames_info={**_frames_info(source, results, n_excluded), **corrupt_info,
                     "glare": glare_warning(glare, drum)[1],
                     "surface_detector": {"method": detector.method, **detector.numbers},
                     "theta_gate": None if gate is None else {
                         "theta_ref_deg": gate.theta_ref_deg, "tol_deg": gate.tol_deg,
                         "n_samples": gate.n_samples, "n_frames_set_aside": len(outliers),
                         "frames_set_aside": [int(i) for i, _ in outliers]}},
        drum_speed=speed,
        grain_size=grain,
        omega_rad_s=settings.omega_rad_s,
        grain_diameter_m=d_m,
    )


def _uses_circular_fft(settings: AnalyzeSettings, drum) -> bool:
    """Whether this video's pass may correlate with OpenPIV's circular FFT
    (:func:`drumpiv.piv.strip.uses_circular_fft`; the whole-bed field always may)."""
    if settings.full_field_every:
        return True
    from drumpiv.piv.strip import uses_circular_fft

    return uses_circular_fft(settings.piv_settings(), drum, settings.grain_diameter_m)


def _motion_words(detector) -> str:
    """What the detection against the still background found, for the refusal."""
    n = detector.numbers
    if "motion_ok" not in n:
        return ""
    curved = n.get("motion_span_curved_frames", 0)
    head = (f" Against what does not move (the frames' still background) no surface either "
            f"({n['motion_ok']} of {n['n_sampled']} frames"
            + (f": {n['motion_why']}" if n.get("motion_why") else "") + ")")
    if curved:
        from drumpiv.surface.background import SPAN_STRAIGHT_D

        # the measured causes, not a guess at them: random-1070 turns at 5.4 rpm, 11 px a
        # frame, and was told its grains "move too little between frames"
        return (head + "; the envelope of the top grains over the sampled frames is curved in "
                f"{curved} of them (its chord's height and its height at Sigma more than "
                f"{SPAN_STRAIGHT_D} d apart): its chord is not the surface's (random scene 025: "
                "3.4 deg off), so it is not taken. A longer recording, or a back that differs "
                "more from the grains, gives the motion more to go on.")
    return head + (": is the drum turning, and do the sampled frames span at least a second "
                   "of it?")


def _where(source: str) -> str:
    """Where the drum's geometry came from, in words (DrumLocation.source)."""
    if source.startswith("calibration:"):
        return "from " + Path(source.split(":", 1)[1]).name
    return {"detected": "on the video's mean image", "given": "given by hand"}.get(source, source)


def _resolve_grain(source, drum, settings: AnalyzeSettings, sample_at, decoded):
    """The settings with a grain diameter: given, or estimated on the sampled frames (then
    also the estimate, else None)."""
    if settings.grain_diameter_m is not None:
        return settings, None
    from dataclasses import replace

    from drumpiv.pipeline.unknowns import estimate_grain_diameter_of

    frames = decoded if len(decoded) == len(sample_at) and decoded else None
    est = estimate_grain_diameter_of(source, drum, sample_at, frames=frames,
                                     mask=_read_excluded(settings.mask, source.shape))
    return replace(settings, grain_diameter_m=est.d_m), est


def _static_light(source, drum, settings, at: range, decoded: list, glare):
    """The static light subtracted from the pairs (``static_light`` PIV setting), or None.

    From the sampled frames (decoded again only if the rim's sweep did not keep them all);
    the glare already excluded is left out (it is masked, not measured).
    """
    if not settings.piv_settings().static_light:
        return None
    from drumpiv.piv.prefilter import static_light

    frames = decoded if len(decoded) == len(at) else [
        f for _, f in source.iter_range(at.start, at.stop, at.step)]
    if not frames or np.asarray(frames[0]).ndim != 2:
        return None
    h, w = np.asarray(frames[0]).shape
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    X, Y = drum.to_drum(jj, ii)
    interior = np.hypot(X, Y) / drum.m_per_px < 0.98 * drum.radius_px
    if glare is not None:
        interior &= ~glare
    return static_light(frames, interior, (settings.grain_diameter_m or 0.0) * drum.px_per_m)


def _resolve_omega(source, drum, settings: AnalyzeSettings, samples, rotation, frames=None):
    """Omega measured on the deep bed (always), and the settings with a drum speed: the given
    one, or the measured one. Returns ``(settings, speed or None, seconds)``. ``frames``: the
    selection's first frames the mean image decoded (``{index: frame}``), not decoded again."""
    from dataclasses import replace

    from drumpiv.pipeline.unknowns import bed_still_message, measure_omega

    t0 = time.perf_counter()
    speed = measure_omega(source, drum, samples, rotation, settings.grain_diameter_m,
                          frames=frames)
    if settings.omega_rad_s is None:
        if speed is None:
            raise InputError(
                f"{source.path}: the drum speed could not be measured on the deep bed (is it "
                "visible near the wall?); give it (--omega-rpm, omega_rpm in drumpiv.toml or "
                "the manifest)"
            )
        settings = replace(settings, omega_rad_s=speed.omega_rad_s)
    else:
        still = bed_still_message(settings.omega_rad_s, speed,
                                  source=settings.sources.get("omega_rad_s", "the settings"))
        if still is not None:
            raise InputError(f"{source.path}: {still}")
    return settings, speed, time.perf_counter() - t0


def _unknowns_warnings(settings: AnalyzeSettings, given_omega, speed, grain) -> list[dict]:
    """``grain_diameter_estimated`` and the Omega check's warnings of one video."""
    from drumpiv.pipeline.unknowns import grain_warning, omega_warnings

    where = settings.sources.get("omega_rad_s", "the settings")
    out = [grain_warning(grain)] if grain is not None else []
    return out + omega_warnings(given_omega, speed, source=where)


#: Pairs set aside by their motion (a repeated or a dropped frame) are excluded when they are
#: at most this fraction of the measured pairs; more, they are the rule and merged back.
SET_ASIDE_MAX = 0.1


def _set_aside(results, n: int, n_measured: int, attr: str, acc) -> bool:
    """True when the ``n`` pairs set aside (their vectors in each chunk's ``attr``
    accumulator) are few enough to be excluded (:data:`SET_ASIDE_MAX`); otherwise their
    vectors are merged back into ``acc`` (the rule, not a few bad frames) and False."""
    if n and n <= SET_ASIDE_MAX * n_measured:
        return True
    if n:
        for r in results:
            part = getattr(r, attr)
            if part is not None:
                acc.merge(part)
    return False


def _frame_warnings(source, results, acc, settings: AnalyzeSettings) -> tuple[list, int]:
    """Warnings on the frames themselves (timing, repeats, colour) and the pairs excluded.

    Pairs whose lower bed moved ~(gap + 1) / gap times what Omega predicts were kept apart:
    a few of them are frames the camera dropped in a constant-rate file, and stay excluded;
    when they are the rule (over 10 % of the pairs) the fault is more likely Omega itself,
    so they are merged back and the warning says so. Pairs whose lower bed hardly moved
    (under (gap - 1/2) / gap of it: a repeated frame drawn with fresh noise, which the
    bit-level repeat check misses) are kept apart the same way, excluded with
    ``duplicate_frames`` when they are a few (<= 10 %), merged back otherwise (the lower bed's
    motion is then not a frame's fault). Returns ``(warnings, n_excluded)``.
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
    n_still = sum(r.n_pairs_still for r in results)
    still_msg = (f"{n_still} pair(s) of {n_measured} excluded: the bed near the wall hardly "
                 f"moved (under {1 - 0.5 / settings.pair_gap:g}x what the drum speed "
                 "predicts) while the other pairs moved, as when the camera repeated a frame")
    fast_msg = (f"{n_fast} pair(s) of {n_measured} excluded: the bed near the wall moved "
                f"~{(settings.pair_gap + 1) / settings.pair_gap:g}x what the drum speed "
                "predicts, as when the camera dropped a frame in a constant-rate file")
    kept_aside = {}
    for code, n, attr, msg in (("duplicate_frames", n_still, "still_accumulator", still_msg),
                               ("dropped_frames", n_fast, "fast_accumulator", fast_msg)):
        kept_aside[code] = _set_aside(results, n, n_measured, attr, acc)
        if kept_aside[code]:
            excluded += n
            out.append({"code": code, "message": msg})
    if n_fast and not kept_aside["dropped_frames"]:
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
    n_still = sum(r.n_pairs_still for r in results)
    n_measured = sum(r.n_pairs for r in results)
    n_still_excluded = n_still if n_still <= 0.1 * n_measured else 0  # as _frame_warnings
    return {
        "kind": source.kind,
        "timing": {k: v for k, v in source.timing.items()},
        "colour": None if col is None else {k: v for k, v in col.items() if k != "matrix"},
        "n_pairs_duplicate": int(sum(r.n_pairs_duplicate for r in results)),
        "n_pairs_dropped": int(n_excluded - n_still_excluded),
        "n_pairs_still": int(n_still),  # the bed hardly moved: a repeated frame
    }
