"""Physics of the DEM: restitution, friction on an incline, energy, packing, shapes."""

import math

import numpy as np
import pytest

from drumpiv.dem.shapes import cross_contains, cross_shape, grain_tips
from drumpiv.dem.solver import DemConfig, DemSystem, fill_drum, grain_density

R_GRAIN = 1e-3
RHO = 10.0


def _mass(eta, r=R_GRAIN):
    return RHO * cross_shape(eta, r).area_m2


@pytest.mark.parametrize("e", [0.3, 0.8])
def test_binary_collision_of_disks_gives_the_restitution(e):
    kn = 1e3
    m_eff = 0.5 * _mass(0.0)
    dt = 2 * math.pi * math.sqrt(m_eff / kn) / 200
    s = DemSystem.create([-1.2e-3, 1.2e-3], [0, 0], 0.0, R_GRAIN, eta=0.0, R_m=0.05, kn=kn,
                         dt=dt, density_kg_m2=RHO, vx=[0.1, -0.1], restitution=e, g=0.0,
                         mu_gg=0.0)
    s.advance(int(4e-4 / 0.2 / dt) + int(math.pi * math.sqrt(m_eff / kn) / dt) + 200)
    assert s.vx[0] < 0 < s.vx[1]  # they bounced and separated
    measured = (s.vx[1] - s.vx[0]) / 0.2
    assert measured == pytest.approx(e, rel=0.02)
    assert s.vx[0] + s.vx[1] == pytest.approx(0.0, abs=1e-12)  # momentum


@pytest.mark.parametrize("eta", [0.5, 0.9])
def test_cross_hitting_the_wall_arm_first_gives_the_restitution(eta):
    e, kn = 0.5, 1e3
    R = 0.05
    m = _mass(eta)
    dt = 2 * math.pi * math.sqrt(m / kn) / 200
    # arm 2 points straight down at the bottom of the drum: the normal has no lever arm
    y0 = -R + R_GRAIN + 0.3e-3
    s = DemSystem.create([0.0], [y0], 0.0, R_GRAIN, eta=eta, R_m=R, kn=kn, dt=dt,
                         density_kg_m2=RHO, vy=[-0.1], restitution=e, g=0.0, mu_gw=0.9)
    s.advance(int(0.3e-3 / 0.1 / dt) + int(math.pi * math.sqrt(m / kn) / dt) + 200)
    assert s.vy[0] == pytest.approx(0.1 * e, rel=0.02)
    assert abs(s.w[0]) < 1e-6 and abs(s.vx[0]) < 1e-9


def _on_incline(alpha_deg, mu, eta=0.9, t_s=0.1):
    """A cross standing on two tips on the drum wall at ``alpha`` from the bottom: a local
    incline of slope ``alpha`` (drum 400 r, so the wall is flat at the grain's scale)."""
    R = 400 * R_GRAIN
    sh = cross_shape(eta, R_GRAIN)
    a = math.radians(alpha_deg)
    angle = a + math.pi / 4  # two tips down, at ±45° from the wall normal
    rho = R - sh.r0_m - sh.half_length_m * math.cos(math.pi / 4)
    for _ in range(20):  # exactly touching: farthest tip at R - r0
        tx, ty = grain_tips(np.array([rho * math.sin(a)]), np.array([-rho * math.cos(a)]),
                            np.array([angle]), sh.half_length_m, 2)
        rho -= np.max(np.hypot(tx, ty)) + sh.r0_m - R
    x, y = rho * math.sin(a), -rho * math.cos(a)
    kn = 2e3
    m = _mass(eta)
    dt = 2 * math.pi * math.sqrt(m / (8 * kn)) / 60
    s = DemSystem.create([x], [y], angle, R_GRAIN, eta=eta, R_m=R, kn=kn, dt=dt,
                         density_kg_m2=RHO, restitution=0.3, mu_gw=mu, g=9.81)
    s.advance(int(t_s / dt))
    return R * (math.atan2(s.x[0], -s.y[0]) - a)  # displacement along the wall (> 0 uphill)


def test_grain_on_an_incline_sticks_below_and_slides_above_atan_mu():
    mu = 0.3  # atan(0.3) = 16.7 deg; the cross (eta 0.9) only tips over beyond 41 deg
    stick = _on_incline(12.0, mu)
    slide = _on_incline(22.0, mu)
    assert abs(stick) < 0.01 * R_GRAIN
    # sliding down at g (sin a - mu cos a) for 0.1 s is ~ 3.7 mm (the wall's slope barely
    # changes over half a degree of arc)
    g_eff = 9.81 * (math.sin(math.radians(22)) - mu * math.cos(math.radians(22)))
    assert -slide == pytest.approx(0.5 * g_eff * 0.1**2, rel=0.1)


def _energy_error(dt_factor, n=30, t_end=0.25):
    rng = np.random.default_rng(3)
    R = 0.02
    g = np.arange(-0.8 * R, 0.8 * R, 3.0e-3)
    X, Y = np.meshgrid(g, g)
    X, Y = X.ravel(), Y.ravel()
    ok = np.hypot(X, Y) < R - 1.5e-3
    X, Y = X[ok][:n], Y[ok][:n]
    radius = R_GRAIN * rng.uniform(0.8, 1.2, X.size)
    kn = 500.0
    dt = 2 * math.pi * math.sqrt(0.5 * _mass(0.0, 0.8e-3) / kn) / 40 * dt_factor
    s = DemSystem.create(X, Y, 0.0, radius, eta=0.0, R_m=R, kn=kn, dt=dt, density_kg_m2=RHO,
                         vx=rng.normal(0, 0.1, X.size), vy=rng.normal(0, 0.1, X.size),
                         restitution=1.0, mu_gg=0.0, mu_gw=0.0, g=9.81)

    def energy():
        s.advance(1, record=True)
        return s.kinetic_energy() + s.potential_energy() + s.elastic_energy

    e0 = energy()
    scale = s.kinetic_energy() + np.sum(s.mass) * 9.81 * R
    n_chunk = int(t_end / dt / 20)
    err = max(abs(energy() - e0) for _ in range(20) if s.advance(n_chunk - 1) is None)
    return err / scale


def test_energy_is_conserved_to_second_order_without_damping_or_friction():
    e1, e2 = _energy_error(1.0), _energy_error(0.5)
    assert e1 < 1e-2
    assert e1 / e2 > 3.0  # velocity Verlet: error ∝ dt² (ratio 4)


def test_deposit_of_disks_reaches_a_dense_random_packing():
    cfg = DemConfig(eta=0.0, drum_radius_grains=16, seed=2, revolutions=1)
    s = fill_drum(cfg)
    R = cfg.R_m
    # a central box well inside the bed and away from the wall
    x_lo, x_hi, y_lo, y_hi = -0.45 * R, 0.45 * R, -0.75 * R, -0.25 * R
    # area of each disk inside the box, from a fine raster of the box
    gx = np.linspace(x_lo, x_hi, 700)
    gy = np.linspace(y_lo, y_hi, 400)
    X, Y = np.meshgrid(gx, gy)
    covered = np.zeros(X.shape, bool)
    for x, y, r in zip(s.x, s.y, s.radius, strict=True):
        if x_lo - r < x < x_hi + r and y_lo - r < y < y_hi + r:
            covered |= (X - x) ** 2 + (Y - y) ** 2 <= r * r
    phi = covered.mean()
    assert 0.78 < phi < 0.87


@pytest.mark.parametrize("eta", [0.0, 0.2, 0.4, 0.6, 0.9])
def test_area_mass_and_inertia_match_a_fine_raster(eta):
    r = 1.0
    n = 1600
    g = (np.arange(n) + 0.5) / n * 2 * r - r
    X, Y = np.meshgrid(g, g)
    inside = cross_contains(X, Y, eta, r, angle_rad=0.37)
    dA = (2 * r / n) ** 2
    area = inside.sum() * dA
    polar = ((X**2 + Y**2) * inside).sum() * dA
    sh = cross_shape(eta, r)
    assert sh.area_m2 == pytest.approx(area, rel=2e-3)
    assert sh.polar_moment_m4 == pytest.approx(polar, rel=2e-3)
    # the solver's mass and inertia are the density times these
    s = DemSystem.create([0.0], [0.0], 0.0, r, eta=eta, R_m=5.0, kn=1.0, dt=1e-3,
                         density_kg_m2=RHO)
    assert s.mass[0] == pytest.approx(RHO * area, rel=2e-3)
    assert s.inertia[0] == pytest.approx(RHO * polar, rel=2e-3)


def test_grain_mass_is_the_same_for_every_eta():
    r = 2e-3
    masses = [grain_density(eta, r, RHO) * cross_shape(eta, r).area_m2 for eta in (0, 0.5, 0.9)]
    assert masses == pytest.approx([RHO * math.pi * r * r] * 3, rel=1e-12)


def test_a_settled_bed_is_in_static_balance():
    cfg = DemConfig(eta=0.5, drum_radius_grains=10, seed=1, revolutions=1)
    s = fill_drum(cfg)
    s.advance(int(1.0 / s.dt), record=True)  # one more second at rest
    weight = float(np.sum(s.mass)) * cfg.g_m_s2
    fx, fy, _ = s.wall_force
    assert fy == pytest.approx(-weight, rel=0.02)  # the wall carries the bed
    assert abs(fx) < 0.02 * weight
    M = s.moment_tensor
    # torque balance: sum of (M_xy - M_yx) is minus the sum of contact torques, ~0 at rest
    assert abs(np.sum(M[:, 1] - M[:, 2])) < 0.02 * abs(np.sum(M[:, 3]))
    assert np.all(s.n_contacts[np.abs(s.vx) < 1e-3] >= 1)


def test_moment_tensor_of_a_grain_resting_on_the_wall():
    """M_ij = Σ F_i r_j: the wall pushes up (+m g) at r = (0, -r): M_yy = -m g r."""
    R, kn = 0.05, 1e3
    m = _mass(0.0)
    dt = 2 * math.pi * math.sqrt(m / kn) / 60
    s = DemSystem.create([0.0], [-R + R_GRAIN], 0.0, R_GRAIN, eta=0.0, R_m=R, kn=kn, dt=dt,
                         density_kg_m2=RHO, g=9.81)
    s.advance(int(0.2 / dt), record=True)
    M = s.moment_tensor[0]
    assert s.n_contacts[0] == 1
    assert M[3] == pytest.approx(-m * 9.81 * R_GRAIN, rel=0.01)
    assert abs(M[0]) < 1e-6 * abs(M[3]) and abs(M[1]) < 1e-6 * abs(M[3])
