"""A user's mask image: the pixels no measurement may use (glare on the glass, a bolt, a label).

``--mask PNG`` on ``calibrate`` and ``analyze``: a PNG of the frames' size whose **non-zero**
pixels are excluded (any channel: a white blob painted on black, or on a transparent layer).
The surface detector neither counts them as bed nor as empty drum
(:func:`drumpiv.surface.detect.detect_surface`), the PIV never correlates them (the mask is
resampled
into the PIV's own frame with nearest-neighbour and ANDed with the bed mask), the rim detection
drops edge points that fall on them, and the overlays draw them.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from drumpiv.errors import InputError

__all__ = ["read_mask", "check_mask_shape", "warp_mask", "mask_outline"]


def read_mask(path: str | os.PathLike, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Read a mask image: True where excluded (non-zero in any channel).

    Parameters
    ----------
    path : path-like
        PNG (or any image OpenCV reads), 8 or 16 bit, grey, RGB or RGBA.
    shape : (height, width), optional
        The frames' shape; the mask must match it (no silent rescaling: a mask drawn on a
        different resolution would cover the wrong pixels).

    Returns
    -------
    (height, width) bool array

    Raises
    ------
    InputError
        Missing or unreadable file, or a size other than the frames'.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"--mask {p}: no such file")
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"--mask {p}: not an image OpenCV can read (give a PNG)")
    excluded = img != 0 if img.ndim == 2 else (img != 0).any(axis=2)
    if shape is not None:
        check_mask_shape(excluded, shape, what=str(p))
    return excluded


def check_mask_shape(excluded: np.ndarray, shape, what: str = "the mask") -> None:
    """Raise InputError unless the mask has the frames' ``(height, width)``."""
    h, w = (int(shape[0]), int(shape[1]))
    mh, mw = excluded.shape[:2]
    if (mh, mw) != (h, w):
        raise InputError(
            f"--mask {what} is {mw}x{mh} px but the frames are {w}x{h} px: draw the mask on a "
            "frame of this video (same size, no scaling)"
        )


def warp_mask(excluded: np.ndarray, M: np.ndarray, size_wh: tuple[int, int]) -> np.ndarray:
    """The excluded pixels seen in another frame: ``M`` maps its pixels to the image's.

    ``M`` is the 2x3 affine map (destination pixel -> image pixel, as ``cv2.warpAffine`` with
    ``WARP_INVERSE_MAP``). A destination pixel is excluded when any of the image pixels its
    bilinear resampling reads is: the frames are resampled bilinearly, so a pixel beside a
    glare spot carries part of its brightness (measured on a 50 px glare disc: vectors beside
    it +0.24 px off without a mask, +0.09 px with a nearest-neighbour mask, +0.005 px with
    this rule). Outside the image: not excluded (the bed mask handles the frame's edge).
    """
    out = cv2.warpAffine(
        np.ascontiguousarray(excluded, dtype=np.float32),
        np.asarray(M, dtype=np.float64),
        (int(size_wh[0]), int(size_wh[1])),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    return out > 1e-3


def mask_outline(excluded: np.ndarray) -> list[np.ndarray]:
    """Outlines of the excluded regions, each an ``(n, 2)`` array of image ``(x, y)``, to draw."""
    contours, _ = cv2.findContours(
        np.ascontiguousarray(excluded, dtype=np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
    )
    return [np.vstack([c[:, 0, :], c[:1, 0, :]]).astype(float) for c in contours]


def fill_excluded(image: np.ndarray, excluded: np.ndarray) -> np.ndarray:
    """The image with its excluded pixels painted over from their surroundings (float32).

    For the rim search on a mean image: a glare spot's sharp edge would otherwise give edge
    points as strong as the rim's. OpenCV's Telea inpainting (fast for small regions).
    """
    img = np.ascontiguousarray(image, dtype=np.float32)
    ex = np.asarray(excluded, dtype=bool)
    check_mask_shape(ex, img.shape)
    if not ex.any():
        return img
    grown = cv2.dilate(ex.astype(np.uint8), np.ones((3, 3), np.uint8))  # its blurred edge too
    return cv2.inpaint(img, grown, 3, cv2.INPAINT_TELEA)


