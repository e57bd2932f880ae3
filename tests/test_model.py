"""Identities of the paper's model (Section II), not numbers copied from the code."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from drumpiv.errors import InputError
from drumpiv.model import equations as m

G = 9.81


def _params(theta_deg=30.0, H=0.1, R=0.14, d=0.003, omega=0.4, k=1.0, xi=2.0, zs_H=0.6, lam_H=0.2):
    return dict(
        theta_rad=np.radians(theta_deg), H_m=H, R_m=R, d_m=d, omega_rad_s=omega, k=k, xi=xi,
        z_s_m=zs_H * H, lambda_m=lam_H * H,
    )


def _no_R(p):
    return {k: v for k, v in p.items() if k != "R_m"}


def test_fluidity_is_half_at_z0():
    assert m.fluidity(0.037, z0_m=0.037, l_m=0.004) == pytest.approx(0.5, abs=1e-15)
    f = m.fluidity(np.array([0.0, 1.0]), z0_m=0.5, l_m=0.01)
    assert f[0] == pytest.approx(1.0) and f[1] == pytest.approx(0.0, abs=1e-12)


@given(
    xi=st.floats(0.5, 5.0),
    l=st.floats(1e-4, 2e-2),
    z_s=st.floats(0.0, 0.08),
    phi_s=st.floats(0.75, 0.9),
    dphi=st.floats(0.05, 0.3),
    dz_c=st.floats(0.005, 0.05),
)
@settings(max_examples=40, deadline=None)
def test_F_of_phi_equals_f_when_phi_follows_eq_phi_generic(xi, l, z_s, phi_s, dphi, dz_c):
    lam = m.lambda_from(l, xi)
    z0 = m.z0_from(z_s, lam)
    phi_c, z_c = phi_s - dphi, z_s + dz_c
    z = np.linspace(z_s, z_s + 3 * lam, 50)
    phi = m.packing_fraction(z, phi_s=phi_s, phi_c=phi_c, z_s_m=z_s, z_c_m=z_c)
    phi0 = m.packing_fraction_at_z0(phi_s=phi_s, phi_c=phi_c, z_s_m=z_s, z_c_m=z_c, lambda_m=lam)
    F = m.fluidity_of_phi(phi, phi_s=phi_s, phi_0=phi0, xi=xi)
    np.testing.assert_allclose(F, m.fluidity(z, z0_m=z0, l_m=l), atol=1e-9)
    # and 1 - f is the factor (1 + tanh(xi (z - z_s)/lambda - xi))/2 of eq:shear_rate
    np.testing.assert_allclose(
        1 - m.fluidity(z, z0_m=z0, l_m=l), 0.5 * (1 + np.tanh(xi * (z - z_s) / lam - xi)),
        atol=1e-12,
    )


def test_packing_fraction_is_phi_s_below_z_s_and_phi_c_at_z_c():
    kw = dict(phi_s=0.82, phi_c=0.7, z_s_m=0.05, z_c_m=0.08)
    phi = m.packing_fraction(np.array([0.0, 0.03, 0.05, 0.08]), **kw)
    np.testing.assert_allclose(phi, [0.82, 0.82, 0.82, 0.7])


def test_stresses_vanish_at_surface_and_pressure_is_linear_in_depth():
    kw = dict(theta_rad=np.radians(32), H_m=0.12, rho_kg_m3=1500.0)
    z = np.linspace(0, 0.12, 13)
    tau = m.shear_stress(z, **kw)
    P = m.pressure(z, **kw)
    assert tau[-1] == pytest.approx(0.0, abs=1e-12) and P[-1] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(np.diff(P, 2), 0.0, atol=1e-9 * P[0])
    # hydrostatic: dP/d(depth) = rho g cos(theta)
    assert -np.diff(P)[0] / np.diff(z)[0] == pytest.approx(1500 * G * np.cos(np.radians(32)))
    # tau decreases monotonically to the surface, dtau/dz = -rho g z sin(theta)/H
    assert np.all(np.diff(tau) < 0)


def test_tau_is_sum_of_relative_and_drum_parts():
    kw = dict(theta_rad=np.radians(35), H_m=0.1, rho_kg_m3=1200.0)
    z = np.linspace(0, 0.1, 11)
    total = m.relative_shear_stress(z, **kw) + m.drum_shear_stress(z, **kw)
    np.testing.assert_allclose(total, m.shear_stress(z, **kw), rtol=1e-12, atol=1e-12)
    # the drum's part is minus basal friction times pressure, and mu_d(0) = tan(theta)/2
    assert m.basal_friction(0.0, theta_rad=kw["theta_rad"], H_m=0.1) == pytest.approx(
        0.5 * np.tan(kw["theta_rad"])
    )
    assert np.all(m.drum_shear_stress(z[:-1], **kw) < 0)


def test_normalised_stresses_match_unnormalised_with_rho_phi():
    theta, H, d, rho0 = np.radians(30), 0.1, 0.002, 2500.0
    z = np.linspace(0, H, 7)
    phi = np.linspace(0.8, 0.6, 7)
    tau_n = m.shear_stress_normalised(z, theta_rad=theta, H_m=H, d_m=d, phi=phi)
    P_n = m.pressure_normalised(z, theta_rad=theta, H_m=H, d_m=d, phi=phi)
    rho = rho0 * phi
    np.testing.assert_allclose(
        tau_n * rho0 * G * d, m.shear_stress(z, theta_rad=theta, H_m=H, rho_kg_m3=rho)
    )
    np.testing.assert_allclose(
        P_n * rho0 * G * d, m.pressure(z, theta_rad=theta, H_m=H, rho_kg_m3=rho)
    )
    # Appendix C: equal normal stresses give back Eq_tau2; unequal ones add a positive term
    corr = m.corrected_shear_stress_normalised(
        z, theta_rad=theta, H_m=H, d_m=d, phi=phi, sigma_xx_Pa=P_n, sigma_zz_Pa=P_n
    )
    np.testing.assert_allclose(corr[:-1], tau_n[:-1])
    corr2 = m.corrected_shear_stress_normalised(
        z[:1], theta_rad=theta, H_m=H, d_m=d, phi=phi[:1], sigma_xx_Pa=5.0, sigma_zz_Pa=3.0
    )
    assert corr2[0] == pytest.approx(tau_n[0] + 4.0 / 3.0)


def test_mixing_length_and_f1():
    z0, l, k = 0.05, 0.003, 1.7
    z = np.linspace(0.0, 0.1, 20)
    alpha = m.mixing_length_coefficient(z, k=k, z0_m=z0, l_m=l)
    assert alpha[-1] == pytest.approx(k, rel=1e-4)  # f -> 0 at the surface
    assert np.all(np.diff(alpha) < 0)  # diverges towards the bed
    phi_s, phi_c, z_s, z_c = 0.83, 0.7, 0.03, 0.09
    xi = 2.0
    lam = m.lambda_from(l, xi)
    z_s = z0 - lam
    zz = np.linspace(z_s, 0.1, 20)
    phi = m.packing_fraction(zz, phi_s=phi_s, phi_c=phi_c, z_s_m=z_s, z_c_m=z_c)
    phi0 = m.packing_fraction_at_z0(phi_s=phi_s, phi_c=phi_c, z_s_m=z_s, z_c_m=z_c, lambda_m=lam)
    f1 = m.bagnold_f1(phi, k=k, phi_s=phi_s, phi_0=phi0, xi=xi)
    np.testing.assert_allclose(f1, m.mixing_length_coefficient(zz, k=k, z0_m=z0, l_m=l) ** 2)


def test_wall_velocity_and_deep_shear_rate_is_solid_body():
    p = _params(zs_H=0.7, lam_H=0.05)
    assert m.velocity_profile(0.0, **p) == pytest.approx(-p["omega_rad_s"] * p["R_m"], abs=1e-15)
    assert m.drum_velocity(0.0, p["omega_rad_s"], p["R_m"]) == -p["omega_rad_s"] * p["R_m"]
    sr = m.shear_rate(np.array([0.0, 0.1 * p["H_m"]]), **_no_R(p))
    np.testing.assert_allclose(sr, p["omega_rad_s"], rtol=1e-6)
    # near the surface the flow shears far faster than the drum
    assert m.shear_rate(0.95 * p["H_m"], **_no_R(p)) > 10 * p["omega_rad_s"]


@given(
    theta_deg=st.floats(15, 50),
    H=st.floats(0.02, 0.5),
    d_over_H=st.floats(0.005, 0.1),
    omega=st.floats(0.0, 1.5),
    k=st.floats(0.3, 20),
    xi=st.floats(1.0, 4.0),
    zs_H=st.floats(0.0, 0.95),
    lam_H=st.floats(0.002, 0.6),
)
@settings(max_examples=30, deadline=None)
def test_velocity_profile_matches_adaptive_quadrature(
    theta_deg, H, d_over_H, omega, k, xi, zs_H, lam_H
):
    p = _params(theta_deg, H, 1.3 * H, d_over_H * H, omega, k, xi, zs_H, lam_H)
    z = np.linspace(0, H, 25)
    v = m.velocity_profile(z, **p)
    kw = {q: val for q, val in p.items() if q not in ("R_m", "omega_rad_s")}
    z0 = p["z_s_m"] + p["lambda_m"]

    def ref(zz):
        pts = [z0] if 0 < z0 < zz else None
        val = quad(lambda s: m.relative_shear_rate(s, **kw), 0, zz, points=pts, limit=400,
                   epsabs=0, epsrel=1e-12)[0]
        return m.drum_velocity(zz, omega, p["R_m"]) + val

    vref = np.array([ref(zz) for zz in z])
    scale = np.max(np.abs(vref))
    assert np.max(np.abs(v - vref)) < 1e-6 * scale


def test_velocity_profile_any_order_and_shape():
    p = _params()
    rng = np.random.default_rng(1)
    z = rng.uniform(0, p["H_m"], 40)
    v = m.velocity_profile(z, **p)
    order = np.argsort(z)
    np.testing.assert_allclose(m.velocity_profile(z[order], **p), v[order], rtol=1e-13)
    assert m.velocity_profile(z.reshape(4, 10), **p).shape == (4, 10)


@pytest.mark.parametrize("zs_H,lam_H,xi", [(0.6, 0.2, 2.0), (0.3, 0.02, 2.0), (0.8, 0.1, 3.0)])
def test_generalised_bagnold_holds_pointwise_for_integrated_profile(zs_H, lam_H, xi):
    p = _params(zs_H=zs_H, lam_H=lam_H, xi=xi)
    H = p["H_m"]
    z = np.linspace(0.02 * H, 0.98 * H, 60)
    h = 1e-6 * H
    dv = (m.velocity_profile(z + h, **p) - m.velocity_profile(z - h, **p)) / (2 * h)
    gdot_rel = dv - p["omega_rad_s"]  # the relation is for the flow relative to the drum
    lam = p["lambda_m"]
    res = m.generalized_bagnold_residual(
        z, gdot_rel, theta_rad=p["theta_rad"], H_m=H, d_m=p["d_m"], k=p["k"],
        z0_m=p["z_s_m"] + lam, l_m=m.l_from(lam, xi), rho_kg_m3=1500.0,
    )
    tau_scale = m.shear_stress(0.0, theta_rad=p["theta_rad"], H_m=H, rho_kg_m3=1500.0)
    assert np.max(np.abs(res)) < 1e-6 * tau_scale
    # and the relation is not trivially satisfied: a wrong k breaks it
    res_bad = m.generalized_bagnold_residual(
        z, gdot_rel, theta_rad=p["theta_rad"], H_m=H, d_m=p["d_m"], k=1.1 * p["k"],
        z0_m=p["z_s_m"] + lam, l_m=m.l_from(lam, xi), rho_kg_m3=1500.0,
    )
    assert np.max(np.abs(res_bad)) > 1e-3 * tau_scale


def test_jacobian_matches_finite_differences():
    p = _params(zs_H=0.55, lam_H=0.15, xi=2.3, k=1.4)
    z = np.linspace(0, p["H_m"], 30)
    v, jac = m.velocity_profile_and_jacobian(z, **p)
    np.testing.assert_allclose(v, m.velocity_profile(z, **p))
    for col, name in enumerate(["z_s_m", "lambda_m", "xi", "k"]):
        h = 1e-6 * p[name]
        up, dn = dict(p), dict(p)
        up[name] += h
        dn[name] -= h
        fd = (m.velocity_profile(z, **up) - m.velocity_profile(z, **dn)) / (2 * h)
        np.testing.assert_allclose(jac[:, col], fd, rtol=1e-5, atol=1e-8 * np.max(np.abs(fd)))


def test_derived_quantities():
    out = m.derived_quantities(z_s_m=0.06, lambda_m=0.03, xi=2.0, H_m=0.1)
    assert out["z0_m"] == pytest.approx(0.09)
    assert out["z0_over_H"] == pytest.approx(0.9)
    assert out["lambda_over_H"] == pytest.approx(0.3)
    assert m.lambda_from(out["l_m"], 2.0) == pytest.approx(0.03)


def test_z_outside_bed_is_an_input_error():
    p = _params()
    with pytest.raises(InputError, match="within"):
        m.velocity_profile(np.array([0.0, 1.1 * p["H_m"]]), **p)
    with pytest.raises(InputError):
        m.shear_rate(-0.01, **_no_R(p))


def test_velocity_depends_on_z_s_lambda_xi_only_through_z0_and_lambda_over_xi():
    # why xi cannot be fitted from a velocity profile alone (see fit_profile_free)
    p = _params(zs_H=0.6, lam_H=0.2, xi=2.0)
    z0, width = p["z_s_m"] + p["lambda_m"], p["lambda_m"] / p["xi"]
    xi2 = 3.0
    lam2 = xi2 * width
    q = dict(p, xi=xi2, lambda_m=lam2, z_s_m=z0 - lam2)
    z = np.linspace(0, p["H_m"], 30)
    np.testing.assert_allclose(m.velocity_profile(z, **q), m.velocity_profile(z, **p), rtol=1e-12)
