"""Damaged frames in ``analyze``: the still reference before the pass, the warning after it.

:func:`_still_reference` builds the reference of the still pixels from the frames sampled before
the pass (:mod:`drumpiv.camera.damage`); each chunk then sets aside the frames that break from
it (:func:`drumpiv.pipeline._pairs._chunk_pairs`). :func:`_corrupt_frames_warnings` names them
(``corrupt_frames``: how many, which time ranges) or refuses the file when too little is left.
"""

from __future__ import annotations

import logging

from drumpiv.errors import InputError

log = logging.getLogger(__name__)

#: Above this fraction of damaged frames the video is refused as damaged: what is left is a
#: biased remnant (and the regime check would blame the flow for the file's fault).
MAX_CORRUPT_FRACTION = 0.5
#: Time ranges listed in the warning's message at most (all are in ``frames_info``).
MAX_RANGES_SAID = 5


def _still_reference(source, sample_at, decoded, grain_px: float):
    """The :class:`~drumpiv.camera.damage.StillReference` of the video, from its sampled frames
    (``decoded`` when the drum search kept them all, else read again), or None."""
    from drumpiv.camera.damage import still_reference

    frames = decoded if len(decoded) == len(sample_at) else [source.read(i) for i in sample_at]
    ref = still_reference(frames, margin_px=grain_px)
    if ref is None:
        log.info("no still part of the picture to check the frames against: no damage check")
    return ref


def _corrupt_frames(results) -> list[int]:
    """Every frame the chunks found damaged, in order."""
    return sorted({i for r in results for i in r.corrupt_frames})


def _corrupt_frames_warnings(path, source, results, n_frames: int) -> tuple[list[dict], dict]:
    """The ``corrupt_frames`` warning (empty when none) and what ``frames_info`` records.

    Raises
    ------
    InputError
        When more than :data:`MAX_CORRUPT_FRACTION` of the frames are damaged: the file is
        damaged, and says so (not "not in the rolling regime").
    """
    from drumpiv.camera.damage import time_ranges

    bad = _corrupt_frames(results)
    n_pairs = sum(r.n_pairs_corrupt for r in results)
    ranges = time_ranges(bad, source.time_s)
    info = {"n_frames_corrupt": len(bad), "n_pairs_corrupt": int(n_pairs),
            "corrupt_time_ranges_s": [list(r) for r in ranges]}
    if not bad:
        return [], info
    said = ", ".join(f"{a:.3f}-{b:.3f} s" if b > a else f"{a:.3f} s"
                     for a, b in ranges[:MAX_RANGES_SAID])
    if len(ranges) > MAX_RANGES_SAID:
        said += f" and {len(ranges) - MAX_RANGES_SAID} more (run.json)"
    frac = len(bad) / max(n_frames, 1)
    if frac > MAX_CORRUPT_FRACTION:
        raise InputError(
            f"{path}: the file is damaged: {len(bad)} of {n_frames} frames ({frac:.0%}) decode "
            f"to pictures broken where nothing moves ({said}); too little is left to measure. "
            "Copy the file again from the camera or the card")
    return [{
        "code": "corrupt_frames",
        "message": (f"{len(bad)} of {n_frames} frames are damaged (the decoder's guesses where "
                    f"the file is broken: {said}); they are left out of the surface series "
                    f"and of the PIV ({n_pairs} pair(s) not measured)"),
    }], info
