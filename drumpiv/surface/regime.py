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
    "surface_jumps",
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
    n_jumps : int
        Changes of ``theta`` between consecutive frames that grains cannot make
        (:func:`surface_jumps`; 0 without ``R_m``).
    jump_max_deg : float
        The largest of them (NaN if none).
    curved : bool
        The surface is curved (median ``|curvature| R`` above ``cataract_curvature_R``) in a
        drum whose Froude number says grains are not thrown: an S-shaped or cascading rolling
        surface, flagged, not refused.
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
    n_jumps: int = 0
    jump_max_deg: float = float("nan")
    curved: bool = False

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


def surface_jumps(theta_deg, time_s, half_chord_m, g: float = 9.81) -> np.ndarray:
    """Which changes of ``theta`` between consecutive frames no grain can make.

    Parameters
    ----------
    theta_deg, time_s : array-like
        The surface angle of consecutive frames with a surface (finite), in time order.
    half_chord_m : float or array-like
        Half the surface's chord (per frame, or one value): the lever of the angle.
    g : float
        Gravity.

    Returns
    -------
    numpy.ndarray of bool
        One per interval (``len(theta) - 1``): True where the chord's end would move further
        in the interval than a grain falling freely from rest moves in twice that time.

    Notes
    -----
    A slumping drum's bed rotates with the drum between avalanches (``theta`` rises at Omega)
    and then flows down from rest: no part of the surface moves faster than free fall. A
    change of ``theta`` by ``d`` moves the chord's ends by ``L/2 sin d``; over an interval
    ``dt`` free fall from rest covers ``g dt^2 / 2``. The bound is taken over ``2 dt`` (an
    avalanche that started unseen in the interval before) -- at 60 fps 5.4 mm, 2.3 deg on the
    0.14 m drums of the random suite; real avalanches accelerate at ``g (sin theta - mu cos
    theta)``, a tenth of that, and take several frames. A change beyond it is the detector's
    step from one line to another (random scene 027: drops of 4.4-7.6 deg in one frame at
    60 fps, and 012: 38 -> 27 -> 38 deg), never the flow's.
    """
    th = np.asarray(theta_deg, dtype=float)
    t = np.asarray(time_s, dtype=float)
    if len(th) < 2:
        return np.zeros(0, dtype=bool)
    lever = np.broadcast_to(np.asarray(half_chord_m, dtype=float), th.shape)
    lever = np.minimum(lever[:-1], lever[1:])  # the shorter of the two chords: the safer side
    dt = np.diff(t)
    moved = lever * np.abs(np.sin(np.radians(np.diff(th))))
    fall = 0.5 * g * (2.0 * dt) ** 2
    return np.isfinite(moved) & (dt > 0) & (moved > fall)


def _segments_std(x: np.ndarray, breaks: np.ndarray) -> float:
    """Pooled standard deviation of ``x`` about each segment's mean, the segments split at
    the intervals marked in ``breaks`` (one per interval)."""
    seg = np.concatenate([[0], np.cumsum(breaks.astype(int))])
    dev = np.empty_like(x)
    for k in np.unique(seg):
        m = seg == k
        dev[m] = x[m] - x[m].mean()
    return float(np.sqrt(np.mean(dev * dev)))


def classify_regime(
    theta_deg,
    time_s,
    *,
    ok=None,
    curvature_1_m=None,
    R_m: float | None = None,
    omega_rad_s: float | None = None,
    H_m=None,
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
    H_m : array-like, optional
        Bed height per frame (the chord's, ``SurfaceLine.H_m``), for the chord's length in the
        test of jumps (:func:`surface_jumps`); without it half a radius is taken (the shortest
        half chord of a bed between 13 % and 87 % of the diameter: the fewest jumps).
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
        Cataracting when ``Omega^2 R / g`` exceeds ``cataract_froude`` (cataracting sets in at
        Froude numbers of order 0.1; Mellmann 2001), or, the drum speed not given, when the
        median ``|curvature| R`` exceeds ``cataract_curvature_R``. A surface that curved at a
        Froude number below ``cataract_froude`` is a rolling one, S-shaped or cascading
        (``curved``): grains are not thrown there, and the shape is the surface's to report.

    Returns
    -------
    RegimeVerdict

    Notes
    -----
    In the rolling regime the paper's analysis holds: the surface angle is steady and its
    histogram narrow. Slumping drums avalanche periodically: ``theta`` climbs slowly as the
    drum carries the bed up, then drops at once, so ``theta(t)`` is a saw-tooth -- periodic
    (an autocorrelation peak) and asymmetric (its increments are skewed) -- and its drops are
    ones grains can make (:func:`surface_jumps`): a saw-tooth whose sudden edge is the
    detector's jumps is not the flow's, nor are the fluctuations made by them (the spread is
    then taken within the stretches between jumps). Cataracting drums throw grains: the
    surface is S-shaped, far from a line, at Froude numbers of order 0.1 and above.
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
    jumps = np.zeros(max(len(x) - 1, 0), dtype=bool)
    if R_m is not None:
        if H_m is not None:
            c = R_m - np.asarray(H_m, dtype=float)[use][order]
            lever = np.sqrt(np.clip(R_m**2 - c * c, 0.0, None))
            lever = np.where(np.isfinite(lever), lever, 0.5 * R_m)
        else:
            lever = 0.5 * R_m
        jumps = surface_jumps(x, tt, lever, g=g)
    dx = np.diff(x)
    n_jumps = int(jumps.sum())
    jump_max = float(np.max(np.abs(dx[jumps]))) if n_jumps else nan
    fr_known = np.isfinite(froude)
    curved = bool(np.isfinite(curv_R) and curv_R > cataract_curvature_R)
    extra = {"n_jumps": n_jumps, "jump_max_deg": jump_max,
             "curved": curved and fr_known and froude <= cataract_froude}

    def verdict(regime, why):
        return RegimeVerdict(regime, why, *nums, **extra)

    if fr_known and froude > cataract_froude:
        return verdict("cataracting", f"Froude number {froude:.3g} > {cataract_froude}")
    if curved and not fr_known:
        return verdict(
            "cataracting",
            f"surface curvature |k| R = {curv_R:.2f} > {cataract_curvature_R} (the drum speed "
            "not given: the Froude number cannot tell a thrown bed from an S-shaped rolling one)",
        )
    jumped = ""
    if n_jumps:
        jumped = (
            f"; {n_jumps} changes of theta between frames (up to {jump_max:.1f} deg) are "
            "faster than grains can move, the detector's steps between lines, not the flow's"
        )
    big = p2p > max(amplitude_min_deg, 4.0 * noise)
    # a peak is periodicity only if it stands out of the noise of a short series' estimate
    periodic = peak > max(periodic_min, 2.0 / math.sqrt(max(len(xg), 1)))
    # the saw-tooth's sudden edge: the increments beyond 3 noise on the skew's side; slumping
    # only if grains made most of it (random scene 027: all four drops, 4.4-7.6 deg, jumps)
    edge = (dx * np.sign(skew) > 3.0 * noise) if len(dx) else np.zeros(0, bool)
    edge_sum = float(np.abs(dx[edge]).sum())
    edge_jumped = edge_sum > 0 and float(np.abs(dx[edge & jumps]).sum()) > 0.5 * edge_sum
    # a skewness stands out of a short series' noise only beyond 3 of its standard errors
    # (sqrt(6 / n) for n increments of white noise): the 26 frames of a rolling 13 fps synth
    # video gave -1.00 (0.49 its error) with an autocorrelation peak of 0.43 (0.39 its bound)
    skewed = abs(skew) > max(skew_min, 3.0 * math.sqrt(6.0 / max(len(dx), 1)))
    if periodic and skewed and big and not edge_jumped:
        return verdict(
            "slumping",
            f"saw-tooth theta(t): autocorrelation peak {peak:.2f} at {period:.3g} s, "
            f"increment skewness {skew:.2f}, amplitude {p2p:.2f} deg",
        )
    shape = (
        f"; the surface is curved (|k| R = {curv_R:.2f} > {cataract_curvature_R}), S-shaped "
        f"or cascading, at a Froude number {froude:.2g} <= {cataract_froude} where grains are "
        "not thrown"
        if extra["curved"] else ""
    )
    # the spread the flow makes: within the stretches between the detector's jumps -- unless
    # they are too short to hold any (random scene 006: 28 jumps in 59 intervals, stretches of
    # 1-3 frames): then theta(t) is the detector's scatter and tells no regime
    if len(jumps) and n_jumps > 0.25 * len(jumps):
        why = (
            f"theta(t) is the detector's scatter, not the flow's: {n_jumps} of {len(jumps)} "
            f"changes between frames (up to {jump_max:.1f} deg) are faster than grains can "
            f"move (std {std:.2f} deg with them)"
        )
        if fr_known:
            return verdict("rolling", f"{why}; the regime is not read from it: at a Froude "
                           f"number {froude:.2g} <= {cataract_froude} grains are not thrown"
                           f"{shape}")
        return verdict("unsteady", f"{why}; the drum speed not given, no regime is told")
    spread = _segments_std(x, jumps) if n_jumps else std
    if spread > unsteady_std_deg:
        return verdict(
            "unsteady",
            f"theta fluctuates by {spread:.2f} deg (std"
            + (" between the detector's jumps" if n_jumps else "")
            + f") without a periodic saw-tooth{jumped}{shape}",
        )
    return verdict(
        "rolling",
        f"steady theta: std {spread:.2f} deg"
        + (f" between jumps ({std:.2f} with them)" if n_jumps else "")
        + f", no periodic saw-tooth of the flow (autocorrelation peak {peak:.2f}, increment "
        f"skewness {skew:.2f}){jumped}{shape}",
    )
