"""Drum-like image pairs with an exactly known shear flow, for the PIV tests and bench (private).

A grain texture is drawn once in the surface frame ``(x_s, z)`` and sampled into the camera image
through ``drumpiv.camera.drum_frame``; frame B samples it at ``x_s - u(z)``, so the true flow is the
steady shear ``v_x = u(z)``, ``v_z = 0`` (divergence-free, exact for one step). Outside the drum
and above the free surface the image is dark, with a bright rim, as a lab video.
"""

from __future__ import annotations

import cv2
import numpy as np

from drumpiv.camera.drum_frame import DrumFrame, surface_coordinates

__all__ = ["grain_texture", "sheared_drum_pair", "shear_profile_px"]


def grain_texture(shape, d_px: float, rng: np.random.Generator, *, density: float = 1.3):
    """Dense lit grains on a dark background: a float32 image of ``shape``.

    Grains are disks of diameter ``d_px * U(0.8, 1.2)`` with a grey level drawn per grain and a
    small highlight, ``density`` grains per ``d_px**2`` (overlapping like a packed bed seen from
    the side), slightly blurred.
    """
    ny, nx = shape
    img = np.full((ny, nx), 25.0, np.float32)
    n = int(density * ny * nx / d_px**2)
    xs = rng.uniform(-d_px, nx + d_px, n)
    ys = rng.uniform(-d_px, ny + d_px, n)
    rs = 0.5 * d_px * rng.uniform(0.8, 1.2, n)
    grey = rng.uniform(90, 200, n)
    for x, y, r, g in zip(xs, ys, rs, grey, strict=True):
        c = (int(round(x * 4)), int(round(y * 4)))
        cv2.circle(img, c, int(round(r * 4)), float(g) * 0.75, -1, cv2.LINE_AA, 2)
        cv2.circle(img, c, int(round(r * 0.7 * 4)), float(g), -1, cv2.LINE_AA, 2)
        hc = (int(round((x - 0.25 * r) * 4)), int(round((y - 0.25 * r) * 4)))
        cv2.circle(img, hc, int(round(r * 0.25 * 4)), min(255.0, float(g) + 50), -1, cv2.LINE_AA, 2)
    return cv2.GaussianBlur(img, (0, 0), 0.8)


def shear_profile_px(
    z_px, H_px: float, *, u_wall: float = -1.0, u_top: float = 6.0, lam: float = 0.12
):
    """A test profile in px/pair: solid-body-like linear part plus a steep exponential top layer.

    ``u(z) = u_wall (1 - z/H) + u_top exp((z - H) / (lam H))``: the shear is steepest at the
    surface, the hardest case for the top bins.
    """
    z = np.asarray(z_px, dtype=float)
    return u_wall * (1.0 - z / H_px) + u_top * np.exp((z - H_px) / (lam * H_px))


def sheared_drum_pair(
    *,
    image_shape=(480, 480),
    drum: DrumFrame,
    theta_rad: float,
    rotation: str,
    H_px: float,
    d_px: float,
    profile,
    seed: int = 0,
    noise: float = 3.0,
    background: float = 12.0,
):
    """One frame pair of a drum whose bed moves by ``profile(z_px)`` pixels along ``+e_x``.

    Returns ``(frame_a, frame_b)`` as uint8 images.
    """
    rng = np.random.default_rng(seed)
    ny, nx = image_shape
    R = drum.radius_px
    margin = 32
    # texture over x_s in [-R - margin, R + margin], z in [-margin, 2R + margin]
    tex_shape = (int(2 * R + 2 * margin), int(2 * R + 2 * margin))
    tex = grain_texture(tex_shape, d_px, rng)
    yy, xx = np.mgrid[0:ny, 0:nx].astype(np.float64)
    X = xx - drum.center_px[0]
    Y = drum.center_px[1] - yy
    xs, z = surface_coordinates(X, Y, theta_rad, rotation, R)
    u = profile(np.clip(z, 0.0, H_px))
    inside = (X**2 + Y**2 <= R**2) & (z <= H_px)
    rim = (X**2 + Y**2 > R**2) & (X**2 + Y**2 <= (R + 6) ** 2)
    frames = []
    for shift in (0.0, 1.0):
        mx = (xs - shift * u + R + margin).astype(np.float32)
        my = (z + margin).astype(np.float32)
        img = cv2.remap(tex, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
        img = np.where(inside, img, background)
        img = np.where(rim, 190.0, img)
        img = img + rng.normal(0.0, noise, img.shape)
        frames.append(np.clip(img, 0, 255).astype(np.uint8))
    return frames[0], frames[1]
