"""Frames the decoder mangled: found by what no flow can change, the still part of the picture.

Takes grey frames; gives a :class:`StillReference` (the pixels that stay still across frames
sampled over the video, and their levels) and, per frame, whether it is damaged
(:meth:`StillReference.damaged`).

A few bytes lost in an H.264 file (an SD card, a copy gone wrong) break one slice of one frame:
from the macroblock where the error is to the end of the slice, the decoder conceals what it
could not read (stripes, blocks of another place or time), and every later frame that predicts
from it carries the damage until the next key frame. The grains move, so a frame of the bed
cannot be told wrong by itself; but much of the picture does not move at all (the drum's face,
its rim, the empty part of the drum, the lab behind), and a flow cannot reach it. A frame is
damaged when many of those still pixels differ from their reference by far more than noise or
compression; a flicker of the light moves them all together (the frame's median offset is
removed first). Which pixels are still is read from the sampled frames themselves (they agree
there), so nothing is assumed of the set-up.

Not found this way: damage confined to the moving bed (concealment that copies the still part
right and misplaces the grains), and damage already present in most sampled frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Rows and columns between the pixels compared (a frame's damage covers whole rows of
#: macroblocks, 16 px high: every 4th row and 2nd column sees it, at 1/8 of the cost).
ROW_STEP, COL_STEP = 4, 2
#: A pixel is still when all but :data:`OUTLIER_SAMPLES` of the sampled frames are within this
#: many grey levels (8 bit) of their median, after each frame's median offset.
STEADY_LEVELS = 8
#: The fraction of the sampled frames allowed to disagree there: damaged samples (a damaged
#: run of frames can cover several samples, and carries the same damage from one to the next).
OUTLIER_SAMPLES = 1 / 3
#: A still pixel has changed when it differs from the reference by more than this many grey
#: levels (8 bit) after the frame's median offset: H.264 noise on a still background is a level
#: or two, the concealed blocks tens of levels.
CHANGED_LEVELS = 24
#: A frame is damaged when more than this fraction of its still pixels changed (the damage
#: seen on the test videos covers 1-13 % of them), or more than 4x the fraction typical of the
#: sampled frames (a background that does move a little: reflections, a rotating face).
DAMAGED_FRACTION = 0.004
#: Below this many still pixels to compare (a drum filling the frame) there is no check.
MIN_STILL_PIXELS = 2000
#: At most this many are compared (evenly spread): the cost per frame stays that of 720p at 4K.
MAX_STILL_PIXELS = 100_000


@dataclass(frozen=True)
class StillReference:
    """The still pixels of a video and the levels they have; see :func:`still_reference`.

    Attributes
    ----------
    index : ndarray of int
        Flat indices (into ``frame.ravel()``) of the pixels compared.
    levels : ndarray of float32
        Their reference levels (the median over the sampled frames).
    threshold : float
        Fraction of changed pixels above which a frame is damaged.
    scale : float
        Grey levels per 8-bit level (257 for 16-bit frames).
    """

    index: np.ndarray
    levels: np.ndarray
    threshold: float
    scale: float

    def changed_fraction(self, frame: np.ndarray) -> float:
        """Fraction of the still pixels of ``frame`` that moved away from the reference."""
        v = frame.ravel()[self.index].astype(np.float32) - self.levels
        v -= np.median(v[::16])  # a flicker of the light moves every pixel together
        return float(np.count_nonzero(np.abs(v) > CHANGED_LEVELS * self.scale)) / v.size

    def damaged(self, frame: np.ndarray) -> bool:
        """Whether ``frame`` is damaged: its still pixels changed as no flow changes them."""
        return self.changed_fraction(frame) > self.threshold


def still_reference(frames, margin_px: float = 0.0) -> StillReference | None:
    """The still pixels of a video, and their levels, from frames sampled across it; or None.

    Parameters
    ----------
    frames : sequence of ndarray
        Grey frames (at least 5; the sampled frames of ``analyze``, far enough apart in time
        for the grains to have moved). Their median is the reference, so damaged frames
        among them (up to :data:`OUTLIER_SAMPLES`) do not change it.
    margin_px : float
        Pixels within this distance of a moving one are not compared (a grain diameter: the
        grains near the surface reach a little further than the samples show).

    Returns
    -------
    StillReference or None
        None when there are fewer than 5 frames or fewer than :data:`MIN_STILL_PIXELS` still
        pixels (a frame full of moving grains): no check then.
    """
    import cv2

    frames = [np.asarray(f) for f in frames]
    if len(frames) < 5 or frames[0].ndim != 2:
        return None
    h, w = frames[0].shape
    scale = 257.0 if frames[0].dtype == np.uint16 else 1.0
    sub = np.stack([f[::ROW_STEP, ::COL_STEP] for f in frames]).astype(np.float32)
    levels = np.median(sub, axis=0)
    dev = sub - levels
    dev -= np.median(dev.reshape(len(frames), -1), axis=1)[:, None, None]
    keep = len(frames) - 1 - int(OUTLIER_SAMPLES * len(frames))  # the largest spread kept
    spread = np.partition(np.abs(dev), keep, axis=0)[keep]
    still = (spread <= STEADY_LEVELS * scale).astype(np.uint8)
    ky, kx = (int(math.ceil(margin_px / step)) for step in (ROW_STEP, COL_STEP))
    if ky or kx:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * kx + 1, 2 * ky + 1))
        still = cv2.erode(still, kernel, borderType=cv2.BORDER_REPLICATE)
    rr, cc = np.nonzero(still)
    if rr.size < MIN_STILL_PIXELS:
        return None
    if rr.size > MAX_STILL_PIXELS:
        pick = np.linspace(0, rr.size - 1, MAX_STILL_PIXELS).astype(np.intp)
        rr, cc = rr[pick], cc[pick]
    index = (rr * ROW_STEP * w + cc * COL_STEP).astype(np.intp)
    ref = StillReference(index, levels[rr, cc], DAMAGED_FRACTION, scale)
    # what the sampled frames themselves show (a background that moves a little): the
    # middle one, so that a damaged sample does not set the bar
    seen = sorted(ref.changed_fraction(f) for f in frames)
    typical = seen[len(seen) // 2]
    return StillReference(index, ref.levels, max(DAMAGED_FRACTION, 4.0 * typical), scale)


def time_ranges(frames, time_of) -> list[tuple[float, float]]:
    """Runs of consecutive frame indices as ``(first_time_s, last_time_s)`` pairs."""
    idx = np.unique(np.asarray(list(frames), dtype=int))
    if idx.size == 0:
        return []
    runs = np.split(idx, np.nonzero(np.diff(idx) != 1)[0] + 1)
    return [(float(time_of(int(r[0]))), float(time_of(int(r[-1])))) for r in runs]
