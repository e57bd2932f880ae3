"""Lab-camera stressor videos: a drum drawn apart from drumpiv's own renderers, with known truth.

This module draws rotating-drum videos the way a lab camera films them -- rim styles, uneven
light, glare, back light, colour, motion blur, H.264 / MJPEG compression, a rolled or tilted
camera, lens distortion, dropped / duplicated frames, variable frame rate, 1080p and 4K -- and
writes beside each video a ``truth.json`` with the exact geometry and velocity profile. It is a
library module so that a lab can stress-test its own settings::

    from drumpiv.synthetic.labcam import LabScene, stressor_scene, write_lab_video
    scene = stressor_scene(LabScene(width_px=1280, height_px=720), "h264", 2)
    truth = write_lab_video("stress/h264/video.mp4", scene)

Independence
------------
It imports nothing from drumpiv's drawing or model code (not ``synth``, ``dem.render``,
``model`` nor ``geometry``): its grains, its light, its rim and its velocity profile (the
paper's model integrated here) are its own, so the analyzer is not checked only against its
own assumptions. Only numpy, scipy-free numerics, OpenCV and imageio-ffmpeg's ffmpeg binary
are used.

Scene and flow
--------------
* Image frame: pixel ``(row i, column j)`` has its centre at ``(x=j, y=i)``, y down. The world
  (the scene before the camera's roll, tilt and lens) uses the same pixel grid; the drum frame
  has X right, Y up, origin at the drum centre.
* Surface frame (the design's): ``e_x`` parallel to the free surface, downhill; ``e_z`` normal,
  out of the bed. ``ccw`` (grains carried up on the right): ``e_x = (-cos t, -sin t)``,
  ``e_z = (-sin t, cos t)``; ``cw``: ``e_x = (cos t, -sin t)``, ``e_z = (sin t, cos t)``.
  A point is ``P = s e_x + (zeta - R) e_z``: ``zeta`` is its height above the wall measured
  on Sigma (``s = 0``, the perpendicular from the centre to the surface line).
* Grains lie in rows of constant ``zeta`` and slide along ``e_x`` at exactly ``v_x(zeta)``, the
  paper's model profile (:func:`model_profile`), wrapping round at the chord ends (where the row
  meets the wall). The truth on Sigma is therefore exact: ``v_x(0) = -Omega R``, the solid-body
  line ``-Omega (R - z)`` deep down and the flowing layer at the top.
* The tops of the largest grains of the top row touch the surface ``z = H``. A curved
  (S-shaped) surface is ``zeta_surface(s) = H_sigma + bow (s/s_e)^2 + s_shape (s/s_e)^3``: its
  tangent at Sigma is the rows' direction (so ``theta_sigma``, ``H_sigma`` are exact), and the
  chord angle is the line fitted over the central 80 % of the chord (:func:`chord_line`).
  Under it the rows follow the curve: each is lifted along ``e_z`` by its share of the
  surface's rise above ``H_sigma`` (all of it for the top row, whose largest grains then touch
  the curve everywhere; tapering linearly to none at the wall's bottom), so the bed shows the
  surface the truth describes. (Rows of whole steps, drawn where the curve rounded to the
  nearest row reached them, showed a staircase whose chord was up to 2.2 deg off the curve's:
  the curves rise only 0.6-3 d at the ends, rows are 1.12 d apart.) The rise and its slope
  vanish on Sigma, so there the rows and ``v_x(z)`` are those of the flat surface.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

__all__ = [
    "LabScene",
    "LabCamera",
    "RIM_STYLES",
    "COLOUR_MODES",
    "ISOLUMINANT_RGB",
    "STRESSORS",
    "stressor_scene",
    "model_profile",
    "chord_line",
    "write_lab_video",
    "read_timestamps_s",
    "ffmpeg_exe",
    "RANDOM_STRESSORS",
    "random_scene",
    "drawing_version",
]

G_M_S2 = 9.81
#: Bumped whenever the drawing changes, so cached videos of an older drawing are remade.
GENERATOR_VERSION = 4  # 4: H.264 encoded on one thread (reproducible files)
#: Bumped when only the drawing of curved surfaces changes: it is part of the drawing's version
#: for curved scenes only (:func:`drawing_version`), so flat scenes' cached videos stay valid.
CURVED_DRAWING_VERSION = 1  # 1: the rows follow the curve (were whole-row steps round it)
#: Bumped when only the truth of a tilted rim seen through a barrel lens changes (the pixels do
#: not): part of the version for such scenes only, so their cached truth.json is remade.
BARREL_ELLIPSE_TRUTH_VERSION = 1  # 1: the rim's semi-major axis (was the circle through it)
RIM_STYLES = ("bright", "dark", "none", "ribs")
COLOUR_MODES = ("grey", "several", "isoluminant")
CODECS = ("h264", "mjpeg")
#: Two grain colours (RGB, 0..255) with the same OpenCV grey level (123): a grey conversion
#: that weights R, G, B like ``cv2.COLOR_BGR2GRAY`` sees one colour where the camera saw two.
ISOLUMINANT_RGB = ((214, 72, 150), (48, 166, 96))
#: Further colours of the "several" mode (RGB, 0..255): red, blue, yellow, off-white.
_PALETTE_RGB = ((200, 50, 40), (50, 90, 215), (225, 200, 50), (215, 215, 205))

# Grey levels (0..1) of the scene per rim style: outside the drum, the ring (the drum wall's
# front face seen outside the inner wall), the empty drum interior. "none": the interior is
# the background and there is no ring at all.
_RIM_LEVELS = {
    "bright": (0.18, 0.78, 0.06),
    "dark": (0.42, 0.03, 0.14),
    "none": (0.06, 0.06, 0.06),
    "ribs": (0.16, 0.62, 0.06),
}
_BACKLIT_LEVELS = (0.22, 0.04, 0.92)  # housing, dark wall silhouette, bright diffuser


@dataclass(frozen=True)
class LabScene:
    """Everything one lab-camera video shows (lengths in m unless named ``_px``).

    Parameters
    ----------
    width_px, height_px : int
        Frame size.
    fps : float
        Nominal (container) frame rate.
    duration_s : float
        Length of the recording.
    drum_diameter_m, grain_diameter_m : float
        Inner drum diameter (at the base of the ribs) and the mean grain diameter ``d``.
    grain_size_spread : float
        Grain diameters are uniform in ``d (1 +- spread)``.
    radius_frac : float
        Drum radius in the image as a fraction of ``min(width, height)``.
    center_offset_px : (float, float)
        Drum centre offset from the frame centre (sub-pixel, so nothing sits on the grid).
    theta_deg : float
        Angle of the surface (tangent at Sigma) against the true horizontal.
    h_over_r : float
        Bed height on Sigma over the drum radius.
    omega_rpm, rotation : float, str
        Drum speed (magnitude) and sense as the camera sees it (``cw`` or ``ccw``).
    k, xi, z0_over_h, lambda_over_h : float
        Model constants and shape of the flowing layer (``z_s = z0 - lambda``).
    rim : str
        One of :data:`RIM_STYLES`.
    rim_levels : (float, float, float), optional
        Grey levels (0..1) of the outside, the ring and the empty interior, instead of the
        style's own.
    ring_width_m : float
        Width of the ring outside the inner wall.
    rib_height_m, rib_count : float, int
        Teeth on the inner wall (``rim="ribs"``), rotating with the drum.
    frame_visible : bool
        Draw the drum's flange with its bolts (rotating) and the support frame (fixed).
    level_mark : bool
        Draw a level edge (a horizontal bar in a corner) a lab can measure the roll on.
    edge_blur_px, noise : float
        Optics blur (Gaussian sigma, screen px) and sensor noise (sigma, fraction of full scale).
    light_gradient, vignetting : float
        Illumination ``1 + g u`` across the frame (u in [-1, 1]) and ``1 - v rho^2`` to the
        corners.
    glare : int
        0 none; 1 a few blobs and a streak; 2 more and brighter (saturating) on the glass.
    glare_items : tuple of tuples
        Glare placed by hand, drawn over ``glare``'s: ``("spot", u, v, size, amp)`` a soft
        Gaussian spot at ``(cx + u R, cy + v R)`` of standard deviation ``size R``;
        ``("stripe", u, v, angle_deg, width, length, amp)`` a long reflection through that
        point (``width`` and ``length`` as fractions of ``R``). ``amp`` is in full-scale units
        (1 saturates on a dark back).
    back_rgb : (float, float, float), optional
        The empty drum's back (the interior level) as an RGB colour (0..1), instead of the rim
        style's grey level: a front-lit drum with a grey or coloured back.
    grain_levels : (float, float)
        Range of the grey grains' level (``colour="grey"``), uniform.
    palette_rgb : tuple of RGB, optional
        The grain colours of ``colour="several"`` (0..1 each), instead of the built-in six.
    grain_gain : float
        Every grain colour is multiplied by it (clipped to 1): with ``back_rgb``, grains whose
        luma is only a little above the back's.
    flicker : float
        LED flicker: each frame's brightness is ``1 + f U(-1, 1)``.
    backlit : bool
        Back light: dark grain silhouettes on a bright drum.
    colour : str
        One of :data:`COLOUR_MODES`.
    exposure_s : float
        Exposure time (0: instantaneous); the frame integrates the motion over it.
    roll_deg : float
        Camera roll: the true horizontal appears turned counter-clockwise on screen by it.
    axis_ratio, ellipse_angle_deg : float
        Camera tilt: the drum is squeezed by ``axis_ratio`` along the direction
        ``ellipse_angle_deg`` (image x towards image y) before the roll.
    barrel : float
        Barrel distortion: a screen point at ``rho`` (fraction of the half diagonal) shows the
        scene at ``rho (1 + barrel rho^2)``.
    curve_bow_m, curve_s_m : float
        Curved surface (see module notes); 0 for a flat one.
    dropped_frames, duplicated_frames : tuple of int
        Scene frames left out / written twice (indices of the nominal sequence).
    vfr_jitter : float
        Variable frame rate: frame intervals ``(1 + j U(-1, 1)) / fps`` in the container.
    codec, bitrate_mbit_s, gop, mjpeg_q, crf : str, float, int, int, int
        ``h264`` (``bitrate_mbit_s`` None: constant quality ``crf``; a GOP of ``gop`` frames)
        or ``mjpeg`` (quality ``mjpeg_q``, 2 best .. 31).
    seed : int
        Random seed of the grains, glare and flicker.
    """

    width_px: int = 640
    height_px: int = 360
    fps: float = 60.0
    duration_s: float = 1.5
    drum_diameter_m: float = 0.28
    grain_diameter_m: float = 0.010
    grain_size_spread: float = 0.1
    radius_frac: float = 0.42
    center_offset_px: tuple[float, float] = (3.37, -2.61)
    theta_deg: float = 31.0
    h_over_r: float = 0.9
    omega_rpm: float = 4.0
    rotation: str = "ccw"
    k: float = 2.0
    xi: float = 2.0
    z0_over_h: float = 0.88
    lambda_over_h: float = 0.4
    rim: str = "bright"
    rim_levels: tuple[float, float, float] | None = None
    ring_width_m: float = 0.012
    rib_height_m: float = 0.0015
    rib_count: int = 60
    frame_visible: bool = False
    level_mark: bool = True
    edge_blur_px: float = 0.7
    noise: float = 0.006
    light_gradient: float = 0.0
    vignetting: float = 0.0
    glare: int = 0
    glare_items: tuple = ()
    back_rgb: tuple[float, float, float] | None = None
    grain_levels: tuple[float, float] = (0.42, 0.85)
    palette_rgb: tuple | None = None
    grain_gain: float = 1.0
    flicker: float = 0.0
    backlit: bool = False
    colour: str = "grey"
    exposure_s: float = 0.0
    roll_deg: float = 0.0
    axis_ratio: float = 1.0
    ellipse_angle_deg: float = 90.0
    barrel: float = 0.0
    curve_bow_m: float = 0.0
    curve_s_m: float = 0.0
    dropped_frames: tuple[int, ...] = ()
    duplicated_frames: tuple[int, ...] = ()
    vfr_jitter: float = 0.0
    codec: str = "h264"
    bitrate_mbit_s: float | None = None
    gop: int = 30
    mjpeg_q: int = 3
    crf: int = 10
    seed: int = 11
    stressor: str = "none"
    strength: int = 0
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.rim not in RIM_STYLES:
            raise ValueError(f"rim must be one of {RIM_STYLES}, got {self.rim!r}")
        if self.colour not in COLOUR_MODES:
            raise ValueError(f"colour must be one of {COLOUR_MODES}, got {self.colour!r}")
        if self.rotation not in ("cw", "ccw"):
            raise ValueError(f"rotation must be cw or ccw, got {self.rotation!r}")
        if self.codec not in CODECS:
            raise ValueError(f"codec must be one of {CODECS}, got {self.codec!r}")
        if not 0.3 <= self.h_over_r <= 1.3:
            raise ValueError("h_over_r must lie in [0.3, 1.3]")
        if not 0.9 <= self.axis_ratio <= 1.0:
            raise ValueError("axis_ratio must lie in [0.9, 1]")

    # -- derived quantities (SI unless _px) ----------------------------------------------------
    @property
    def R_m(self) -> float:
        return self.drum_diameter_m / 2

    @property
    def radius_px(self) -> float:
        return self.radius_frac * min(self.width_px, self.height_px)

    @property
    def px_per_m(self) -> float:
        return self.radius_px / self.R_m

    @property
    def H_sigma_m(self) -> float:
        return self.h_over_r * self.R_m

    @property
    def omega_rad_s(self) -> float:
        return self.omega_rpm * 2 * math.pi / 60

    @property
    def center_px(self) -> tuple[float, float]:
        return ((self.width_px - 1) / 2 + self.center_offset_px[0],
                (self.height_px - 1) / 2 + self.center_offset_px[1])


# --------------------------------------------------------------------------------------------
# the velocity profile of the paper's model, integrated here (independent of
# drumpiv.model.equations)

def shear_excess(z_m, *, theta_rad, H_m, d_m, k, xi, z_s_m, lambda_m):
    """A(z) = 1/(2 k d) sqrt(g (H^2 - z^2)/(2H) sin theta) (1 + tanh(xi (z - z_s)/lambda - xi)).

    The shear rate in excess of the solid-body rotation, s^-1 (design.md's velocity model).
    """
    z = np.asarray(z_m, dtype=float)
    p = np.clip(H_m**2 - z**2, 0.0, None) / (2 * H_m) * G_M_S2 * math.sin(theta_rad)
    return np.sqrt(p) / (2 * k * d_m) * (1 + np.tanh(xi * (z - z_s_m) / lambda_m - xi))


def model_profile(z_m, *, theta_rad, H_m, R_m, d_m, omega_rad_s, k, xi, z_s_m, lambda_m,
                  n_steps=8000):
    """v_x(z) = -Omega R + int_0^z (A + Omega) dz', m/s, at heights ``z_m`` (0 <= z <= H).

    Integrated by Simpson's rule on a fine grid (``n_steps`` intervals over [0, H]) and
    interpolated cubically; the error is far below a micrometre per second.
    """
    z = np.asarray(z_m, dtype=float)
    n = n_steps + (n_steps % 2)
    grid = np.linspace(0.0, H_m, n + 1)
    f = shear_excess(grid, theta_rad=theta_rad, H_m=H_m, d_m=d_m, k=k, xi=xi, z_s_m=z_s_m,
                     lambda_m=lambda_m) + omega_rad_s
    h = grid[1] - grid[0]
    # cumulative Simpson on the even nodes, trapezoid-corrected odd nodes
    cum = np.zeros_like(grid)
    pairs = h / 3 * (f[0:-2:2] + 4 * f[1:-1:2] + f[2::2])
    cum[2::2] = np.cumsum(pairs)
    # odd node i: Simpson up to i - 1 plus the half-interval by the quadratic through i-1, i, i+1
    fa, fb, fc = f[0:-2:2], f[1:-1:2], f[2::2]
    cum[1::2] = cum[0:-2:2] + h / 12 * (5 * fa + 8 * fb - fc)
    v = -omega_rad_s * R_m + cum
    return np.interp(z, grid, v)


# --------------------------------------------------------------------------------------------
# geometry helpers (own code; the analyzer's geometry module is not used)

def drawing_version(scene: LabScene) -> list[int]:
    """The versions of the drawing that show ``scene``: a cached video is valid only if drawn
    with these (``[GENERATOR_VERSION]``, ``CURVED_DRAWING_VERSION`` for a curved one and
    ``BARREL_ELLIPSE_TRUTH_VERSION`` for a tilted rim through a barrel lens)."""
    version = [GENERATOR_VERSION]
    if scene.curve_bow_m or scene.curve_s_m:
        version.append(CURVED_DRAWING_VERSION)
    if scene.barrel and scene.axis_ratio != 1:
        version.append(BARREL_ELLIPSE_TRUTH_VERSION)
    return version


def _basis(theta_rad: float, rotation: str) -> tuple[np.ndarray, np.ndarray]:
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    if rotation == "ccw":
        return np.array([-c, -s]), np.array([-s, c])
    return np.array([c, -s]), np.array([s, c])


def _surface_zeta(s_m, scene: LabScene):
    """Height of the free surface above the wall, measured on Sigma's normal, at ``s``."""
    s = np.asarray(s_m, dtype=float)
    s_e = math.sqrt(max(scene.R_m**2 - (scene.H_sigma_m - scene.R_m) ** 2, 1e-12))
    u = s / s_e
    return scene.H_sigma_m + scene.curve_bow_m * u**2 + scene.curve_s_m * u**3


def _row_lift(s_px, zeta_px, first_px, px_per_m, scene: LabScene):
    """How far a row of height ``zeta_px`` on Sigma is lifted at ``s_px`` (px, along e_z).

    The top row (``first_px``, its largest grains touching z = H on Sigma) is lifted by the
    surface's whole rise above H there, so its grains touch the curve; the lift tapers
    linearly with depth to none at the wall's bottom, so a row's spacing from the next changes
    by ``rise * pitch / first`` only (rows 1.12 d apart: a rise of 2.7 d over a 12 d bed moves
    them 0.25 d) and the lower bed barely leaves its straight rows. The rise and its slope are
    zero on Sigma: there the rows, ``H_sigma`` and ``v_x(z)`` are those of a flat surface.
    """
    rise = (_surface_zeta(np.asarray(s_px) / px_per_m, scene) - scene.H_sigma_m) * px_per_m
    w = np.clip(np.asarray(zeta_px) / first_px, 0.0, 1.0)
    return w * rise


def _row_ends_px(zeta_px, first_px, px_per_m, R_px, scene: LabScene) -> tuple[float, float]:
    """Where the lifted row of height ``zeta_px`` meets the wall: its (lowest, highest) ``s``,
    px (the root of ``|P(s)| = R`` on either side of Sigma, bisected to 1e-9 px)."""
    def outside(s):
        z = zeta_px + _row_lift(s, zeta_px, first_px, px_per_m, scene)
        return math.hypot(s, z - R_px) - R_px

    if outside(0.0) >= 0:
        return 0.0, 0.0
    ends = []
    for sign in (-1.0, 1.0):
        a, b = 0.0, sign * R_px
        while outside(b) < 0:  # a lifted row can reach beyond R from the axis
            b *= 1.5
        for _ in range(80):
            c = (a + b) / 2
            a, b = (c, b) if outside(c) < 0 else (a, c)
        ends.append((a + b) / 2)
    return ends[0], ends[1]


def _tls_line(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthogonal least-squares line through points (n, 2): (a point, a unit direction)."""
    m = pts.mean(axis=0)
    w, v = np.linalg.eigh(np.cov((pts - m).T))
    return m, v[:, -1]


def chord_line(scene: LabScene, fraction: float = 0.8, n_points: int = 4001) -> dict:
    """The chord line of the (possibly curved) surface, fitted over the central ``fraction``.

    The design's definition, by a fixed point: the line meets the wall at the chord's ends;
    the surface points whose projection on the chord falls in its central ``fraction`` are
    fitted by an orthogonal least-squares line; repeat until the line no longer moves (from
    the tangent at Sigma). Returns ``theta_deg`` (against the true horizontal), ``c_m`` (signed
    distance from the centre, > 0 below it), ``H_m = R - c``, the line's height above the wall
    where it crosses Sigma, ``zeta_at_sigma_m``, and the chord ends (drum frame, m).
    """
    R = scene.R_m
    ex, ez = _basis(math.radians(scene.theta_deg), scene.rotation)
    s = np.linspace(-R, R, n_points)
    n = _surface_zeta(s, scene) - R
    pts = s[:, None] * ex + n[:, None] * ez
    pts = pts[np.hypot(pts[:, 0], pts[:, 1]) < R]  # the surface inside the drum
    p0, u = np.zeros(2) + (scene.H_sigma_m - R) * ez, ex.copy()
    for _ in range(100):
        # chord ends: p0 + t u on the circle
        b = float(p0 @ u)
        disc = b * b - (float(p0 @ p0) - R * R)
        t0, t1 = -b - math.sqrt(disc), -b + math.sqrt(disc)
        t = (pts - p0) @ u
        pad = (1 - fraction) / 2 * (t1 - t0)
        sel = pts[(t >= t0 + pad) & (t <= t1 - pad)]
        q0, v = _tls_line(sel)
        v = v if v @ ex > 0 else -v  # keep it pointing downhill
        moved = abs(float((q0 - p0) @ np.array([-u[1], u[0]]))) + float(np.hypot(*(v - u)))
        p0, u = q0 - (q0 @ v) * v, v  # the foot of the perpendicular from the centre
        if moved < 1e-13:
            break
    normal_up = np.array([-u[1], u[0]]) if np.array([-u[1], u[0]]) @ ez > 0 else np.array(
        [u[1], -u[0]])
    c = -float(p0 @ normal_up)
    theta = math.degrees(math.atan2(abs(u[1]), abs(u[0])))
    # the line's height above the wall on Sigma (s = 0 of the tangent frame): where it crosses
    # the normal through the centre along e_z
    lam = float((p0 @ normal_up) / (ez @ normal_up))
    b = float(p0 @ u)
    disc = b * b - (float(p0 @ p0) - R * R)
    ends = [(p0 + (-b - math.sqrt(disc)) * u).tolist(), (p0 + (-b + math.sqrt(disc)) * u).tolist()]
    return {"theta_deg": theta, "c_m": c, "H_m": R - c, "zeta_at_sigma_m": lam + R,
            "chord_ends_m": ends}


def _camera_matrix(scene: LabScene) -> np.ndarray:
    """World -> screen linear map about the drum centre (image coordinates, y down).

    The tilt squeezes the scene by ``axis_ratio`` along ``ellipse_angle_deg``; the roll then
    turns it counter-clockwise on screen by ``roll_deg`` (in y-down coordinates a visual
    counter-clockwise turn by a is the matrix [[cos a, sin a], [-sin a, cos a]]).
    """
    psi = math.radians(scene.ellipse_angle_deg)
    u = np.array([math.cos(psi), math.sin(psi)])
    S = np.eye(2) - (1 - scene.axis_ratio) * np.outer(u, u)
    a = math.radians(scene.roll_deg)
    Rm = np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])
    return Rm @ S


def _barrel_norm(scene: LabScene) -> float:
    return math.hypot(scene.width_px / 2, scene.height_px / 2)


def world_to_screen(xy_px, scene: LabScene) -> np.ndarray:
    """Map world pixel points ``(..., 2)`` to the screen the camera records (roll, tilt, lens)."""
    p = np.asarray(xy_px, dtype=float)
    c = np.asarray(scene.center_px)
    q = c + (p - c) @ _camera_matrix(scene).T
    if scene.barrel:
        ic = np.array([(scene.width_px - 1) / 2, (scene.height_px - 1) / 2])
        rn = _barrel_norm(scene)
        d = q - ic
        r_a = np.hypot(d[..., 0], d[..., 1]) / rn
        r = r_a.copy()
        for _ in range(30):  # solve r (1 + k r^2) = r_a (Newton)
            r -= (r * (1 + scene.barrel * r**2) - r_a) / (1 + 3 * scene.barrel * r**2)
        scale = np.where(r_a > 0, r / np.where(r_a > 0, r_a, 1), 1.0)
        q = ic + d * scale[..., None]
    return q


def _fit_ellipse(xy: np.ndarray) -> tuple[float, float, float, float]:
    """Algebraic least-squares conic ``A x^2 + B xy + C y^2 + D x + E y = 1`` about the points'
    mean: centre x, y and semi-major, semi-minor axes."""
    m = xy.mean(axis=0)
    x, y = (xy - m).T
    A, B, C, D, E = np.linalg.lstsq(np.column_stack([x * x, x * y, y * y, x, y]),
                                    np.ones_like(x), rcond=None)[0]
    Q = np.array([[A, B / 2], [B / 2, C]])
    x0 = np.linalg.solve(2 * Q, -np.array([D, E]))  # where the conic's gradient vanishes
    level = 1 + x0 @ Q @ x0  # the conic through the points is (p - x0)' Q (p - x0) = level
    lam = np.linalg.eigvalsh(Q / level)
    return (float(m[0] + x0[0]), float(m[1] + x0[1]), float(1 / math.sqrt(lam[0])),
            float(1 / math.sqrt(lam[1])))


# --------------------------------------------------------------------------------------------
# the renderer

class LabCamera:
    """Draws the frames of a :class:`LabScene` (world scene, then the camera).

    ``frame(t_s, index)`` returns one uint8 frame (grey ``(h, w)`` or RGB ``(h, w, 3)``) showing
    the scene at time ``t_s`` (the start of the exposure); ``index`` picks the flicker gain.
    """

    def __init__(self, scene: LabScene):
        self.scene = sc = scene
        self.rng = np.random.default_rng(sc.seed)
        self.h, self.w = sc.height_px, sc.width_px
        self.C = 3 if sc.colour != "grey" else 1
        self.cx, self.cy = sc.center_px
        self.R = sc.radius_px
        self.ppm = sc.px_per_m
        self.ex, self.ez = _basis(math.radians(sc.theta_deg), sc.rotation)
        self.sense = 1.0 if sc.rotation == "ccw" else -1.0
        yy, xx = np.mgrid[0 : self.h, 0 : self.w].astype(np.float32)
        self.xx, self.yy = xx, yy
        self.rr = np.hypot(xx - self.cx, yy - self.cy)
        self.phi = np.arctan2(-(yy - self.cy), xx - self.cx)  # drum frame angle, Y up
        self._grains()
        self.background = self._background()
        self._camera_maps()
        self._light_maps()

    # -- grains -------------------------------------------------------------------------------
    def _grains(self):
        sc, rng = self.scene, self.rng
        d = sc.grain_diameter_m * self.ppm
        dmax = d * (1 + sc.grain_size_spread)
        pitch_z = dmax * 1.02  # rows never touch: every grain is drawn whole, no overlap
        self.row_pitch, self.row_top = pitch_z, dmax / 2
        R = self.R
        zeta_top = float(np.max(_surface_zeta(np.linspace(-sc.R_m, sc.R_m, 401), sc))) * self.ppm
        H = sc.H_sigma_m * self.ppm
        # rows from the top down: the largest grains of the row under z = H touch the surface
        first = H - dmax / 2
        n_up = int(math.ceil(max(zeta_top - H, 0.0) / pitch_z)) + 1
        zetas = first + pitch_z * np.arange(n_up, -int(first / pitch_z) - 1, -1)
        zetas = zetas[(zetas > 0.15 * pitch_z) & (zetas < 2 * R)]
        # Under a curved surface the rows follow the curve: a row of height ``zr`` on Sigma is
        # lifted at ``s`` by its share of the surface's rise there (:func:`_row_lift`), so the
        # top row's largest grains touch the curve everywhere; the rows above it never show.
        self.row_first = first
        curved = bool(sc.curve_bow_m or sc.curve_s_m)
        s0, zeta, r, row_len, row_mid = [], [], [], [], []
        for zr in zetas:
            half = math.sqrt(max(R**2 - (zr - R) ** 2, 0.0))
            mid = 0.0
            if curved:  # the lifted row meets the wall elsewhere: its own ends
                lo, hi = _row_ends_px(zr, first, self.ppm, R, sc)
                half, mid = (hi - lo) / 2, (hi + lo) / 2
            L = 2 * half + dmax  # the period: one grain more than the chord holds
            if half < dmax:
                continue
            diam = []
            total = 0.0
            while True:
                di = d * (1 + sc.grain_size_spread * rng.uniform(-1, 1))
                gap = d * rng.uniform(0.04, 0.35)
                if total + di + gap > L:
                    break
                diam.append((di, gap))
                total += di + gap
            if not diam:
                continue
            stretch = L / total  # spread the last gap over the row so the period is exact
            pos = 0.0
            phase = rng.uniform(0, L)
            for di, gap in diam:
                s0.append((pos + di / 2) * stretch + phase)
                zeta.append(zr)
                r.append(di / 2)
                row_len.append(L)
                row_mid.append(mid)
                pos += di + gap
        self.g_s0 = np.asarray(s0)
        self.g_zeta = np.asarray(zeta)
        self.g_r = np.asarray(r)
        self.g_L = np.asarray(row_len)
        self.g_mid = np.asarray(row_mid)
        n = len(self.g_r)
        prof = model_profile(self.g_zeta / self.ppm, **self.model_kwargs())
        self.g_v = prof * self.ppm  # px/s along e_x
        self.g_val, self.g_spot_val = self._grain_colours(n)
        # two texture spots per grain: offsets (fraction of r), size and weight
        ang = rng.uniform(0, 2 * np.pi, (n, 2))
        rad = np.sqrt(rng.uniform(0, 1, (n, 2))) * 0.55
        self.g_spot_dx = rad * np.cos(ang)
        self.g_spot_dy = rad * np.sin(ang)
        self.g_spot_sig = rng.uniform(0.18, 0.32, (n, 2))
        self.g_spot_w = rng.uniform(0.6, 1.0, (n, 2)) * (0 if sc.backlit else 1)
        self.patch = int(math.ceil(2 * (dmax / 2) + 4))

    def model_kwargs(self) -> dict:
        sc = self.scene
        H = sc.H_sigma_m
        lam = sc.lambda_over_h * H
        return {"theta_rad": math.radians(chord_line(sc)["theta_deg"]), "H_m": H, "R_m": sc.R_m,
                "d_m": sc.grain_diameter_m, "omega_rad_s": sc.omega_rad_s, "k": sc.k,
                "xi": sc.xi, "z_s_m": sc.z0_over_h * H - lam, "lambda_m": lam}

    def _grain_colours(self, n):
        sc, rng = self.scene, self.rng
        if sc.backlit:
            val = rng.uniform(0.06, 0.14, (n, 1))
            return val, val.copy()
        g = sc.grain_gain
        if sc.colour == "grey":
            val = rng.uniform(*sc.grain_levels, (n, 1))
            spot = np.clip(val * rng.choice([0.45, 1.45], (n, 1)), 0, 1)
            return (val, spot) if g == 1.0 else (np.clip(g * val, 0, 1), np.clip(g * spot, 0, 1))
        iso = np.asarray(ISOLUMINANT_RGB, float) / 255
        if sc.colour == "isoluminant":
            pick = rng.integers(0, 2, n)
            val, spot = iso[pick], iso[1 - pick]  # the spot has the other colour, same grey
            return (val, spot) if g == 1.0 else (np.clip(g * val, 0, 1), np.clip(g * spot, 0, 1))
        if sc.palette_rgb is not None:
            pal = np.asarray(sc.palette_rgb, float).reshape(-1, 3)
        else:
            pal = np.vstack([iso, np.asarray(_PALETTE_RGB, float) / 255])
        pick = rng.integers(0, len(pal), n)
        val = pal[pick] * rng.uniform(0.8, 1.05, (n, 1))
        spot = pal[(pick + rng.integers(1, len(pal), n)) % len(pal)]
        if g != 1.0:
            val, spot = g * val, g * spot
        return np.clip(val, 0, 1), np.clip(spot, 0, 1)

    def _grain_sz(self, t_s):
        """The grains shown at ``t_s``: (index, ``s``, ``zeta``) in px, the surface frame.

        Each grain slides along its row at ``v_x`` of the row's height on Sigma and wraps round
        at the row's ends (where it meets the wall).
        """
        m, L = self.g_mid, self.g_L
        s = np.mod(self.g_s0 + self.g_v * t_s - m + L / 2, L) - L / 2 + m
        n = len(s)
        # each grain and its periodic images one period either side: a row nearly tangent to
        # the wall (near the bottom) shows a grain over a long stretch beyond the chord end
        idx = np.tile(np.arange(n), 3)
        s_all = np.concatenate([s, s - L, s + L])
        zr = self.g_zeta[idx]
        r = self.g_r[idx]
        zeta = zr + _row_lift(s_all, zr, self.row_first, self.ppm, self.scene)
        # Only the rows up to the one under z = H show: the top row touches the surface
        # (lifted onto the curve where it is curved), the ones above it never show. The disk
        # must also reach inside the wall.
        vis = ((zr <= self.row_first + self.row_pitch / 2)
               & (np.hypot(s_all, zeta - self.R) < self.R + r))
        return idx[vis], s_all[vis], zeta[vis]

    def _grain_positions(self, t_s):
        idx, s_all, zeta = self._grain_sz(t_s)
        X = s_all * self.ex[0] + (zeta - self.R) * self.ez[0]
        Y = s_all * self.ex[1] + (zeta - self.R) * self.ez[1]
        return idx, self.cx + X, self.cy - Y

    def _disks(self, img, x, y, r, val, spot_val=None, spot=None, limb=0.18, clip_r=None):
        """Composite anti-aliased textured disks onto ``img`` (h, w, C) in place.

        The disks do not overlap (rows and gaps keep them apart), so coverage adds up.
        """
        if len(x) == 0:
            return
        P = self.patch if clip_r is not None else int(math.ceil(2 * r.max() + 4))
        ox = np.floor(x).astype(int) - P // 2 + 1
        oy = np.floor(y).astype(int) - P // 2 + 1
        j = np.arange(P)
        X = ox[:, None] + j[None, :]
        Y = oy[:, None] + j[None, :]
        dx = (X - x[:, None])[:, None, :]
        dy = (Y - y[:, None])[:, :, None]
        d2 = dx * dx + dy * dy
        rr = r[:, None, None]
        alpha = np.clip(rr - np.sqrt(d2) + 0.5, 0.0, 1.0)
        if clip_r is not None:  # the inner wall hides what lies beyond it
            rw = np.hypot(X[:, None, :] - self.cx, Y[:, :, None] - self.cy)
            alpha *= np.clip(clip_r - rw + 0.5, 0.0, 1.0)
        shade = 1.0 - limb * np.clip(d2 / (rr * rr), 0, 1)
        valid = ((X[:, None, :] >= 0) & (X[:, None, :] < self.w) & (Y[:, :, None] >= 0)
                 & (Y[:, :, None] < self.h) & (alpha > 0))
        flat = (np.clip(Y, 0, self.h - 1)[:, :, None] * self.w
                + np.clip(X, 0, self.w - 1)[:, None, :])[valid]
        a = alpha[valid]
        m = None
        if spot is not None:
            sdx, sdy, ssig, sw = spot
            m = np.zeros_like(d2)
            for k in range(sdx.shape[1]):
                q = ((dx - (sdx[:, k] * r)[:, None, None]) ** 2
                     + (dy - (sdy[:, k] * r)[:, None, None]) ** 2)
                m += sw[:, k, None, None] * np.exp(-q / (2 * (ssig[:, k] * r)[:, None, None] ** 2))
            m = np.clip(m, 0, 1)
        asum = np.bincount(flat, weights=a, minlength=self.h * self.w)
        cover = np.minimum(asum, 1.0).reshape(self.h, self.w)
        norm = np.maximum(asum, 1.0)
        out = img.reshape(-1, img.shape[2])
        for c in range(img.shape[2]):
            base = val[:, c][:, None, None]
            v = base * np.ones_like(d2)
            if m is not None:
                v = base + (spot_val[:, c][:, None, None] - base) * m
            v = v * shade
            vs = np.bincount(flat, weights=(a * v[valid]), minlength=self.h * self.w) / norm
            out[:, c] = out[:, c] * (1 - cover.ravel()) + vs
        return img

    # -- static scene -------------------------------------------------------------------------
    def _levels(self):
        sc = self.scene
        if sc.backlit:
            return _BACKLIT_LEVELS
        return sc.rim_levels if sc.rim_levels is not None else _RIM_LEVELS[sc.rim]

    def _tint(self, level):
        """A grey level as a (C,) colour (the colour modes get a slight blue-grey cast)."""
        if self.C == 1:
            return np.array([level])
        return np.array([level * 0.95, level, level * 1.08])

    def _background(self):
        sc = self.scene
        out_l, ring_l, in_l = self._levels()
        img = np.empty((self.h, self.w, self.C), np.float64)
        img[:] = self._tint(out_l)
        ring_px = sc.ring_width_m * self.ppm
        if sc.frame_visible:
            # fixed support frame: two posts and a beam; a rotating flange is drawn per frame
            fl_out = self.R + ring_px + 0.035 * self.ppm
            post_w = 0.03 * self.ppm
            for side in (-1, 1):
                x0 = self.cx + side * (fl_out + 0.015 * self.ppm)
                m = (np.abs(self.xx - (x0 + side * post_w / 2)) < post_w / 2)
                img[m] = self._tint(0.30)
            beam = self.yy > self.cy + fl_out + 0.01 * self.ppm
            img[beam] = self._tint(0.30)
            flange = (self.rr < fl_out) & (self.rr >= self.R + ring_px)
            img[flange] = self._tint(0.36)
        if sc.rim != "none" or sc.backlit:
            cov = np.clip(self.R + ring_px - self.rr + 0.5, 0, 1)[..., None]
            img = img * (1 - cov) + cov * self._tint(ring_l)
        cov = np.clip(self.R - self.rr + 0.5, 0, 1)[..., None]  # the inner wall: a step at R
        back = self._tint(in_l) if sc.back_rgb is None else self._back_colour(sc.back_rgb)
        img = img * (1 - cov) + cov * back
        if sc.level_mark:
            x0, x1, yb = self.level_bar_world()
            thick = max(2.0, 0.004 * self.h)
            m = ((np.abs(self.yy - yb) < thick / 2 + 0.5) & (self.xx >= x0) & (self.xx <= x1))
            img[m] = self._tint(0.05 if sc.backlit else 0.88)
        return img

    def _back_colour(self, rgb):
        """The back's colour as a (C,) value: its own RGB, or its luma on a grey camera."""
        rgb = np.asarray(rgb, float)
        if self.C == 3:
            return rgb
        return np.array([0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2]])

    def level_bar_world(self) -> tuple[float, float, float]:
        """Level edge in the world image: x from, x to, y (a bar in the top-left corner)."""
        return 0.03 * self.w, 0.03 * self.w + 0.16 * min(self.w, self.h), 0.05 * self.h

    def _dynamic_wall(self, img, t_s):
        """Ribs on the inner wall and bolts on the flange, both turning with the drum."""
        sc = self.scene
        turn = self.sense * sc.omega_rad_s * t_s
        if sc.rim == "ribs" and sc.rib_height_m > 0:
            hpx = sc.rib_height_m * self.ppm
            band = (self.rr > self.R - hpx - 2) & (self.rr < self.R + 1)
            period = 2 * np.pi / sc.rib_count
            u = np.mod(self.phi[band] - turn, period) * self.rr[band]  # arc length, px
            wt = 0.5 * period * self.rr[band]
            a_ang = np.clip(np.minimum(u, wt - u) + 0.5, 0, 1)
            # the tooth spans R - h .. R; beyond R lies the ring, of the same colour
            a_rad = np.clip(self.rr[band] - (self.R - hpx) + 0.5, 0, 1)
            a = (a_ang * a_rad)[:, None]
            img[band] = img[band] * (1 - a) + a * self._tint(self._levels()[1])
        if sc.frame_visible:
            ring_px = sc.ring_width_m * self.ppm
            rb = self.R + ring_px + 0.0175 * self.ppm
            n = 16
            ang = turn + 2 * np.pi * np.arange(n) / n + 0.1
            x = self.cx + rb * np.cos(ang)
            y = self.cy - rb * np.sin(ang)
            r = np.full(n, 0.005 * self.ppm)
            val = np.tile(self._tint(0.75), (n, 1))
            self._disks(img, x, y, r, val, limb=0.5)

    # -- camera -------------------------------------------------------------------------------
    def _camera_maps(self):
        sc = self.scene
        self.maps = None
        if sc.roll_deg == 0 and sc.axis_ratio == 1 and sc.barrel == 0:
            return
        q = np.stack([self.xx, self.yy], axis=-1).astype(np.float64)
        if sc.barrel:
            ic = np.array([(self.w - 1) / 2, (self.h - 1) / 2])
            d = q - ic
            rho2 = (d[..., 0] ** 2 + d[..., 1] ** 2) / _barrel_norm(sc) ** 2
            q = ic + d * (1 + sc.barrel * rho2)[..., None]
        Minv = np.linalg.inv(_camera_matrix(sc))
        c = np.array([self.cx, self.cy])
        p = c + (q - c) @ Minv.T
        self.maps = (p[..., 0].astype(np.float32), p[..., 1].astype(np.float32))

    def _light_maps(self):
        sc = self.scene
        ic = ((self.w - 1) / 2, (self.h - 1) / 2)
        u = ((self.xx - ic[0]) * math.cos(0.35) + (self.yy - ic[1]) * math.sin(0.35)) / (
            self.w / 2)
        light = 1 + sc.light_gradient * np.clip(u, -1, 1)
        rho2 = ((self.xx - ic[0]) ** 2 + (self.yy - ic[1]) ** 2) / (ic[0] ** 2 + ic[1] ** 2)
        light = light * (1 - sc.vignetting * rho2)
        self.light = light[..., None].astype(np.float64)
        glare = np.zeros((self.h, self.w))
        if sc.glare:
            g = np.random.default_rng(sc.seed + 1)
            n_blob, n_streak, amp = (3, 1, 0.55) if sc.glare == 1 else (6, 3, 1.1)
            for _ in range(n_blob):  # reflections of the lamps on the glass, over the drum
                a = g.uniform(0, 2 * np.pi)
                rad = self.R * math.sqrt(g.uniform(0.05, 0.8))
                x0, y0 = self.cx + rad * math.cos(a), self.cy + rad * math.sin(a)
                s = self.R * g.uniform(0.02, 0.07)
                glare += amp * g.uniform(0.6, 1) * np.exp(
                    -((self.xx - x0) ** 2 + (self.yy - y0) ** 2) / (2 * s * s))
            for _ in range(n_streak):  # a scratch or window reflection: a long thin streak
                a = g.uniform(0, np.pi)
                x0 = self.cx + self.R * g.uniform(-0.5, 0.5)
                y0 = self.cy + self.R * g.uniform(-0.5, 0.5)
                dpar = (self.xx - x0) * math.cos(a) + (self.yy - y0) * math.sin(a)
                dperp = -(self.xx - x0) * math.sin(a) + (self.yy - y0) * math.cos(a)
                wpx = max(1.2, 0.006 * self.R)
                glare += amp * 0.8 * np.exp(-dperp**2 / (2 * wpx**2)) * np.exp(
                    -dpar**2 / (2 * (0.35 * self.R) ** 2))
        for item in sc.glare_items:
            glare += self._glare_item(item)
        self.glare = glare[..., None]
        self.noise_rng = np.random.default_rng(sc.seed + 2)
        self.flicker_rng = np.random.default_rng(sc.seed + 3)

    def _glare_item(self, item) -> np.ndarray:
        """One hand-placed glare (see :class:`LabScene`'s ``glare_items``), full-scale units."""
        kind, u, v, *rest = item
        x0, y0 = self.cx + u * self.R, self.cy + v * self.R
        if kind == "spot":
            size, amp = rest
            s = max(size * self.R, 0.5)
            return amp * np.exp(-((self.xx - x0) ** 2 + (self.yy - y0) ** 2) / (2 * s * s))
        if kind == "stripe":
            angle_deg, width, length, amp = rest
            a = math.radians(angle_deg)
            dpar = (self.xx - x0) * math.cos(a) + (self.yy - y0) * math.sin(a)
            dperp = -(self.xx - x0) * math.sin(a) + (self.yy - y0) * math.cos(a)
            wpx = max(width * self.R, 0.8)
            return amp * np.exp(-dperp**2 / (2 * wpx**2)) * np.exp(
                -dpar**2 / (2 * (length * self.R) ** 2))
        raise ValueError(f"unknown glare item {kind!r} (spot or stripe)")

    # -- frames -------------------------------------------------------------------------------
    def world(self, t_s: float) -> np.ndarray:
        """The scene at time ``t_s`` (float, (h, w, C), 0..1), before the camera."""
        img = self.background.copy()
        idx, x, y = self._grain_positions(t_s)
        spot = (self.g_spot_dx[idx], self.g_spot_dy[idx], self.g_spot_sig[idx],
                self.g_spot_w[idx])
        self._disks(img, x, y, self.g_r[idx], self.g_val[idx], self.g_spot_val[idx], spot,
                    limb=0.0 if self.scene.backlit else 0.18, clip_r=self.R)
        self._dynamic_wall(img, t_s)
        return img

    def n_subframes(self) -> int:
        """Sub-frames integrated over the exposure: one per ~0.5 px of the fastest motion."""
        sc = self.scene
        if sc.exposure_s <= 0:
            return 1
        vmax = float(np.max(np.abs(self.g_v))) if len(self.g_v) else 0.0
        return int(min(24, max(2, math.ceil(vmax * sc.exposure_s / 0.5))))

    def exposed(self, t_s: float) -> np.ndarray:
        """The scene integrated over the exposure that starts at ``t_s``."""
        n = self.n_subframes()
        if n == 1:
            return self.world(t_s)
        T = self.scene.exposure_s
        acc = np.zeros((self.h, self.w, self.C))
        for j in range(n):
            acc += self.world(t_s + (j + 0.5) / n * T)
        return acc / n

    def frame(self, t_s: float, index: int) -> np.ndarray:
        """The recorded uint8 frame of the exposure starting at ``t_s`` (written frame
        ``index``)."""
        sc = self.scene
        img = self.exposed(t_s).astype(np.float32)
        if self.maps is not None:
            img = cv2.remap(img, self.maps[0], self.maps[1], cv2.INTER_CUBIC,
                            borderMode=cv2.BORDER_REPLICATE)
            if img.ndim == 2:
                img = img[..., None]
        img = img * self.light + self.glare
        if sc.flicker:
            img = img * (1 + sc.flicker * self.flicker_rng.uniform(-1, 1))
        if sc.edge_blur_px > 0:
            img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), sc.edge_blur_px)
            if img.ndim == 2:
                img = img[..., None]
        img = img + self.noise_rng.normal(0.0, sc.noise, img.shape)
        out = np.clip(np.rint(img * 255), 0, 255).astype(np.uint8)
        return out[..., 0] if self.C == 1 else out


# --------------------------------------------------------------------------------------------
# timing, encoding, truth

def _timeline(sc: LabScene) -> tuple[np.ndarray, np.ndarray]:
    """(container timestamps, scene times) of the frames written, s."""
    n = int(round(sc.duration_s * sc.fps))
    scene_t = np.arange(n) / sc.fps
    if sc.vfr_jitter:
        g = np.random.default_rng(sc.seed + 4)
        dt = (1 + sc.vfr_jitter * g.uniform(-1, 1, n - 1)) / sc.fps
        # on the container's 90 kHz clock, so that the scene shows what the stamps say
        scene_t = np.round(np.concatenate([[0.0], np.cumsum(dt)]) * 90000) / 90000
        return scene_t.copy(), scene_t
    keep = []
    for i in range(n):
        if i in sc.dropped_frames:
            continue
        keep.append(i)
        if i in sc.duplicated_frames:
            keep.append(i)
    scene_t = scene_t[keep]
    return np.arange(len(scene_t)) / sc.fps, scene_t


def ffmpeg_exe() -> str:
    """The ffmpeg binary shipped with imageio-ffmpeg (or ``ffmpeg`` on the PATH)."""
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except ImportError:  # pragma: no cover - the dev extra installs it
        exe = shutil.which("ffmpeg")
        if exe is None:
            raise RuntimeError(
                "labcam needs imageio-ffmpeg (pip install imageio-ffmpeg)") from None
        return exe


def _codec_args(sc: LabScene) -> list[str]:
    if sc.codec == "mjpeg":
        return ["-c:v", "mjpeg", "-q:v", str(sc.mjpeg_q), "-pix_fmt", "yuvj420p"]
    # one encoder thread: libx264's frame threads with rate control give another file on every
    # run (measured: three encodes of the bad_day scene, three files, theta moved 0.05 deg)
    args = ["-c:v", "libx264", "-preset", "fast", "-pix_fmt", "yuv420p", "-threads", "1"]
    if sc.bitrate_mbit_s is None:
        args += ["-crf", str(sc.crf), "-g", str(sc.gop)]
    else:
        # a camera's constant-bitrate stream with a long GOP: one key frame per 10 s, B-frames
        b = f"{sc.bitrate_mbit_s}M"
        args += ["-b:v", b, "-maxrate", b, "-bufsize", f"{2 * sc.bitrate_mbit_s}M",
                 "-g", str(sc.gop), "-keyint_min", str(sc.gop), "-sc_threshold", "0",
                 "-bf", "3"]
    return args


def read_timestamps_s(path) -> np.ndarray:
    """Each frame's timestamp as OpenCV reads it from the container (``CAP_PROP_POS_MSEC``)."""
    cap = cv2.VideoCapture(str(path))
    out = []
    try:
        while True:
            ok = cap.grab()
            if not ok:
                break
            out.append(cap.get(cv2.CAP_PROP_POS_MSEC) / 1e3)
    finally:
        cap.release()
    return np.asarray(out)


def write_lab_video(path, scene: LabScene, *, truth_path=None, progress=None) -> dict:
    """Draw and encode the video of ``scene`` to ``path``; write ``truth.json`` beside it.

    Parameters
    ----------
    path : path-like
        ``.mp4`` for H.264, ``.avi`` for MJPEG (the suffix follows ``scene.codec``).
    scene : LabScene
    truth_path : path-like, optional
        Default ``truth.json`` in the video's folder.
    progress : callable, optional
        ``progress(done, total)`` after each frame.

    Returns
    -------
    dict
        The truth (also written as JSON).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cam = LabCamera(scene)
    stamps, scene_t = _timeline(scene)
    exe = ffmpeg_exe()
    pix = "gray" if cam.C == 1 else "rgb24"
    tmp = path.with_name(path.stem + ".part" + path.suffix)
    vfr = _vfr_args(stamps) if scene.vfr_jitter else []
    cmd = [exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", pix, "-s",
           f"{scene.width_px}x{scene.height_px}", "-r", repr(float(scene.fps)), "-i", "-",
           *vfr, *_codec_args(scene), str(tmp)]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        for i, t in enumerate(scene_t):
            proc.stdin.write(np.ascontiguousarray(cam.frame(float(t), i)).tobytes())
            if progress:
                progress(i + 1, len(scene_t))
        proc.stdin.close()
    except BrokenPipeError:  # ffmpeg stopped: its message says why
        pass
    err = proc.stderr.read().decode(errors="replace")
    if proc.wait() != 0:
        raise RuntimeError(f"ffmpeg failed on {path}: {err}")
    os.replace(tmp, path)
    truth = lab_truth(scene, cam)
    truth["frame_times_s"] = [float(t) for t in stamps]
    truth["scene_times_s"] = [float(t) for t in scene_t]
    truth["frame_times_read_s"] = [float(t) for t in read_timestamps_s(path)]
    truth["n_frames"] = len(stamps)
    truth["video"] = path.name
    tp = Path(truth_path) if truth_path else path.parent / "truth.json"
    tp.write_text(json.dumps(truth, indent=1) + "\n")
    return truth


def _vfr_args(stamps) -> list[str]:
    """ffmpeg options that give frame ``N`` the container timestamp ``stamps[N]`` (s, on a
    90 kHz clock): a ``setpts`` expression, passed through to the muxer untouched."""
    expr = "+".join(f"eq(N\\,{i})*{t:.6f}" for i, t in enumerate(stamps))
    return ["-vf", f"settb=1/90000,setpts=({expr})/TB", "-fps_mode", "passthrough",
            "-enc_time_base", "1/90000", "-video_track_timescale", "90000"]


def lab_truth(scene: LabScene, cam: LabCamera | None = None) -> dict:
    """The truth of a scene: geometry, model, profile on Sigma, camera, stressor."""
    cam = cam or LabCamera(scene)
    kw = cam.model_kwargs()
    H = kw["H_m"]
    chord = chord_line(scene)
    curved = bool(scene.curve_bow_m or scene.curve_s_m)
    z = np.linspace(0.0, H, 121)
    v = model_profile(z, **kw)
    # the rim as recorded: the inner wall's circle through the camera (roll, tilt, lens)
    ang = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    c = np.array(scene.center_px)
    rim_world = c + scene.radius_px * np.column_stack([np.cos(ang), np.sin(ang)])
    rim_screen = world_to_screen(rim_world, scene)
    M = _camera_matrix(scene)
    U, S, Vt = np.linalg.svd(M)
    major = U[:, 0]
    centre_screen = world_to_screen(c, scene)
    if scene.barrel:  # the rim the camera shows is no longer the world's circle
        # its radius is the shown rim's semi-major axis, as without the lens (S[0]): the
        # circle through a tilted rim averages in the foreshortened minor axis (random-1048,
        # axis ratio 0.9945: 0.27 % short of the axis calibrate rightly measures)
        ex, ey, radius_px, _ = _fit_ellipse(rim_screen)
        center_px = [ex, ey]
    else:
        center_px, radius_px = [float(centre_screen[0]), float(centre_screen[1])], float(
            scene.radius_px * S[0])
    x0, x1, yb = cam.level_bar_world()
    inset = 0.1 * (x1 - x0)
    level = world_to_screen(np.array([[x0 + inset, yb], [x1 - inset, yb]]), scene)
    px_per_m = scene.px_per_m
    vmax_px_frame = float(np.max(np.abs(v))) * px_per_m / scene.fps
    truth = {
        "generator": "drumpiv.synthetic.labcam (own grains, light and rim; model integrated here)",
        "stressor": scene.stressor,
        "strength": scene.strength,
        "theta_deg": chord["theta_deg"],
        "H_m": chord["H_m"] if curved else H,
        "theta_sigma_deg": scene.theta_deg,
        "H_sigma_m": H,
        "R_m": scene.R_m,
        "drum_diameter_m": scene.drum_diameter_m,
        "d_m": scene.grain_diameter_m,
        "omega_rad_s": scene.omega_rad_s,
        "omega_rpm": scene.omega_rpm,
        "rotation": scene.rotation,
        "px_per_m": px_per_m,
        "m_per_px": 1 / px_per_m,
        "center_px": center_px,
        "radius_px": radius_px,
        "world_center_px": list(scene.center_px),
        "world_radius_px": scene.radius_px,
        "rim_ellipse": {"center_px": [float(centre_screen[0]), float(centre_screen[1])],
                        "semi_major_px": float(scene.radius_px * S[0]),
                        "semi_minor_px": float(scene.radius_px * S[1]),
                        "axis_ratio": float(S[1] / S[0]),
                        "angle_deg": float(math.degrees(math.atan2(major[1], major[0])) % 180),
                        "angle_convention": "major axis, degrees from image +x towards image +y"},
        "roll_deg": float(math.degrees(math.atan2(-(level[1, 1] - level[0, 1]),
                                                  level[1, 0] - level[0, 0]))),
        "level_line_px": [float(level[0, 0]), float(level[0, 1]), float(level[1, 0]),
                          float(level[1, 1])] if scene.level_mark else None,
        "barrel": scene.barrel,
        "fps": scene.fps,
        "width_px": scene.width_px,
        "height_px": scene.height_px,
        "k": scene.k,
        "xi": scene.xi,
        "z_s_m": kw["z_s_m"],
        "lambda_m": kw["lambda_m"],
        "z0_m": kw["z_s_m"] + kw["lambda_m"],
        "z0_over_H": (kw["z_s_m"] + kw["lambda_m"]) / H,
        "lambda_over_H": kw["lambda_m"] / H,
        "profile_z_m": [float(x) for x in z],
        "profile_vx_m_s": [float(x) for x in v],
        "chord": chord,
        "surface_definition": ("tops of the largest top-row grains touch the curve "
                               "zeta_surface(s) (the rows follow it; z = H on Sigma); theta_deg "
                               "is its chord" if curved else
                               "tops of the largest top-row grains touch z = H (Sigma)"),
        "max_speed_px_per_frame": vmax_px_frame,
        "d_px": scene.grain_diameter_m * px_per_m,
        "n_grains": int(len(cam.g_r)),
        "subframes_per_exposure": cam.n_subframes(),
        "scene": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(scene).items()},
    }
    return truth


# --------------------------------------------------------------------------------------------
# the stressors, each at two strengths (1 mild, 2 hard); "bad_day" has them all

def _s(strength, a, b):
    return a if strength == 1 else b


STRESSORS = {
    "clean": lambda sc, k: sc,
    # 3: issue #10's drum -- a plain lighter ring 12 mm wide on a darker background, the step
    # at the inner wall from ~25 to ~105 grey
    "rim_bright": lambda sc, k: replace(sc, rim="bright", ring_width_m=_s(k, 0.012, 0.005),
                                        edge_blur_px=_s(k, 0.7, 1.5)) if k < 3 else replace(
        sc, rim="bright", ring_width_m=0.012, rim_levels=(0.16, 0.41, 0.10), edge_blur_px=0.5),
    "rim_dark": lambda sc, k: replace(sc, rim="dark", ring_width_m=_s(k, 0.012, 0.005),
                                      edge_blur_px=_s(k, 0.7, 1.5)),
    "rim_none": lambda sc, k: replace(sc, rim="none", h_over_r=_s(k, 0.9, 0.75)),
    "rim_ribs": lambda sc, k: replace(sc, rim="ribs", rib_height_m=_s(k, 0.001, 0.002),
                                      frame_visible=True),
    "light_gradient": lambda sc, k: replace(sc, light_gradient=_s(k, 0.2, 0.4)),
    "vignetting": lambda sc, k: replace(sc, vignetting=_s(k, 0.2, 0.45)),
    "glare": lambda sc, k: replace(sc, glare=k),
    "flicker": lambda sc, k: replace(sc, flicker=_s(k, 0.05, 0.10)),
    "backlit": lambda sc, k: replace(sc, backlit=True, noise=_s(k, 0.006, 0.02),
                                     edge_blur_px=_s(k, 0.7, 1.2)),
    "colour": lambda sc, k: replace(sc, colour=_s(k, "several", "isoluminant")),
    "motion_blur": lambda sc, k: replace(sc, exposure_s=_s(k, 1 / 120, 1 / 60)),
    "h264": lambda sc, k: replace(sc, bitrate_mbit_s={1: 10.0, 2: 5.0, 3: 2.0}[k], gop=600),
    "mjpeg": lambda sc, k: replace(sc, codec="mjpeg", mjpeg_q=_s(k, 5, 15)),
    "roll": lambda sc, k: replace(sc, roll_deg=_s(k, 1.0, 3.0)),
    "ellipse": lambda sc, k: replace(sc, axis_ratio=_s(k, 0.99, 0.98)),
    "barrel": lambda sc, k: replace(sc, barrel=_s(k, 0.01, 0.03)),
    "dropped": lambda sc, k: replace(sc, dropped_frames=_s(k, (40,), (20, 45, 70))),
    "duplicated": lambda sc, k: replace(sc, duplicated_frames=_s(k, (40,), (20, 45, 70))),
    "vfr": lambda sc, k: replace(sc, vfr_jitter=_s(k, 0.1, 0.3)),
    "curved": lambda sc, k: replace(sc, curve_bow_m=_s(k, 0.8, 3.0) * sc.grain_diameter_m,
                                    curve_s_m=_s(k, -0.5, -1.5) * sc.grain_diameter_m),
    "resolution": lambda sc, k: replace(sc, width_px=_s(k, 1920, 3840),
                                        height_px=_s(k, 1080, 2160)),
}


def _bad_day(sc: LabScene, k: int) -> LabScene:
    """Every stressor at once (mild strength, colour rather than back light, constant fps)."""
    for name in ("rim_ribs", "light_gradient", "vignetting", "glare", "flicker", "colour",
                 "motion_blur", "roll", "ellipse", "barrel"):
        sc = STRESSORS[name](sc, 1)
    return replace(sc, bitrate_mbit_s=5.0, gop=600, dropped_frames=(30,),
                   duplicated_frames=(60,))


STRESSORS["bad_day"] = _bad_day


def stressor_scene(base: LabScene, stressor: str, strength: int = 1) -> LabScene:
    """``base`` with one stressor of :data:`STRESSORS` applied at ``strength`` (1 or 2; h264 has
    3 strengths: 10, 5, 2 Mbit/s; rim_bright's 3 is issue #10's lighter ring)."""
    if stressor not in STRESSORS:
        raise ValueError(f"unknown stressor {stressor!r}; one of {sorted(STRESSORS)}")
    sc = STRESSORS[stressor](base, strength)
    return replace(sc, stressor=stressor, strength=strength)


# --------------------------------------------------------------------------------------------
# random scenes: the whole stressor space at once (issue #19)

#: The stressors :func:`random_scene` draws, each with a strength in [0, 1] recorded in
#: ``scene.extra["strengths"]`` (0: absent; 1: the hardest drawn).
RANDOM_STRESSORS = ("contrast", "colour", "backlit", "glare", "glare_on_sigma", "flicker",
                    "light_gradient", "vignetting", "motion_blur", "noise", "compression",
                    "roll", "ellipse", "barrel", "curved", "dropped", "duplicated", "vfr",
                    "rim")


def _luma(rgb) -> float:
    r, g, b = rgb
    return 0.299 * r + 0.587 * g + 0.114 * b


def random_scene(seed: int, *, hd_fraction: float = 0.0, duration_s: float = 1.0) -> LabScene:
    """A scene with every stressor's strength drawn at once, from one seed.

    Each stressor is present with its own probability and, when present, its strength is
    drawn continuously over the range the one-at-a-time suite spans (or wider); the back's
    and the grains' levels and colours are drawn independently, down to grains barely
    brighter than the back. The drawn strengths are in ``extra["strengths"]`` (names of
    :data:`RANDOM_STRESSORS`, 0..1), the seed in ``extra["random_seed"]``.

    Parameters
    ----------
    seed : int
        The scene's seed (the grains, glare and flicker are drawn from it too).
    hd_fraction : float
        Probability of a 1280x720 frame (else 640x360).
    duration_s : float
        Length of the recording.
    """
    g = np.random.default_rng([19, seed])
    st = dict.fromkeys(RANDOM_STRESSORS, 0.0)
    hd = g.uniform() < hd_fraction
    w, h = (1280, 720) if hd else (640, 360)
    radius_frac = g.uniform(0.38, 0.46)
    radius_px = radius_frac * min(w, h)
    d_px = g.uniform(12.0, 28.0)
    drum_d = 0.28
    kw = dict(width_px=w, height_px=h, duration_s=duration_s, radius_frac=radius_frac,
              drum_diameter_m=drum_d, grain_diameter_m=d_px * drum_d / (2 * radius_px),
              center_offset_px=(float(g.uniform(-8, 8)), float(g.uniform(-8, 8))),
              theta_deg=float(g.uniform(24.0, 40.0)), h_over_r=float(g.uniform(0.6, 1.15)),
              omega_rpm=float(g.uniform(1.0, 10.0)),
              rotation=str(g.choice(["cw", "ccw"])), seed=int(seed) + 1000)
    kw["fps"] = 60.0
    # the drum and its light
    rim = str(g.choice(["bright", "dark", "ribs", "none"], p=[0.4, 0.3, 0.22, 0.08]))
    kw["rim"] = rim
    st["rim"] = {"bright": 0.0, "dark": 0.3, "ribs": 0.7, "none": 1.0}[rim]
    if rim == "ribs":
        kw["rib_height_m"] = float(g.uniform(0.0008, 0.002))
    if g.uniform() < 0.15:
        kw["backlit"] = True
        st["backlit"] = 1.0
    else:
        back = float(g.uniform(0.02, 0.45))  # black to mid-grey back
        tint = g.uniform(0.9, 1.1, 3)
        kw["back_rgb"] = tuple(float(np.clip(back * t, 0, 1)) for t in tint)
        lo = back + float(g.uniform(0.05, 0.35))  # the darkest grains above the back
        hi = min(lo + float(g.uniform(0.1, 0.45)), 1.0)
        st["contrast"] = float(np.clip((0.35 - (lo - back)) / 0.30, 0, 1))
        mode = str(g.choice(["grey", "several", "isoluminant"], p=[0.45, 0.45, 0.10]))
        kw["colour"] = mode
        if mode == "grey":
            kw["grain_levels"] = (min(lo, 0.99), max(hi, min(lo, 0.99) + 0.01))
        elif mode == "several":
            n_col = int(g.integers(2, 7))
            pal = []
            for _ in range(n_col):  # colours whose luma lies in [lo, hi]
                c = g.uniform(0, 1, 3)
                target = g.uniform(lo, hi)
                c = np.clip(c * target / max(_luma(c), 1e-3), 0, 1)
                pal.append(tuple(float(x) for x in c))
            kw["palette_rgb"] = tuple(pal)
            st["colour"] = n_col / 6
        else:
            st["colour"] = 1.0
            kw["grain_gain"] = float(np.clip(0.5 * (lo + hi) / (123 / 255), 0.2, 1.6))
    # glare: spots and stripes anywhere on the glass, soft or sharp, some saturating
    items = []
    if g.uniform() < 0.6:
        for _ in range(int(g.integers(1, 5))):
            a, r = g.uniform(0, 2 * np.pi), math.sqrt(g.uniform(0, 0.85))
            items.append(("spot", float(r * math.cos(a)), float(r * math.sin(a)),
                          float(g.uniform(0.02, 0.12)), float(g.uniform(0.2, 1.2))))
        for _ in range(int(g.integers(0, 3))):
            items.append(("stripe", float(g.uniform(-0.6, 0.6)), float(g.uniform(-0.6, 0.6)),
                          float(g.uniform(0, 180)), float(g.uniform(0.004, 0.02)),
                          float(g.uniform(0.15, 0.5)), float(g.uniform(0.2, 1.0))))
        st["glare"] = max(it[-1] for it in items) / 1.2
    kw["glare_items"] = tuple(items)
    if g.uniform() < 0.5:
        kw["flicker"] = float(g.uniform(0.0, 0.10))
        st["flicker"] = kw["flicker"] / 0.10
    if g.uniform() < 0.5:
        kw["light_gradient"] = float(g.uniform(0.0, 0.4))
        st["light_gradient"] = kw["light_gradient"] / 0.4
    if g.uniform() < 0.5:
        kw["vignetting"] = float(g.uniform(0.0, 0.45))
        st["vignetting"] = kw["vignetting"] / 0.45
    if g.uniform() < 0.4:
        kw["exposure_s"] = float(g.uniform(0.0, 1 / 60))
        st["motion_blur"] = kw["exposure_s"] * 60
    kw["noise"] = float(g.uniform(0.003, 0.02))
    st["noise"] = (kw["noise"] - 0.003) / 0.017
    kw["edge_blur_px"] = float(g.uniform(0.5, 1.5))
    codec = str(g.choice(["h264-cbr", "h264-crf", "mjpeg"], p=[0.7, 0.15, 0.15]))
    if codec == "h264-cbr":
        b720 = float(g.uniform(2.0, 10.0))  # Mbit/s at 720p; scaled to the frame's area
        kw["bitrate_mbit_s"] = b720 * (w * h) / (1280 * 720)
        kw["gop"] = 600
        st["compression"] = (10 - b720) / 8
    elif codec == "mjpeg":
        kw["codec"], kw["mjpeg_q"] = "mjpeg", int(g.integers(3, 16))
        st["compression"] = (kw["mjpeg_q"] - 3) / 12
    # the camera
    if g.uniform() < 0.5:
        kw["roll_deg"] = float(g.uniform(-3.0, 3.0))
        st["roll"] = abs(kw["roll_deg"]) / 3
    if g.uniform() < 0.3:
        kw["axis_ratio"] = float(g.uniform(0.985, 1.0))
        kw["ellipse_angle_deg"] = float(g.uniform(0, 180))
        st["ellipse"] = (1 - kw["axis_ratio"]) / 0.015
    if g.uniform() < 0.3:
        kw["barrel"] = float(g.uniform(0.0, 0.01))
        st["barrel"] = kw["barrel"] / 0.01
    # the flow and the recording
    if g.uniform() < 0.3:
        dm = kw["grain_diameter_m"]
        kw["curve_bow_m"] = float(g.uniform(0.0, 2.0)) * dm
        kw["curve_s_m"] = float(g.uniform(-1.0, 1.0)) * dm
        st["curved"] = min(1.0, (kw["curve_bow_m"] + abs(kw["curve_s_m"])) / (3 * dm))
    n = int(round(duration_s * kw["fps"]))
    if g.uniform() < 0.15:
        kw["dropped_frames"] = tuple(sorted(int(x) for x in g.choice(
            np.arange(5, n - 5), size=int(g.integers(1, 4)), replace=False)))
        st["dropped"] = len(kw["dropped_frames"]) / 3
    if g.uniform() < 0.15:
        kw["duplicated_frames"] = tuple(sorted(int(x) for x in g.choice(
            np.arange(5, n - 5), size=int(g.integers(1, 4)), replace=False)))
        st["duplicated"] = len(kw["duplicated_frames"]) / 3
    if g.uniform() < 0.1:
        kw["vfr_jitter"] = float(g.uniform(0.0, 0.2))
        st["vfr"] = kw["vfr_jitter"] / 0.2
    sc = LabScene(**kw, stressor="random", strength=0,
                  extra={"random_seed": int(seed), "strengths": st})
    # glare on Sigma: the glare's share of the slice band near the surface (where it matters)
    st["glare_on_sigma"] = _glare_on_sigma(sc) if items else 0.0
    return sc


def _glare_on_sigma(sc: LabScene) -> float:
    """The largest glare amplitude (over 1.2) within the slice Sigma (6 d wide) near the
    surface line, from the hand-placed items."""
    t = math.radians(sc.theta_deg)
    ex, ez = _basis(t, sc.rotation)
    R = sc.radius_px
    H = sc.H_sigma_m * sc.px_per_m
    d = sc.grain_diameter_m * sc.px_per_m
    cx, cy = sc.center_px
    worst = 0.0
    for it in sc.glare_items:
        x, y = cx + it[1] * R, cy + it[2] * R
        X, Y = x - cx, cy - y  # drum frame, Y up
        s = X * ex[0] + Y * ex[1]
        zeta = X * ez[0] + Y * ez[1] + R
        if abs(s) < 3 * d + 0.1 * R and H - 0.5 * R < zeta < H + 0.1 * R:
            worst = max(worst, it[-1] / 1.2)
    return float(worst)
