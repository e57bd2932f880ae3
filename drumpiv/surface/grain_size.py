"""The grain diameter estimated from the bed's texture, when the set-up does not give it.

Takes grey frames, the :class:`~drumpiv.camera.drum_frame.DrumFrame` and each frame's surface
line; gives a :class:`GrainSize` (d and its uncertainty, metres).

Method
------
The bed is a dense packing of grains, each a bright, shaded blob about one grain across. The
autocorrelation of the bed's grey levels (mean removed, over the bed only: a masked
autocorrelation, the correlation of the masked image normalised by that of the mask, computed
with FFTs: Padfield's normalisation, as scikit-image's ``cross_correlate_masked``, which is
private to ``skimage.registration``) falls from 1 at zero lag to its first minimum about one
grain radius further and rises again to the neighbour peak near one grain diameter, where a
packing's neighbours touch: its lag is set by the packing, not by how the grains are lit (the
central peak's width is). :func:`autocorrelation_profile` gives its radial mean;
:func:`grain_diameter_from_profile` the lag of the neighbour peak scaled by
:data:`PEAK_TO_DIAMETER`, calibrated on the known-truth videos of the accuracy record. Each
frame gives one estimate; the result is their median, the uncertainty their spread over the
square root of their number combined with the constant's own spread over the calibration cases.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from drumpiv.camera.drum_frame import DrumFrame, rotation_from_rise, surface_coordinates

__all__ = [
    "GrainSize",
    "autocorrelation_profile",
    "bed_mask",
    "estimate_grain_diameter",
    "grain_diameter_from_profile",
]

#: d / (lag of the autocorrelation's neighbour peak), calibrated on known-truth videos
#: (docs/setup.md, "The grain diameter"): 0.931 and 0.933 on drumpiv's synthetic drums
#: with 14 and 27 px grains, 0.944 and 0.937 on filmed DEM runs (11 and 16 px); the
#: lab-camera scenes, whose grains sit in rows 1.2 d apart, give 0.80 and are not a dense
#: bed. The spread: the relative uncertainty given to the ratio.
PEAK_TO_DIAMETER = 0.935
PEAK_TO_DIAMETER_SPREAD = 0.05


@dataclass(frozen=True)
class GrainSize:
    """The grain diameter read from the images.

    Attributes
    ----------
    d_m, d_err_m : float
        Grain diameter and its uncertainty, metres.
    d_px : float
        The same in pixels.
    n_frames : int
        Frames measured.
    method : str
    """

    d_m: float
    d_err_m: float
    d_px: float
    n_frames: int
    method: str = "bed texture autocorrelation, neighbour peak"

    def to_dict(self) -> dict:
        return asdict(self)


def bed_mask(shape: tuple[int, int], drum: DrumFrame, *, theta_rad: float, rotation: str,
             H_m: float, margin_m: float) -> np.ndarray:
    """Pixels of the bed at least ``margin_m`` below the surface and inside the wall."""
    h, w = shape
    y, x = np.mgrid[0:h, 0:w]
    X, Y = drum.to_drum(x, y)
    _, z = surface_coordinates(X, Y, theta_rad, rotation, drum.radius_m)
    r = np.hypot(X, Y)
    return (z < H_m - margin_m) & (r < drum.radius_m - margin_m)


def autocorrelation_profile(image: np.ndarray, mask: np.ndarray, max_lag_px: int) -> np.ndarray:
    """Radial mean of the masked, normalised autocorrelation of ``image`` over ``mask``.

    Returns the values at integer lags ``0 .. max_lag_px`` (1 at zero lag).
    """
    f = np.asarray(image, dtype=float)
    m = np.asarray(mask, dtype=bool)
    rows, cols = np.nonzero(m)
    if rows.size == 0:
        return np.full(max_lag_px + 1, np.nan)
    # crop to the mask's box (the FFT's size), padded against wrap-round
    r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    f, m = f[r0:r1, c0:c1], m[r0:r1, c0:c1].astype(float)
    g = np.where(m > 0, f - f[m > 0].mean(), 0.0)
    shape = (f.shape[0] + max_lag_px + 1, f.shape[1] + max_lag_px + 1)
    fg, fm = np.fft.rfft2(g, shape), np.fft.rfft2(m, shape)
    num = np.fft.irfft2(fg * np.conj(fg), shape)
    den = np.fft.irfft2(fm * np.conj(fm), shape)
    L = max_lag_px
    num = np.fft.fftshift(num)
    den = np.fft.fftshift(den)
    cy, cx = shape[0] // 2, shape[1] // 2
    num = num[cy - L:cy + L + 1, cx - L:cx + L + 1]
    den = den[cy - L:cy + L + 1, cx - L:cx + L + 1]
    ac = np.where(den > 0.5 * den.max(), num / np.maximum(den, 1e-12), np.nan)
    ac /= ac[L, L]
    yy, xx = np.mgrid[-L:L + 1, -L:L + 1]
    lag = np.rint(np.hypot(yy, xx)).astype(int)
    ok = np.isfinite(ac) & (lag <= L)
    sums = np.bincount(lag[ok], ac[ok], minlength=L + 1)
    counts = np.bincount(lag[ok], minlength=L + 1)
    return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)[: L + 1]


def _first_extremum(p: np.ndarray, start: int, sign: float) -> float:
    """Lag of the first minimum (``sign`` 1) or maximum (-1) at or after ``start``, refined by
    a parabola through it and its neighbours; NaN if there is none."""
    for i in range(max(1, start), len(p) - 1):
        a, b, c = sign * p[i - 1], sign * p[i], sign * p[i + 1]
        if np.isfinite([a, b, c]).all() and b <= a and b < c:
            den = a - 2 * b + c
            return i + (float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if den > 0 else 0.0)
    return float("nan")


def grain_diameter_from_profile(profile: np.ndarray) -> float:
    """The grain diameter in pixels from an autocorrelation profile, or NaN.

    The lag of the neighbour peak (the first maximum after the first minimum) times
    :data:`PEAK_TO_DIAMETER`.
    """
    p = np.asarray(profile, dtype=float)
    low = _first_extremum(p, 1, 1.0)
    if not np.isfinite(low):
        return float("nan")
    return PEAK_TO_DIAMETER * _first_extremum(p, int(low) + 1, -1.0)


def estimate_grain_diameter(frames, drum: DrumFrame, surfaces, *,
                            max_d_frac: float = 0.25) -> GrainSize | None:
    """The grain diameter from the bed's texture in ``frames`` (one estimate per frame).

    Parameters
    ----------
    frames : sequence of (h, w) arrays
        Grey frames.
    drum : DrumFrame
    surfaces : sequence of SurfaceLine
        Each frame's surface line, found without a grain size (``ok`` need not be set: the
        line only bounds the bed, with a margin of 6 % of the radius; frames without a line
        are skipped).
    max_d_frac : float
        Largest grain searched, as a fraction of the drum radius.

    Returns
    -------
    GrainSize or None
        None when no frame gave an estimate.
    """
    max_lag = max(8, int(max_d_frac * drum.radius_px))
    est = []
    for frame, s in zip(frames, surfaces, strict=False):
        if not (math.isfinite(s.theta_rad) and math.isfinite(s.H_m)):
            continue
        rotation = rotation_from_rise(bool(s.rises_to_the_right))
        mask = bed_mask(np.shape(frame), drum, theta_rad=s.theta_rad, rotation=rotation,
                        H_m=s.H_m, margin_m=0.06 * drum.radius_m)
        if np.count_nonzero(mask) < 16 * max_lag:
            continue
        d_px = grain_diameter_from_profile(autocorrelation_profile(frame, mask, max_lag))
        if np.isfinite(d_px):
            est.append(d_px)
    if not est:
        return None
    est = np.asarray(est)
    d_px = float(np.median(est))
    spread = 1.4826 * float(np.median(np.abs(est - d_px))) / math.sqrt(len(est))
    err_px = math.hypot(spread, PEAK_TO_DIAMETER_SPREAD * d_px)
    return GrainSize(d_px * drum.m_per_px, err_px * drum.m_per_px, d_px, int(len(est)))
