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
and the angle is not known better than that. What moves is kept then, unless it found the
surface in fewer frames: nothing still misleads it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["DetectorChoice", "choose_detector", "DISAGREE_DEG"]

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
        ``{"code", "message"}``: ``surface_from_motion``, ``surface_disagrees``.
    numbers : dict
        For ``run.json``: frames with a surface and median angle by each method.
    refinements : tuple of str
        For ``"motion"``: the sharper detections the pass tries after what moves alone
        (:func:`~drumpiv.surface.background.refinements_kept` of the sampled frames).
    """

    method: str
    lines: list
    background: object = None
    warnings: tuple = ()
    numbers: dict = field(default_factory=dict)
    refinements: tuple = ()


def _summary(lines) -> tuple[int, float]:
    ok = [ln for ln in lines if ln.ok]
    if not ok:
        return 0, math.nan
    return len(ok), float(np.median(np.degrees([ln.theta_rad for ln in ok])))


def choose_detector(bright, moving, background, *, why_bright: str = "",
                    kept=()) -> DetectorChoice:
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
    numbers.update(motion_ok=nm, motion_theta_deg=tm, motion_refinements=list(refine))
    half = max(1, math.ceil(n / 2))
    if nm < half or (nb >= half and abs(tb - tm) <= DISAGREE_DEG):
        return DetectorChoice("brightness", list(bright), None, (), numbers)
    if nb < half:
        msg = (f"the brightness tells the bed from the back in {nb} of {n} sampled frames"
               + (f" ({why_bright})" if why_bright else "")
               + f"; the surface was found from what moves instead ({nm} of {n} frames): "
               "where the top grains hardly move it may lie up to a grain low")
        return DetectorChoice("motion", list(moving), background,
                              ({"code": "surface_from_motion", "message": msg},), numbers,
                              refine)
    # Both found a surface and they disagree: one is misled. What moves is not misled by
    # anything still (glare, marks, a lit back), so it is kept unless it found the surface in
    # fewer frames; either way the warning says by how much theta is uncertain.
    use_motion = nm >= nb
    msg = (f"the surface found by brightness and the one found from what moves differ by "
           f"{abs(tb - tm):.1f} deg ({tb:.1f} against {tm:.1f} deg, medians of {n} sampled "
           "frames): glare or marks at the surface mislead the first, grains that hardly move "
           "at the top the second; theta is not known better than that. Kept: "
           + ("what moves (blind to anything still)" if use_motion else
              f"the brightness (a surface in more frames: {nb} against {nm})"))
    warn = ({"code": "surface_disagrees", "message": msg},)
    if use_motion:
        return DetectorChoice("motion", list(moving), background, warn, numbers, refine)
    return DetectorChoice("brightness", list(bright), None, warn, numbers)
