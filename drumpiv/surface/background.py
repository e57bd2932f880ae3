"""What does not move in a video: the still background the bed is found against.

Takes frames sampled across one video and the drum (:class:`~drumpiv.camera.drum_frame.DrumFrame`);
gives a :class:`StillBackground`, the darkest and brightest each pixel of the drum was over
those frames, with the frames' gain divided out. :func:`~drumpiv.surface.detect.detect_surface`
takes it (``background=``) and looks for the bed in what is left of a frame once the background
is taken out.

In a turning drum the bed moves and the rest does not: the glass, the back, glare and
reflections, a label, the drum's marks. Over frames seconds apart every pixel of the bed sees
grains and the gaps between them pass, while a still pixel keeps its value, whatever that value
is. What a frame holds above a pixel's darkest value (``x - lo``; for a back-lit drum, whose
grains are the dark ones, below its brightest, ``hi - x``) is then the grains of that frame and
nothing else: zero, up to the noise, on anything still however bright (a glare spot brighter
than the grains, a grey back as bright as them, a light ramp, vignetting), and the grains'
contrast against the gaps on the bed. Which of the two is the bed's side: the grains are the bright
side when the part of the drum that moves most is brighter than the part that moves least.

Three things are taken care of:

* **flicker** -- each frame is divided by its own gain (the median of the drum interior): an
  LED's flicker or an exposure change scales the whole frame, the glare with it;
* **saturation** -- a still pixel saturated in some sampled frame (glare, a lit back) does
  not scale with the light (the gain division would make it move) and is never bed; a
  grain's highlight that saturates a bed pixel now and then does not count, for the gaps
  that pass that pixel are darker than the light's swing alone makes a still one;
* **noise** -- the extremes are taken on the detector's smoothed working image (0.2 grain
  diameters), where the sensor's and the codec's noise is a fraction of the grains' contrast.

What it cannot see is a grain that does not move: where the zero-velocity depth z0 lies within
a grain of the surface, the top grains may stay put over the sampled frames, and the bed's edge
is then found below them. ``pipeline.surface_method`` compares the two detections and keeps the
brightness where they agree in angle.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import cv2
import numpy as np

from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.surface.detect import (
    _excluded_work,
    _np_median_in_place,
    _plan,
    _working_image,
    detect_surface,
)

__all__ = ["StillBackground", "still_background", "detect_moving_surface",
           "moving_surface_and_refinement", "median_alone_theta_rad", "refinements_kept",
           "REFINEMENTS", "span_is_straight", "SPAN_STRAIGHT_D"]

#: Smoothing (grain diameters) that merges the grains left by the subtraction into one bed.
MERGE_D = 0.3
#: A pixel this close to its type's largest value is saturated.
_SATURATED = 0.98
#: A pixel saturated in some sampled frame is never bed if it was never darker than this
#: fraction of what the light's swing (the frames' gains) alone allows a still pixel: the
#: margin is the codec's noise and the bed's own share of the gains.
NEVER_DARK = 0.9
#: The least range (a fraction of the frame's gain) :meth:`StillBackground.span` takes the log of.
SPAN_FLOOR = 1e-4
#: The percentile of the range of the working grid (mostly still: the back, the ring, the
#: glass) that a never-bed pixel is given in :meth:`StillBackground.span`.
STILL_Q = 5.0


@dataclass(frozen=True, eq=False)
class StillBackground:
    """The extremes of each working pixel over frames sampled across a video.

    Attributes
    ----------
    lo, hi : (h_w, w_w) float32 arrays
        Darkest and brightest value of each pixel of the detector's smoothed working image,
        over the sampled frames, each frame divided by its gain.
    never_bed : (h_w, w_w) bool array
        Pixels saturated in some sampled frame and no darker in any than the light's swing
        allows (glare, a lit back; :data:`NEVER_DARK`).
    bright_bed : bool
        The grains are the bright side (``x - lo`` is the bed); False for silhouettes
        (``hi - x``).
    n_frames : int
        Frames the extremes were taken over.
    key : tuple
        The working grid's parameters (the drum, the frame size, the grain size in pixels,
        ``work_px``, ``rim_margin``); a frame on another grid is refused.
    """

    lo: np.ndarray
    hi: np.ndarray
    never_bed: np.ndarray
    n_frames: int
    key: tuple
    bright_bed: bool = True
    merge_px: float = 0.0
    over_span: bool = False

    def subtract(self, small: np.ndarray, interior: np.ndarray) -> np.ndarray:
        """What moves in a smoothed working image: what it holds beyond the still background.

        ``small`` is the detector's smoothed working image of one frame, ``interior`` the
        drum's inside on that grid (its median is the frame's gain). For the background
        :meth:`span` gives, the frame's own values do not count: the log of the range.
        """
        if small.shape != self.lo.shape:
            raise ValueError(f"frame grid {small.shape} is not the background's {self.lo.shape}")
        if self.over_span:
            return self._log_range
        x = small * np.float32(1.0 / _gain(small, interior))
        out = x - self.lo if self.bright_bed else self.hi - x
        np.maximum(out, 0.0, out=out)  # a frame outside the sampled range: no more than its edge
        out[self.never_bed] = 0.0
        # what is left is the grains without the gaps between them (a gap is a pixel's
        # darkest): merged into one bed at the grain scale
        return cv2.GaussianBlur(out, (0, 0), self.merge_px) if self.merge_px > 0 else out

    def span(self) -> StillBackground:
        """The same background, whose :meth:`subtract` gives every frame the bed's extent
        over the sampled frames: the log of each pixel's range ``hi - lo`` (made once).

        Where a frame's grains stand out from the darkest values too little (large grains
        that move less than a grain over the sampled span: gaps where a grain has not yet
        moved off its place), the range still holds the whole bed: each of its pixels saw a
        grain and a gap pass, and a still one only the noise. The log makes the two levels
        apart whatever their spread (random scene 011: the still pixels' range 0.013-0.027 of
        the gain, the bed's 0.12-0.64; Otsu's threshold of the range itself, 0.28, split the
        flowing top from the slow deep bed, that of its log, at 0.06, the bed from the rest).
        It is one line for the whole span, not each frame's.
        """
        return self._span

    @cached_property
    def _span(self) -> StillBackground:
        return replace(self, over_span=True)

    @cached_property
    def _log_range(self) -> np.ndarray:
        # the floor is far below any noise (the gains are ~1): it only keeps the log finite
        rng = np.maximum(self.hi - self.lo, np.float32(SPAN_FLOOR))
        if self.never_bed.any() and not self.never_bed.all():
            # a saturated still pixel (never bed) moves by the gain division alone: it is given
            # a still pixel's range (at the floor, Otsu's threshold split it from the rest:
            # random scene 011, no line)
            rng[self.never_bed] = np.percentile(rng[~self.never_bed], STILL_Q)
        return np.log(rng)

    def moving_contrast(self, interior: np.ndarray) -> float:
        """Median range ``hi - lo`` of the lowest fifth of the interior (always bed) over the
        median range of the highest fifth (above the bed unless the drum is full)."""
        rng = (self.hi - self.lo)[interior]
        if rng.size < 10:
            return float("nan")
        q20, q80 = np.percentile(rng, [20, 80])
        return float(q80 / max(q20, 1e-9))


def _gain(small: np.ndarray, interior: np.ndarray) -> float:
    vals = small[interior]  # a copy: partitioned in place for np.median's number
    return max(_np_median_in_place(vals), 1e-6) if vals.size else 1.0


def _saturation(dtype) -> float:
    if dtype == np.uint8:
        return _SATURATED * 255
    if dtype == np.uint16:
        return _SATURATED * 65535
    return np.inf  # float frames have no known ceiling


def still_background(
    frames,
    drum: DrumFrame,
    *,
    grain_diameter_m: float | None = None,
    mask: np.ndarray | None = None,
    work_px: int = 120,
    rim_margin: float = 0.02,
    min_frames: int = 5,
) -> StillBackground | None:
    """The still background of a video, from frames sampled across it.

    Parameters
    ----------
    frames : sequence of (h, w) arrays
        Grey frames spread over the video, far enough apart that the bed moves by a grain or
        more between the first and the last (the frames ``analyze`` samples before its pass).
    drum : DrumFrame
        The drum (sets the working grid, as in :func:`~drumpiv.surface.detect.detect_surface`).
    grain_diameter_m : float, optional
        Grain size, as given to the detector. Default 5 % of the drum radius.
    mask : (h, w) bool array, optional
        Excluded pixels; they take no part in the frames' gains.
    work_px, rim_margin : optional
        As given to :func:`~drumpiv.surface.detect.detect_surface`: the same working grid.
    min_frames : int
        Fewer frames give None.

    Returns
    -------
    StillBackground or None
    """
    frames = [np.asarray(f) for f in frames]
    if len(frames) < min_frames or frames[0].ndim != 2:
        return None
    shape = frames[0].shape
    R = drum.radius_px
    grain_px = 0.05 * R if grain_diameter_m is None else grain_diameter_m / drum.m_per_px
    plan = _plan(drum, shape, int(work_px), float(grain_px), float(rim_margin))
    interior = plan.interior
    if mask is not None:
        interior = interior & ~_excluded_work(mask, plan, shape)
    sat_level = _saturation(frames[0].dtype)
    saturated = np.zeros(plan.interior.shape, bool)
    darkest = np.full(plan.interior.shape, np.inf, np.float32)
    xs, gains = [], []
    for f in frames:
        work = _working_image(f, plan)
        if np.isfinite(sat_level):
            saturated |= work >= sat_level
            np.minimum(darkest, work, out=darkest)
        small = cv2.GaussianBlur(work, (0, 0), plan.blur_w)
        gains.append(_gain(small, interior))
        xs.append(small * np.float32(1.0 / gains[-1]))
    # Saturated, and never darker than the light's own swing allows: a still pixel (glare, a
    # lit back) clipped in the brightest frame is at least min/max gain of that in the
    # darkest. A grain's highlight saturates a bed pixel now and then and the gaps that pass
    # it are darker than that: such a pixel moves, and is bed (drumpiv's own renders: a
    # third of the bed was lost when any saturated pixel was never bed).
    swing = min(gains) / max(gains)
    never = saturated & (darkest >= NEVER_DARK * swing * sat_level)
    del darkest
    stack = np.stack(xs)
    lo, hi = stack.min(axis=0), stack.max(axis=0)
    if never.any():  # the smoothing spreads a saturated core's edge into its neighbours
        r = max(1, int(np.ceil(2.0 * plan.blur_w)))
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        never = cv2.dilate(never.astype(np.uint8), kernel).astype(bool)
    key = (drum, tuple(shape), float(grain_px), int(work_px), float(rim_margin))
    merge = MERGE_D * grain_px / 2**plan.n_halvings
    # Which side the grains are: the bed (where the drum moves most) brighter than the still
    # part (where it moves least: the empty drum, mostly the back) for lit grains, darker for
    # silhouettes. Medians, so that glare on a part of the back does not count.
    rng = (hi - lo)[interior]
    bright = True
    if rng.size >= 10:
        q33, q67 = np.percentile(rng, [33, 67])
        moving = interior & (hi - lo >= q67)
        still = interior & (hi - lo <= q33) & ~never
        if moving.any() and still.any():
            bright = bool(np.median(stack[:, moving]) >= np.median(stack[:, still]))
    return StillBackground(lo, hi, never, len(frames), key, bright, merge)


#: The frame's brightness places the edge only where it agrees in angle with what moves alone
#: (degrees): a glare halo that the brightness takes for bed tilts its line.
REFINE_TOL_DEG = 0.5


#: A line of the bed's extent over the sampled frames (:meth:`StillBackground.span`) whose
#: chord height and local height at Sigma differ by more than this many grain diameters is
#: curved, and no surface. Measured on the span lines of random scenes 011, 025 and 015
#: (chord theta err +0.10, +3.4, +0.4 deg): |H_sigma - H| 0.11, 0.53, 0.90 d (the drawn
#: surfaces: 0, 0.22, 0.41 d). The envelope's curve is not the surface's: the least-squares
#: chord of its smooth curve (as :func:`~drumpiv.surface.detect._chord_of_curve` takes a curved
#: interface's) is off by +1.5 deg on 025 and +1.8 deg on 015 (and +4.2 on the straight 011).
SPAN_STRAIGHT_D = 0.25


def span_is_straight(line, grain_diameter_m: float | None) -> bool:
    """Whether a line found on the bed's extent over the sampled frames may stand for the
    surface: its chord's height ``H_m`` and its local height at Sigma ``H_sigma_m`` within
    :data:`SPAN_STRAIGHT_D` grain diameters.

    The extent is the envelope of where grains were over the sample, not one frame's
    surface: where it is curved its ends or its middle stand apart from the surface by more
    than a grain, and neither its upper line nor its curve's chord gives the surface's
    chord (see :data:`SPAN_STRAIGHT_D`). Without a grain diameter or a local height, False.
    """
    if not grain_diameter_m or not line.ok:
        return False
    dH = abs(line.H_sigma_m - line.H_m)
    return bool(np.isfinite(dH) and dH <= SPAN_STRAIGHT_D * grain_diameter_m)


#: The sharper detections :func:`detect_moving_surface` tries after what moves alone, in order.
REFINEMENTS = ("plain", "inside")
#: A refinement that was kept in fewer than this fraction of a video's sampled frames is not
#: tried in its pass (:func:`refinements_kept`): each try costs a whole detection.
MIN_REFINEMENT_SHARE = 0.1


def detect_moving_surface(frame, drum: DrumFrame, background: StillBackground, *,
                          refinements=REFINEMENTS, reference_theta_rad: float | None = None,
                          **kw):
    """The free surface of one frame found against the video's still background.

    First on what moves alone (:func:`~drumpiv.surface.detect.detect_surface` with
    ``background``, ``refine_brightness=False``): where the bed is, blind to anything still;
    where that finds none, on the bed's extent over the sampled frames
    (:meth:`StillBackground.span`) where that line is straight (:func:`span_is_straight`;
    ``kw`` must then give ``grain_diameter_m``). Then the sharper detections of
    ``refinements`` are tried in turn and the first that is ``ok`` and agrees with it in
    angle within
    :data:`REFINE_TOL_DEG` is kept: ``"plain"``, the frame's brightness alone (the plain
    detector: to a fraction of a pixel, where nothing still misleads it), then ``"inside"``,
    the brightness inside what moves (the grains' own edge, and top grains that move little).
    Otherwise the first. With ``reference_theta_rad`` (the median angle of the video's
    sampled frames by what moves alone, :func:`median_alone_theta_rad`) a refinement is also
    kept where it agrees with that within the tolerance: what moves alone is the noisy one
    (random scene 003, motion blur: alone -0.7 to -1.6 deg off in 6 of 15 sampled frames
    where "inside" was -0.1 to -0.9; kept alone there, theta -0.41 deg). ``kw`` are passed to
    the detector.

    Returns
    -------
    SurfaceLine
    """
    return moving_surface_and_refinement(frame, drum, background, refinements=refinements,
                                         reference_theta_rad=reference_theta_rad, **kw)[0]


def moving_surface_and_refinement(frame, drum: DrumFrame, background: StillBackground, *,
                                  refinements=REFINEMENTS,
                                  reference_theta_rad: float | None = None, **kw):
    """:func:`detect_moving_surface` and which detection it kept: ``(line, which)``, ``which``
    one of ``"alone"`` (what moves alone, or no surface), ``"span"`` (the bed's extent over
    the sampled frames, :meth:`StillBackground.span`, where what moves in the frame alone
    found none), ``"span_curved"`` (no surface: that extent's line is curved,
    :func:`span_is_straight`), ``"plain"``, ``"inside"``."""
    shared = {}  # the frame's working image and what moves in it, made once for all tries
    alone = detect_surface(frame, drum, background=background, refine_brightness=False,
                           _shared=shared, **kw)
    first = "alone"
    if not alone.ok:
        # The frame's grains against the darkest values leave no bed (grains that move less
        # than a grain over the span): the bed's extent over the sampled frames instead
        # (random scenes 011, 015: no surface in any frame by either; over the span theta
        # 27.5 and 38.2 deg for a true 27.7 and 38.1).
        # The range's edge by the threshold alone: the log range holds no grains whose own
        # peak an edge could be taken from (random 024, its 12 span frames of 15: theta
        # -0.80 deg with the grains' edges, -0.44 by the threshold alone)
        span = detect_surface(frame, drum, background=background.span(),
                              refine_brightness=False, _shared=shared,
                              **{**kw, "edge_fraction": None})
        if not span.ok:
            return alone, "alone"
        if not span_is_straight(span, kw.get("grain_diameter_m")):
            return alone, "span_curved"  # no surface; the refusal says why
        alone, first, background = span, "span", background.span()
    tol = np.radians(REFINE_TOL_DEG)
    for name in refinements:
        if name == "plain":
            sharp = detect_surface(frame, drum, _shared=shared, **kw)
        elif name == "inside":
            sharp = detect_surface(frame, drum, background=background, refine_brightness=True,
                                   _shared=shared, **kw)
        else:
            raise ValueError(f"refinements are among {REFINEMENTS}, got {name!r}")
        if sharp.ok and (abs(sharp.theta_rad - alone.theta_rad) <= tol
                         or (reference_theta_rad is not None
                             and abs(sharp.theta_rad - reference_theta_rad) <= tol)):
            return sharp, name
    return alone, first


def median_alone_theta_rad(frames, drum: DrumFrame, background: StillBackground, *,
                           min_frames: int = 3, **kw) -> float | None:
    """The median angle (rad) of the surfaces what moves alone finds on sampled frames.

    The reference a refinement is checked against besides its own frame's line
    (:func:`moving_surface_and_refinement`): a rolling surface is steady over the samples,
    and the median is not misled by the frames where what moves alone strays. None with
    fewer than ``min_frames`` such surfaces. ``kw`` are passed to the detector.
    """
    theta = [ln.theta_rad for ln in (
        detect_surface(f, drum, background=background, refine_brightness=False, **kw)
        for f in frames) if ln.ok]
    return float(np.median(theta)) if len(theta) >= min_frames else None


def refinements_kept(kept, *, min_share: float = MIN_REFINEMENT_SHARE) -> tuple[str, ...]:
    """The refinements worth trying in a video's pass: those kept in at least ``min_share`` of
    its sampled frames (``kept``: the ``which`` of each,
    :func:`moving_surface_and_refinement`), in :data:`REFINEMENTS`' order.

    In a video whose surface is found from what moves the plain brightness mostly fails (that
    is why): trying it on every frame of the pass cost a third of the detector's time for
    nothing.
    """
    kept = list(kept)
    if not kept:
        return REFINEMENTS
    return tuple(r for r in REFINEMENTS
                 if kept.count(r) > 0 and kept.count(r) >= min_share * len(kept))
