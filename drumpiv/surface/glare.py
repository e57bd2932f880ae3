"""Glare on the glass: bright, fixed regions that are not bed, found from a few frames.

Takes a few greyscale frames and the drum (:class:`~drumpiv.camera.drum_frame.DrumFrame`);
gives the automatic exclusion mask that ``analyze`` ANDs with the user's ``--mask``.
It sits with the surface detector because it separates bed from not-bed the same way (the
detector's smoothing and Otsu threshold) and is judged by the same scenes.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from drumpiv.surface.detect import _otsu

__all__ = ["static_glare"]


def static_glare(
    frames,
    drum,
    grain_px: float,
    *,
    still: float = 0.2,
    frozen: float = 0.05,
    min_frames: int = 5,
) -> np.ndarray | None:
    """Fixed bright glare on the glass, found from a few frames: the automatic ``--mask``.

    Glare is fixed in the image while the grains move: a pixel inside the drum that is bright
    in every frame (its mean above Otsu's threshold of the mean image) and hardly changes
    (temporal standard deviation below ``still`` times the median one of the bright pixels,
    i.e. of the moving bed) is glass, not bed. Only such still regions that hold a saturated
    core of at least a quarter grain's area are kept: a core hardly changes at all (below
    ``frozen`` times the bed's deviation; measured: glare 0.01 x, the slow bed along the
    zero-velocity line or at the rotation axis 0.1 x and more), so grains that move slowly are
    never taken for glass.
    Kept regions are grown by half a grain diameter (their blurred edge). All frames smoothed at
    the grain scale first (the surface detector's smoothing).

    Returns
    -------
    (h, w) bool array, True where excluded, or None: too few frames, nothing found, a dark bed
    (back-lit drum: the bright part is the empty drum, still by nature), or no motion in most
    of the bright drum to tell glass from a still bed.
    """
    frames = [np.asarray(f) for f in frames]
    if len(frames) < min_frames or frames[0].ndim != 2:
        return None
    h, w = frames[0].shape
    cx, cy = drum.center_px
    R = drum.radius_px
    x0, x1 = max(int(cx - R), 0), min(int(math.ceil(cx + R)) + 1, w)
    y0, y1 = max(int(cy - R), 0), min(int(math.ceil(cy + R)) + 1, h)
    if x1 - x0 < 8 or y1 - y0 < 8:
        return None
    sig = max(0.7, 0.2 * grain_px)
    jj, ii = np.meshgrid(np.arange(x0, x1), np.arange(y0, y1))
    X, Y = drum.to_drum(jj, ii)
    r_px = np.hypot(X, Y) / drum.m_per_px
    inside = r_px < 0.98 * R
    # smoothed over the drum's interior only (a normalised convolution): a bright ring blurred
    # into the drum is bright and still too, and was taken for glare (random scenes 016 and
    # 021, drawn without glare: a 7 972 px band at 0.85-0.98 R, the ring's halo over a black
    # back, with the warning)
    within = (r_px < R).astype(np.float32)
    weight = np.maximum(cv2.GaussianBlur(within, (0, 0), sig), 1e-3)
    s1 = np.zeros((y1 - y0, x1 - x0), np.float64)
    s2 = np.zeros_like(s1)
    for f in frames:
        c = f[y0:y1, x0:x1].astype(np.float32)
        b = (cv2.GaussianBlur(c * within, (0, 0), sig) / weight).astype(np.float64)
        s1 += b
        s2 += b * b
    n = len(frames)
    mean = s1 / n
    std = np.sqrt(np.maximum(s2 / n - mean * mean, 0.0))
    vals = mean[inside]
    if vals.size < 64 or not np.ptp(vals) > 0:
        return None
    thr = _otsu(vals)
    bright = inside & (mean > thr)
    low = inside & (Y / drum.m_per_px < -0.8 * R)  # the lowest cap: always bed
    if not bright.any() or not low.any() or np.mean(mean[low] > thr) < 0.5:
        return None  # a dark bed on a bright drum: the bright part is the still empty drum
    ref = float(np.median(std[bright]))
    still_px = bright & (std < still * ref)
    if still_px.sum() > 0.5 * bright.sum():
        return None  # most of the bright drum is still: no moving bed to tell glass from
    core = still_px & (std < frozen * ref)
    n_core, core_lab, stats, _ = cv2.connectedComponentsWithStats(core.astype(np.uint8))
    big = stats[:, cv2.CC_STAT_AREA] >= 0.25 * math.pi / 4.0 * grain_px**2
    big[0] = False
    core &= big[core_lab]
    if not core.any():
        return None
    n_lab, labels = cv2.connectedComponents(still_px.astype(np.uint8), connectivity=8)
    keep = np.zeros(n_lab, bool)
    keep[np.unique(labels[core])] = True
    keep[0] = False
    region = keep[labels]
    r = max(1, int(math.ceil(0.5 * grain_px)))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    region = cv2.dilate(region.astype(np.uint8), kernel).astype(bool) & inside
    if not region.any():
        return None
    out = np.zeros((h, w), bool)
    out[y0:y1, x0:x1] = region
    return out
