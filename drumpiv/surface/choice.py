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
           "span_warning", "DISAGREE_DEG"]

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
    from drumpiv.surface.background import refinements_kept

    refine = refinements_kept(kept)
    numbers.update(motion_ok=nm, motion_theta_deg=tm, motion_refinements=list(refine),
                   motion_span_frames=list(kept).count("span"),
                   motion_span_curved_frames=list(kept).count("span_curved"))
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
    msg = (f"the surface found by brightness and the one found from what moves differ by "
           f"{abs(tb - tm):.1f} deg ({tb:.1f} against {tm:.1f} deg, medians of {n} sampled "
           "frames): glare or marks at the surface mislead the first, grains that hardly move "
           "at the top the second; theta is not known better than that. Kept: "
           + ("what moves" if use_motion else "the brightness")
           + f", the steadier over the frames (scatter {sm if use_motion else sb:.2f} deg "
           f"in {nm if use_motion else nb} frames against {sb if use_motion else sm:.2f} in "
           f"{nb if use_motion else nm})")
    warn = ({"code": "surface_disagrees", "message": msg},)
    if use_motion:
        span = span_warning(kept)
        return DetectorChoice("motion", list(moving), background,
                              warn + ((span,) if span else ()), numbers, refine,
                              reference_theta_rad)
    return DetectorChoice("brightness", list(bright), None, warn, numbers)
