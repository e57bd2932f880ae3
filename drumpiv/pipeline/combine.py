"""Steps 3 and 4 of ``analyze``: the repeats of one condition combined, and the fit.

:func:`combine_runs` -- the videos' profiles combined bin by bin (the paper's three repeats),
the surface angle and heights averaged, the regime kept; gives a :class:`ConditionResult`.
:func:`fit_condition` -- the model fitted to it with xi and k fixed
(:func:`drumpiv.model.fit.fit_profile`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from drumpiv.errors import InputError, NotRollingError
from drumpiv.pipeline.measure import VideoResult
from drumpiv.pipeline.settings import AnalyzeSettings

__all__ = [
    "ConditionResult",
    "combine_runs",
    "fit_condition",
    "fit_warnings",
    "window_bins",
]

# The fit's own 1-sigma errors beyond which z0/H and lambda/H are not measured to the accuracy
# the design promises (bench/robustness.md: z0/H within 0.03, lambda/H within 20 %). Measured
# on the 640x360 random scenes (1 s clips): fits within those bars have z0/H errors of
# 0.003-0.025; the ones 0.13-0.33 off (random 011, 013, 028: 4.5-6 grains deep, two rows of
# grains in the flowing layer) report 0.063-0.135 themselves.
Z0_OVER_H_ERR_MAX = 0.03
LAMBDA_OVER_H_RELERR_MAX = 0.2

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


# Step 3: repeats of one condition combined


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
    from drumpiv.piv.profile import combine_repeats, trim_empty_bins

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
        (r.path, _regime_name(r.regime), getattr(r.regime, "reason", ""))
        for r in runs if _regime_name(r.regime) != "rolling"
    ]
    if non_rolling and not settings.include_non_rolling:
        # the measured cause with the verdict: "unsteady" alone reads as a flow that
        # fluctuates, when it is as often a surface found in too few frames
        msg = ", ".join(f"{p}: {g}" + (f", {why}" if why else "") for p, g, why in non_rolling)
        raise NotRollingError(
            f"not in the rolling regime ({msg}); the model describes rolling flows only "
            "(--include-non-rolling to analyse anyway)",
            runs,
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


# Step 4: the fit


def fit_condition(cond: ConditionResult, settings: AnalyzeSettings):
    """Fit z_s and lambda (xi and k fixed) on the part of the profile the model covers."""
    from drumpiv.model.fit import fit_profile
    from drumpiv.piv.profile import check_profile

    prof = cond.profile
    check_profile(prof)
    z = np.asarray(prof.z_m)
    keep = np.isfinite(prof.vx_m_s) & (prof.n > 0)
    H = cond.H_fit_m  # z/H with the local height at Sigma (the chord's theta stays the model's)
    keep &= (z >= settings.fit_z_min_h * H) & (z <= settings.fit_z_max_h * H)
    _enough_bins(int(keep.sum()), H, settings)
    sem = np.asarray(prof.vx_sem_m_s)[keep]
    sem = sem if np.all(np.isfinite(sem) & (sem > 0)) else None
    repeats = None
    if len(cond.runs) > 1:
        repeats = []
        for r in cond.runs:
            ok = np.isfinite(r.profile.vx_m_s)
            repeats.append(np.interp(z[keep], r.profile.z_m[ok], r.profile.vx_m_s[ok]))
    fit = fit_profile(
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
    # fit.json's errors count the bins a PIV window spans as one measurement (random-1058:
    # z0/H +- 0.027 taking its 11 bins as independent, +- 0.037 counting 1.9 per window)
    return fit.with_correlated_bins(window_bins(settings, cond.runs[0].drum.drum.m_per_px))


def _enough_bins(n_bins: int, H_m: float, settings: AnalyzeSettings) -> None:
    """Refuse, naming the cause, a profile with fewer measured bins than the fit needs.

    The fit's own message ("too few points to fit: 5") does not say why: a bed only a few
    grains deep at Sigma (random scene 005: H = 3.6 d, so 5 bins of 0.5 d with vectors), or a
    cut of the fit range. It is said here with the numbers and what to try.
    """
    from drumpiv.model.fit import MIN_POINTS

    if n_bins >= MIN_POINTS:
        return
    d = settings.grain_diameter_m
    deep = f"{H_m / d:.1f} grain diameters" if d else f"{1e3 * H_m:.1f} mm"
    raise InputError(
        f"the profile has {n_bins} measured bins of {settings.bin_d:g} d in the fit range "
        f"({settings.fit_z_min_h:g}-{settings.fit_z_max_h:g} H) and the fit needs "
        f"{MIN_POINTS}: the bed is {deep} deep at Sigma. Finer bins (--bin-d 0.25) give more "
        "points from the same vectors (they are then closer than a window apart, so not "
        "independent); a deeper fill gives a profile the model can be fitted to")


def window_bins(settings: AnalyzeSettings, m_per_px: float) -> float:
    """How many of the profile's bins the last PIV pass's window spans across z (at least 1).

    Neighbouring bins closer than a window's height share the grains their vectors were
    correlated on, so their errors are not independent: the fit's ``n`` bins hold about
    ``n / window_bins`` independent measurements (:func:`fit_warnings`).

    Parameters
    ----------
    settings : AnalyzeSettings
        The run's settings (grain diameter, ``bin_d``, the PIV's windows).
    m_per_px : float
        The image scale.

    Returns
    -------
    float
        Window height over bin height, both in image pixels, or 1 when the windows are
        shorter than a bin (each bin then has its own vectors).
    """
    grain_px = settings.grain_diameter_m / m_per_px
    piv = settings.piv_settings().to_dict(grain_px=grain_px)
    window_px = piv["window_sizes"][-1][0] / piv.get("strip_scale", 1.0)  # strip px -> image px
    return max(1.0, window_px / (settings.bin_d * grain_px))


def fit_warnings(fit) -> list[dict]:
    """``fit_uncertain`` when the fit's errors are larger than the accuracy promised.

    The fit's quality flags are not used: its weights are the PIV's standard errors, which miss
    the systematic error, so nearly every video profile is "poor" by its reduced chi2 (25 to
    1000 on the random scenes, good fits included). The 1-sigma errors of z0/H and lambda/H,
    scaled by that reduced chi2, do separate them (see :data:`Z0_OVER_H_ERR_MAX`) once they
    count the bins a PIV window spans (:meth:`~drumpiv.model.fit.ProfileFit.
    with_correlated_bins`, which :func:`fit_condition` applies): that scaling takes the
    residuals as independent, while bins closer than a window share vectors' windows, so the
    errors are ``sqrt(window_bins)`` larger (random-1058: z0/H +- 0.027 from 11 bins of 0.5 d
    under windows 1.0 d tall is +- 0.037, and it was 0.049 off).

    Parameters
    ----------
    fit : drumpiv.model.fit.ProfileFit
        The condition's fit, its errors as :func:`fit_condition` reports them.

    Returns
    -------
    list of dict
        ``[{"code": "fit_uncertain", "message": ...}]`` or ``[]``.
    """
    inflation = float(getattr(fit, "error_inflation", 1.0))
    z0_err = float(fit.z0_over_H_err)
    lam = abs(float(fit.lambda_over_H))
    lam_rel = float(fit.lambda_over_H_err) / lam if lam > 0 else math.inf
    bad = []
    if not z0_err <= Z0_OVER_H_ERR_MAX:
        bad.append(f"z0/H = {fit.z0_over_H:.3f} +- {z0_err:.3f} (1 sigma, more than "
                   f"{Z0_OVER_H_ERR_MAX:g})")
    if not lam_rel <= LAMBDA_OVER_H_RELERR_MAX:
        bad.append(f"lambda/H = {fit.lambda_over_H:.3f} +- {100 * lam_rel:.0f} % (1 sigma, more "
                   f"than {100 * LAMBDA_OVER_H_RELERR_MAX:g} %)")
    if not bad:
        return []
    shared = (f", counting {inflation**2:.1f} bins per PIV window as one measurement"
              if inflation > 1 else "")
    return [{"code": "fit_uncertain",
             "message": "the profile does not pin the model: " + "; ".join(bad)
             + f" (fit quality {fit.quality}{shared}); the flowing layer may hold too few grains "
             f"(H = {fit.H_m / fit.d_m:.1f} d) or too few bins for z_s and lambda (finer bins "
             "share their windows and add no independent points)"}]
