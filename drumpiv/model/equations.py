"""The analytical model of Wang, Barés, Renouf & Azéma (Section II of the paper), as pure functions.

Every function implements one equation of the paper and cites its LaTeX ``\\label`` in its Notes.
SI units throughout (m, s, rad, Pa, kg/m^3).

Conventions (see ``docs/model.md`` and ``docs/conventions.md``): ``z`` is the height above the drum
wall along e_z (z = 0 at the wall, z = H at the free surface); v_x is positive *downhill*; the drum
wall moves uphill, so the solid-body velocity in the slice is v_d(z) = -Omega (R - z). In these
conventions the velocity model reads

    dv_x/dz = A(z) + Omega,
    A(z) = 1/(2 k d) sqrt(g (H^2 - z^2)/(2H) sin(theta)) (1 + tanh(xi (z - z_s)/lambda - xi)),
    v_x(z) = -Omega R + int_0^z (A + Omega) dz'.

The paper writes "- Omega" in eq:shear_rate because its x axis is oriented the other way.
"""

from __future__ import annotations

import numpy as np
from scipy.special import expit

from drumpiv.errors import InputError

__all__ = [
    "G_M_S2",
    # stresses
    "shear_stress",
    "shear_stress_normalised",
    "pressure",
    "pressure_normalised",
    "relative_shear_stress",
    "basal_friction",
    "drum_shear_stress",
    "corrected_shear_stress_normalised",
    # fluidity and packing
    "fluidity",
    "packing_fraction",
    "packing_fraction_at_z0",
    "fluidity_of_phi",
    "mixing_length_coefficient",
    "bagnold_f1",
    "generalized_bagnold_residual",
    # velocity
    "drum_velocity",
    "relative_shear_rate",
    "shear_rate",
    "relative_velocity",
    "velocity_profile",
    "velocity_profile_and_jacobian",
    # derived
    "z0_from",
    "l_from",
    "lambda_from",
    "derived_quantities",
]

G_M_S2 = 9.81
_SQRT8 = np.sqrt(8.0)

# Gauss-Legendre rule used on every panel of the velocity quadrature.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
# Panels of the quadrature: a uniform grid in u (z = H sin u) plus one panel per unit of the tanh
# argument over |x| <= 14 (1 - tanh(14) ~ 1e-12): the integrand is analytic on each panel.
_U_GRID = np.linspace(0.0, 0.5 * np.pi, 33)
_X_GRID = np.arange(-14.0, 14.5, 1.0)


# --------------------------------------------------------------------------------------------
# Stresses (Section II.B)
# --------------------------------------------------------------------------------------------


def shear_stress(z_m, *, theta_rad, H_m, rho_kg_m3, g_m_s2=G_M_S2):
    """Shear stress tau(z) in the drum, un-normalised.

    Parameters
    ----------
    z_m : array_like
        Height above the wall (m), 0 <= z <= H.
    theta_rad : float
        Mean free-surface angle <theta> (rad).
    H_m : float
        Bed height in the slice (m).
    rho_kg_m3 : float or array_like
        Bulk density rho = rho_0 phi (kg/m^3).
    g_m_s2 : float
        Gravity (m/s^2).

    Returns
    -------
    ndarray
        tau(z) in Pa; tau(H) = 0.

    Notes
    -----
    eq:tau: tau(z) = rho g (H^2 - z^2)/(2H) sin<theta>, the sum of the heap-like relative stress
    (Eq:tauRPR a) and the drum part (eq:tau_drum).
    """
    z = np.asarray(z_m, dtype=float)
    return rho_kg_m3 * g_m_s2 * (H_m**2 - z**2) / (2.0 * H_m) * np.sin(theta_rad)


def shear_stress_normalised(z_m, *, theta_rad, H_m, d_m, phi):
    """Shear stress scaled by rho_0 g d.

    Parameters
    ----------
    z_m : array_like
        Height above the wall (m).
    theta_rad, H_m, d_m : float
        Surface angle (rad), bed height (m), grain diameter (m).
    phi : float or array_like
        Packing fraction phi(z) (rho = rho_0 phi).

    Returns
    -------
    ndarray
        tau(z) / (rho_0 g d), dimensionless.

    Notes
    -----
    Eq_tau2: tau/(rho_0 g d) = phi(z) (H^2 - z^2)/(2 H d) sin<theta>.
    """
    z = np.asarray(z_m, dtype=float)
    return np.asarray(phi) * (H_m**2 - z**2) / (2.0 * H_m * d_m) * np.sin(theta_rad)


def pressure(z_m, *, theta_rad, H_m, rho_kg_m3, g_m_s2=G_M_S2):
    """Pressure (normal stress) P(z), un-normalised.

    Parameters
    ----------
    z_m : array_like
        Height above the wall (m).
    theta_rad, H_m : float
        Surface angle (rad), bed height (m).
    rho_kg_m3 : float or array_like
        Bulk density (kg/m^3).
    g_m_s2 : float
        Gravity (m/s^2).

    Returns
    -------
    ndarray
        P(z) in Pa, linear in the depth H - z.

    Notes
    -----
    Eq:tauRPR (b): P(z) = rho g (H - z) cos<theta>; P = P_r (the drum carries shear only).
    """
    z = np.asarray(z_m, dtype=float)
    return rho_kg_m3 * g_m_s2 * (H_m - z) * np.cos(theta_rad)


def pressure_normalised(z_m, *, theta_rad, H_m, d_m, phi):
    """Pressure scaled by rho_0 g d.

    Notes
    -----
    eq:Pressure2: P/(rho_0 g d) = phi(z) (H - z)/d cos<theta>.
    """
    z = np.asarray(z_m, dtype=float)
    return np.asarray(phi) * (H_m - z) / d_m * np.cos(theta_rad)


def relative_shear_stress(z_m, *, theta_rad, H_m, rho_kg_m3, g_m_s2=G_M_S2):
    """Heap-like shear stress tau_r(z) of the flow relative to the drum.

    Notes
    -----
    Eq:tauRPR (a): tau_r(z) = rho g (H - z) sin<theta>.
    """
    z = np.asarray(z_m, dtype=float)
    return rho_kg_m3 * g_m_s2 * (H_m - z) * np.sin(theta_rad)


def basal_friction(z_m, *, theta_rad, H_m):
    """Basal friction coefficient mu_d(z) transmitted by the drum.

    Notes
    -----
    eq:friction_assumption with mu_w = tan<theta>/2: mu_d(z) = mu_w (H - z)/H.
    """
    z = np.asarray(z_m, dtype=float)
    return 0.5 * np.tan(theta_rad) * (H_m - z) / H_m


def drum_shear_stress(z_m, *, theta_rad, H_m, rho_kg_m3, g_m_s2=G_M_S2):
    """Shear stress tau_d(z) carried by the drum (negative: it drags the bed uphill).

    Returns
    -------
    ndarray
        tau_d(z) in Pa.

    Notes
    -----
    eq:tau_annular and eq:tau_drum2 with mu_w = tan<theta>/2 and P from Eq:tauRPR (b):
    tau_d = -mu_d P = -mu_w P (H - z)/H = -rho g (H - z)^2/(2H) sin<theta>.
    The paper's eq:tau_drum prints cos<theta>; tan * cos = sin, and only the sine makes
    tau_r + tau_d equal eq:tau, so the sine is implemented (see docs/model.md).
    """
    mu_d = basal_friction(z_m, theta_rad=theta_rad, H_m=H_m)
    return -mu_d * pressure(z_m, theta_rad=theta_rad, H_m=H_m, rho_kg_m3=rho_kg_m3, g_m_s2=g_m_s2)


def corrected_shear_stress_normalised(z_m, *, theta_rad, H_m, d_m, phi, sigma_xx_Pa, sigma_zz_Pa):
    """Shear stress scaled by rho_0 g d, corrected for sigma_xx != sigma_zz (Appendix C).

    Parameters
    ----------
    z_m : array_like
        Height above the wall (m).
    theta_rad, H_m, d_m : float
        Surface angle (rad), bed height (m), grain diameter (m).
    phi : float or array_like
        Packing fraction phi(z).
    sigma_xx_Pa, sigma_zz_Pa : array_like
        Measured normal stresses along e_x and e_z (Pa), sigma_zz > 0.

    Returns
    -------
    ndarray
        tau(z)/(rho_0 g d) with the correction term.

    Notes
    -----
    Eq:tau2_plus: tau/(rho_0 g d) = phi (H^2 - z^2)/(2Hd) sin<theta>
    + sqrt(|sigma_xx^2 - sigma_zz^2|)/sigma_zz, implemented as printed.
    """
    sxx = np.asarray(sigma_xx_Pa, dtype=float)
    szz = np.asarray(sigma_zz_Pa, dtype=float)
    base = shear_stress_normalised(z_m, theta_rad=theta_rad, H_m=H_m, d_m=d_m, phi=phi)
    with np.errstate(divide="ignore", invalid="ignore"):
        return base + np.sqrt(np.abs(sxx**2 - szz**2)) / szz


# --------------------------------------------------------------------------------------------
# Fluidity and packing fraction (Section II.C.1)
# --------------------------------------------------------------------------------------------


def fluidity(z_m, *, z0_m, l_m):
    """Fluidity profile f(z) (1 deep in the solid bed, 0 near the surface).

    Parameters
    ----------
    z_m : array_like
        Height above the wall (m).
    z0_m : float
        Height where f = 1/2 (m); z0 = z_s + lambda.
    l_m : float
        Characteristic length l of the Ginzburg-Landau equation (m).

    Returns
    -------
    ndarray
        f(z) in [0, 1].

    Notes
    -----
    eq:orig_f: f(z) = 1/2 (1 - tanh((z - z0)/(sqrt(8) l))).
    """
    z = np.asarray(z_m, dtype=float)
    return 0.5 * (1.0 - np.tanh((z - z0_m) / (_SQRT8 * l_m)))


def packing_fraction(z_m, *, phi_s, phi_c, z_s_m, z_c_m):
    """Piecewise packing-fraction profile phi(z).

    Parameters
    ----------
    z_m : array_like
        Height above the wall (m).
    phi_s : float
        Packing fraction of the solid bed (z <= z_s).
    phi_c : float
        Packing fraction at z_c, the liquid-to-collisional transition.
    z_s_m, z_c_m : float
        Heights of the solid-to-liquid and liquid-to-collisional transitions (m), z_s < z_c.

    Returns
    -------
    ndarray
        phi_s for z <= z_s, linear from phi_s at z_s to phi_c at z_c above (the line is
        continued beyond z_c, where the real phi drops faster).

    Notes
    -----
    eq:phi_generic: (phi_0 - phi)/(phi_s - phi_0) = (z - z_0)/lambda, i.e. a straight line
    through (z_s, phi_s) and (z_0, phi_0); here parameterised by its second point (z_c, phi_c).
    """
    z = np.asarray(z_m, dtype=float)
    slope = (phi_c - phi_s) / (z_c_m - z_s_m)
    return np.where(z <= z_s_m, phi_s, phi_s + slope * (z - z_s_m))


def packing_fraction_at_z0(*, phi_s, phi_c, z_s_m, z_c_m, lambda_m):
    """phi_0 = phi(z_0) on the line of :func:`packing_fraction`, with z_0 = z_s + lambda.

    Notes
    -----
    eq:phi_generic defines phi_0 = phi(z_0).
    """
    return float(
        packing_fraction(
            z_s_m + lambda_m, phi_s=phi_s, phi_c=phi_c, z_s_m=z_s_m, z_c_m=z_c_m
        )
    )


def fluidity_of_phi(phi, *, phi_s, phi_0, xi):
    """Fluidity as a functional of the packing fraction, F(phi).

    Parameters
    ----------
    phi : array_like
        Packing fraction.
    phi_s : float
        Solid-bed packing fraction.
    phi_0 : float
        Packing fraction at z_0 (where f = 1/2).
    xi : float
        The "universal" parameter xi = lambda/(sqrt(8) l).

    Returns
    -------
    ndarray
        F(phi); F(phi(z)) = f(z) wherever phi follows eq:phi_generic.

    Notes
    -----
    eq:Fphi: F(phi) = 1/2 (1 - tanh(xi (phi_0 - phi)/(phi_s - phi_0))).
    """
    phi = np.asarray(phi, dtype=float)
    return 0.5 * (1.0 - np.tanh(xi * (phi_0 - phi) / (phi_s - phi_0)))


def mixing_length_coefficient(z_m, *, k, z0_m, l_m):
    """Mixing-length coefficient alpha(z) = l_m(z)/d.

    Notes
    -----
    eq:mixlength1: alpha(z) = k/(1 - F(phi(z))) = k/(1 - f(z)); it diverges deep in the bed
    (f -> 1) and tends to k at the surface (f -> 0).
    """
    f = fluidity(z_m, z0_m=z0_m, l_m=l_m)
    with np.errstate(divide="ignore"):
        return k / (1.0 - f)


def bagnold_f1(phi, *, k, phi_s, phi_0, xi):
    """Bagnold's f_1(phi) built from the fluidity.

    Notes
    -----
    eq:f_1_fluidity: f_1(phi) = k^2/(1 - F(phi))^2.
    """
    F = fluidity_of_phi(phi, phi_s=phi_s, phi_0=phi_0, xi=xi)
    with np.errstate(divide="ignore"):
        return k**2 / (1.0 - F) ** 2


def generalized_bagnold_residual(
    z_m, relative_shear_rate_1_s, *, theta_rad, H_m, d_m, k, z0_m, l_m, rho_kg_m3=1.0,
    g_m_s2=G_M_S2,
):
    """Residual of the generalised Bagnold relation, scaled by rho (in Pa).

    Parameters
    ----------
    z_m : array_like
        Height above the wall (m).
    relative_shear_rate_1_s : array_like
        Shear rate of the flow relative to the drum, d(v_x - v_d)/dz (1/s).
    theta_rad, H_m, d_m, k : float
        Surface angle, bed height, grain diameter, the constant k.
    z0_m, l_m : float
        Fluidity parameters of eq:orig_f.
    rho_kg_m3 : float
        Density; it multiplies both sides and cancels.

    Returns
    -------
    ndarray
        (1 - f)^2 tau - rho (k d)^2 (dv/dz)^2; zero where the relation holds.

    Notes
    -----
    eq:gBagnold: (1 - f(z))^2 tau(z) = rho (k d)^2 (dv_x/dz)^2, with tau from eq:tau. The shear
    rate in it is the one relative to the drum (the "-Omega" of eq:shear_rate removed).
    """
    f = fluidity(z_m, z0_m=z0_m, l_m=l_m)
    tau = shear_stress(z_m, theta_rad=theta_rad, H_m=H_m, rho_kg_m3=rho_kg_m3, g_m_s2=g_m_s2)
    gdot = np.asarray(relative_shear_rate_1_s, dtype=float)
    return (1.0 - f) ** 2 * tau - rho_kg_m3 * (k * d_m) ** 2 * gdot**2


# --------------------------------------------------------------------------------------------
# Velocity profile (Section II.C.2)
# --------------------------------------------------------------------------------------------


def drum_velocity(z_m, omega_rad_s, R_m):
    """Solid-body velocity of the drum along the slice, v_d(z) = -Omega (R - z).

    Parameters
    ----------
    z_m : array_like
        Height above the wall (m).
    omega_rad_s : float
        Drum speed magnitude (rad/s).
    R_m : float
        Drum radius (m).

    Returns
    -------
    ndarray
        v_d(z) (m/s), negative (uphill) below the drum centre's projection.

    Notes
    -----
    eq:relative_v splits v = v_r + v_d; the sign follows the design (v_x positive downhill).
    """
    z = np.asarray(z_m, dtype=float)
    return -omega_rad_s * (R_m - z)


def _check_z(z, H_m):
    tol = 1e-9 * H_m
    if z.size and (np.nanmin(z) < -tol or np.nanmax(z) > H_m + tol):
        raise InputError(
            f"z must lie within [0, H] = [0, {H_m:.6g}] m; got [{np.nanmin(z):.6g}, "
            f"{np.nanmax(z):.6g}] m"
        )
    return np.clip(z, 0.0, H_m)


def _prefactor(theta_rad, H_m, d_m, k, g_m_s2):
    # 1/(2kd) sqrt(g sin(theta)/(2H)): what multiplies sqrt(H^2 - z^2)(1 + tanh) in eq:shear_rate
    return np.sqrt(g_m_s2 * np.sin(theta_rad) / (2.0 * H_m)) / (2.0 * k * d_m)


def _one_plus_tanh(x):
    # 1 + tanh(x) = 2 expit(2x), without cancellation deep in the bed (x -> -inf)
    return 2.0 * expit(2.0 * x)


def relative_shear_rate(z_m, *, theta_rad, H_m, d_m, k, xi, z_s_m, lambda_m, g_m_s2=G_M_S2):
    """Shear rate relative to the drum, A(z) = dv_x/dz - Omega.

    Returns
    -------
    ndarray
        A(z) >= 0 (1/s).

    Notes
    -----
    eq:shear_rate without its Omega term: A = 1/(2kd) sqrt(g (H^2 - z^2)/(2H) sin<theta>)
    (1 + tanh(xi (z - z_s)/lambda - xi)); it is eq:gBagnold solved with eq:tau and eq:orig_f,
    since 1 - f = (1 + tanh(xi (z - z_s)/lambda - xi))/2 when lambda = xi sqrt(8) l.
    """
    z = _check_z(np.asarray(z_m, dtype=float), H_m)
    x = xi * (z - z_s_m) / lambda_m - xi
    return (
        _prefactor(theta_rad, H_m, d_m, k, g_m_s2)
        * np.sqrt(np.maximum(H_m**2 - z**2, 0.0))
        * _one_plus_tanh(x)
    )


def shear_rate(
    z_m, *, theta_rad, H_m, d_m, omega_rad_s, k, xi, z_s_m, lambda_m, g_m_s2=G_M_S2
):
    """Shear rate dv_x/dz of the model, in the design's sign convention.

    Parameters
    ----------
    z_m : array_like
        Height above the wall (m), 0 <= z <= H.
    theta_rad : float
        Mean free-surface angle (rad).
    H_m, d_m : float
        Bed height and grain diameter (m).
    omega_rad_s : float
        Drum speed magnitude (rad/s).
    k, xi : float
        The "universal" constants of eq:f_1_fluidity and eq:Fphi.
    z_s_m, lambda_m : float
        Solid-to-liquid height and quasi-static thickness (m).
    g_m_s2 : float
        Gravity (m/s^2).

    Returns
    -------
    ndarray
        dv_x/dz = A(z) + Omega (1/s); -> Omega deep in the bed (solid body).

    Notes
    -----
    eq:shear_rate. The paper's "- Omega" is "+ Omega" here because x points downhill and the
    wall moves uphill (v_d = -Omega (R - z), dv_d/dz = +Omega).
    """
    return (
        relative_shear_rate(
            z_m, theta_rad=theta_rad, H_m=H_m, d_m=d_m, k=k, xi=xi, z_s_m=z_s_m,
            lambda_m=lambda_m, g_m_s2=g_m_s2,
        )
        + omega_rad_s
    )


def _integral(z, H_m, xi, z_s_m, lambda_m, jac=False):
    """int_0^z sqrt(H^2 - z'^2) (1 + tanh(xi (z' - z_s)/lambda - xi)) dz' at every z (flat array).

    The substitution z' = H sin(u) removes the square-root endpoint singularity at z' = H; the
    panels (the requested points, a uniform u grid and one panel per unit of the tanh argument)
    keep the integrand analytic on each, so 8-point Gauss-Legendre per panel is accurate to
    ~1e-12 relative. With ``jac`` also the derivatives with respect to (z_s, lambda, xi).
    """
    u_req = np.arcsin(np.clip(z / H_m, 0.0, 1.0))
    w = lambda_m / xi
    zb = z_s_m + lambda_m + w * _X_GRID
    zb = zb[(zb > 0.0) & (zb < H_m)]
    ub = np.unique(np.concatenate([u_req, _U_GRID, np.arcsin(zb / H_m)]))
    half = 0.5 * (ub[1:] - ub[:-1])
    mid = 0.5 * (ub[1:] + ub[:-1])
    un = mid[:, None] + half[:, None] * _GL_X[None, :]
    zn = H_m * np.sin(un)
    cos_u = np.cos(un)
    base = (H_m * cos_u) ** 2  # sqrt(H^2 - z^2) dz/du
    x = xi * (zn - z_s_m) / lambda_m - xi
    T = _one_plus_tanh(x)
    wts = _GL_W[None, :] * half[:, None]
    idx = np.searchsorted(ub, u_req)

    def cum(values):
        panel = (values * wts).sum(axis=1)
        return np.concatenate([[0.0], np.cumsum(panel)])[idx]

    I = cum(base * T)
    if not jac:
        return I
    sech2 = T * (2.0 - T)  # d(1 + tanh x)/dx = 1 - tanh^2 x
    s = zn - z_s_m
    dI_dzs = cum(base * sech2 * (-xi / lambda_m))
    dI_dlam = cum(base * sech2 * (-xi * s / lambda_m**2))
    dI_dxi = cum(base * sech2 * (s / lambda_m - 1.0))
    return I, np.stack([dI_dzs, dI_dlam, dI_dxi], axis=-1)


def relative_velocity(
    z_m, *, theta_rad, H_m, d_m, k, xi, z_s_m, lambda_m, g_m_s2=G_M_S2
):
    """Velocity relative to the drum, v_r(z) = v_x(z) - v_d(z) = int_0^z A dz' (v_r(0) = 0).

    Notes
    -----
    Integral of eq:shear_rate without Omega (eq:relative_v: v = v_r + v_d).
    """
    z = _check_z(np.asarray(z_m, dtype=float), H_m)
    c = _prefactor(theta_rad, H_m, d_m, k, g_m_s2)
    return (c * _integral(z.ravel(), H_m, xi, z_s_m, lambda_m)).reshape(z.shape)


def velocity_profile(
    z_m, *, theta_rad, H_m, R_m, d_m, omega_rad_s, k, xi, z_s_m, lambda_m, g_m_s2=G_M_S2
):
    """Velocity profile v_x(z) of the model along the slice, integrated from the wall.

    Parameters
    ----------
    z_m : array_like
        Heights above the wall (m), 0 <= z <= H; any shape, any order.
    theta_rad : float
        Mean free-surface angle (rad).
    H_m, R_m, d_m : float
        Bed height, drum radius and grain diameter (m).
    omega_rad_s : float
        Drum speed magnitude (rad/s).
    k, xi : float
        The "universal" constants.
    z_s_m, lambda_m : float
        Solid-to-liquid height and quasi-static thickness (m).
    g_m_s2 : float
        Gravity (m/s^2).

    Returns
    -------
    ndarray
        v_x(z) (m/s), positive downhill; v_x(0) = -Omega R.

    Notes
    -----
    v_x(z) = -Omega R + int_0^z (A + Omega) dz', the integral of eq:shear_rate (see
    :func:`shear_rate` for the sign). Composite Gauss-Legendre quadrature after z = H sin(u),
    relative error < 1e-9; about 0.1 ms for 60 points.
    """
    z = _check_z(np.asarray(z_m, dtype=float), H_m)
    c = _prefactor(theta_rad, H_m, d_m, k, g_m_s2)
    vr = c * _integral(z.ravel(), H_m, xi, z_s_m, lambda_m).reshape(z.shape)
    return drum_velocity(z, omega_rad_s, R_m) + vr


def velocity_profile_and_jacobian(
    z_m, *, theta_rad, H_m, R_m, d_m, omega_rad_s, k, xi, z_s_m, lambda_m, g_m_s2=G_M_S2
):
    """v_x(z) and its derivatives with respect to (z_s, lambda, xi, k), for the fits.

    Returns
    -------
    v : ndarray, shape (n,)
        :func:`velocity_profile` at the flattened ``z_m``.
    jac : ndarray, shape (n, 4)
        dv/dz_s, dv/dlambda, dv/dxi, dv/dk (same units as v per unit parameter).

    Notes
    -----
    Derivatives of the integral of eq:shear_rate, on the same quadrature as the profile.
    """
    z = _check_z(np.asarray(z_m, dtype=float).ravel(), H_m)
    c = _prefactor(theta_rad, H_m, d_m, k, g_m_s2)
    I, dI = _integral(z, H_m, xi, z_s_m, lambda_m, jac=True)
    vr = c * I
    v = drum_velocity(z, omega_rad_s, R_m) + vr
    jac = np.column_stack([c * dI, -vr / k])
    return v, jac


# --------------------------------------------------------------------------------------------
# Derived quantities
# --------------------------------------------------------------------------------------------


def z0_from(z_s_m, lambda_m):
    """z_0 = z_s + lambda, the quasi-static-to-inertial transition height (Fig. fig_3)."""
    return z_s_m + lambda_m


def l_from(lambda_m, xi):
    """l = lambda/(xi sqrt(8)) (definition of xi in eq:Fphi)."""
    return lambda_m / (xi * _SQRT8)


def lambda_from(l_m, xi):
    """lambda = xi sqrt(8) l (definition of xi in eq:Fphi)."""
    return xi * _SQRT8 * l_m


def derived_quantities(*, z_s_m, lambda_m, xi, H_m):
    """z0, l, lambda/H and z0/H from the fitted parameters.

    Returns
    -------
    dict
        ``z0_m, l_m, lambda_over_H, z0_over_H``.
    """
    z0 = z0_from(z_s_m, lambda_m)
    return {
        "z0_m": z0,
        "l_m": l_from(lambda_m, xi),
        "lambda_over_H": lambda_m / H_m,
        "z0_over_H": z0 / H_m,
    }
