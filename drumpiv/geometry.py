"""Frames and the slice Sigma: the one place where coordinates change.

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

from dataclasses import dataclass

import numpy as np

__all__ = [
    "DrumFrame",
    "ROTATIONS",
    "surface_basis",
    "surface_coordinates",
    "drum_coordinates",
    "velocity_to_surface",
    "rotation_from_rise",
]

ROTATIONS = ("cw", "ccw")


@dataclass(frozen=True)
class DrumFrame:
    """Image <-> drum frame conversion for one calibrated camera view.

    Parameters
    ----------
    center_px : (float, float)
        Drum centre in the image, ``(x, y)`` pixels.
    radius_px : float
        Inner radius of the drum rim, pixels.
    m_per_px : float
        Scale, metres per pixel.
    """

    center_px: tuple[float, float]
    radius_px: float
    m_per_px: float

    @property
    def radius_m(self) -> float:
        return self.radius_px * self.m_per_px

    @property
    def px_per_m(self) -> float:
        return 1.0 / self.m_per_px

    def to_drum(self, x_px, y_px):
        """Image pixels -> drum-frame metres (``Y`` up)."""
        X = (np.asarray(x_px, dtype=float) - self.center_px[0]) * self.m_per_px
        Y = -(np.asarray(y_px, dtype=float) - self.center_px[1]) * self.m_per_px
        return X, Y

    def to_image(self, X_m, Y_m):
        """Drum-frame metres -> image pixels (``y`` down)."""
        x = self.center_px[0] + np.asarray(X_m, dtype=float) / self.m_per_px
        y = self.center_px[1] - np.asarray(Y_m, dtype=float) / self.m_per_px
        return x, y

    def velocity_to_drum(self, u_px, v_px, dt_s: float):
        """Image displacement (px per ``dt_s``, ``v`` down) -> drum-frame velocity (m/s, Y up)."""
        s = self.m_per_px / dt_s
        return np.asarray(u_px, dtype=float) * s, -np.asarray(v_px, dtype=float) * s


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
