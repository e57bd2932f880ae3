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
    "bed_still_message",
]

#: A given Omega further than this (relative) from the measured one warns ``omega_mismatch``.
OMEGA_MISMATCH = 0.03
#: A deep bed measured turning under this fraction of the given Omega (by more than
#: :data:`BED_STILL_SIGMAS` of its own uncertainty) is refused as not seen moving.
BED_STILL = 0.2
BED_STILL_SIGMAS = 3.0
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


def bed_still_message(given_rad_s: float | None, speed, *, source: str = "--omega-rpm"
                      ) -> str | None:
    """Why the video is refused when its deep bed is measured still while the drum turns.

    The deep bed near the wall turns with the drum: when its measured speed, plus
    :data:`BED_STILL_SIGMAS` times its uncertainty, is under :data:`BED_STILL` of the given
    one, the PIV did not see the grains move. Either the drum does not turn at the given speed
    (a wrong ``--omega-rpm`` by 5x or more, or a still drum), or every window correlates a
    pattern that does not move (glare or a reflection on the glass over the bed, a periodic
    packing blurred by the exposure): the profile and the fit would be those of the glass,
    not of the flow (random scene 019: 0.0096 +- 0.027 rpm measured for 3.38 rpm given, then
    v_x RMS 45 % of max|v| and z0/H +1.07). None when it moved, or when nothing was given
    or measured.
    """
    if given_rad_s is None or speed is None or not given_rad_s > 0:
        return None
    m, e = abs(speed.omega_rad_s), speed.omega_err_rad_s
    if not (math.isfinite(m) and math.isfinite(e)):
        return None
    if m + BED_STILL_SIGMAS * e >= BED_STILL * given_rad_s:
        return None
    return (f"the deep bed near the wall was measured turning at {rad_s_to_rpm(m):.3g} ± "
            f"{rad_s_to_rpm(e):.2g} rpm for the {rad_s_to_rpm(given_rad_s):.4g} rpm given "
            f"({source}): the PIV does not see the grains move (bed_still). Check the drum "
            "speed and the frame rate; if they are right, a pattern that does not move (glare "
            "or a reflection on the glass over the bed) dominates the correlation: mask it "
            "(--mask) or move the light")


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
