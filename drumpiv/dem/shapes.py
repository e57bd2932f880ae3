"""Cross-shaped grains of concavity eta: geometry, area, mass and moment of inertia.

A cross of circumscribed radius ``r`` and concavity ``eta = (r - r0) / r``
(the paper's Eq_concavity_parameter) is the union of two perpendicular capsules through its
centre: segments of half-length ``a = r - r0 = eta r`` swept by a disk of radius
``r0 = (1 - eta) r``. ``eta = 0`` is a disk (a zero-length segment), ``eta -> 1`` a pair of
thin crossed rods.

Units: metres, kilograms; a 2D "mass" is a surface density (kg/m^2) times an area.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import integrate

__all__ = [
    "CrossShape",
    "cross_shape",
    "cross_area",
    "cross_polar_moment",
    "cross_contains",
    "polydisperse_radii",
    "grain_tips",
]


@dataclass(frozen=True)
class CrossShape:
    """Geometry of one cross (or disk) of circumscribed radius ``radius_m``.

    Attributes
    ----------
    radius_m : float
        Circumscribed radius r (arm tip to centre, cap included).
    r0_m : float
        Arm half-thickness r0 = (1 - eta) r.
    half_length_m : float
        Half-length of each arm's core segment, a = r - r0.
    n_arms : int
        1 for a disk (eta = 0: one point segment), 2 for a cross.
    area_m2 : float
        Exact area of the union of the two capsules.
    polar_moment_m4 : float
        Exact ``∫∫ (x² + y²) dA`` of the union about the centre (inertia per unit density).
    """

    radius_m: float
    r0_m: float
    half_length_m: float
    n_arms: int
    area_m2: float
    polar_moment_m4: float


def _half_height(x: np.ndarray | float, a: float, r0: float) -> np.ndarray:
    """Half-height of the union at abscissa ``x``, arm 1 along x and arm 2 along y.

    Both capsules are symmetric about y = 0, so at a given ``x`` each covers a centred
    interval ``|y| <= h_k(x)`` and the union covers ``|y| <= max(h_1, h_2)``.
    """
    x = np.abs(np.asarray(x, dtype=float))
    # capsule along x: rectangle |x| <= a of half-height r0, then the round cap
    h1 = np.where(x <= a, r0, np.sqrt(np.clip(r0**2 - (x - a) ** 2, 0.0, None)))
    h1 = np.where(x <= a + r0, h1, 0.0)
    # capsule along y: at |x| <= r0 it reaches a + sqrt(r0² - x²) (its cap)
    h2 = np.where(x <= r0, a + np.sqrt(np.clip(r0**2 - x**2, 0.0, None)), 0.0)
    return np.maximum(h1, h2)


def _union_integrals(a: float, r0: float) -> tuple[float, float]:
    """Area and polar moment of the union of two crossed capsules, by exact 1D integration.

    Notes
    -----
    With ``h(x)`` the union's half-height, ``A = ∫ 2 h dx`` and
    ``J = ∫ (2 x² h + 2 h³ / 3) dx``. ``h`` is smooth between the break points
    ``a``, ``r0``, ``a + r0`` and the crossing of the two capsules' profiles, so adaptive
    quadrature on those pieces converges to round-off (relative error ~1e-13).
    """
    if a == 0.0:
        return np.pi * r0**2, 0.5 * np.pi * r0**4
    x_end = a + r0
    pts = sorted({p for p in (a, r0) if 0.0 < p < x_end})

    def fa(x):
        return 2.0 * float(_half_height(x, a, r0))

    def fj(x):
        h = float(_half_height(x, a, r0))
        return 2.0 * x * x * h + 2.0 * h**3 / 3.0

    kw = {"points": pts or None, "limit": 400, "epsabs": 0.0, "epsrel": 1e-13}
    area = 2.0 * integrate.quad(fa, 0.0, x_end, **kw)[0]
    polar = 2.0 * integrate.quad(fj, 0.0, x_end, **kw)[0]
    return area, polar


def _capsule_union_closed_form(a: float, r0: float) -> tuple[float, float]:
    """Closed form of area and polar moment for ``a >= r0`` (eta >= 1/2).

    Notes
    -----
    Inclusion–exclusion: two capsules minus their overlap, which for ``a >= r0`` is the
    central square of side ``2 r0``. One capsule: a ``2a × 2r0`` rectangle
    (area ``4 a r0``, ``J = 4 a r0 (a² + r0²) / 3``) plus two half disks whose flat sides
    sit at ``±a`` (together: area ``π r0²``, ``J = π r0⁴/2 + π r0² a² + 8 a r0³ / 3`` by the
    parallel-axis theorem with the half-disk centroid at ``4 r0 / 3π``). The square has
    ``J = (2 r0)⁴ / 6``.
    """
    area_cap = 4.0 * a * r0 + np.pi * r0**2
    j_cap = 4.0 * a * r0 * (a**2 + r0**2) / 3.0 + np.pi * r0**4 / 2.0
    j_cap += np.pi * r0**2 * a**2 + 8.0 * a * r0**3 / 3.0
    return 2.0 * area_cap - 4.0 * r0**2, 2.0 * j_cap - (2.0 * r0) ** 4 / 6.0


def cross_area(eta: float, radius_m: float) -> float:
    """Exact area of a cross of concavity ``eta`` and circumscribed radius ``radius_m``."""
    return cross_shape(eta, radius_m).area_m2


def cross_polar_moment(eta: float, radius_m: float) -> float:
    """Exact polar second moment ``∫∫ (x² + y²) dA`` of a cross about its centre (m⁴)."""
    return cross_shape(eta, radius_m).polar_moment_m4


def cross_shape(eta: float, radius_m: float) -> CrossShape:
    """Geometry of a cross of concavity ``eta`` (Eq_concavity_parameter) and radius ``radius_m``.

    Parameters
    ----------
    eta : float
        Concavity, ``0 <= eta < 1``; 0 is a disk.
    radius_m : float
        Circumscribed radius r > 0.

    Returns
    -------
    CrossShape
        Arm segment half-length ``a = eta r``, arm half-thickness ``r0 = (1 - eta) r``,
        the exact area and polar moment of the union of the two capsules.
    """
    if not 0.0 <= eta < 1.0:
        raise ValueError(f"eta must be in [0, 1), got {eta}")
    if radius_m <= 0:
        raise ValueError(f"radius must be > 0, got {radius_m}")
    r0 = (1.0 - eta) * radius_m
    a = radius_m - r0
    if eta == 0.0:
        area, polar = np.pi * r0**2, 0.5 * np.pi * r0**4
        n_arms = 1
    else:
        area, polar = _capsule_union_closed_form(a, r0) if a >= r0 else _union_integrals(a, r0)
        n_arms = 2
    return CrossShape(float(radius_m), float(r0), float(a), n_arms, float(area), float(polar))


def cross_contains(
    x_m: np.ndarray, y_m: np.ndarray, eta: float, radius_m: float, angle_rad: float = 0.0
) -> np.ndarray:
    """True where points lie inside a cross centred at the origin, arm 1 at ``angle_rad``.

    A point is inside when it is within ``r0`` of either arm's core segment. Used by tests
    (raster integration) and by rendering.
    """
    r0 = (1.0 - eta) * radius_m
    a = radius_m - r0
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    x = np.asarray(x_m, dtype=float)
    y = np.asarray(y_m, dtype=float)
    u = c * x + s * y  # body frame
    v = -s * x + c * y
    d1 = np.hypot(np.clip(np.abs(u) - a, 0.0, None), v)
    d2 = np.hypot(np.clip(np.abs(v) - a, 0.0, None), u)
    return np.minimum(d1, d2) <= r0


def polydisperse_radii(
    n: int, r_mean_m: float, rng: np.random.Generator, spread: float = 0.2
) -> np.ndarray:
    """Circumscribed radii uniform in ``[(1 - spread), (1 + spread)] · r_mean_m``.

    The paper: r from 1.6 to 2.4 mm around 2 mm (``spread = 0.2``), to avoid crystallisation.
    """
    return r_mean_m * rng.uniform(1.0 - spread, 1.0 + spread, size=n)


def grain_tips(x_m, y_m, angle_rad, half_length_m, n_arms: int):
    """World positions of the arm-segment end points (the centres of the round caps).

    Returns arrays of shape ``(n, 2 * n_arms)`` for X and Y; tip ``k`` lies along the body
    direction ``angle + k π / 2`` (for a disk, the single "tip" is the centre).
    """
    x = np.asarray(x_m, dtype=float)[:, None]
    y = np.asarray(y_m, dtype=float)[:, None]
    if n_arms == 1:
        return x.copy(), y.copy()
    k = np.arange(4)[None, :]
    ang = np.asarray(angle_rad, dtype=float)[:, None] + k * (np.pi / 2.0)
    a = np.asarray(half_length_m, dtype=float)
    a = a[:, None] if a.ndim else a
    return x + a * np.cos(ang), y + a * np.sin(ang)
