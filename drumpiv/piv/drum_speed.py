"""The drum speed Omega read from the video: the deep bed turns with the drum.

Takes grey frames, their times, the :class:`~drumpiv.camera.drum_frame.DrumFrame` and the
surface line (angle, rotation sense); gives a :class:`DrumSpeed` (Omega and its standard
error, rad/s).

Method
------
Near the wall the bed moves with the drum as a rigid body: on any line parallel to the surface
at height ``z`` above the wall (the surface frame of ``docs/conventions.md``), the grains move
along ``e_x`` at ``v_x = -Omega (R - z)``, whatever their ``x_s`` (a rigid rotation's ``e_x``
component depends on ``z`` only). So a band of the deep bed, resampled in the surface frame
(:func:`bed_strip`), slides uphill by ``Omega (R - z) dt`` between two frames.

The band lies 0.5-3 grain diameters above the wall on Sigma (:data:`BAND_CENTRES_D`), where
the flowing layer's relative velocity is a small fraction of the drum's (the model's
``1 + tanh(xi (z - z_s)/lambda - xi)`` vanishes there). Its slide is measured between frames
far apart in time (a long baseline, :data:`TARGET_TURN_RAD` of drum turn: tens of pixels), so
that the registration's sub-pixel error is a small fraction of it: the consecutive-frame PIV
of the profile, ~1 px per pair with errors of a few hundredths of a pixel, cannot give 1 %.
The whole-pixel slide is the peak of OpenCV's normalised cross-correlation
(``cv2.matchTemplate``); the rest, with the band's affine map (the slide grows with ``z``,
and a rigid turn tilts the rows), Lucas-Kanade on the grey levels (:func:`band_slide_px`). A
first estimate from consecutive frames picks the baseline (:func:`baseline_frames`); pairs
of a few different gaps average out the registration's dependence on the fractional pixel.

Measured on the known-truth videos at 1-10 rpm (issue #20): within +1.1 % on drumpiv's
synthetic drums, -1.3 % on the lab-camera scenes (at 1 rpm, whose flowing layer creeps down to
the wall), -0.7 % on a filmed DEM run (15 rpm); hence :data:`SYSTEMATIC_REL`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from drumpiv.camera.drum_frame import DrumFrame, drum_coordinates

__all__ = [
    "DrumSpeed",
    "frame_intervals",
    "bed_bands",
    "bed_strip",
    "band_slide_px",
    "baseline_frames",
    "drum_speed_from_strips",
]

#: Drum turn between the two frames of a measuring pair, rad: long enough for the slide to be
#: tens of pixels (the registration's error, ~0.04 px on sharp-edged grains, is then ~0.3 %),
#: short enough for the patch to stay near Sigma (bed_strip's polar grid makes a rigid turn a
#: pure slide; a bed that slides in rows parallel to the surface turns slower away from Sigma,
#: by cos^2 of the angle from it).
TARGET_TURN_RAD = 0.1
#: Centres of the bands above the wall on Sigma, in grain diameters, and their height (one
#: tall band: thin ones are biased by where in them the grains' texture happens to lie).
BAND_CENTRES_D = (1.75,)
BAND_HEIGHT_D = 2.5
#: Length of the compared patch along the surface, grain diameters.
PATCH_LENGTH_D = 2.5
#: Rows searched above and below the patch, px (a rigid turn also moves the patch along e_z by
#: ~alpha x_s).
Z_MARGIN_PX = 3
#: Correlation peaks below this are not the same grains.
MIN_PEAK = 0.5
#: Pairs measured at the long baseline.
N_PAIRS = 24
#: The method's own error, relative, added to the pairs' spread in the standard error: on
#: the known-truth videos (issue #20, 1-10 rpm) it was within +1.1 % (drumpiv's synthetic
#: drums, whose texture runs ~0.8 % ahead of their grains near the wall) and -1.3 % (the
#: lab-camera scenes at 1 rpm, whose flowing layer creeps down to the wall).
SYSTEMATIC_REL = 0.01


@dataclass(frozen=True)
class DrumSpeed:
    """The drum speed measured from the deep bed.

    Attributes
    ----------
    omega_rad_s, omega_err_rad_s : float
        Omega (magnitude) and its standard error, rad/s: the spread of the pairs' values over
        the square root of their number, and the method's own :data:`SYSTEMATIC_REL`.
    n_pairs : int
        Frame pairs measured at the long baseline.
    gap_frames : int
        Frames between the two images of a pair.
    z_bands_m : tuple of float
        Heights above the wall (on Sigma) of the bands' centres.
    n_frames_retimed : int
        Frames of a constant-rate file whose motion says the camera dropped or repeated the
        frame before them (:func:`frame_intervals`); the pairs' times were corrected.
    """

    omega_rad_s: float
    omega_err_rad_s: float
    n_pairs: int
    gap_frames: int
    z_bands_m: tuple
    n_frames_retimed: int = 0

    def to_dict(self) -> dict:
        d = asdict(self)
        d["z_bands_m"] = [float(z) for z in self.z_bands_m]
        return d


def bed_bands(d_m: float, H_m: float) -> list[tuple[float, float]]:
    """The ``(z_lo, z_hi)`` of the measuring bands (m above the wall), those below 0.35 H.

    Raises ``ValueError`` when the bed is too shallow for one (H < ~5 grains).
    """
    bands = [((c - 0.5 * BAND_HEIGHT_D) * d_m, (c + 0.5 * BAND_HEIGHT_D) * d_m)
             for c in BAND_CENTRES_D]
    bands = [b for b in bands if 0.5 * (b[0] + b[1]) <= 0.35 * H_m]
    if not bands:
        raise ValueError(f"the bed ({H_m:.3g} m) is too shallow for grains of {d_m:.3g} m")
    return bands


def bed_strip(frame: np.ndarray, drum: DrumFrame, *, theta_rad: float, rotation: str,
              z_m: tuple[float, float], x_s_m: tuple[float, float]) -> np.ndarray:
    """The frame resampled on a grid of the surface frame, one drum pixel per step.

    Parameters
    ----------
    frame : (h, w) array
        A grey frame.
    drum : DrumFrame
    theta_rad, rotation : float, str
        The surface line's angle and the rotation sense (its frame, ``surface_basis``).
    z_m, x_s_m : (float, float)
        Ranges of height above the wall and of position along the surface (downhill > 0).

    Returns
    -------
    (n_z, n_x) float32 array
        Rows: ``z`` increasing; columns: ``x_s`` increasing; bicubic interpolation.
    """
    import cv2

    step = drum.m_per_px
    z = np.arange(z_m[0], z_m[1] + 0.5 * step, step)
    xs = np.arange(x_s_m[0], x_s_m[1] + 0.5 * step, step)
    XS, Z = np.meshgrid(xs, z)
    X, Y = drum_coordinates(XS, Z, theta_rad, rotation, drum.radius_m)
    x_px, y_px = drum.to_image(X, Y)
    return cv2.remap(np.asarray(frame, dtype=np.float32), x_px.astype(np.float32),
                     y_px.astype(np.float32), cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)


def band_slide_px(a: np.ndarray, b: np.ndarray, *, template_cols: tuple[int, int],
                  turn_rad: float = 0.0, z_margin_px: int = Z_MARGIN_PX) -> tuple[float, float]:
    """How far the middle row of the patch ``a[:, c0:c1]`` (rows trimmed by the margin) slid
    along ``x_s`` in ``b``, px.

    ``a`` and ``b`` are strips of the same grid (:func:`bed_strip`). The deep bed's motion
    over a band is affine: the slide grows with the height (``d dx/dz = Omega dt``, the
    solid-body line's slope) and, in a rigid turn, the rows tilt (``d dz/dx = -Omega dt``).
    Fitting the whole map measures the slide of the patch's middle row, wherever its texture
    lies (a patch whose texture sits on its lower rows would otherwise report their slide).
    The whole-pixel slide is the peak of the normalised cross-correlation; the rest and the
    map are Lucas-Kanade (Gauss-Newton on the grey levels, from ``turn_rad`` = Omega dt as
    the first guess of the slopes). Returns ``(dx_px, peak)`` (> 0 downhill; NaN where the
    search fails).
    """
    import cv2

    c0, c1 = template_cols
    m = int(z_margin_px)
    tpl = np.ascontiguousarray(a[m:a.shape[0] - m, c0:c1])
    if tpl.size == 0 or b.shape[0] < tpl.shape[0] or b.shape[1] < tpl.shape[1] or tpl.std() == 0:
        return float("nan"), float("nan")
    ncc = cv2.matchTemplate(np.ascontiguousarray(b), tpl, cv2.TM_CCOEFF_NORMED)
    r, c = np.unravel_index(int(np.argmax(ncc)), ncc.shape)
    peak = float(ncc[r, c])
    h, w = tpl.shape
    zz, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    zr, xr = zz - 0.5 * (h - 1), xx - 0.5 * (w - 1)  # about the patch's middle
    # p = (dx, dz, a, b): b's pixel for the patch's (x, z) is
    # (x + c0 + dx + a z_r, z + m + dz + b x_r)
    p = np.array([float(c - c0), float(r - m), turn_rad, -turn_rad])
    inner = (slice(1, -1), slice(1, -1))
    for _ in range(12):
        map_x = (xx + c0 + p[0] + p[2] * zr).astype(np.float32)
        map_z = (zz + m + p[1] + p[3] * xr).astype(np.float32)
        patch = cv2.remap(b, map_x, map_z, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
        gz, gx = np.gradient(patch)
        J = np.stack([gx[inner], gz[inner], (gx * zr)[inner], (gz * xr)[inner]], -1)
        J = J.reshape(-1, 4).astype(float)
        err = (patch - tpl)[inner].ravel().astype(float)
        JTJ = J.T @ J
        if not np.linalg.cond(JTJ) < 1e12:
            return float("nan"), peak
        step = np.linalg.solve(JTJ, -J.T @ err)
        p += step
        if abs(p[0] - (c - c0)) > 2.0 or abs(p[1] - (r - m)) > 2.0:  # left the peak
            return float("nan"), peak
        if abs(step[0]) < 1e-3 and abs(step[1]) < 1e-3:
            break
    return float(p[0]), peak


def _half_chord_m(R_m: float, z_m: float) -> float:
    """Half the chord of the drum at height ``z`` above the wall on Sigma."""
    return math.sqrt(max(0.0, R_m * R_m - (R_m - z_m) ** 2))


def strip_layout(drum: DrumFrame, d_m: float, z_band: tuple[float, float],
                 slide_m: float, tolerance: float = 0.5
                 ) -> tuple[tuple[float, float], tuple[int, int]]:
    """The ``x_s`` range of a band's strip and its patch's columns, for a slide of ``slide_m``.

    The patch (``PATCH_LENGTH_D`` long) starts downhill of Sigma by half the slide, so that
    the pair's two patches straddle Sigma; the strip reaches uphill past it by the slide and
    ``tolerance`` of it more (the first estimate of Omega it comes from is rough), and both
    stay inside the drum (the chord at the band's foot, a quarter grain from the wall).
    """
    px = drum.m_per_px
    L = PATCH_LENGTH_D * d_m
    reach = _half_chord_m(drum.radius_m, z_band[0]) - 0.25 * d_m
    hi = min(0.5 * slide_m + 0.5 * L + 2 * px, reach)
    lo = max(hi - L - (1 + tolerance) * slide_m - 4 * px, -reach)
    c1 = int(round((hi - 2 * px - lo) / px))
    c0 = max(0, c1 - int(round(L / px)))
    return (lo, hi), (c0, c1)


def max_slide_m(drum: DrumFrame, d_m: float, z_band: tuple[float, float]) -> float:
    """The longest slide a band's strip can follow inside the drum."""
    reach = _half_chord_m(drum.radius_m, z_band[0]) - 0.25 * d_m
    return max(0.0, reach - 0.5 * PATCH_LENGTH_D * d_m - 2 * drum.m_per_px)


def frame_intervals(slides_px, *, tolerance: float = 0.3) -> np.ndarray | None:
    """How many nominal frame intervals each consecutive pair of frames spans, from its slide.

    In a constant-rate file a frame the camera dropped makes one pair span two intervals (a
    slide twice the median) and a frame it repeated none (no slide); a long-baseline pair
    across either is then off by one interval in ``gap`` (-6 % at 3 drops in 90 frames, with
    most pairs spanning one). Returns the intervals (0, 1, 2, 3) when every slide is within
    ``tolerance`` of a whole number of the median slide, else None (the motion is too small or
    too noisy to tell, and the timestamps stand).
    """
    s = np.asarray(slides_px, dtype=float)
    if len(s) < 3 or not np.isfinite(s).all():
        return None
    m = float(np.median(s))
    if not abs(m) > 0:
        return None
    r = s / m
    n = np.rint(r)
    if np.any(np.abs(r - n) > tolerance) or np.any(n < 0) or np.any(n > 3):
        return None
    return n.astype(int)


def baseline_frames(omega_rad_s: float, dt_frame_s: float, *, max_turn_rad: float,
                    target_turn_rad: float = TARGET_TURN_RAD) -> int:
    """Frames between a pair's images for a drum turn of ~``target_turn_rad`` (>= 1)."""
    if not (omega_rad_s > 0 and dt_frame_s > 0):
        return 1
    turn = min(target_turn_rad, max_turn_rad)
    return max(1, int(turn / (omega_rad_s * dt_frame_s)))


def drum_speed_from_strips(strips: dict, times_s: dict, pairs, drum: DrumFrame,
                           bands, layouts, omega_guess_rad_s: float = 0.0
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Omega of each pair and band: ``-slide / ((R - z_c) dt)``.

    ``strips[i][k]`` is frame ``i``'s strip of band ``k``, ``times_s[i]`` its time, ``pairs``
    the ``(i, j)`` measured, ``layouts[k]`` band ``k``'s :func:`strip_layout`,
    ``omega_guess_rad_s`` a first estimate (the slopes' first guess). Returns
    ``(omega, peak)`` arrays of shape ``(n_pairs, n_bands)`` (NaN where a match failed).
    """
    R = drum.radius_m
    out = np.full((len(pairs), len(bands)), np.nan)
    peaks = np.full_like(out, np.nan)
    for p, (i, j) in enumerate(pairs):
        dt = float(times_s[j] - times_s[i])
        for k, (zb, (_, cols)) in enumerate(zip(bands, layouts, strict=True)):
            dx, peak = band_slide_px(strips[i][k], strips[j][k], template_cols=cols,
                                     turn_rad=omega_guess_rad_s * dt)
            peaks[p, k] = peak
            if np.isfinite(dx) and peak >= MIN_PEAK and dt > 0:
                z_c = 0.5 * (zb[0] + zb[1])
                out[p, k] = -dx * drum.m_per_px / ((R - z_c) * dt)
    return out, peaks


def summarize(omega: np.ndarray, gap: int, bands) -> DrumSpeed | None:
    """Omega over the pairs: the median of each pair's value (its bands' mean), its standard
    error the pairs' robust spread over the square root of their number combined with
    :data:`SYSTEMATIC_REL`. None when fewer than 3 pairs were measured."""
    ok = np.isfinite(omega).any(axis=1)
    if np.count_nonzero(ok) < 3:
        return None
    per_pair = np.nanmean(omega[ok], axis=1)
    med = float(np.median(per_pair))
    spread = 1.4826 * float(np.median(np.abs(per_pair - med))) / math.sqrt(len(per_pair))
    err = math.hypot(spread, SYSTEMATIC_REL * abs(med))
    return DrumSpeed(abs(med), err, int(len(per_pair)), int(gap),
                     tuple(0.5 * (b[0] + b[1]) for b in bands))
