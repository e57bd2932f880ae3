"""Step 1 of ``analyze``: where the drum is, and the surfaces sampled before the pass.

Takes the settings and an open frame source; gives a :class:`DrumLocation` (the
:class:`~drumpiv.camera.drum_frame.DrumFrame` from a calibration file, a rim given by hand, or
the rim found on the mean image of the first seconds, :func:`locate_drum`), the surfaces of
frames sampled across the video (rotation sense, glare, the regime check before the pass) and
the automatic glare mask with its warning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.errors import InputError
from drumpiv.pipeline._excluded import _read_excluded, _union_excluded
from drumpiv.pipeline.pool import release_freed_memory
from drumpiv.pipeline.settings import AnalyzeSettings

__all__ = [
    "locate_drum",
]



@dataclass(frozen=True)
class DrumLocation:
    """Where the drum is in the image, and where that came from."""

    drum: DrumFrame
    source: str  # "calibration:<file>" or "detected"
    nominal_radius_m: float  # half the drum diameter the user or the calibration gave
    rotation: str | None = None  # from the calibration, when it says
    warnings: tuple = ()  # {"code", "message"} dicts: level_unknown, rim_ellipse, rim_uncertain,
    # level_line_lens
    # the detected rim's arc and jackknife 1-sigmas (rim_arc_deg, center_jackknife_px,
    # radius_jackknife_px; drumpiv.pipeline.calibrate.rim_uncertainty), or None
    rim_uncertainty: dict | None = None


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
    the mean image are decoded on ``threads`` threads (1, as ``analyze`` does: one forward
    sweep, see :func:`~drumpiv.camera.video.mean_image`); ``keep`` is passed to
    :func:`drumpiv.camera.video.mean_image` (frames wanted later, kept when it decodes them).
    """
    from dataclasses import replace

    from drumpiv.camera import calibration as calib
    from drumpiv.camera.rim import detect_drum, find_rim, rim_uncertain_warning, wall_behind_ribs
    from drumpiv.camera.video import mean_image
    from drumpiv.pipeline.calibrate import rim_uncertainty

    roll = settings.roll_deg
    lens_warnings = []
    uncertainty = None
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
        if roll is None:
            roll = cal.roll_deg
            lens = calib.lens_warning(cal)  # the calibration's roll line, read without the lens
            lens_warnings = [] if lens is None else [lens]
        uncertainty = cal.rim_uncertainty
    elif settings.center_px is not None:
        rim = calib.given_rim(settings.center_px, settings.radius_px, source.shape)
        mpp = settings.drum_diameter_m / (2 * rim.radius_px)
        drum = DrumFrame(rim.center_px, rim.radius_px, mpp)
        rot, where, nominal = None, "given", 0.5 * settings.drum_diameter_m
    else:
        ext = {}
        img = mean_image(source, max_span_s=mean_span_s(settings), threads=threads, keep=keep,
                         extremes=ext)
        release_freed_memory()  # the decoder threads' buffers, before the rim search's
        if settings.mask:  # glare edges under the mask must not pass for the rim
            from drumpiv.camera.mask import fill_excluded, read_mask

            excl = read_mask(settings.mask, img.shape)
            img = fill_excluded(img, excl)
            ext = {k: fill_excluded(v, excl) for k, v in ext.items()}
        fit = find_rim(img)
        uncertainty = rim_uncertainty(fit)
        drum = detect_drum(img, drum_diameter_m=settings.drum_diameter_m, fit=fit)
        drum, _ = wall_behind_ribs(drum, img, ext, drum_diameter_m=settings.drum_diameter_m)
        del ext
        calib.check_ellipse(drum.axis_ratio, settings.max_ellipse, str(source.path))
        rot, where, nominal = None, "detected", 0.5 * settings.drum_diameter_m
    warnings = list(lens_warnings)
    if uncertainty is not None and (w := rim_uncertain_warning(
            drum.radius_px, uncertainty["center_jackknife_px"],
            uncertainty["radius_jackknife_px"], uncertainty["rim_arc_deg"])) is not None:
        warnings.append(w)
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
    return DrumLocation(drum, where, nominal, rot, tuple(warnings), uncertainty)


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
    if settings.omega_rad_s is None or settings.grain_diameter_m is None:
        return hi  # not known yet (measured after the rim is found): the longest span
    speed = settings.omega_rad_s * 0.5 * (settings.drum_diameter_m or 0.0)
    if not speed > 0:
        return hi
    return float(np.clip(MEAN_TRAVEL_D * settings.grain_diameter_m / speed, lo, hi))


def _sample_indices(source, settings: AnalyzeSettings, n_samples: int = 25,
                    min_step: int = 4) -> range:
    """The frames sampled before the pass: ``n_samples`` near the start, ``>= min_step`` apart.

    When the rim is found from the video they are frames the mean image decodes anyway
    (:func:`drumpiv.camera.video.mean_image_frames`), so they are not decoded twice; otherwise every
    ``min_step``-th frame from the start.
    """
    sel = source.frame_indices
    if rim_from_video(settings):
        from drumpiv.camera.video import mean_image_frames

        picked = mean_image_frames(source, max_span_s=mean_span_s(settings))
        k = max(1, math.ceil(min_step / max(picked.step, 1)))
        return picked[::k][:n_samples]
    return sel[: n_samples * min_step : min_step]


def _omega_frames(source, settings: AnalyzeSettings) -> range:
    """The frames of the mean image that the measurement of Omega reads too, to be kept when
    the mean image decodes them (:func:`drumpiv.pipeline.drum_speed.frames_to_keep`); none
    when the rim is not found on the video (no mean image)."""
    if not rim_from_video(settings):
        return range(0)
    from drumpiv.camera.video import mean_image_frames
    from drumpiv.pipeline.drum_speed import frames_to_keep

    return frames_to_keep(source, mean_image_frames(source, max_span_s=mean_span_s(settings)),
                          omega_rad_s=settings.omega_rad_s)


def _sample_surfaces(source, drum: DrumFrame, settings: AnalyzeSettings, at: range, *,
                     frames=None, executor=None):
    """The free surface on the frames ``at`` near the start of the selection (before the main
    pass), the detector the video is measured with, and the fixed glare those frames show
    (:func:`drumpiv.surface.glare.static_glare`, or None).

    ``frames``: those frames already decoded (by the mean image); otherwise they are decoded
    in one forward sweep (seeking a compressed video costs a decode from the previous key
    frame, ~50 ms at 720p; a skipped frame about 1 ms). The glare is excluded as the user's
    ``--mask`` is, from these surfaces and from the main pass. Each frame's surface is found
    by brightness and against the frames' still background
    (:mod:`drumpiv.surface.background`); :func:`drumpiv.surface.choice.choose_detector`
    picks the method. With an ``executor`` the surfaces are found on its workers. Returns
    ``(choice, glare)``: ``choice.lines`` are the sampled surfaces by the chosen method.
    """
    from drumpiv.surface.choice import choose_detector
    from drumpiv.surface.detect import why_no_surface

    if frames is None:
        frames = [frame for _, frame in source.iter_range(at.start, at.stop, at.step)]
    glare = _glare_mask(frames, drum, settings)
    excluded = _union_excluded(_read_excluded(settings.mask, source.shape), glare)
    d_m = settings.grain_diameter_m
    if executor is None:
        surfaces = _surfaces_of(frames, drum, d_m, excluded)
        background, moving, kept, ref = _moving_surfaces_of(frames, drum, d_m, excluded)
    else:  # the surface detector's compiled kernels stay out of this process (~120 MB)
        half = (len(frames) + 1) // 2
        parts = [executor.submit(_surfaces_of, part, drum, d_m, excluded)
                 for part in (frames[:half], frames[half:]) if part]
        moving_part = executor.submit(_moving_surfaces_of, frames, drum, d_m, excluded)
        surfaces = [srf for f in parts for srf in f.result()]
        background, moving, kept, ref = moving_part.result()
    why = ""
    if not any(s.ok for s in surfaces):
        why = why_no_surface(surfaces, grain_px=d_m * drum.px_per_m, hint=False)
    return choose_detector(surfaces, moving, background, why_bright=why, kept=kept,
                           reference_theta_rad=ref), glare


def _surfaces_of(frames, drum: DrumFrame, d_m: float, excluded) -> list:
    """The free surface of each frame by brightness (a task for a worker)."""
    from drumpiv.surface.detect import detect_surface

    return [detect_surface(f, drum, grain_diameter_m=d_m, mask=excluded) for f in frames]


def _moving_surfaces_of(frames, drum: DrumFrame, d_m: float, excluded):
    """The frames' still background, each frame's surface against it, which refinement each
    kept and the median angle by what moves alone the refinements are checked against (a
    task for a worker); ``(None, None, (), None)`` when too few frames make a background."""
    from drumpiv.surface.background import (
        median_alone_theta_rad,
        moving_surface_and_refinement,
        still_background,
    )

    background = still_background(frames, drum, grain_diameter_m=d_m, mask=excluded)
    if background is None:
        return None, None, (), None
    ref = median_alone_theta_rad(frames, drum, background, grain_diameter_m=d_m, mask=excluded)
    found = [moving_surface_and_refinement(f, drum, background, grain_diameter_m=d_m,
                                           mask=excluded, reference_theta_rad=ref)
             for f in frames]
    return background, [line for line, _ in found], tuple(which for _, which in found), ref


def _glare_mask(frames, drum: DrumFrame, settings: AnalyzeSettings):
    """Fixed, still, bright regions on the glass in the sampled frames (None if there are none)."""
    from drumpiv.surface.glare import static_glare

    if not frames or np.asarray(frames[0]).ndim != 2:
        return None
    return static_glare(frames, drum, settings.grain_diameter_m * drum.px_per_m)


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
