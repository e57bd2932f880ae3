"""The drum frame: image <-> drum <-> surface coordinates, the one place where they change.

:class:`DrumFrame` (centre, radius, scale, camera roll) maps pixels to metres in the drum
frame and back; :func:`surface_basis` and :func:`surface_coordinates` give the surface frame
of a surface line. The rim finder that produces a :class:`DrumFrame` from images is
:mod:`drumpiv.camera.rim`.

Conventions (see ``docs/conventions.md``):

* Image frame: pixels, origin top-left, ``x`` right, ``y`` down.
* Drum frame: metres, origin at the drum centre, ``X`` right, ``Y`` up (as the camera sees it).
* Surface frame: ``e_x`` parallel to the free surface, **positive downhill**; ``e_z`` normal to
  it, out of the bed. ``z`` is the height above the drum wall along ``e_z`` on the slice Sigma
  (the perpendicular from the centre to the surface): ``z = 0`` at the wall, ``z = H`` at the
  surface, ``H = R - c`` with ``c`` the signed distance from the centre to the surface line
  (``c > 0`` when the drum is less than half full). ``x_s`` is the abscissa along ``e_x``
  measured from Sigma's axis.
* Rotation sense, as the camera sees it: ``"ccw"`` carries grains up on the right, so the
  surface rises to the right and flows down to the left; ``"cw"`` is the mirror image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "DrumFrame",
    "ROTATIONS",
    "SURFACE_CHORD_FRACTION",
    "surface_basis",
    "surface_coordinates",
    "drum_coordinates",
    "velocity_to_surface",
    "rotation_from_rise",
]

ROTATIONS = ("cw", "ccw")

#: The part of the surface chord (centred on Sigma) on which the free-surface line is fitted,
#: for video frames (drumpiv.surface.detect), DEM states (drumpiv.dem.analysis) and the DEM
# renderer's
#: truth alike: theta depends on it by up to 0.7 deg on the curved surfaces of concave grains,
#: so there is one definition. The ends near the wall curl and are left out.
SURFACE_CHORD_FRACTION = 0.8


@dataclass(frozen=True)
class DrumFrame:
    """Image <-> drum frame conversion for one calibrated camera view.

    The drum frame is the gravity frame: ``X`` along the true horizontal, ``Y`` up against
    gravity, origin at the drum centre. The camera may be rolled (gravity not along the image
    columns) and slightly tilted (the circular rim appears as an ellipse); both are a linear
    map between drum-frame pixels and image pixels, applied by every conversion here, so the
    rest of the library never looks at image rows.

    Parameters
    ----------
    center_px : (float, float)
        Drum centre in the image, ``(x, y)`` pixels.
    radius_px : float
        Inner radius of the drum rim, pixels (the major semi-axis when the rim is an ellipse).
    m_per_px : float
        Scale, metres per pixel (along the rim ellipse's major axis).
    roll_deg : float
        Camera roll: > 0 when the true horizontal appears turned counter-clockwise on screen
        (``docs/conventions.md``). 0 = level camera.
    axis_ratio : float
        Minor over major semi-axis of the rim as imaged (1 = a circle; a camera tilted by
        ``acos(q)`` foreshortens one direction by ``q``).
    ellipse_angle_deg : float
        Direction of the rim ellipse's major axis, degrees counter-clockwise from the image
        ``+x`` axis as seen on screen (irrelevant when ``axis_ratio == 1``).
    """

    center_px: tuple[float, float]
    radius_px: float
    m_per_px: float
    roll_deg: float = 0.0
    axis_ratio: float = 1.0
    ellipse_angle_deg: float = 0.0

    @property
    def radius_m(self) -> float:
        return self.radius_px * self.m_per_px

    @property
    def px_per_m(self) -> float:
        return 1.0 / self.m_per_px

    @property
    def is_plain(self) -> bool:
        """Level camera and circular rim: image rows are the true horizontal."""
        return self.roll_deg == 0.0 and self.axis_ratio == 1.0

    def linear_px(self) -> np.ndarray:
        """2x2 map from drum-frame pixels ``(X, Y)`` (Y up) to image offsets ``(dx, dy)`` (y down).

        ``S Rot(roll)`` on screen (y up), with ``S = Rot(phi) diag(1, q) Rot(-phi)`` the
        foreshortening of a tilted camera, then the flip to image rows (y down).
        """
        r = math.radians(self.roll_deg)
        rot = np.array([[math.cos(r), -math.sin(r)], [math.sin(r), math.cos(r)]])
        phi = math.radians(self.ellipse_angle_deg)
        ax = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
        stretch = ax @ np.diag([1.0, float(self.axis_ratio)]) @ ax.T
        return np.diag([1.0, -1.0]) @ stretch @ rot

    def to_drum(self, x_px, y_px):
        """Image pixels -> drum-frame metres (``Y`` up, against gravity)."""
        dx = np.asarray(x_px, dtype=float) - self.center_px[0]
        dy = np.asarray(y_px, dtype=float) - self.center_px[1]
        if self.is_plain:
            return dx * self.m_per_px, -dy * self.m_per_px
        inv = np.linalg.inv(self.linear_px()) * self.m_per_px
        return inv[0, 0] * dx + inv[0, 1] * dy, inv[1, 0] * dx + inv[1, 1] * dy

    def to_image(self, X_m, Y_m):
        """Drum-frame metres -> image pixels (``y`` down)."""
        X = np.asarray(X_m, dtype=float) / self.m_per_px
        Y = np.asarray(Y_m, dtype=float) / self.m_per_px
        if self.is_plain:
            return self.center_px[0] + X, self.center_px[1] - Y
        L = self.linear_px()
        return (
            self.center_px[0] + L[0, 0] * X + L[0, 1] * Y,
            self.center_px[1] + L[1, 0] * X + L[1, 1] * Y,
        )

    def velocity_to_drum(self, u_px, v_px, dt_s: float):
        """Image displacement (px per ``dt_s``, ``v`` down) -> drum-frame velocity (m/s, Y up)."""
        s = self.m_per_px / dt_s
        u = np.asarray(u_px, dtype=float)
        v = np.asarray(v_px, dtype=float)
        if self.is_plain:
            return u * s, -v * s
        inv = np.linalg.inv(self.linear_px()) * s
        return inv[0, 0] * u + inv[0, 1] * v, inv[1, 0] * u + inv[1, 1] * v


def _check_rotation(rotation: str) -> str:
    if rotation not in ROTATIONS:
        raise ValueError(f"rotation must be one of {ROTATIONS}, got {rotation!r}")
    return rotation


def surface_basis(theta_rad: float, rotation: str) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors ``(e_x, e_z)`` of the surface frame, in drum coordinates.

    ``theta_rad`` is the magnitude of the surface inclination (> 0). For ``"cw"`` the surface
    rises to the left and ``e_x = (cos θ, -sin θ)``; for ``"ccw"`` it rises to the right and
    ``e_x = (-cos θ, -sin θ)``. ``e_z`` is ``e_x`` turned so that it points out of the bed.
    """
    _check_rotation(rotation)
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    if rotation == "cw":
        return np.array([c, -s]), np.array([s, c])
    return np.array([-c, -s]), np.array([-s, c])


def surface_coordinates(X_m, Y_m, theta_rad: float, rotation: str, R_m: float):
    """Drum-frame positions -> surface-frame ``(x_s, z)``; ``z`` measured from the wall on Sigma."""
    e_x, e_z = surface_basis(theta_rad, rotation)
    X = np.asarray(X_m, dtype=float)
    Y = np.asarray(Y_m, dtype=float)
    return X * e_x[0] + Y * e_x[1], X * e_z[0] + Y * e_z[1] + R_m


def drum_coordinates(x_s_m, z_m, theta_rad: float, rotation: str, R_m: float):
    """Surface-frame ``(x_s, z)`` -> drum-frame ``(X, Y)``; the inverse of surface_coordinates."""
    e_x, e_z = surface_basis(theta_rad, rotation)
    xs = np.asarray(x_s_m, dtype=float)
    h = np.asarray(z_m, dtype=float) - R_m
    return xs * e_x[0] + h * e_z[0], xs * e_x[1] + h * e_z[1]


def velocity_to_surface(vX, vY, theta_rad: float, rotation: str):
    """Drum-frame velocity components -> surface-frame ``(v_x, v_z)`` (v_x > 0 downhill)."""
    e_x, e_z = surface_basis(theta_rad, rotation)
    vX = np.asarray(vX, dtype=float)
    vY = np.asarray(vY, dtype=float)
    return vX * e_x[0] + vY * e_x[1], vX * e_z[0] + vY * e_z[1]


def rotation_from_rise(rises_to_the_right: bool) -> str:
    """Rotation sense read from the tilt: the surface rises on the side the drum carries up."""
    return "ccw" if rises_to_the_right else "cw"
