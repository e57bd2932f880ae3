"""Omega measured on a video before the pass (:mod:`drumpiv.piv.drum_speed`'s method).

Takes an open frame source, the drum, the surfaces sampled before the pass and the grain
diameter; decodes the first frames of the selection (a few for a first estimate, then as many
as a long baseline needs: ~0.05 rad of drum turn plus :data:`~drumpiv.piv.drum_speed.N_PAIRS`
frames) and gives a :class:`~drumpiv.piv.drum_speed.DrumSpeed`, or None when the deep bed
cannot be followed. Each of those frames is decoded once: the ones the mean image of the rim
search already decoded are handed over (:data:`KEEP_FRAMES`), the first estimate's frames
are reused by the long baseline, and the rest are decoded in one forward sweep.
"""

from __future__ import annotations

import numpy as np

from drumpiv.camera.drum_frame import DrumFrame

__all__ = [
    "measure_drum_speed",
]

#: Consecutive frame pairs of the first estimate.
N_FIRST = 4
#: Different gaps of the long-baseline pairs.
N_GAPS = 4
#: The selection's first frames that the mean image's frames hand over to the measurement
#: when they are consecutive (:func:`frames_to_keep`), at most, and the memory they may take,
#: MB; with Omega given, only as many as a measurement at 90 % of it would read (41 frames at
#: 4 rpm and 60 fps: kept through the rim search, each frame adds to the process's peak
#: memory). The rest, if any, are decoded.
KEEP_FRAMES = 64
KEEP_MB = 64.0


def frames_to_keep(source, decoded: range, omega_rad_s: float | None = None) -> range:
    """The frames among ``decoded`` (absolute indices, e.g. the mean image's,
    :func:`drumpiv.camera.video.mean_image_frames`) worth keeping for
    :func:`measure_drum_speed`: the selection's first frames when ``decoded`` holds them
    consecutively (:data:`KEEP_FRAMES`, or with the given ``omega_rad_s`` as many as its long
    baseline reads), else none; none either when they take more than :data:`KEEP_MB`
    (1080p: 43 frames at 4 rpm, 85 MB).

    The measurement reads consecutive frames from the start of the selection; a mean image
    that decodes every frame of its span from there has already decoded them.
    """
    from drumpiv.piv import drum_speed as ds

    sel = source.frame_indices
    if not len(decoded) or decoded.step != sel.step or decoded.start != sel.start:
        return range(0)
    n = min(KEEP_FRAMES, len(decoded))
    if omega_rad_s is not None and omega_rad_s > 0:
        # the long baseline's gap is at most the target turn's (the strips may shorten it)
        gap = ds.baseline_frames(0.9 * omega_rad_s, sel.step / source.fps,
                                 max_turn_rad=ds.TARGET_TURN_RAD)
        n = min(n, gap + N_GAPS + ds.N_PAIRS)
    frame_mb = float(np.prod(source.shape)) * np.dtype(source.dtype).itemsize / 2**20
    if n * frame_mb > KEEP_MB:
        # all or nothing: the frames past the kept ones are reached by a seek, which decodes
        # again from the key frame before them, the kept ones included
        return range(0)
    return decoded[:n]


def _strips(source, drum, positions, bands, layouts, theta_rad, rotation, decoded,
            keep=range(0)):
    """The bed strips and times of the selection's ``positions``.

    ``decoded``: ``{index: frame}`` already decoded; the frames from the first one missing
    there on are decoded in one forward sweep (a decoder left just before them goes on
    without a seek), and those of them in ``keep`` (absolute indices) are added to it.
    """
    from drumpiv.piv.drum_speed import bed_strip

    def _strip(frame):
        return [bed_strip(frame, drum, theta_rad=theta_rad, rotation=rotation, z_m=zb,
                          x_s_m=lay[0])
                for zb, lay in zip(bands, layouts, strict=True)]

    sel = source.frame_indices[positions.start:positions.stop]
    strips, times = {}, {}
    n_have = 0
    for idx in sel:
        if idx not in decoded:
            break
        strips[idx], times[idx] = _strip(decoded[idx]), source.time_s(idx)
        n_have += 1
    rest = sel[n_have:]
    if len(rest):
        for idx, frame in source.iter_range(rest.start, rest.stop, rest.step):
            strips[idx], times[idx] = _strip(frame), source.time_s(idx)
            if idx in keep:
                decoded[idx] = frame
    return strips, times


def measure_drum_speed(source, drum: DrumFrame, *, theta_rad: float, rotation: str,
                       H_m: float, d_m: float, frames: dict | None = None):
    """Omega from the deep bed of the selection's first frames, or None.

    Parameters
    ----------
    source : drumpiv.camera.video.FrameSource
    drum : DrumFrame
    theta_rad, rotation : float, str
        The surface line (the sampled surfaces' median angle) and the rotation sense.
    H_m, d_m : float
        Bed height at Sigma and grain diameter, metres.
    frames : dict, optional
        ``{absolute index: frame}`` of the selection's first frames already decoded (the mean
        image's, :func:`frames_to_keep`): not decoded again. Left unchanged.

    Returns
    -------
    drumpiv.piv.drum_speed.DrumSpeed or None
    """
    from drumpiv.piv import drum_speed as ds

    try:
        bands = ds.bed_bands(d_m, H_m)
    except ValueError:
        return None
    n = len(source)
    if n < N_FIRST + 1:
        return None
    R = drum.radius_m
    z_c = np.array([0.5 * (b[0] + b[1]) for b in bands])
    # first estimate: consecutive frames, each strip as long as the chord allows
    wide = [ds.strip_layout(drum, d_m, zb, ds.max_slide_m(drum, d_m, zb), tolerance=0.0)
            for zb in bands]
    # the first estimate's frames serve the long baseline again: kept, not decoded twice
    decoded = dict(frames or {})
    first_at = source.frame_indices[:N_FIRST + 1]
    strips, times = _strips(source, drum, range(0, N_FIRST + 1), bands, wide, theta_rad,
                            rotation, decoded, keep=first_at)
    idx = sorted(strips)
    consecutive = list(zip(idx[:-1], idx[1:], strict=True))
    first, _ = ds.drum_speed_from_strips(strips, times, consecutive, drum, bands, wide)
    if not np.isfinite(first).any():
        return None
    omega0 = abs(float(np.nanmedian(first)))
    if not omega0 > 0:
        return None
    # the long baseline: a turn of ~TARGET_TURN_RAD that every band's strip can follow
    dt_frame = float(np.median(np.diff([times[i] for i in idx])))
    max_turn = min(ds.max_slide_m(drum, d_m, zb) / (R - zc)
                   for zb, zc in zip(bands, z_c, strict=True))
    gap = ds.baseline_frames(omega0, dt_frame, max_turn_rad=max_turn / 1.5)
    gap = min(gap, max(1, n - 4))
    # gaps of gap .. gap + N_GAPS - 1 frames: slides whose fractional pixels differ, so that
    # the registration's error, which depends on them, averages out
    n_gaps = max(1, min(N_GAPS, gap))
    n_pairs = min(ds.N_PAIRS, n - gap - n_gaps + 1)
    if n_pairs < 3:
        return None
    top = gap + n_gaps - 1
    layouts = [ds.strip_layout(drum, d_m, zb, omega0 * top * dt_frame * (R - zc))
               for zb, zc in zip(bands, z_c, strict=True)]
    strips, times = _strips(source, drum, range(0, top + n_pairs), bands, layouts, theta_rad,
                            rotation, decoded)
    del decoded
    idx = sorted(strips)
    retimed = 0
    if getattr(source, "regular_timing", True):
        times, retimed = _motion_times(strips, times, idx, bands, layouts, dt_frame)
    pairs = [(idx[k], idx[k + gap + k % n_gaps]) for k in range(n_pairs)]
    omega, _ = ds.drum_speed_from_strips(strips, times, pairs, drum, bands, layouts,
                                         omega_guess_rad_s=omega0)
    speed = ds.summarize(omega, gap, bands)
    if speed is not None and retimed:
        from dataclasses import replace

        speed = replace(speed, n_frames_retimed=retimed)
    return speed


def _motion_times(strips, times, idx, bands, layouts, dt_frame):
    """The frames' times from the bed's own motion, where a constant-rate file's frames were
    dropped or repeated (:func:`drumpiv.piv.drum_speed.frame_intervals`); else as given.
    Returns ``(times, n_frames_retimed)``."""
    from drumpiv.piv import drum_speed as ds

    slides = []
    for a, b in zip(idx[:-1], idx[1:], strict=True):
        per_band = [ds.band_slide_px(strips[a][k], strips[b][k], template_cols=lay[1])[0]
                    for k, lay in enumerate(layouts)]
        slides.append(float(np.nanmean(per_band)) if np.isfinite(per_band).any()
                      else float("nan"))
    n = ds.frame_intervals(slides)
    if n is None or np.all(n == 1):
        return times, 0
    t0 = times[idx[0]]
    new = {i: t0 + dt_frame * float(k) for i, k in zip(idx, np.concatenate([[0], np.cumsum(n)]),
                                                       strict=True)}
    return new, int(np.count_nonzero(n != 1))
