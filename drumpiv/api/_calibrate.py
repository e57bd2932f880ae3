"""``drumpiv.calibrate``: a video -> the set-up's calibration (rim, scale, roll, rotation)."""

from __future__ import annotations

from pathlib import Path

from drumpiv.api._parse import numbers
from drumpiv.api._repr import html_summary, text_summary
from drumpiv.api._warn import emit
from drumpiv.errors import DrumpivError, InputError, UsageError

__all__ = ["calibrate", "find_calibration", "CalibrationResult"]


def calibrate(video, *, drum_diameter=None, out=None, setup=None, fps=None, rotation="auto",
              grain_diameter=None, slice_width_d=6.0, start_s=0.0, duration_s=None,
              n_frames=100, allow_truncated=False, center_px=None, radius_px=None,
              roll_deg=None, level_line=None, plumb_line=None, max_ellipse=0.03,
              mask=None, lens_k=None) -> CalibrationResult:
    """Find the drum rim and scale on a video (the function behind ``drumpiv calibrate``).

    Parameters are the command's with underscores (``drum_diameter`` in m, ``roll_deg`` in
    degrees; ``center_px``, ``level_line``, ``plumb_line`` as sequences or the command's
    comma strings; ``lens_k`` the lens's radial coefficient, > 0 barrel, see
    :func:`~drumpiv.camera.calibration.undistort_points`). The drum and grain diameters and
    the mask come from the set-up file (``drumpiv.toml`` beside the video or above it, or
    ``setup``) when not given. ``out`` (a ``.toml``) writes the calibration and its overlay
    PNG beside it; nothing is written without it (:meth:`CalibrationResult.write`).

    Returns
    -------
    CalibrationResult
        ``.calibration`` (the record ``analyze`` reads), ``.toml``, ``.warnings``,
        ``.plot(ax)`` (the overlay), ``.write(path)``.
    """
    try:
        result = find_calibration(
            video, drum_diameter=drum_diameter, setup=setup, fps=fps, rotation=rotation,
            grain_diameter=grain_diameter, slice_width_d=slice_width_d, start_s=start_s,
            duration_s=duration_s, n_frames=n_frames, allow_truncated=allow_truncated,
            center_px=center_px, radius_px=radius_px, roll_deg=roll_deg, level_line=level_line,
            plumb_line=plumb_line, max_ellipse=max_ellipse, mask=mask, lens_k=lens_k)
    except DrumpivError as exc:  # a usage error of the command line is bad input here
        if isinstance(exc, InputError) and not isinstance(exc, UsageError):
            raise
        raise InputError(str(exc)) from None
    if out is not None:
        result.write(out)
    emit(result.warnings)
    return result


def find_calibration(video, *, drum_diameter=None, setup=None, fps=None, rotation="auto",
                     grain_diameter=None, slice_width_d=6.0, start_s=0.0, duration_s=None,
                     n_frames=100, allow_truncated=False, center_px=None, radius_px=None,
                     roll_deg=None, level_line=None, plumb_line=None, max_ellipse=0.03,
                     mask=None, lens_k=None) -> CalibrationResult:
    """:func:`calibrate` without writing or warning, and with the options' own errors as
    :class:`~drumpiv.errors.UsageError` (the command's path: they keep their exit code 2)."""
    from drumpiv.camera.calibration import (
        MAX_LENS_K,
        roll_from_level_line,
        roll_from_plumb_line,
    )
    from drumpiv.campaign.setup import calibrate_options
    from drumpiv.pipeline.calibrate import calibrate_video, calibration_warnings

    try:
        given, _ = calibrate_options({"drum_diameter": drum_diameter,
                                      "grain_diameter": grain_diameter, "mask": mask},
                                     video=video, setup=setup)
    except InputError as exc:  # a bad set-up file is bad usage, as a bad option
        raise UsageError(str(exc)) from None
    drum_diameter, grain_diameter, mask = (given.get("drum_diameter"),
                                           given.get("grain_diameter"), given.get("mask"))
    problems = []
    if drum_diameter is None:
        problems.append("missing the drum's inner diameter (--drum-diameter, or [drum] "
                        "inner_diameter_m in drumpiv.toml)")
    if rotation not in ("auto", "cw", "ccw"):
        problems.append(f"rotation must be auto, cw or ccw, got {rotation!r}")
    if sum(v is not None for v in (roll_deg, level_line, plumb_line)) > 1:
        problems.append("give one of --roll-deg, --level-line, --plumb-line")
    if (center_px is None) != (radius_px is None):
        problems.append("give both --center-px X,Y and --radius-px R, or neither")
    if n_frames < 1:
        problems.append("--n-frames must be at least 1")
    if not 0 <= max_ellipse < 0.5:
        problems.append(f"--max-ellipse must be in [0, 0.5), got {max_ellipse}")
    if lens_k is not None and not abs(lens_k) <= MAX_LENS_K:
        problems.append(f"--lens-k must be within +-{MAX_LENS_K} (> 0: barrel), got {lens_k}")
    if problems:
        raise UsageError("; ".join(problems))
    roll_source = "given" if roll_deg is not None else None
    roll_line = None
    try:
        if level_line is not None:
            roll_line = numbers(level_line, 4, "--level-line")
            roll_deg, roll_source = roll_from_level_line(roll_line), "level-line"
        elif plumb_line is not None:
            roll_line = numbers(plumb_line, 4, "--plumb-line")
            roll_deg, roll_source = roll_from_plumb_line(roll_line), "plumb-line"
        center = numbers(center_px, 2, "--center-px")
    except InputError as exc:
        raise UsageError(str(exc)) from None
    if roll_deg is not None and not abs(roll_deg) <= 45:
        raise UsageError(f"the camera roll must be within +-45 deg, got {roll_deg:g}")
    run = calibrate_video(video, drum_diameter_m=drum_diameter, fps=fps, rotation=rotation,
                          start_s=start_s, duration_s=duration_s, n_frames=n_frames,
                          grain_diameter_m=grain_diameter, allow_truncated=allow_truncated,
                          center_px=center, radius_px=radius_px, roll_deg=roll_deg,
                          roll_source=roll_source, max_ellipse=max_ellipse, mask=mask,
                          roll_line_px=roll_line, lens_k=lens_k)
    result = CalibrationResult(run, video=video, slice_width_m=(
        slice_width_d * grain_diameter if grain_diameter else None))
    result.roll_line, result.roll_source = roll_line, roll_source
    result.warnings = calibration_warnings(run.calibration)
    return result


class CalibrationResult:
    """What ``drumpiv.calibrate`` gives.

    Attributes
    ----------
    calibration : drumpiv.camera.calibration.Calibration
        The record (centre, radius, m/px, fps, roll, rim ellipse, rotation).
    run : drumpiv.pipeline.calibrate.CalibrationRun
        The rim fit, the per-frame surface table, the frame drawn on the overlay.
    warnings : list of dict
        ``{"code", "message"}``: ``level_unknown``, ``rim_ellipse``, ``level_line_lens`` ...
    """

    def __init__(self, run, *, video, slice_width_m=None):
        self.run = run
        self.calibration = run.calibration
        self.video = Path(video)
        self.slice_width_m = slice_width_m
        self.warnings: list[dict] = []
        self.roll_line = self.roll_source = None

    @property
    def toml(self) -> str:
        """The calibration file's text."""
        from drumpiv.camera.calibration import calibration_toml

        return calibration_toml(self.calibration)

    def write(self, path) -> dict:
        """The TOML at ``path`` (with a header saying how the rim was found) and its overlay
        PNG beside it, as ``drumpiv calibrate`` writes them; returns ``{name: path}``."""
        from datetime import UTC, datetime

        from drumpiv import __version__
        from drumpiv.camera.calibration import write_calibration
        from drumpiv.figures.surface import plot_calibration_overlay

        path = Path(path)
        if path.suffix.lower() != ".toml":
            raise InputError(f"the calibration file must be a .toml, got {path}")
        png = path.with_suffix(".png")
        cal, run = self.calibration, self.run
        when = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
        rim_text = (
            "Rim given by hand (--center-px/--radius-px)."
            if cal.geometry_source == "given"
            else f"Rim: {run.rim.support:.0%} of the circumference carries edges, RMS "
            f"{run.rim.rms_px:.2f} px, axis ratio {cal.axis_ratio:.4f}."
        )
        header = (f"Calibration of a drum set-up, written by drumpiv {__version__} calibrate "
                  f"on {when}.\n{rim_text} Check {png.name} by eye.")
        # the overlay first: the TOML, which analyze reads, appears only when all succeeded
        try:
            plot_calibration_overlay(
                run.sample_frame, cal.drum, run.sample_line, png,
                slice_width_m=self.slice_width_m, excluded=run.excluded,
                title=f"{self.video.name}: centre ({cal.center_px[0]:.1f}, "
                f"{cal.center_px[1]:.1f}) px, R = {cal.radius_px:.1f} px, "
                f"{cal.m_per_px * 1e3:.4f} mm/px")
            write_calibration(path, cal, header=header)
        except BaseException:
            png.unlink(missing_ok=True)
            raise
        return {"overlay": png, "calibration": path}

    def plot(self, ax=None):
        """The sampled frame with the rim and the free surface found on ``ax``; returns it."""
        import numpy as np

        if ax is None:
            import matplotlib.pyplot as plt

            ax = plt.gca()
        cal = self.calibration
        ax.imshow(self.run.sample_frame, cmap="gray")
        t = np.linspace(0, 2 * np.pi, 400)
        ax.plot(cal.center_px[0] + cal.radius_px * np.cos(t),
                cal.center_px[1] + cal.radius_px * np.sin(t), color="tab:cyan", lw=1)
        ax.set_title(f"R = {cal.radius_px:.1f} px, {cal.m_per_px * 1e3:.4f} mm/px", fontsize=9)
        return ax

    def _rows(self):
        c = self.calibration
        rows = [("centre, radius", f"({c.center_px[0]:.2f}, {c.center_px[1]:.2f}) px, "
                 f"{c.radius_px:.2f} px"), ("scale", f"{c.m_per_px * 1e3:.5f} mm/px"),
                ("fps", f"{c.fps:g}"), ("rotation", str(c.rotation)),
                ("roll", "unknown" if c.roll_deg is None else f"{c.roll_deg:+.3f}°"),
                ("warnings", ", ".join(w["code"] for w in self.warnings) or "none")]
        return rows

    def __repr__(self) -> str:
        return text_summary("CalibrationResult", self._rows())

    def _repr_html_(self) -> str:
        return html_summary("drumpiv calibration", self._rows())
