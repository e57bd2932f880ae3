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
  not dominate a window's normalised correlation.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["high_pass", "cap_intensity"]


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
