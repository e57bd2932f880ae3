"""Which detector a video's surface comes from: its brightness, or what moves.

Takes the surfaces of the frames sampled across one video found both ways
(:func:`~drumpiv.surface.detect.detect_surface` on the frames, and
:func:`~drumpiv.surface.background.detect_moving_surface` against their still background);
gives a :class:`DetectorChoice`: the method the whole video is measured with, and the
warnings that say why when it is not the plain one.

The brightness detector is the sharper where it works (the threshold on the frame itself, to a
fraction of a pixel on real back-lit footage), so it is kept whenever it finds the surface and
what moves agrees with it. What moves is taken when the brightness finds no surface (a grey
back, grains barely brighter than it, glare brighter than the bed). When both find one and
they disagree in angle, a warning says by how much: one of them is misled (glare or a mark at
the surface misleads the brightness; grains that hardly move at the top mislead the motion)
and the angle is not known better than that. The one kept then is the one whose median angle
the sampled frames measure the better (:func:`theta_scatter_deg`): in a rolling flow the
surface is steady over them, so a detector's frame-to-frame scatter is its own noise, and
what moves is kept on a tie (nothing still misleads it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["DetectorChoice", "choose_detector", "theta_scatter_deg", "median_error_deg",
           "span_warning", "band_motion_agreement", "DISAGREE_DEG", "BAND_DECIDES"]

#: Brightness and motion surfaces further apart in angle than this (degrees, medians over the
#: sampled frames) are reported as disagreeing.
DISAGREE_DEG = 0.5


@dataclass(frozen=True)
class DetectorChoice:
    """The surface detector of one video.

    Attributes
    ----------
    method : {"brightness", "motion"}
    lines : list of SurfaceLine
        The sampled frames' surfaces by that method.
    background : StillBackground or None
        The still background for ``"motion"`` (the pass detects every frame against it).
    warnings : tuple of dict
        ``{"code", "message"}``: ``surface_from_motion``, ``surface_disagrees``,
        ``surface_from_span`` (:func:`span_warning`).
    numbers : dict
        For ``run.json``: frames with a surface and median angle by each method.
    refinements : tuple of str
        For ``"motion"``: the sharper detections the pass tries after what moves alone
        (:func:`~drumpiv.surface.background.refinements_kept` of the sampled frames).
    reference_theta_rad : float or None
        For ``"motion"``: the median angle of the sampled frames by what moves alone, that
        the pass checks a refinement against besides its frame's own line
        (:func:`~drumpiv.surface.background.median_alone_theta_rad`).
    """

    method: str
    lines: list
    background: object = None
    warnings: tuple = ()
    numbers: dict = field(default_factory=dict)
    refinements: tuple = ()
    reference_theta_rad: float | None = None


def _summary(lines) -> tuple[int, float]:
    ok = [ln for ln in lines if ln.ok]
    if not ok:
        return 0, math.nan
    return len(ok), float(np.median(np.degrees([ln.theta_rad for ln in ok])))


def theta_scatter_deg(lines) -> float:
    """Frame-to-frame scatter of the surface angle over a video's sampled frames, degrees.

    A robust standard deviation (1.4826 times the median absolute deviation from the median)
    of ``theta`` over the frames with an ``ok`` surface, so that one frame misled by a passing
    glint does not count more than its share. NaN with fewer than 3 such frames.

    Parameters
    ----------
    lines : sequence of SurfaceLine

    Returns
    -------
    float
    """
    theta_deg = np.degrees([ln.theta_rad for ln in lines if ln.ok])
    if theta_deg.size < 3:
        return math.nan
    return float(1.4826 * np.median(np.abs(theta_deg - np.median(theta_deg))))


def median_error_deg(lines) -> float:
    """How well a video's sampled frames measure the median surface angle, degrees: the
    scatter (:func:`theta_scatter_deg`) over the square root of the frames with a surface,
    times 1.2533 (the median's error of a normal sample). NaN with fewer than 3 frames."""
    n_ok = sum(1 for ln in lines if ln.ok)
    scatter = theta_scatter_deg(lines)
    return 1.2533 * scatter / math.sqrt(n_ok) if n_ok >= 3 else math.nan


#: How far the envelope of the top grains over the sampled frames lies above the surface,
#: grain diameters, measured on random scene 011 (its span line: chord H +5.3 mm, H at Sigma
#: +8.2 mm, grains of 25 mm; theta +0.10 deg): said in the ``surface_from_span`` warning.
SPAN_HIGH_D = (0.2, 0.3)


def span_warning(kept) -> dict | None:
    """The ``surface_from_span`` warning, or None when no sampled frame's surface is the bed's
    extent over the sampled frames (``"span"`` in ``kept``,
    :meth:`~drumpiv.surface.background.StillBackground.span`)."""
    kept = list(kept)
    n_span = kept.count("span")
    if not n_span:
        return None
    msg = (f"in {n_span} of {len(kept)} sampled frames the grains moved too little between "
           "frames to show the bed, and the surface is the envelope of the top grains over the "
           "sampled frames (the bed's extent): one line for all such frames, also in the pass. "
           "There theta is not measured frame by frame: its scatter is none and the regime "
           "(rolling, slumping) is not judged from it; a change of the surface over the "
           "sample is not seen. The envelope lies above the surface (random scene 011: by "
           f"{SPAN_HIGH_D[0]:.1f} d on the chord, {SPAN_HIGH_D[1]:.1f} d at Sigma), and H, z "
           "and the profile's z/H with it; a curved envelope is refused")
    return {"code": "surface_from_span", "message": msg}


#: The band between the two lines decides which one is misled where this fraction of its pixels
#: (or fewer) sides with one of them (see :func:`band_motion_agreement`); nearer one half it does
#: not tell, and the steadier line is kept.
BAND_DECIDES = 0.35
#: Fewer band pixels than this many grain areas (over all the sampled frames) decide nothing.
BAND_MIN_GRAINS = 2.0


def _plan_of(background):
    """The detector's working grid of a still background."""
    from drumpiv.surface.detect import _plan

    drum, shape, grain_px, work_px, rim_margin = background.key
    return _plan(drum, shape, work_px, grain_px, rim_margin)


def _below(line, X, Y, m_per_px):
    """Whether each drum-frame pixel (X, Y; Y up) lies below ``line``."""
    s, c = math.sin(line.theta_rad), math.cos(line.theta_rad)
    nx = -s if line.rises_to_the_right else s  # the line's up-normal
    return X * nx + Y * c < -line.c_m / m_per_px


def band_motion_agreement(bright, moving, background) -> tuple[float, int]:
    """Which of two disagreeing surfaces the bed's motion bears out, from the band between them.

    In each sampled frame where both lines are ``ok``, the pixels of the drum's inside that one
    line puts in the bed and the other above it (the band between them; for lines that differ in
    angle two wedges, one on each side of their crossing) are told moving or still by their
    range over the sampled frames (the log of ``hi - lo`` of the still background, split by
    Otsu's threshold over the inside, as :meth:`StillBackground.span` does): the bed moves
    there (the grains pass, their gaps pass), glare, a reflection or the back do not. The
    line that puts the moving pixels of the band below it and the still ones above it is the
    right one; a line tilted by glare takes still, bright pixels for bed.

    Parameters
    ----------
    bright, moving : list of SurfaceLine
        The sampled frames' surfaces by brightness and against the still background.
    background : StillBackground

    Returns
    -------
    (float, int)
        The fraction of the band's pixels, over those frames, on which the brightness line
        sides with the motion (1 - that fraction for the line of what moves: in the band the
        two lines always disagree), and the band's pixels (working grid) it is measured on
        (NaN, 0 with no band).
    """
    from drumpiv.surface.detect import _otsu

    plan = _plan_of(background)
    drum = background.key[0]
    inside = plan.interior & ~background.never_bed
    log_rng = np.log(np.maximum(background.hi - background.lo, 1e-4))[inside]
    if log_rng.size < 16:
        return math.nan, 0
    moves = log_rng > _otsu(log_rng, lo=float(log_rng.min()), hi=float(log_rng.max()))
    X, Y = plan.X[inside], plan.Y[inside]
    agree = total = 0
    for lb, lm in zip(bright, moving, strict=True):
        if not (lb.ok and lm is not None and lm.ok):
            continue
        below_b = _below(lb, X, Y, drum.m_per_px)
        band = below_b != _below(lm, X, Y, drum.m_per_px)
        total += int(np.count_nonzero(band))
        agree += int(np.count_nonzero(band & (below_b == moves)))
    return (agree / total if total else math.nan), total


def choose_detector(bright, moving, background, *, why_bright: str = "",
                    kept=(), reference_theta_rad: float | None = None) -> DetectorChoice:
    """The detector a video is measured with, from its sampled frames found both ways.

    Parameters
    ----------
    bright : list of SurfaceLine
        The sampled frames by brightness.
    moving : list of SurfaceLine or None
        The same frames against the still background (None: no background could be made).
    background : StillBackground or None
    why_bright : str
        Why the brightness failed, in words (:func:`~drumpiv.surface.detect.why_no_surface`),
        for the warning when what moves is taken instead.
    kept : sequence of str, optional
        Which detection each sampled frame kept against the background
        (:func:`~drumpiv.surface.background.moving_surface_and_refinement`); sets
        ``refinements``.
    reference_theta_rad : float, optional
        The median angle by what moves alone of the sampled frames: ``reference_theta_rad``.

    Returns
    -------
    DetectorChoice
    """
    n = len(bright)
    nb, tb = _summary(bright)
    numbers = {"n_sampled": n, "brightness_ok": nb, "brightness_theta_deg": tb}
    if moving is None or background is None:
        return DetectorChoice("brightness", list(bright), None, (), numbers)
    nm, tm = _summary(moving)
    from drumpiv.surface.background import StillBackground, refinements_kept

    refine = refinements_kept(kept)
    numbers.update(motion_ok=nm, motion_theta_deg=tm, motion_refinements=list(refine),
                   motion_span_frames=list(kept).count("span"),
                   motion_span_curved_frames=list(kept).count("span_curved"))
    if nm == 0 and moving and isinstance(background, StillBackground):
        # the tests that failed against the still background, for the refusal's words
        from drumpiv.surface.detect import why_no_surface

        numbers["motion_why"] = why_no_surface(moving, grain_px=background.key[2], hint=False)
    half = max(1, math.ceil(n / 2))
    if nm < half or (nb >= half and abs(tb - tm) <= DISAGREE_DEG):
        return DetectorChoice("brightness", list(bright), None, (), numbers)
    if nb < half:
        msg = (f"the brightness tells the bed from the back in {nb} of {n} sampled frames"
               + (f" ({why_bright})" if why_bright else "")
               + f"; the surface was found from what moves instead ({nm} of {n} frames): "
               "where the top grains hardly move it may lie up to a grain low")
        span = span_warning(kept)
        return DetectorChoice("motion", list(moving), background,
                              ({"code": "surface_from_motion", "message": msg},)
                              + ((span,) if span else ()), numbers, refine,
                              reference_theta_rad)
    # Both found a surface and they disagree: one is misled. The surface of a rolling flow is
    # steady over the sampled frames, so each one's frame-to-frame scatter is its own noise:
    # the one whose median the frames pin down better is kept (what moves on a tie: nothing
    # still misleads it). Measured on the random stressor scenes (bench/robustness.md):
    # 006 (flicker, noise, vignetting) brightness scatter 0.41 deg, motion 4.0 (what moves
    # alone, 7 px off its line); 008 brightness 0.04, motion 0.25 (its "inside" refinement
    # lies low on the downhill half); the brightness is the closer in both (+0.36 against
    # -0.59, -0.15 against +1.14 deg). Either way the warning says by how much theta is
    # uncertain.
    sb, sm = theta_scatter_deg(bright), theta_scatter_deg(moving)
    eb, em = median_error_deg(bright), median_error_deg(moving)
    numbers.update(brightness_theta_scatter_deg=sb, motion_theta_scatter_deg=sm)
    use_motion = not eb < em  # NaN (too few frames) on the brightness side: what moves
    if list(kept).count("span") > 0.5 * max(nm, 1):
        # the span's line is one line for all frames: its scatter (zero) measures nothing
        use_motion = False
    # Steadiness is a proxy; the band between the two lines is the evidence: glare taken for
    # bed is still there, grains the motion missed move (random 005, glare on Sigma: the
    # brightness +1.09 deg off with scatter 0.10, what moves +0.07 with 0.21; the steadier
    # was the misled one).
    decided = False
    if isinstance(background, StillBackground):
        band_b, band_px = band_motion_agreement(bright, moving, background)
        numbers.update(band_brightness_agreement=band_b, band_px=band_px)
        decided = (band_px * 4**_plan_of(background).n_halvings
                   >= BAND_MIN_GRAINS * math.pi / 4 * background.key[2]**2)
    why = "the steadier over the frames"
    if decided and not BAND_DECIDES < band_b < 1.0 - BAND_DECIDES:
        use_motion = band_b <= BAND_DECIDES
        share = 1.0 - band_b if use_motion else band_b
        why = (f"the one the bed's motion bears out between them ({100 * share:.0f} % of the "
               "band between the two lines moves where it puts the bed and is still where it "
               "does not)")
    steadiness = (f" (scatter {sm if use_motion else sb:.2f} deg in {nm if use_motion else nb} "
                  f"frames against {sb if use_motion else sm:.2f} in {nb if use_motion else nm})")
    msg = (f"the surface found by brightness and the one found from what moves differ by "
           f"{abs(tb - tm):.1f} deg ({tb:.1f} against {tm:.1f} deg, medians of {n} sampled "
           "frames): glare or marks at the surface mislead the first, grains that hardly move "
           "at the top the second; theta is not known better than that. Kept: "
           + ("what moves" if use_motion else "the brightness") + ", " + why + steadiness)
    warn = ({"code": "surface_disagrees", "message": msg},)
    if use_motion:
        span = span_warning(kept)
        return DetectorChoice("motion", list(moving), background,
                              warn + ((span,) if span else ()), numbers, refine,
                              reference_theta_rad)
    return DetectorChoice("brightness", list(bright), None, warn, numbers)
