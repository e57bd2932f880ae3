"""Pre-filters of Sigma's strips before the correlation: light that is not the grains' texture.

A static pattern over the bed (glare or a reflection on the glass, a light gradient,
vignetting) adds the same image to both frames of a pair, and a correlation window that holds
it peaks at zero displacement as well as at the grains' shift, drawing ``v_x`` towards zero.
The PIV field's usual cures, applied here to the strips (:func:`drumpiv.piv.strip.measure_strip`):

* :func:`high_pass`: the strip minus its Gaussian blur (OpenPIV's ``preprocess.high_pass``,
  PIVlab's "highpass"), over the bed only, which removes light that varies slowly against
  the grain and keeps the grains' texture;
* :func:`cap_intensity`: PIVlab's "intensity capping" (Shavit, Lowe & Steinbuck 2007):
  brightness above ``median + n std`` of the bed is set to that cap, so a bright spot does
  not dominate a window's normalised correlation;
* :func:`static_light` and :func:`remove_static`: the light that stays while the grains
  under it change, estimated on the frames sampled before the pass and subtracted from each
  frame of a pair (the ``static_light`` setting).
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["high_pass", "cap_intensity", "static_light", "remove_static"]


def high_pass(image, mask, sigma_px: float) -> np.ndarray:
    """The image minus its Gaussian blur, the blur normalised over the bed.

    Parameters
    ----------
    image : (h, w) array
        A strip (any real dtype).
    mask : (h, w) array
        Non-zero where the strip is bed. The blur is normalised convolution over it (Knutsson &
        Westin 1993), so the empty drum above the surface and the rim beyond the wall do not
        leak into the bed's low-pass: a plain blur there darkens or brightens a band a sigma
        wide along the surface and the wall, a static pattern of its own.
    sigma_px : float
        Standard deviation of the Gaussian, pixels (> 0).

    Returns
    -------
    (h, w) float32 array
        ``image - blur``; outside the bed the plain (unnormalised) blur is subtracted.
    """
    if not sigma_px > 0:
        raise ValueError("sigma_px must be positive")
    img = np.asarray(image, dtype=np.float32)
    m = (np.asarray(mask) != 0).astype(np.float32)
    low = cv2.GaussianBlur(img, (0, 0), sigma_px, borderType=cv2.BORDER_REFLECT)
    num = cv2.GaussianBlur(img * m, (0, 0), sigma_px, borderType=cv2.BORDER_REFLECT)
    den = cv2.GaussianBlur(m, (0, 0), sigma_px, borderType=cv2.BORDER_REFLECT)
    # a bed pixel always has its own weight in den (> 0.15 for sigma >= 0.5 px); 1e-3 only
    # guards the division where the bed is absent
    in_bed = (m > 0) & (den > 1e-3)
    low = np.where(in_bed, num / np.maximum(den, 1e-3), low)
    return img - low


def cap_intensity(image, mask, n_std: float) -> np.ndarray:
    """Brightness above ``median + n_std * std`` of the bed's pixels set to that value.

    Parameters
    ----------
    image : (h, w) array
        A strip.
    mask : (h, w) array
        Non-zero where the strip is bed (where the median and std are taken).
    n_std : float
        The cap in standard deviations above the median (PIVlab: 2 by default; > 0).

    Returns
    -------
    (h, w) float32 array
        The capped image (the image itself, as float32, when the bed is empty).
    """
    if not n_std > 0:
        raise ValueError("n_std must be positive")
    img = np.asarray(image, dtype=np.float32)
    vals = img[np.asarray(mask) != 0]
    if vals.size == 0:
        return img
    cap = float(np.median(vals) + n_std * np.std(vals))
    return np.minimum(img, cap)


def static_light(frames, interior, grain_px: float, *, floor_percentile: float = 10.0,
                 still: float = 0.3, moving: float = 0.6,
                 min_frames: int = 5) -> np.ndarray | None:
    """The static light over the moving bed: each pixel's minimum over ``frames`` above the
    back's level, kept only where grains pass under it.

    Glare on the glass is added to every frame (it does not move); where grains pass under a
    pixel, its darkest value over frames spread across the video is the back between grains
    plus that light. Where grains hardly move in the lab frame (along the zero-velocity depth,
    at the rotation axis) the minimum is their own texture, and subtracting it would print a
    static pattern of its own (measured with the bare minimum: random 008 z0/H +0.009 ->
    +0.63): the estimate is weighted by the pixel's temporal deviation (blurred over half a
    grain) against the moving bed's median one, 0 below ``still`` times it and 1 above
    ``moving`` times it. Static light over a still bed does not draw its velocity, which is
    near zero already.

    Parameters
    ----------
    frames : sequence of (h, w) arrays
        Grey frames spread over the video (the frames ``analyze`` samples before its pass).
    interior : (h, w) bool array
        The drum's interior (the back's level and the bed's deviation are taken there).
    grain_px : float
        Grain diameter in pixels (the deviation's blur).
    floor_percentile : float
        The back's level: this percentile of the minimum image over ``interior``.
    still, moving : float
        The weight's ramp, in units of the moving bed's median temporal deviation (the slow
        bed along the zero-velocity line has 0.1 x and more, :func:`drumpiv.surface.glare.
        static_glare`).
    min_frames : int
        Fewer frames give None.

    Returns
    -------
    (h, w) array of the frames' dtype, or None
        None when too few frames or nothing lies above the floor. A back-lit drum's bright,
        still empty part gets weight 0 (it does not change), its moving bed its own darkest
        level, near the floor.
    """
    frames = [np.asarray(f) for f in frames]
    if len(frames) < min_frames or frames[0].ndim != 2 or not 0 < still < moving:
        return None
    interior = np.asarray(interior, bool)
    if not interior.any():
        return None
    stack = np.stack(frames).astype(np.float32)
    lo = stack.min(axis=0)
    mean = stack.mean(axis=0)
    sd = cv2.GaussianBlur(stack.std(axis=0), (0, 0), max(1.0, 0.5 * float(grain_px)))
    del stack
    vals = np.clip(mean[interior], 0, 255).astype(np.uint8)
    thr, _ = cv2.threshold(vals.reshape(-1, 1), 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    bright = interior & (mean > thr)
    if not bright.any():
        return None
    ref = float(np.median(sd[bright]))
    if not ref > 0:
        return None
    weight = np.clip((sd / ref - still) / (moving - still), 0.0, 1.0)
    floor = float(np.percentile(lo[interior], floor_percentile))
    est = np.clip(lo - floor, 0, None) * weight * interior
    if not np.any(est >= 1):
        return None
    if frames[0].dtype == np.uint8:
        return np.clip(np.rint(est), 0, 255).astype(np.uint8)
    return est.astype(frames[0].dtype)


def remove_static(frame: np.ndarray, static: np.ndarray | None) -> np.ndarray:
    """``frame - static``, saturated at zero (the frame's dtype); the frame itself when
    ``static`` is None or of another shape."""
    if static is None or static.shape != frame.shape:
        return frame
    if frame.dtype == static.dtype and frame.dtype in (np.uint8, np.uint16):
        return cv2.subtract(frame, static)
    return np.clip(frame.astype(np.float32) - static, 0, None).astype(frame.dtype)
