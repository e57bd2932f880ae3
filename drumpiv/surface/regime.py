"""The flow regime from the surface angle over time: rolling, slumping, cataracting, unsteady.

Takes the per-frame surface table (:mod:`drumpiv.surface.series`); gives a
:class:`RegimeVerdict` (:func:`classify_regime`): the regime, the angle's mean and spread, the
avalanche period where there is one, and the reason in words. Only the rolling regime is
analysed without ``--include-non-rolling``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = [
    "RegimeVerdict",
    "classify_regime",
    "REGIMES",
]

REGIMES = ("rolling", "slumping", "cataracting", "unsteady")


# -- regime -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class RegimeVerdict:
    """The flow regime of a run and the numbers behind it.

    Attributes
    ----------
    regime : str
        ``"rolling"`` (steady surface), ``"slumping"`` (periodic avalanches: saw-tooth
        ``theta(t)``), ``"cataracting"`` (strongly curved surface, grains thrown) or
        ``"unsteady"`` (none of these: large irregular fluctuations, or too few frames).
    reason : str
        One sentence: which numbers decided.
    theta_mean_deg, theta_std_deg : float
        Mean and standard deviation of ``theta`` over ok frames.
    theta_p2p_deg : float
        Robust peak-to-peak amplitude (5th to 95th percentile).
    noise_deg : float
        Frame-to-frame measurement noise, ``1.4826 MAD(diff theta) / sqrt 2``.
    autocorr_peak : float
        Height of the first autocorrelation maximum after its first zero crossing (0 if none):
        close to 1 for a periodic signal, near 0 for noise.
    period_s : float
        Lag of that maximum (NaN if none).
    sawtooth_skew : float
        Skewness of ``diff theta``: strongly negative for slow rises and sudden drops.
    ok_fraction : float
        Fraction of frames with a surface.
    curvature_R : float
        Median ``|curvature| R`` of the surface (0 for a straight line), NaN if not given.
    froude : float
        ``Omega^2 R / g`` if ``omega_rad_s`` and ``R_m`` were given, NaN otherwise.
    n_frames : int
    """

    regime: str
    reason: str
    theta_mean_deg: float
    theta_std_deg: float
    theta_p2p_deg: float
    noise_deg: float
    autocorr_peak: float
    period_s: float
    sawtooth_skew: float
    ok_fraction: float
    curvature_R: float
    froude: float
    n_frames: int

    def to_dict(self) -> dict:
        return asdict(self)


def _autocorr_peak(x: np.ndarray) -> tuple[float, int]:
    """First autocorrelation maximum after the first zero crossing: ``(height, lag)``."""
    n = len(x)
    x = x - x.mean()
    var = float((x * x).sum())
    if n < 8 or var <= 0:
        return 0.0, 0
    f = np.fft.rfft(x, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[: n // 2] / var
    neg = np.nonzero(ac < 0)[0]
    if len(neg) == 0:
        return 0.0, 0
    start = int(neg[0])
    if start >= len(ac) - 2:
        return 0.0, 0
    lag = start + int(np.argmax(ac[start:]))
    return float(max(ac[lag], 0.0)), lag


def classify_regime(
    theta_deg,
    time_s,
    *,
    ok=None,
    curvature_1_m=None,
    R_m: float | None = None,
    omega_rad_s: float | None = None,
    min_ok_fraction: float = 0.5,
    periodic_min: float = 0.3,
    skew_min: float = 1.0,
    amplitude_min_deg: float = 1.0,
    unsteady_std_deg: float = 3.0,
    cataract_curvature_R: float = 0.5,
    cataract_froude: float = 0.1,
    g: float = 9.81,
) -> RegimeVerdict:
    """Classify a run's flow regime from its surface-angle series.

    Parameters
    ----------
    theta_deg, time_s : array-like
        Surface angle per frame (NaN where none was found) and frame times.
    ok : array-like of bool, optional
        Frames to use (default: finite ``theta``).
    curvature_1_m : array-like, optional
        Surface curvature per frame (``SurfaceLine.curvature_1_m``); needs ``R_m``.
    R_m, omega_rad_s : float, optional
        Drum radius and speed, for the curvature in units of ``1/R`` and the Froude number.
    min_ok_fraction : float
        Fewer frames with a surface than this -> ``"unsteady"``.
    periodic_min, skew_min, amplitude_min_deg : float
        Slumping needs an autocorrelation peak above ``periodic_min`` (and above
        ``2 / sqrt(n)``, twice the scatter of a white-noise autocorrelation over ``n`` samples: a
        short series' peaks are noise), a saw-tooth asymmetry
        ``|skew(diff theta)| > skew_min`` and a peak-to-peak amplitude above both
        ``amplitude_min_deg`` and four times the measurement noise.
    unsteady_std_deg : float
        Larger fluctuations that are not slumping -> ``"unsteady"``.
    cataract_curvature_R, cataract_froude : float
        Cataracting when the median ``|curvature| R`` or ``Omega^2 R / g`` exceeds these
        (cataracting sets in at Froude numbers of order 0.1; Mellmann 2001).

    Returns
    -------
    RegimeVerdict

    Notes
    -----
    In the rolling regime the paper's analysis holds: the surface angle is steady and its
    histogram narrow. Slumping drums avalanche periodically: ``theta`` climbs slowly as the
    drum carries the bed up, then drops at once, so ``theta(t)`` is a saw-tooth -- periodic
    (an autocorrelation peak) and asymmetric (its increments are skewed). Cataracting drums
    throw grains: the surface is S-shaped, far from a line.
    """
    th = np.asarray(theta_deg, dtype=float)
    t = np.asarray(time_s, dtype=float)
    use = np.isfinite(th) if ok is None else (np.asarray(ok, dtype=bool) & np.isfinite(th))
    n = len(th)
    ok_fraction = float(use.mean()) if n else 0.0
    nan = float("nan")
    froude = (
        float(omega_rad_s**2 * R_m / g) if (omega_rad_s is not None and R_m is not None) else nan
    )
    curv_R = nan
    if curvature_1_m is not None and R_m is not None:
        cv = np.asarray(curvature_1_m, dtype=float)[use]
        cv = cv[np.isfinite(cv)]
        if len(cv):
            curv_R = float(np.median(np.abs(cv)) * R_m)
    x = th[use]
    tt = t[use]
    if len(x) < 8 or ok_fraction < min_ok_fraction:
        return RegimeVerdict(
            "unsteady",
            f"a free surface was found in only {ok_fraction:.0%} of {n} frames",
            float(np.mean(x)) if len(x) else nan,
            float(np.std(x)) if len(x) else nan,
            nan,
            nan,
            0.0,
            nan,
            nan,
            ok_fraction,
            curv_R,
            froude,
            n,
        )
    # Gaps (frames without a surface) are bridged by interpolation on the frame times, so
    # that the autocorrelation sees a regularly sampled signal.
    order = np.argsort(tt)
    tt, x = tt[order], x[order]
    dt = float(np.median(np.diff(tt))) if len(tt) > 1 else 1.0
    if not dt > 0:
        dt = 1.0
    grid = np.arange(tt[0], tt[-1] + 0.5 * dt, dt)
    xg = np.interp(grid, tt, x)
    d = np.diff(xg)
    mean, std = float(np.mean(x)), float(np.std(x))
    p2p = float(np.percentile(x, 95) - np.percentile(x, 5))
    noise = float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2)) if len(d) else 0.0
    ds = d.std()
    skew = float(np.mean((d - d.mean()) ** 3) / ds**3) if ds > 0 else 0.0
    peak, lag = _autocorr_peak(xg - np.polyval(np.polyfit(grid, xg, 1), grid))
    period = lag * dt if lag else nan
    nums = (mean, std, p2p, noise, peak, period, skew, ok_fraction, curv_R, froude, n)

    if (np.isfinite(froude) and froude > cataract_froude) or (
        np.isfinite(curv_R) and curv_R > cataract_curvature_R
    ):
        why = (
            f"Froude number {froude:.3g} > {cataract_froude}"
            if np.isfinite(froude) and froude > cataract_froude
            else f"surface curvature |k| R = {curv_R:.2f} > {cataract_curvature_R}"
        )
        return RegimeVerdict("cataracting", why, *nums)
    big = p2p > max(amplitude_min_deg, 4.0 * noise)
    # a peak is periodicity only if it stands out of the noise of a short series' estimate
    periodic = peak > max(periodic_min, 2.0 / math.sqrt(max(len(xg), 1)))
    if periodic and abs(skew) > skew_min and big:
        return RegimeVerdict(
            "slumping",
            f"saw-tooth theta(t): autocorrelation peak {peak:.2f} at {period:.3g} s, "
            f"increment skewness {skew:.2f}, amplitude {p2p:.2f} deg",
            *nums,
        )
    if std > unsteady_std_deg:
        return RegimeVerdict(
            "unsteady",
            f"theta fluctuates by {std:.2f} deg (std) without a periodic saw-tooth",
            *nums,
        )
    return RegimeVerdict(
        "rolling",
        f"steady theta: std {std:.2f} deg, no periodic saw-tooth (autocorrelation peak "
        f"{peak:.2f}, increment skewness {skew:.2f})",
        *nums,
    )
