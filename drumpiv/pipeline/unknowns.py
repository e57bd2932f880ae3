"""What a run reads from the video itself: the grain diameter when not given, and Omega always.

Takes an open frame source, the drum and the surfaces sampled before the pass; gives the
:class:`~drumpiv.surface.grain_size.GrainSize` estimate
(:func:`estimate_grain_diameter_of`), the :class:`~drumpiv.piv.drum_speed.DrumSpeed`
measured on the deep bed (:func:`measure_omega`), and the warnings that say so
(``grain_diameter_estimated``, ``omega_mismatch``, ``omega_measured``, ``omega_unmeasured``).
Both run before the pass, so that the surface detector, the PIV windows and the pass's
solid-body check of each pair use them.
"""

from __future__ import annotations

import math

import numpy as np

from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.errors import InputError
from drumpiv.units import rad_s_to_rpm

__all__ = [
    "OMEGA_MISMATCH",
    "estimate_grain_diameter_of",
    "grain_warning",
    "measure_omega",
    "omega_warnings",
]

#: A given Omega further than this (relative) from the measured one warns ``omega_mismatch``.
OMEGA_MISMATCH = 0.03
#: Frames the grain diameter is estimated on.
N_GRAIN_FRAMES = 8


def estimate_grain_diameter_of(source, drum: DrumFrame, at: range, *, frames=None,
                               mask=None):
    """The grain diameter from the bed texture of the frames ``at`` (their first
    :data:`N_GRAIN_FRAMES`); ``frames``: those frames already decoded. Raises InputError when
    no frame gives one."""
    from drumpiv.surface.detect import detect_surface
    from drumpiv.surface.grain_size import estimate_grain_diameter

    at = at[:N_GRAIN_FRAMES]
    if frames is None:
        frames = [f for _, f in source.iter_range(at.start, at.stop, at.step)]
    frames = list(frames)[:N_GRAIN_FRAMES]
    lines = [detect_surface(f, drum, grain_diameter_m=None, mask=mask) for f in frames]
    est = estimate_grain_diameter(frames, drum, lines)
    if est is None:
        raise InputError(
            f"{source.path}: the grain diameter could not be read from the bed's texture; "
            "give it (--grain-diameter, or grain_diameter_m in drumpiv.toml)"
        )
    return est


def grain_warning(est) -> dict:
    """The ``grain_diameter_estimated`` warning of an estimate."""
    return {
        "code": "grain_diameter_estimated",
        "message": f"no grain diameter given: estimated from the bed's texture as "
        f"{est.d_m * 1e3:.3g} ± {est.d_err_m * 1e3:.2g} mm ({est.d_px:.1f} px, {est.n_frames} "
        "frames); give it (--grain-diameter or drumpiv.toml) for a run whose windows, bins "
        "and model do not depend on an estimate",
    }


def measure_omega(source, drum: DrumFrame, samples, rotation: str, d_m: float, *,
                  frames: dict | None = None):
    """Omega from the deep bed (:func:`drumpiv.pipeline.drum_speed.measure_drum_speed`), on
    the surface line of the sampled frames (their median angle and height), or None.
    ``frames``: the selection's first frames already decoded (``{index: frame}``)."""
    from drumpiv.pipeline.drum_speed import measure_drum_speed

    ok = [s for s in samples if s.ok]
    if not ok:
        return None
    theta = float(np.median([s.theta_rad for s in ok]))
    H = np.array([s.H_sigma_m if math.isfinite(s.H_sigma_m) else s.H_m for s in ok])
    return measure_drum_speed(source, drum, theta_rad=theta, rotation=rotation,
                              H_m=float(np.median(H)), d_m=d_m, frames=frames)


def omega_warnings(given_rad_s: float | None, speed, *, source: str = "--omega-rpm") -> list:
    """What the measured Omega says about the given one (``source`` names where it came from).

    ``omega_mismatch`` when they differ by more than :data:`OMEGA_MISMATCH`;
    ``omega_measured`` when none was given (the measured one is used);
    ``omega_unmeasured`` when the bed could not be followed (the given one is used).
    """
    if speed is None:
        if given_rad_s is None:
            return []
        return [{"code": "omega_unmeasured",
                 "message": "the drum speed could not be measured on the deep bed; the given "
                 f"{rad_s_to_rpm(given_rad_s):.4g} rpm ({source}) is used unchecked"}]
    m_rpm, e_rpm = rad_s_to_rpm(speed.omega_rad_s), rad_s_to_rpm(speed.omega_err_rad_s)
    if given_rad_s is None:
        return [{"code": "omega_measured",
                 "message": f"no drum speed given: {m_rpm:.4g} ± {e_rpm:.2g} rpm measured on "
                 "the deep bed is used"}]
    if abs(given_rad_s - speed.omega_rad_s) > OMEGA_MISMATCH * speed.omega_rad_s:
        g_rpm = rad_s_to_rpm(given_rad_s)
        return [{"code": "omega_mismatch",
                 "message": f"the drum speed given ({g_rpm:.4g} rpm, {source}) differs from "
                 f"the one measured on the deep bed ({m_rpm:.4g} ± {e_rpm:.2g} rpm) by "
                 f"{100 * (g_rpm / m_rpm - 1):+.1f} %; the given one is used: check it and "
                 "the frame rate"}]
    return []
