"""DEM analysis on synthetic states whose truth is known (no solver needed).

The states are lattices or jittered packings of disks below a free-surface line of chosen angle,
with velocities from a prescribed v_x(z) and contact moment tensors from a prescribed stress,
in the ``dem.nc`` format of drumpiv.dem.states.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import xarray as xr

from drumpiv.camera.drum_frame import drum_coordinates, surface_basis, surface_coordinates
from drumpiv.dem.analysis import (
    DemAnalysis,
    analyze_states,
    averaging_mask,
    fit_phi_piecewise,
    fit_surface_line,
    gather_sweep,
    grain_tops,
    stress_model,
    surface_series,
    upper_envelope,
)
from drumpiv.dem.voronoi import (
    clip_polygon_circle,
    clip_polygon_halfplane,
    clipped_voronoi_areas,
    polygon_area,
)
from drumpiv.errors import InputError

R_GRAIN = 1e-3
R_DRUM = 40 * R_GRAIN
HEX_PHI = math.pi / (2 * math.sqrt(3))
SQUARE_PHI = math.pi / 4


# --------------------------------------------------------------------------------------------
# synthetic states
# --------------------------------------------------------------------------------------------


def lattice_in_surface_frame(kind, *, spacing, H, R, r, lattice_angle=0.0, offset=(0.0, 0.0)):
    """Lattice sites (x_s, z) inside the bed: centre within R - r of the centre, top below H."""
    n = int(3 * R / spacing) + 2
    i, j = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1))
    if kind == "hex":
        a1, a2 = np.array([1.0, 0.0]), np.array([0.5, math.sqrt(3) / 2])
    else:
        a1, a2 = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    p = spacing * (i.ravel()[:, None] * a1 + j.ravel()[:, None] * a2) + np.asarray(offset)
    c, s = math.cos(lattice_angle), math.sin(lattice_angle)
    p = p @ np.array([[c, s], [-s, c]])
    xs, z = p[:, 0], p[:, 1] + R / 2  # lattice centred half way up the drum
    return xs, z


def make_states(
    *,
    kind="hex",
    theta_deg=25.0,
    rotation="ccw",
    H=R_DRUM,
    r=R_GRAIN,
    R=R_DRUM,
    n_states=3,
    revolutions=(0.0, 1.0, 1.5),
    lattice_angle=0.0,
    jitter=0.0,
    vx_of_z=None,
    stress_of_z=None,
    seed=0,
    omega=1.0,
    vz_amplitude=0.0,
):
    """States of one packing of disks (optionally re-jittered per state) below a line."""
    rng = np.random.default_rng(seed)
    theta = math.radians(theta_deg)
    e_x, e_z = surface_basis(theta, rotation)
    xs, z = lattice_in_surface_frame(kind, spacing=2 * r * (1 + 2 * jitter), H=H, R=R, r=r,
                                     lattice_angle=lattice_angle)
    X0, Y0 = drum_coordinates(xs, z, theta, rotation, R)
    keep = (np.hypot(X0, Y0) <= R - r * (1 + jitter)) & (z <= H - r * (1 + jitter))
    X0, Y0 = X0[keep], Y0[keep]
    n = len(X0)
    cell_area = (2 * math.sqrt(3) if kind == "hex" else 4.0) * (r * (1 + 2 * jitter)) ** 2
    data = {k: np.zeros((n_states, n)) for k in
            ("x_m", "y_m", "angle_rad", "vx_m_s", "vy_m_s", "omega_rad_s",
             "M_xx", "M_xy", "M_yx", "M_yy", "n_contacts")}
    for t in range(n_states):
        X = X0 + jitter * r * rng.uniform(-1, 1, n)
        Y = Y0 + jitter * r * rng.uniform(-1, 1, n)
        data["x_m"][t], data["y_m"][t] = X, Y
        _, zz = surface_coordinates(X, Y, theta, rotation, R)
        v = vx_of_z(zz) if vx_of_z is not None else np.zeros(n)
        w = vz_amplitude * rng.choice([-1.0, 1.0], n)  # fluctuation along e_z
        data["vx_m_s"][t] = v * e_x[0] + w * e_z[0]
        data["vy_m_s"][t] = v * e_x[1] + w * e_z[1]
        if stress_of_z is not None:
            # tension-positive surface-frame tensor -> drum frame, times the cell area
            sxx, szz, sxz = stress_of_z(zz)
            Q = np.array([e_x, e_z])
            S = np.stack([[-sxx, sxz], [sxz, -szz]])  # (2, 2, n): compressive-positive input
            Sd = np.einsum("ai,abn,bj->ijn", Q, S, Q)
            data["M_xx"][t], data["M_xy"][t] = Sd[0, 0] * cell_area, Sd[0, 1] * cell_area
            data["M_yx"][t], data["M_yy"][t] = Sd[1, 0] * cell_area, Sd[1, 1] * cell_area
        data["n_contacts"][t] = 6 if kind == "hex" else 4
    rev = np.asarray(revolutions, dtype=float)[:n_states]
    ds = xr.Dataset(
        {k: (("time", "grain"), v) for k, v in data.items()},
        coords={"time_s": ("time", rev * 2 * math.pi / omega),
                "drum_angle_rad": ("time", rev * 2 * math.pi)},
    )
    rho = 2500.0 * 0.01
    ds["radius_m"] = ("grain", np.full(n, r))
    ds["r0_m"] = ("grain", np.full(n, r))
    ds["mass_kg"] = ("grain", np.full(n, rho * math.pi * r * r))
    ds["inertia_kg_m2"] = ("grain", 0.5 * ds["mass_kg"].values * r * r)
    ds.attrs.update(eta=0.0, omega_rad_s=omega, rotation=rotation, R_m=R, g_m_s2=9.81,
                    mu_gg=0.2, mu_gw=0.9, restitution=0.5, dt_s=1e-5, density_kg_m2=rho,
                    seed=seed, fill=0.5, r_mean_m=r)
    return ds


def rotate_states(ds, alpha):
    """The same states turned by alpha about the drum centre (positions, velocities, M)."""
    c, s = math.cos(alpha), math.sin(alpha)
    Rm = np.array([[c, -s], [s, c]])
    out = ds.copy(deep=True)
    X, Y = ds["x_m"].values, ds["y_m"].values
    out["x_m"].values[:], out["y_m"].values[:] = c * X - s * Y, s * X + c * Y
    vx, vy = ds["vx_m_s"].values, ds["vy_m_s"].values
    out["vx_m_s"].values[:], out["vy_m_s"].values[:] = c * vx - s * vy, s * vx + c * vy
    M = np.stack([[ds["M_xx"].values, ds["M_xy"].values], [ds["M_yx"].values, ds["M_yy"].values]])
    Mr = np.einsum("ia,abtn,jb->ijtn", Rm, M, Rm)
    out["M_xx"].values[:], out["M_xy"].values[:] = Mr[0, 0], Mr[0, 1]
    out["M_yx"].values[:], out["M_yy"].values[:] = Mr[1, 0], Mr[1, 1]
    return out


def bulk(prof, H, margin, R=R_DRUM, half_width=20 * R_GRAIN):
    """Layers clear of the surface and of the wall, which rises to R - sqrt(R^2 - w^2/4) at
    the edges of Sigma (5.4 r for a drum of 40 r)."""
    wall = R - math.sqrt(R * R - half_width * half_width)
    return prof[(prof["z_m"] > wall + margin) & (prof["z_m"] < H - margin)]


# --------------------------------------------------------------------------------------------
# Voronoi and clipping
# --------------------------------------------------------------------------------------------


def test_halfplane_clip_of_unit_square():
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert polygon_area(clip_polygon_halfplane(sq, (1, 1), 1.0)) == pytest.approx(0.5)
    assert polygon_area(clip_polygon_halfplane(sq, (0, 1), -1.0)) == 0.0
    assert polygon_area(clip_polygon_halfplane(sq, (0, 1), 5.0)) == pytest.approx(1.0)


def test_halfplane_clips_partition_convex_polygons():
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(7)
    for _ in range(50):
        pts = rng.normal(size=(12, 2))
        poly = pts[ConvexHull(pts).vertices]
        nrm = rng.normal(size=2)
        off = rng.normal() * 0.5
        a = polygon_area(clip_polygon_halfplane(poly, nrm, off))
        b = polygon_area(clip_polygon_halfplane(poly, -nrm, -off))
        assert a + b == pytest.approx(polygon_area(poly), rel=1e-12)


def test_circle_clip_area_of_a_square_straddling_the_wall():
    # square [0.5, 1.5] x [-0.5, 0.5] cut by the unit circle: exact area by integration
    sq = np.array([[0.5, -0.5], [1.5, -0.5], [1.5, 0.5], [0.5, 0.5]])
    y = np.linspace(-0.5, 0.5, 200001)
    exact = np.trapezoid(np.sqrt(1 - y**2) - 0.5, y)
    got = polygon_area(clip_polygon_circle(sq, 1.0, n_circle=2000))
    assert got == pytest.approx(exact, rel=1e-4)


def test_clipped_tessellation_paves_the_half_drum():
    rng = np.random.default_rng(1)
    p = rng.uniform(-1, 1, (3000, 2))
    p = p[(np.hypot(*p.T) < 1) & (p[:, 1] < 0)]
    a = clipped_voronoi_areas(p, 1.0, surface_normal=(0.0, 1.0), surface_offset_m=0.0)
    assert np.isfinite(a).all()
    assert a.sum() == pytest.approx(math.pi / 2, rel=1e-9)


# --------------------------------------------------------------------------------------------
# free surface
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("theta_deg", [12.0, 27.5, 41.0])
@pytest.mark.parametrize("rotation", ["cw", "ccw"])
@pytest.mark.parametrize("lattice_angle", [0.05, 0.8])
def test_theta_recovered_from_grains_below_a_line(theta_deg, rotation, lattice_angle):
    # the paper's drum (R = 150 r), a rough jittered packing cut by the line at an angle
    R = 150 * R_GRAIN
    ds = make_states(theta_deg=theta_deg, rotation=rotation, R=R, H=0.8 * R, jitter=0.15,
                     lattice_angle=lattice_angle, n_states=1, revolutions=(1.0,))
    st = ds.isel(time=0)
    line = fit_surface_line(st["x_m"].values, st["y_m"].values, R, radius_m=R_GRAIN,
                            sample_spacing_m=0.5 * R_GRAIN)
    assert line.rotation == rotation
    assert abs(line.theta_deg - theta_deg) < 0.3
    # the envelope follows the tops of the surface grains: within two diameters below H
    assert -4 * R_GRAIN < line.H_m - 0.8 * R < 0


def test_theta_of_a_small_drum_is_within_its_roughness():
    # R = 40 r (the solver's default): a surface rough by ~r over a chord of ~50 r limits
    # one state's theta to a few tenths of a degree
    errs = []
    for seed, la in enumerate([0.0, 0.37, 0.8, math.pi / 6]):
        ds = make_states(theta_deg=30, R=R_DRUM, H=R_DRUM, jitter=0.05, lattice_angle=la,
                         n_states=1, revolutions=(1.0,), seed=seed)
        st = ds.isel(time=0)
        line = fit_surface_line(st["x_m"].values, st["y_m"].values, R_DRUM, radius_m=R_GRAIN,
                                sample_spacing_m=0.5 * R_GRAIN)
        errs.append(line.theta_deg - 30)
    assert np.max(np.abs(errs)) < 1.0
    assert np.sqrt(np.mean(np.square(errs))) < 0.5


def test_upper_envelope_of_a_tilted_cross_is_exact():
    # one cross, arms along 30 and 120 deg: compare with a fine raster of its shape
    r, r0, a = 1.0, 0.2, math.radians(30)
    gx = np.linspace(-1.2, 1.2, 49) + 0.0123  # off the tangent points of the caps
    env = upper_envelope([0.0], [0.0], [r], [r0], [a], gx)
    yy = np.linspace(-1.2, 1.2, 4801)
    Xg, Yg = np.meshgrid(gx, yy)
    inside = np.zeros_like(Xg, dtype=bool)
    for phi in (a, a + math.pi / 2):
        u = np.array([math.cos(phi), math.sin(phi)])
        t = np.clip(Xg * u[0] + Yg * u[1], -(r - r0), r - r0)
        inside |= np.hypot(Xg - t * u[0], Yg - t * u[1]) <= r0
    raster = np.where(inside.any(axis=0), np.max(np.where(inside, Yg, -np.inf), axis=0),
                      -np.inf)
    both = np.isfinite(raster)
    assert np.array_equal(both, np.isfinite(env))
    np.testing.assert_allclose(env[both], raster[both], atol=1e-3)


def test_grain_tops_of_a_cross():
    # arms of half-length r - r0 along a and a + pi/2: at a = 30 deg the highest arm is the
    # one at 120 deg, reaching (r - r0) sin 120 + r0 above the centre
    r, r0 = 2.0, 0.5
    top = grain_tops(0.0, math.radians(30), r, r0)
    assert top == pytest.approx((r - r0) * math.sin(math.radians(120)) + r0)
    assert grain_tops(1.0, 0.3, 2.0, 2.0) == pytest.approx(3.0)


def test_surface_series_reads_revolutions_and_rotation():
    ds = make_states(theta_deg=30, rotation="cw", n_states=3, revolutions=(0.2, 1.0, 2.0))
    ds.attrs.pop("rotation")
    s = surface_series(ds)
    assert (s["rotation"] == "cw").all()
    np.testing.assert_allclose(s["revolutions"], [0.2, 1.0, 2.0])
    assert np.all(np.abs(s["theta_deg"] - 30) < 0.5)


def test_forcing_the_wrong_sense_gives_a_negative_angle():
    ds = make_states(theta_deg=30, rotation="ccw", n_states=2, revolutions=(1, 2))
    s = surface_series(ds, rotation="cw")
    assert np.all(np.abs(s["theta_deg"] + 30) < 0.5)
    ds.attrs["rotation"] = "none"
    assert (surface_series(ds)["rotation"] == "ccw").all()


def test_averaging_from_one_revolution_and_fallbacks():
    m, rule = averaging_mask([0, 0.5, 1.0, 1.5], [0, 1, 2, 3])
    assert m.tolist() == [False, False, True, True]
    with pytest.warns(UserWarning, match="too short"):
        m, _ = averaging_mask([0, 0.2, 0.4, 0.6], [0, 1, 2, 3])
    assert m.tolist() == [False, False, True, True]
    # one revolution and a bit: the window from one revolution on holds 1 of 20 rotating states
    rev = np.linspace(0.0, 1.02, 21)
    with pytest.warns(UserWarning, match="too short"):
        m, _ = averaging_mask(rev, np.arange(21.0))
    assert m.tolist() == [False] * 11 + [True] * 10
    m, _ = averaging_mask([0, 0.5, 1.0], [0, 1, 2], t_start_s=0.5)
    assert m.tolist() == [False, True, True]


# --------------------------------------------------------------------------------------------
# profiles in Sigma
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("kind", "phi_true"), [("hex", HEX_PHI), ("square", SQUARE_PHI)])
def test_packing_fraction_of_lattices_in_the_bulk(kind, phi_true):
    ds = make_states(kind=kind, theta_deg=20, H=R_DRUM, n_states=2, revolutions=(1.0, 1.2))
    res = analyze_states(ds, fit_velocity=False)
    b = bulk(res.profiles, res.summary["H_m"], 3 * R_GRAIN)
    assert len(b) >= 12
    np.testing.assert_allclose(b["phi"], phi_true, rtol=1e-9)


def test_stress_recovered_from_prescribed_moment_tensors():
    rho_g = 25.0 * 9.81
    H, th = R_DRUM, math.radians(25)

    def stress(z):  # a heap-like field, compressive-positive normal stresses
        return (1.3 * rho_g * (H - z), rho_g * (H - z) * math.cos(th),
                rho_g * (H - z) * math.sin(th))

    ds = make_states(theta_deg=25, H=H, n_states=2, revolutions=(1, 2), stress_of_z=stress,
                     lattice_angle=0.21)
    res = analyze_states(ds, fit_velocity=False)
    b = bulk(res.profiles, res.summary["H_m"], 3 * R_GRAIN)
    assert len(b) >= 12
    sxx, szz, sxz = stress(b["z_m"].to_numpy())
    # the layer value is the mean over its grains, at their mean height ~ the layer centre
    scale = rho_g * H
    assert np.max(np.abs(b["sigma_zz_N_m"] - szz)) < 0.02 * scale
    assert np.max(np.abs(b["sigma_xz_N_m"] - sxz)) < 0.02 * scale
    assert np.max(np.abs(b["sigma_xx_N_m"] - sxx)) < 0.02 * scale
    assert (b["sigma_xz_N_m"] > 0).all() and (b["sigma_zz_N_m"] > 0).all()


def test_uniform_stress_is_recovered_exactly():
    ds = make_states(theta_deg=33, rotation="cw", n_states=2, revolutions=(1, 2),
                     stress_of_z=lambda z: (np.full_like(z, 7.0), np.full_like(z, 5.0),
                                            np.full_like(z, -2.0)))
    res = analyze_states(ds, fit_velocity=False)
    b = bulk(res.profiles, res.summary["H_m"], 3 * R_GRAIN)
    assert len(b) >= 12
    # exact but for the rotation by the fitted theta (here ~0.02 deg off: 2 x 2 x 3e-4)
    np.testing.assert_allclose(b["sigma_xx_N_m"], 7.0, atol=2e-3)
    np.testing.assert_allclose(b["sigma_zz_N_m"], 5.0, atol=2e-3)
    np.testing.assert_allclose(b["sigma_xz_N_m"], -2.0, atol=2e-3)


def _vx_profile(z, omega=1.0, R=R_DRUM, H=R_DRUM):
    return -omega * (R - z) + 0.05 * (1 + np.tanh((z - 0.7 * H) / (0.08 * H)))


def test_velocity_profile_recovered():
    ds = make_states(theta_deg=28, H=R_DRUM, n_states=3, revolutions=(1, 1.5, 2),
                     vx_of_z=_vx_profile, jitter=0.1, lattice_angle=0.5)
    res = analyze_states(ds, fit_velocity=False)
    p = res.profiles
    H = res.summary["H_m"]
    sel = (p["z_m"] >= 0.05 * H) & (p["z_m"] <= 0.92 * H)
    true = _vx_profile(p["z_m"][sel].to_numpy())
    err = np.sqrt(np.mean((p["vx_m_s"][sel] - true) ** 2)) / np.max(np.abs(true))
    assert err < 0.02
    np.testing.assert_allclose(p["vx_drum_m_s"], -1.0 * (R_DRUM - p["z_m"]))


def test_profiles_do_not_depend_on_the_orientation_of_the_state():
    def stress(z):
        return (1.2 * (R_DRUM - z), R_DRUM - z, 0.4 * (R_DRUM - z))

    ds = make_states(theta_deg=22, H=R_DRUM, n_states=2, revolutions=(1, 2), jitter=0.1,
                     vx_of_z=_vx_profile, stress_of_z=stress, lattice_angle=0.3)
    a = analyze_states(ds, fit_velocity=False)
    b = analyze_states(rotate_states(ds, math.radians(9.0)), fit_velocity=False)
    assert b.summary["theta_deg"] == pytest.approx(a.summary["theta_deg"] + 9.0, abs=0.3)
    m = a.profiles.merge(b.profiles, on="z_m", suffixes=("_a", "_b"))
    m = bulk(m, a.summary["H_m"], 2 * R_GRAIN)
    for col, scale in [("phi", 1.0), ("sigma_zz_N_m", R_DRUM), ("sigma_xz_N_m", R_DRUM),
                       ("vx_m_s", R_DRUM)]:
        assert np.max(np.abs(m[f"{col}_a"] - m[f"{col}_b"])) < 0.03 * scale, col


# --------------------------------------------------------------------------------------------
# z_s, model check, result object
# --------------------------------------------------------------------------------------------


def test_piecewise_linear_fit_finds_z_s():
    rng = np.random.default_rng(3)
    z = np.arange(0.5, 40) * 1.5e-3
    zs, zc, phs, phc = 0.030, 0.050, 0.82, 0.70
    phi = np.where(z < zs, phs, phs + (phc - phs) * (z - zs) / (zc - zs))
    phi = np.where(z > zc, phc - 8.0 * (z - zc), phi) + rng.normal(0, 0.003, len(z))
    f = fit_phi_piecewise(z, phi)
    assert abs(f["z_s_m"] - zs) <= 1.5e-3
    assert abs(f["z_c_m"] - zc) <= 1.5e-3
    assert f["phi_s"] == pytest.approx(phs, abs=0.005)
    assert phc < f["phi_bar"] < phs


def test_stress_model_identities():
    z = np.linspace(0, 1, 11)
    m = stress_model(z, np.full(11, 0.8), theta_rad=0.5, H_m=1.0, rho0_kg_m2=2.0, g_m_s2=10.0,
                     d_m=0.01, sigma_xx=np.full(11, 3.0), sigma_zz=np.full(11, 3.0))
    assert m["sigma_zz"][-1] == pytest.approx(0) and m["sigma_xz"][-1] == pytest.approx(0)
    assert m["sigma_zz"][0] == pytest.approx(2 * 10 * 0.8 * math.cos(0.5))
    assert m["sigma_xz"][0] == pytest.approx(2 * 10 * 0.8 * math.sin(0.5) / 2)
    np.testing.assert_allclose(m["sigma_xz_plus"], m["sigma_xz"])  # sigma_xx = sigma_zz


def test_model_check_is_zero_for_a_model_made_stress():
    rho = 25.0
    th = math.radians(25)

    def stress(z):
        szz = rho * 9.81 * HEX_PHI * (R_DRUM - z) * math.cos(th)
        sxz = rho * 9.81 * HEX_PHI * (R_DRUM**2 - z**2) / (2 * R_DRUM) * math.sin(th)
        return szz, szz, sxz

    ds = make_states(theta_deg=25, H=R_DRUM, n_states=2, revolutions=(1, 2), stress_of_z=stress,
                     lattice_angle=0.2)
    res = analyze_states(ds, fit_velocity=False, stress_z_range=(0.15, 0.85))
    s = res.summary
    assert abs(s["theta_deg"] - 25) < 0.3
    assert s["sigma_zz_rms_rel"] < 0.05
    assert s["sigma_xz_rms_rel"] < 0.05
    for key in ("phi_s", "phi_bar", "z_s_m", "z_c_m", "H_m", "R_m", "d_m", "omega_rad_s", "eta",
                "n_states_averaged", "theta_std_deg"):
        assert key in s
    assert s["n_states_averaged"] == 2


def test_result_columns_xarray_and_sweep(tmp_path):
    ds = make_states(theta_deg=25, n_states=3, revolutions=(0.5, 1, 2), vx_of_z=_vx_profile)
    res = analyze_states(ds, fit_velocity=False)
    assert isinstance(res, DemAnalysis)
    assert list(res.profiles.columns[:5]) == ["z_m", "phi", "vx_m_s", "sigma_zz_N_m",
                                              "sigma_xz_N_m"]
    assert list(res.theta_series.columns[:4]) == ["time_s", "revolutions", "theta_deg", "H_m"]
    assert res.theta_series["averaged"].tolist() == [False, True, True]
    x = res.to_xarray()
    assert x["sigma_zz_N_m"].attrs["units"] == "N m-1"
    assert x["phi"].sizes["z"] == len(res.profiles)
    assert x.attrs["theta_deg"] == pytest.approx(res.summary["theta_deg"])
    x.to_netcdf(tmp_path / "analysis.nc", engine="h5netcdf")
    back = xr.open_dataset(tmp_path / "analysis.nc", engine="h5netcdf")
    np.testing.assert_allclose(back["phi"].values, res.profiles["phi"].to_numpy())
    back.close()
    sweep = gather_sweep([res, {**res.summary, "eta": 0.5}])
    assert isinstance(sweep, pd.DataFrame) and len(sweep) == 2
    assert sweep["eta"].tolist() == [0.0, 0.5]
    assert sweep["omega_rpm"].iloc[0] == pytest.approx(60 / (2 * math.pi))


def test_bad_states_are_refused():
    ds = make_states(n_states=1, revolutions=(1,))
    with pytest.raises(InputError, match="missing"):
        analyze_states(ds.drop_vars("x_m"))
    with pytest.raises(InputError):
        analyze_states(ds, slice_width_r=0)
    with pytest.raises(InputError, match="rotation"):
        analyze_states(ds, rotation="sideways")


def test_figures_are_written(tmp_path):
    from drumpiv.figures.dem import write_run_figures, write_sweep_figures

    runs = []
    for eta, seed in [(0.0, 0), (0.5, 1)]:
        ds = make_states(theta_deg=25 + 5 * eta, n_states=3, revolutions=(0.5, 1, 2),
                         vx_of_z=_vx_profile, jitter=0.05, seed=seed,
                         stress_of_z=lambda z: (R_DRUM - z, R_DRUM - z, 0.4 * (R_DRUM - z)))
        ds.attrs["eta"] = eta
        runs.append(analyze_states(ds, fit_velocity=False))
    paths = write_run_figures(runs[0], tmp_path / "run") + write_sweep_figures(runs,
                                                                               tmp_path / "sw")
    assert len(paths) == 11
    for p in paths:
        assert p.exists() and p.stat().st_size > 5000


# --------------------------------------------------------------------------------------------
# end to end on a real (tiny) DEM run
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    from drumpiv.dem import solver

    out = tmp_path_factory.mktemp("dem_tiny")
    cfg = solver.DemConfig(eta=0.0, drum_radius_grains=15, revolutions=1.3, seed=2,
                           save_every_s=0.05, rotation="cw")
    info = solver.run_drum(cfg, out)
    ds = xr.open_dataset(info.states_path, engine="h5netcdf")
    yield ds
    ds.close()


def test_end_to_end_on_a_tiny_dem_run(tiny_run):
    ds = tiny_run
    res = analyze_states(ds, k=10.0)
    s, p = res.summary, res.profiles
    # steady rolling of frictional disks: a moderate angle, the sense read from the tilt
    assert 12.0 < s["theta_deg"] < 40.0
    no_attr = ds.copy()
    no_attr.attrs = {k: v for k, v in ds.attrs.items() if k != "rotation"}
    assert surface_series(no_attr)["rotation"].iloc[0] == "cw"
    assert s["n_states_averaged"] == int(np.sum(state_revolutions_of(ds) >= 1.0))
    # a 2D polydisperse disk bed
    assert 0.76 < s["phi_s"] < 0.88
    # momentum balance: the normal stress is the weight of the grains above (eq:Pressure2)
    assert s["sigma_zz_rms_rel"] < 0.15
    H = s["H_m"]
    mid = p[(p["z_m"] > 0.25 * H) & (p["z_m"] < 0.75 * H)]
    assert (mid["sigma_zz_N_m"] > 0).all() and (mid["sigma_xz_N_m"] > 0).all()
    # the bed is carried uphill by the drum below the flowing layer (a drum of 7 layers
    # slips by ~20 % at the wall), the top flows downhill
    low = p[p["z_m"] < 0.3 * H]
    assert (low["vx_m_s"] < 0).all()
    np.testing.assert_allclose(low["vx_m_s"], low["vx_drum_m_s"], rtol=0.35)
    assert p[p["z_m"] < H]["vx_m_s"].iloc[-1] > 0
    # a drum of 7 layers has a flowing layer of about two: the model does not explain it, and
    # the status must say so rather than "ok" (issue #21). R^2 recomputed here from the
    # profile's own columns (measured v_x against the fitted model's), not the fit's report.
    fitted = p[(p["z_m"] <= H) & np.isfinite(p["vx_m_s"]) & np.isfinite(p["vx_model_m_s"])]
    res = fitted["vx_m_s"] - fitted["vx_model_m_s"]
    dev = fitted["vx_m_s"] - fitted["vx_m_s"].mean()
    r2 = 1.0 - float((res**2).sum() / (dev**2).sum())
    assert r2 < 0.9, r2
    assert s["vx_fit_status"].startswith("poor: ") and "R^2" in s["vx_fit_status"]


def state_revolutions_of(ds):
    return np.abs(ds["drum_angle_rad"].values) / (2 * math.pi)


def test_kinetic_stress_of_known_fluctuations():
    # v_z = +-a at random: sum m v'^2 / V = rho_0 phi a^2 in the bulk (a hexagonal packing),
    # (less the square of the sampled mean, ~1/n), and no kinetic shear (v'_x = 0)
    a = 0.05
    ds = make_states(theta_deg=25, n_states=4, revolutions=(1, 1.2, 1.4, 1.6), vz_amplitude=a,
                     vx_of_z=_vx_profile)
    res = analyze_states(ds, fit_velocity=False)
    b = bulk(res.profiles, res.summary["H_m"], 3 * R_GRAIN)
    rho0 = ds.attrs["density_kg_m2"]
    np.testing.assert_allclose(b["sigma_kin_zz_N_m"], rho0 * HEX_PHI * a * a, rtol=0.05)
    assert np.max(np.abs(b["sigma_kin_xz_N_m"])) < 0.1 * rho0 * a * a


def test_z_s_found_from_a_packing_that_dilates_above_it():
    # rows of touching-height 2r; in-row spacing 2r (phi = pi/4) below z_s, then growing so
    # that phi falls linearly to phi_c at z_c, as Fig. fig_3; the rows lie parallel to the
    # surface, so each row's mean Voronoi cell is its spacing times 2r
    r, R, theta = R_GRAIN, R_DRUM, math.radians(24)
    H, zs, zc, phc = R, 0.45 * R, 0.85 * R, 0.55
    xs_all, z_all = [], []
    for zk in np.arange(r, H - r + 1e-12, 2 * r):
        frac = np.clip((zk - zs) / (zc - zs), 0.0, 1.0)
        phi_k = SQUARE_PHI + (phc - SQUARE_PHI) * frac
        spacing = math.pi * r * r / (phi_k * 2 * r)
        x = np.arange(-R, R, spacing) + 0.37 * spacing
        xs_all.append(x)
        z_all.append(np.full_like(x, zk))
    xs, z = np.concatenate(xs_all), np.concatenate(z_all)
    X, Y = drum_coordinates(xs, z, theta, "ccw", R)
    keep = np.hypot(X, Y) <= R - r
    ds = make_states(n_states=1, revolutions=(1.0,))
    n = int(keep.sum())
    data = {k: (("time", "grain"), np.zeros((2, n))) for k in
            ("x_m", "y_m", "angle_rad", "vx_m_s", "vy_m_s", "M_xx", "M_xy", "M_yx", "M_yy")}
    data["x_m"][1][:] = X[keep]
    data["y_m"][1][:] = Y[keep]
    st = xr.Dataset(data, coords={"time_s": ("time", [2 * math.pi, 2.5 * math.pi]),
                                  "drum_angle_rad": ("time", [2 * math.pi, 2.5 * math.pi])})
    st["x_m"][0], st["y_m"][0] = X[keep], Y[keep]
    for k in ("radius_m", "r0_m"):
        st[k] = ("grain", np.full(n, r))
    st["mass_kg"] = ("grain", np.full(n, ds.attrs["density_kg_m2"] * math.pi * r * r))
    st.attrs.update(ds.attrs, rotation="ccw")
    res = analyze_states(st, fit_velocity=False)
    s = res.summary
    assert abs(s["theta_deg"] - 24) < 0.3
    assert abs(s["z_s_m"] - zs) < 3 * r  # two layers of 1.5 r
    assert abs(s["phi_s"] - SQUARE_PHI) < 0.02
    assert SQUARE_PHI > s["phi_bar"] > phc


def _model_profile(z_s_over_H=0.45, lambda_over_H=0.3, k=10.0, xi=2.0, noise=0.0, seed=0):
    """A DEM-like profile drawn from the model itself (eq:shear_rate) with a three-zone phi."""
    from drumpiv.model import equations as model

    R, d, omega, theta = 0.3, 0.004, 2 * math.pi * 10 / 60, math.radians(25.0)
    H = R
    z = np.linspace(0.02 * H, 0.98 * H, 60)
    z_s, lam = z_s_over_H * H, lambda_over_H * H
    v = model.velocity_profile(z, theta_rad=theta, H_m=H, R_m=R, d_m=d, omega_rad_s=omega,
                               k=k, xi=xi, z_s_m=z_s, lambda_m=lam)
    v = v + noise * np.max(np.abs(v)) * np.random.default_rng(seed).normal(size=z.size)
    phi = np.where(z < z_s, 0.845, 0.845 - 0.1 * (z - z_s) / H)
    prof = pd.DataFrame({"z_m": z, "vx_m_s": v, "phi": phi})
    return prof, dict(theta_rad=theta, H_m=H, R_m=R, d_m=d, omega_rad_s=omega)


def test_the_dem_fit_says_ok_only_when_it_explains_the_profile():
    """issue #21: a z_s put near the surface (as the 150 r drum's phi fit did) cannot explain
    the profile; the status must say so and why, not "ok"."""
    from drumpiv.dem.analysis import fit_velocity_dem_mode

    prof, geo = _model_profile(noise=0.005)
    good, _ = fit_velocity_dem_mode(prof, z_s_m=0.45 * geo["H_m"], k=10.0, **geo)
    assert good["vx_fit_status"] == "ok", good["vx_fit_status"]
    assert good["vx_fit_lambda_over_H"] == pytest.approx(0.3, rel=0.1)
    bad, _ = fit_velocity_dem_mode(prof, z_s_m=0.956 * geo["H_m"], k=10.0, **geo)
    assert bad["vx_fit_status"].startswith("poor: "), bad["vx_fit_status"]
    assert "R^2" in bad["vx_fit_status"] or "RMSE" in bad["vx_fit_status"]


def test_fit_quality_problems_names_each_failed_test():
    from drumpiv.dem.analysis import fit_quality_problems

    assert fit_quality_problems(r2=0.999, rmse_m_s=0.01, vmax_m_s=1.0, at_bound=[]) == []
    got = fit_quality_problems(r2=0.36, rmse_m_s=0.2, vmax_m_s=1.0, at_bound=["xi"])
    assert len(got) == 3 and "0.36" in got[0] and "20.0 %" in got[1] and "xi" in got[2]
    assert fit_quality_problems(r2=float("nan"), rmse_m_s=0.0, vmax_m_s=1.0,
                                at_bound=[]) == ["R^2 undefined"]
