"""``drumpiv calibrate``: a calibration found on a video (rim, scale, roll, rotation sense).

Takes a video, the drum's inner diameter and, optionally, a roll (given, or a level or plumb
line), a rim by hand and a mask; gives a :class:`CalibrationRun`: the
:class:`~drumpiv.camera.calibration.Calibration` record to write, the rim fit and what to draw
on the overlay. It lives in the pipeline (not in ``camera/``) because the rotation sense is read
from the tilt of the free surface (:mod:`drumpiv.surface`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

from drumpiv.camera.calibration import (
    MAX_ELLIPSE,
    MAX_LENS_K,
    Calibration,
    check_ellipse,
    given_rim,
    roll_from_line,
    roll_through_ellipse,
)
from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.errors import InputError

__all__ = [
    "CalibrationRun",
    "calibrate_video",
    "calibration_warnings",
]

@dataclass(frozen=True)
class CalibrationRun:
    """What :func:`calibrate_video` found: the calibration and the evidence behind it."""

    calibration: Calibration
    rim: object  # drumpiv.camera.rim.RimFit
    surface: object  # pandas.DataFrame from drumpiv.surface.series.surface_series
    sample_frame: object  # a frame for the overlay
    sample_line: object  # its SurfaceLine
    rotation_found: str | None  # from the tilt (None if no surface was found)
    excluded: object = None  # the user's mask (bool image, True = excluded), or None


def _behind_ribs(rim, img, ext, drum_diameter_m):
    """``rim`` moved to the wall behind ribs that turn with the drum, when it has any
    (:func:`drumpiv.camera.rim.wall_behind_ribs`)."""
    from dataclasses import replace

    from drumpiv.camera.rim import wall_behind_ribs

    base = DrumFrame(rim.center_px, rim.radius_px, drum_diameter_m / (2 * rim.radius_px),
                     axis_ratio=rim.axis_ratio, ellipse_angle_deg=rim.ellipse_angle_deg)
    behind, found = wall_behind_ribs(base, img, ext, drum_diameter_m=drum_diameter_m)
    if not found:
        return rim
    return replace(rim, center_px=behind.center_px, radius_px=behind.radius_px,
                   axis_ratio=behind.axis_ratio, ellipse_angle_deg=behind.ellipse_angle_deg)


def rim_uncertainty(rim) -> dict:
    """The rim's arc and jackknife 1-sigmas (:class:`~drumpiv.camera.rim.RimFit`), as the
    calibration and ``run.json`` keep them (infinite ones, too few sections left out, None)."""
    def finite(v):
        return float(v) if math.isfinite(v) else None

    return {"rim_arc_deg": finite(rim.arc_deg),
            "center_jackknife_px": finite(rim.center_jackknife_px),
            "radius_jackknife_px": finite(rim.radius_jackknife_px)}


def calibrate_video(
    path: str | os.PathLike,
    *,
    drum_diameter_m: float,
    fps: float | None = None,
    rotation: str = "auto",
    start_s: float = 0.0,
    duration_s: float | None = None,
    n_frames: int = 100,
    grain_diameter_m: float | None = None,
    allow_truncated: bool = False,
    center_px: tuple[float, float] | None = None,
    radius_px: float | None = None,
    roll_deg: float | None = None,
    roll_source: str | None = None,
    max_ellipse: float = MAX_ELLIPSE,
    mask: str | os.PathLike | None = None,
    roll_line_px: tuple[float, float, float, float] | None = None,
    lens_k: float | None = None,
) -> CalibrationRun:
    """Calibrate a camera set-up from one of its videos (what ``drumpiv calibrate`` runs).

    The rim is found on the mean of ``n_frames`` frames (:func:`drumpiv.camera.video.mean_image`,
    :func:`drumpiv.camera.rim.find_rim`); the free surface is measured on up to 50 of them, which
    gives the rotation sense (unless forced) and the mean angle.

    Parameters
    ----------
    path : path-like
        Video file or image folder.
    drum_diameter_m : float
        Inner drum diameter (0.28 m for the paper's drum).
    fps : float, optional
        Overrides the video's frame rate (required for image folders).
    rotation : {"auto", "cw", "ccw"}
        Force the rotation sense; ``"auto"`` reads it from the surface tilt.
    start_s, duration_s, n_frames, allow_truncated
        Frame selection (see :func:`drumpiv.camera.video.open_frames`).
    grain_diameter_m : float, optional
        Grain size for the surface detection.
    center_px, radius_px : optional
        The rim given by hand (both or neither): no detection (``geometry_source = "given"``).
    roll_deg, roll_source : optional
        Camera roll (degrees, > 0: horizon turned CCW on screen) and how it was obtained
        (``"given"``, ``"level-line"``, ``"plumb-line"``); None: unknown (a level camera assumed).
        A roll read from a line is the line's angle on screen: on a rim ellipse it is turned
        back through the ellipse's squeeze
        (:func:`~drumpiv.camera.calibration.roll_through_ellipse`) before it is used and
        recorded; a given roll is used as it is.
    roll_line_px : (x1, y1, x2, y2), optional
        The level or plumb line ``roll_deg`` was read from (``roll_source`` says which):
        recorded, and read again through the lens when ``lens_k`` is given.
    lens_k : float, optional
        The lens's radial coefficient (:func:`~drumpiv.camera.calibration.undistort_points`:
        the pixel at ``rho`` shows the ideal image at ``rho (1 + lens_k rho^2)``, ``rho`` over
        the half diagonal; > 0 barrel). The roll line is read where a distortion-free camera
        would show it: a line in a corner is turned by the lens by ``2 k x y / r_n^2`` rad
        (random scene 004, 0.71 % barrel: +0.26 deg of roll and theta). Recorded.
    max_ellipse : float
        Largest ``1 - axis_ratio`` of a detected rim accepted (default 3 %).
    mask : path-like, optional
        PNG of the frames' size, non-zero = excluded (:mod:`drumpiv.camera.mask`): painted over on
        the
        mean image before the rim search, and left out by the surface detector.

    Returns
    -------
    CalibrationRun

    Raises
    ------
    InputError
        Unreadable video, no drum found, bad parameters.
    """
    from drumpiv.camera.rim import find_rim
    from drumpiv.camera.video import mean_image, open_frames
    from drumpiv.surface.detect import detect_surface
    from drumpiv.surface.series import rotation_sense, surface_series

    if not (math.isfinite(drum_diameter_m) and drum_diameter_m > 0):
        raise InputError(f"--drum-diameter must be a positive length in m, got {drum_diameter_m}")
    if rotation not in ("auto", "cw", "ccw"):
        raise InputError(f"--rotation must be auto, cw or ccw, got {rotation!r}")
    src = open_frames(
        path, fps=fps, start_s=start_s, duration_s=duration_s, allow_truncated=allow_truncated
    )
    excluded = None
    if (center_px is None) != (radius_px is None):
        raise InputError("give both --center-px X,Y and --radius-px R, or neither")
    if mask is not None:
        from drumpiv.camera.mask import read_mask

        excluded = read_mask(mask, src.shape)
    if center_px is not None:
        rim = given_rim(center_px, radius_px, src.shape)
        geometry_source = "given"
    else:
        ext = {}
        img = mean_image(src, n_frames=n_frames, extremes=ext)
        if excluded is not None:
            from drumpiv.camera.mask import fill_excluded

            img = fill_excluded(img, excluded)  # a glare edge must not pass for the rim
            ext = {k: fill_excluded(v, excluded) for k, v in ext.items()}
        try:
            rim = find_rim(img)
        except InputError as exc:
            raise InputError(f"{src.path}: {exc}") from None
        rim = _behind_ribs(rim, img, ext, drum_diameter_m)
        check_ellipse(rim.axis_ratio, max_ellipse, str(src.path))
        geometry_source = "detected"
    line_kind = {"level-line": "level", "plumb-line": "plumb"}.get(roll_source)
    if lens_k is not None and not abs(lens_k) <= MAX_LENS_K:
        raise InputError(f"--lens-k must be within +-{MAX_LENS_K}, got {lens_k:g}")
    if roll_line_px is not None and line_kind is not None:
        # taken back through the lens (when known) before its angle is read
        roll_deg = roll_from_line(roll_line_px, line_kind, (src.shape[1], src.shape[0]), lens_k)
    if roll_deg is not None and roll_source in ("level-line", "plumb-line"):
        # the line is seen through the rim's squeeze: the roll that puts it there on screen
        roll_deg = roll_through_ellipse(roll_deg, rim.axis_ratio, rim.ellipse_angle_deg,
                                        "level" if roll_source == "level-line" else "plumb")
    drum = DrumFrame(
        rim.center_px,
        rim.radius_px,
        drum_diameter_m / (2 * rim.radius_px),
        roll_deg=0.0 if roll_deg is None else float(roll_deg),
        axis_ratio=rim.axis_ratio,
        ellipse_angle_deg=rim.ellipse_angle_deg,
    )
    sel = src.frame_indices
    picked = sel[:: max(1, len(sel) // 50)][:50]
    series = surface_series(
        src, drum, frames=picked, grain_diameter_m=grain_diameter_m, mask=excluded
    )
    found = None
    if series["ok"].any():
        try:
            found = rotation_sense(series)
        except InputError:
            found = None
    final = rotation if rotation != "auto" else (found or "auto")
    ok = series[series["ok"]]
    theta = float(ok["theta_deg"].mean()) if len(ok) else None
    sample_index = int(ok["frame"].iloc[len(ok) // 2]) if len(ok) else int(picked[0])
    sample = src.read(sample_index)
    line = detect_surface(sample, drum, grain_diameter_m=grain_diameter_m, mask=excluded)
    cal = Calibration(
        center_px=rim.center_px,
        radius_px=rim.radius_px,
        m_per_px=drum.m_per_px,
        drum_diameter_m=float(drum_diameter_m),
        fps=src.fps,
        image_size=(src.shape[1], src.shape[0]),
        rotation=final,
        source=src.path.name,
        theta_deg=theta,
        roll_deg=None if roll_deg is None else float(roll_deg),
        roll_source=None if roll_deg is None else (roll_source or "given"),
        axis_ratio=float(rim.axis_ratio),
        ellipse_angle_deg=float(rim.ellipse_angle_deg),
        geometry_source=geometry_source,
        roll_line_px=None if roll_line_px is None or line_kind is None else tuple(
            float(v) for v in roll_line_px),
        lens_k=None if lens_k is None else float(lens_k),
        **(rim_uncertainty(rim) if geometry_source == "detected" else {}),
    )
    return CalibrationRun(cal, rim, series, sample, line, found, excluded)


def calibration_warnings(cal) -> list[dict]:
    """The warnings a calibration carries, with their codes (what ``calibrate`` prints).

    ``cal`` (a :class:`~drumpiv.camera.calibration.Calibration`) holds the roll line and the
    lens coefficient when given: a line off the image's middle row and column read without
    the coefficient is warned ``level_line_lens``
    (:func:`~drumpiv.camera.calibration.lens_warning`); ``analyze`` repeats it.
    """
    from drumpiv.camera.calibration import LEVEL_UNKNOWN, WARN_ELLIPSE, lens_warning
    from drumpiv.camera.rim import rim_uncertain_warning

    out = []
    if cal.geometry_source != "given" and 1 - cal.axis_ratio > WARN_ELLIPSE:
        out.append({"code": "rim_ellipse", "message": f"rim ellipse: axis ratio "
                    f"{cal.axis_ratio:.4f}, major axis at {cal.ellipse_angle_deg:.1f} deg"})
    if cal.geometry_source != "given" and (w := rim_uncertain_warning(
            cal.radius_px, cal.center_jackknife_px, cal.radius_jackknife_px,
            cal.rim_arc_deg)) is not None:
        out.append(w)
    if cal.roll_deg is None:
        out.append({"code": "level_unknown", "message": LEVEL_UNKNOWN})
    elif (lens := lens_warning(cal)) is not None:
        out.append(lens)
    if cal.theta_deg is None:
        out.append({"code": "few_surfaces", "message": "no free surface found in the sampled "
                    f"frames: rotation left '{cal.rotation}'"})
    return out
