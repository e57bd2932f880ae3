"""The settings of an ``analyze`` run: one frozen dataclass, validated up front.

:class:`AnalyzeSettings` holds every choice of a run in SI units (``omega_rad_s``,
``grain_diameter_m``, ``drum_diameter_m`` ...), the PIV table and the mode (:data:`MODES`);
it checks them at construction and raises one :class:`~drumpiv.errors.InputError` naming every
problem, before any frame is read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from drumpiv.errors import InputError

__all__ = [
    "AnalyzeSettings",
]

#: How the profile is measured (AnalyzeSettings.mode).
MODES = ("pairs", "ensemble")


@dataclass(frozen=True)
class AnalyzeSettings:
    """Every setting of an `analyze` run (all recorded in ``run.json``).

    Parameters
    ----------
    grain_diameter_m : float, optional
        Grain diameter d (circumscribed sphere), metres. None: estimated from the bed's
        texture before the pass (:mod:`drumpiv.surface.grain_size`), with the warning
        ``grain_diameter_estimated``.
    omega_rad_s : float, optional
        Drum speed magnitude Omega, rad/s (>= 0). Measured on every video all the same
        (:mod:`drumpiv.piv.drum_speed`) and checked against this (``omega_mismatch``); None:
        the measured one is used.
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
        the peak found once (:mod:`drumpiv.piv.ensemble`): the time-averaged profile in bands of
        0.1 d, and the fluctuation RMS from the peak's width; for steady flows.
    mask : str, optional
        PNG of the frames' size whose non-zero pixels are excluded (glare, a bolt, a label):
        never bed for the surface detector, never correlated by the PIV
        (:mod:`drumpiv.camera.mask`).
    full_field_every : int
        Measure the whole bed on every Nth PIV pair (0 = off; :mod:`drumpiv.piv.full_field`).
    piv : dict
        Overrides of :class:`drumpiv.piv.strip.PIVSettings` fields.
    center_px, radius_px : optional
        The rim given by hand (pixels, with ``drum_diameter_m``): no detection.
    roll_deg : float, optional
        Camera roll (deg, > 0: horizon turned CCW on screen); overrides the calibration's.
    max_ellipse : float
        Largest ``1 - axis_ratio`` of a detected rim accepted.
    sources : dict
        Where each setting came from (``"command line"``, a set-up file's path,
        ``"manifest"``, ...), keyed by field name; recorded in ``run.json``
        (``settings_sources``) and used in the messages that name a value's origin. Fields
        not listed are defaults.
        The ``[piv]`` table: overrides of :class:`drumpiv.piv.strip.PIVSettings`, with OpenPIV's
        names
        or drumpiv's (:mod:`drumpiv.piv.config`); over the calibration file's own ``[piv]``.
    """

    grain_diameter_m: float | None = None
    omega_rad_s: float | None = None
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
    sources: dict = field(default_factory=dict)

    def __post_init__(self):
        problems = []
        d, om = self.grain_diameter_m, self.omega_rad_s
        if d is not None and not (d > 0 and math.isfinite(d)):
            problems.append(f"grain diameter must be > 0 m, got {d}")
        if om is not None and not (om >= 0 and math.isfinite(om)):
            problems.append(f"drum speed must be >= 0, got {om} rad/s")
        if self.drum_diameter_m is not None and not self.drum_diameter_m > 0:
            problems.append(f"drum diameter must be > 0 m, got {self.drum_diameter_m}")
        if self.drum_diameter_m is None and self.calibration is None:
            problems.append(
                "give the drum's inner diameter (--drum-diameter) or a calibration file "
                "(--calibration), or write them once in a set-up file (drumpiv init; "
                "docs/setup.md)"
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
        from drumpiv.piv.config import calibration_piv_table, piv_settings_from_table

        return piv_settings_from_table(
            {**calibration_piv_table(self.calibration), **_normalized_piv(self.piv)}
        )


def _normalized_piv(table: dict) -> dict:
    from drumpiv.piv.config import normalize_piv_table

    return normalize_piv_table(table)


def _piv_problems(table: dict, calibration: str | None) -> list[str]:
    """The ``[piv]`` tables' problems (the calibration's and this run's), checked up front with
    the other settings."""
    from drumpiv.piv.config import calibration_piv_table, piv_settings_from_table

    try:
        piv_settings_from_table({**calibration_piv_table(calibration), **_normalized_piv(table)})
    except InputError as exc:
        return [str(exc)]
    return []
