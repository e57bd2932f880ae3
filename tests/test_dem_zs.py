"""z_s from phi(z) by the paper's three zones, and the DEM-mode velocity fit (issue 21).

Truth is drawn apart from the code under test: the phi(z) profiles are written out here
(flat phi_s, a linear decline z_s..z_c, a steep divergence to ~0 at H, the wall's layers,
few grains in the top layers), and the velocity profiles are integrated here from the paper's
eq:shear_rate by a trapezoid rule on a fine grid, not by drumpiv.model.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from drumpiv.dem.analysis import fit_phi_piecewise, fit_velocity_dem_mode
from drumpiv.model import fit as F

R_GRAIN = 1e-3
H = 150 * R_GRAIN  # the paper's drum: 150 r, half filled (H = R)
DZ = 1.5 * R_GRAIN  # the paper's layers
Z = (np.arange(int(H / DZ)) + 0.5) * DZ  # layer centres up to H
N_BULK = 5700.0  # grains per layer averaged (as a 60 r run's profiles.csv)


def draw_phi(zs_H, zc_H, *, top="linear", noise=0.003, seed=0, phi_s=0.845, phi_c=0.80,
             wall=True):
    """A three-zone phi(z) per layer of the 150 r drum, with its grain counts."""
    rng = np.random.default_rng(seed)
    u = Z / H
    phi = np.where(u < zs_H, phi_s, phi_s + (phi_c - phi_s) * (u - zs_H) / (zc_H - zs_H))
    t = np.clip((u - zc_H) / (1.0 - zc_H), 0.0, 1.0)
    shape = {"linear": t, "sqrt": np.sqrt(t), "shoulder": 0.3 * t + 0.7 * t**3}[top]
    phi = np.where(u > zc_H, phi_c - (phi_c - 0.02) * shape, phi)  # the divergence
    n = np.where(u > zc_H, np.maximum(5.0, N_BULK * phi / phi_c), N_BULK)
    if wall:  # the wall orders the first layers: phi lower there (paper, Fig. packing_fraction)
        phi = phi - 0.06 * np.exp(-Z / (2 * R_GRAIN))
    phi = phi + noise * np.sqrt(N_BULK / n) * rng.standard_normal(Z.size)
    return phi, n


# ------------------------------------------------------------------------------------------
# z_s and z_c
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("top", ["linear", "sqrt", "shoulder"])
def test_three_zone_fit_recovers_the_break_points(top):
    """z_s/H in 0.3-0.7, z_c/H in 0.8-0.92, the wall's layers in the range: within 0.03 H."""
    errs = []
    for zs in (0.3, 0.45, 0.6, 0.7):
        for zc in (0.8, 0.86, 0.92):
            phi, n = draw_phi(zs, zc, top=top, seed=int(100 * zs + 10 * zc))
            pk = F.fit_packing_fraction(Z, phi, z_max_m=H, weights=n)
            errs.append((pk.z_s_m / H - zs, pk.z_c_m / H - zc))
            assert abs(pk.phi_s - 0.845) < 0.004
    errs = np.abs(np.array(errs))
    assert errs[:, 0].max() <= 0.03, errs[:, 0]
    assert errs[:, 1].max() <= 0.03, errs[:, 1]


def test_noisier_profiles_are_recovered_as_well_as_their_noise_allows():
    """At 0.005 per layer a gentle decline pins z_s to ~0.017 H (1 sd, also for a hinge fit told
    the true range): the fit is unbiased and its errors are of that size."""
    got = []
    for seed in range(8):
        phi, n = draw_phi(0.45, 0.9, top="sqrt", noise=0.005, seed=seed)
        pk = F.fit_packing_fraction(Z, phi, z_max_m=H, weights=n)
        got.append((pk.z_s_m / H, pk.z_c_m / H))
    got = np.array(got)
    assert abs(np.mean(got[:, 0]) - 0.45) < 0.025  # measured: +0.02 (a gentle kink, noisy top)
    assert np.max(np.abs(got[:, 0] - 0.45)) < 0.05
    assert np.max(np.abs(got[:, 1] - 0.9)) < 0.03


def test_a_profile_with_the_divergence_does_not_put_z_s_at_the_top():
    """issue 21: flat 0.845 to 0.45 H, linear to 0.80 at 0.9 H, then the drop to ~0 at H; the
    old fit put z_s at 0.956 H. Through the DEM analysis' own entry point, as analyze_states
    calls it (the wall's layers cut, weighted by the grain counts)."""
    phi, n = draw_phi(0.45, 0.9, top="shoulder", noise=0.005, seed=21)
    f = fit_phi_piecewise(Z, phi, z_min_m=5.3 * R_GRAIN, z_max_m=H, weights=n)
    assert abs(f["z_s_m"] / H - 0.45) <= 0.03, f["z_s_m"] / H
    assert abs(f["z_c_m"] / H - 0.9) <= 0.03, f["z_c_m"] / H
    assert f["packing"].n_top_excluded >= 1  # the divergence is not taken for a line
    assert 0.80 < f["phi_bar"] < 0.845


# ------------------------------------------------------------------------------------------
# DEM-mode velocity fit
# ------------------------------------------------------------------------------------------

GEO = dict(theta_rad=math.radians(25.0), H_m=H, R_m=H, d_m=2 * R_GRAIN,
           omega_rad_s=2 * math.pi * 10 / 60)


def integrate_profile(z_out, *, k, xi, z_s, lam, theta_rad, H_m, R_m, d_m, omega_rad_s,
                      g=9.81):
    """v_x(z) = -Omega R + int_0^z (A + Omega), A of eq:shear_rate (downhill positive), by the
    trapezoid rule on 40001 points."""
    zf = np.linspace(0.0, H_m, 40001)
    A = (1.0 / (2 * k * d_m) * np.sqrt(g * (H_m**2 - zf**2) / (2 * H_m) * math.sin(theta_rad))
         * (1.0 + np.tanh(xi * (zf - z_s) / lam - xi)))
    dv = A + omega_rad_s
    v = -omega_rad_s * R_m + np.concatenate([[0.0], np.cumsum(0.5 * (dv[1:] + dv[:-1])
                                                               * np.diff(zf))])
    return np.interp(z_out, zf, v)


def dem_profile(zs_H=0.45, zc_H=0.9, lam_H=0.3, k=10.0, xi=2.0, noise=0.005, seed=0, **geo):
    import pandas as pd

    g = {**GEO, **geo}
    phi, n = draw_phi(zs_H, zc_H, top="sqrt", noise=0.002, seed=seed)
    v = integrate_profile(Z, k=k, xi=xi, z_s=zs_H * H, lam=lam_H * H, **g)
    v = v + noise * np.max(np.abs(v)) * np.random.default_rng(seed + 1).standard_normal(Z.size)
    return pd.DataFrame({"z_m": Z, "vx_m_s": v, "phi": phi, "n": n}), g


def test_dem_mode_recovers_xi_and_lambda_with_z_s_from_phi():
    prof, geo = dem_profile()
    f = fit_phi_piecewise(prof["z_m"], prof["phi"], z_min_m=5.3 * R_GRAIN, z_max_m=H,
                          weights=prof["n"])
    assert abs(f["z_s_m"] / H - 0.45) < 0.03
    out, cols = fit_velocity_dem_mode(prof, z_s_m=f["z_s_m"], k=10.0, packing=f["packing"],
                                      **geo)
    assert out["vx_fit_status"] == "ok", out["vx_fit_status"]
    # lambda absorbs the error of z_s (z_0 = z_s + lambda is what the velocity pins)
    assert out["vx_fit_z0_over_H"] == pytest.approx(0.75, abs=0.03)
    assert out["vx_fit_lambda_over_H"] == pytest.approx(0.3, abs=0.04)
    assert out["vx_fit_xi"] == pytest.approx(2.0, rel=0.2)
    fixed, _ = fit_velocity_dem_mode(prof, z_s_m=f["z_s_m"], k=10.0, xi=2.0,
                                     packing=f["packing"], **geo)
    assert fixed["vx_fit_xi"] == 2.0 and fixed["vx_fit_status"] == "ok"


def test_a_model_line_that_leaves_the_data_is_flagged():
    """A bump of 20 % of max|v| over five layers of the flowing layer: R^2 stays high, the
    status must still say where the model leaves the data."""
    prof, geo = dem_profile(noise=0.002)
    v = prof["vx_m_s"].to_numpy()
    bump = (Z > 0.7 * H) & (Z < 0.75 * H)
    prof["vx_m_s"] = v + 0.2 * np.max(np.abs(v)) * bump
    out, _ = fit_velocity_dem_mode(prof, z_s_m=0.45 * H, k=10.0, **geo)
    assert out["vx_fit_status"].startswith("poor: "), out["vx_fit_status"]
    assert "leaves the data" in out["vx_fit_status"]
    # and a z_s at the top (the old phi fit's 0.956 H) does not explain the profile either
    prof, geo = dem_profile()
    bad, _ = fit_velocity_dem_mode(prof, z_s_m=0.956 * H, k=10.0, **geo)
    assert bad["vx_fit_status"].startswith("poor: "), bad["vx_fit_status"]


CASES = [dict(zs_H=0.35, lam_H=0.25, omega_rad_s=0.6, theta_rad=math.radians(22)),
         dict(zs_H=0.5, lam_H=0.3, omega_rad_s=1.05, theta_rad=math.radians(26)),
         dict(zs_H=0.6, lam_H=0.2, omega_rad_s=0.8, theta_rad=math.radians(30))]
K_GRID = np.geomspace(2.0, 50.0, 9)


def three_runs():
    """Three runs (z_s, lambda, Omega, theta differ), k = 10 and xi = 2 drawn, each with the
    wall's layers and a divergence in phi(z)."""
    runs = []
    for i, c in enumerate(CASES):
        prof, geo = dem_profile(zs_H=c["zs_H"], lam_H=c["lam_H"], seed=10 + i, noise=0.003,
                                omega_rad_s=c["omega_rad_s"], theta_rad=c["theta_rad"])
        runs.append(F.DemRunData(z_m=prof["z_m"].to_numpy(), vx_m_s=prof["vx_m_s"].to_numpy(),
                                 phi=prof["phi"].to_numpy(), z_s_m=c["zs_H"] * H,
                                 label=f"run{i}", **geo))
    return runs


@pytest.mark.parametrize("xi", [None, 2.0])
def test_one_k_over_several_runs(xi):
    """One k found with the default weights, its interval holds the truth, each run's xi,
    lambda and z0 recovered.

    The fluidity residuals (eq:Fphi against eq:orig_f) are taken on z_s <= z <= z_c only,
    scaled by the noise of phi carried through eq:Fphi. Measured (this draw): k = 10.00
    [9.90, 10.10] (xi fitted), 9.99 [9.91, 10.08] (xi = 2). On every layer (wall, divergence,
    flat bed) at a fixed scale 0.02 it was 8.55 [8.11, 9.02] and 9.05 [8.65, 9.47]; on the
    liquid zone at the fixed scale 9.56 [9.31, 9.80] and 9.80 [9.58, 10.00]."""
    runs = three_runs()
    gk = F.fit_global_k_dem(runs, xi=xi, k_grid=K_GRID)
    assert gk.k == pytest.approx(10.0, rel=0.02), gk.k
    assert gk.k_ci[0] <= 10.0 <= gk.k_ci[1], gk.k_ci
    assert gk.k_ci[1] / gk.k_ci[0] < 1.1 and gk.well_constrained
    for c, f in zip(CASES, gk.fits, strict=True):
        assert f.lambda_over_H == pytest.approx(c["lam_H"], rel=0.05)
        assert f.z0_over_H == pytest.approx(c["zs_H"] + c["lam_H"], abs=0.01)
        assert f.xi == pytest.approx(2.0, abs=0.1)
        assert f.fluidity_zone == "liquid"
        # the layers between the packing fit's z_s and z_c, not the wall's nor the top's
        pk = f.packing
        assert 0 < f.n_fluidity < len(Z) - pk.n_wall_excluded - pk.n_top_excluded
    assert gk.to_dict()["runs"][0]["label"] == "run0"
    # the velocity residuals alone say the same k
    vel = F.fit_global_k_dem(runs, xi=xi, k_grid=K_GRID, fluidity_sigma=1000.0)
    assert vel.k == pytest.approx(10.0, rel=0.01), vel.k
    assert vel.k_ci[0] <= 10.0 <= vel.k_ci[1], vel.k_ci


def test_fluidity_on_every_layer_biases_k():
    """The old default (fluidity residuals on every layer, fixed scale) kept as an option: it
    misses k = 10 by ~15 % with xi fitted, its interval excluding the truth."""
    gk = F.fit_global_k_dem(three_runs(), k_grid=K_GRID, fluidity_zone="all", phi_noise=False)
    assert 8.0 < gk.k < 9.2 and gk.k_ci[1] < 10.0, (gk.k, gk.k_ci)


def test_fluidity_layers_are_the_packing_fits_zones():
    phi, n = draw_phi(0.45, 0.9, top="shoulder", noise=0.002, seed=3)
    pk = F.fit_packing_fraction(Z, phi, z_max_m=H, weights=n)
    liq = F.fluidity_layers(Z, pk)
    assert np.all((Z[liq] >= pk.z_s_m - 1e-9) & (Z[liq] <= pk.z_c_m + 1e-9))
    assert liq.sum() == np.sum((Z >= pk.z_s_m - 1e-9) & (Z <= pk.z_c_m + 1e-9))
    mod = F.fluidity_layers(Z, pk, "modelled")
    assert mod.sum() == len(Z) - pk.n_wall_excluded - pk.n_top_excluded
    assert F.fluidity_layers(Z, pk, "all").all()
    with pytest.raises(F.InputError):
        F.fluidity_layers(Z, pk, "bed")


def test_fit_sweep_k_table_from_summaries_and_profiles():
    """The sweep path (summary.json + profiles.csv of each run, as bench/paper_reproduction.py
    reads them): one k = 10 at xi = 2 with its interval, xi ~ 2 when fitted, lambda/H and z0/H
    per run, z_s from the run's own phi(z)."""
    from drumpiv.dem.analysis import fit_sweep_k

    items = []
    for i, c in enumerate(CASES):
        prof, geo = dem_profile(zs_H=c["zs_H"], lam_H=c["lam_H"], seed=10 + i, noise=0.003,
                                omega_rad_s=c["omega_rad_s"], theta_rad=c["theta_rad"])
        summ = {"H_m": geo["H_m"], "R_m": geo["R_m"], "d_m": geo["d_m"],
                "omega_rad_s": geo["omega_rad_s"], "theta_deg": math.degrees(geo["theta_rad"]),
                "r_mean_m": R_GRAIN, "slice_width_r": 40.0}
        items.append((f"run{i}", summ, prof))
    tab, fits = fit_sweep_k(items, k_grid=K_GRID)
    assert list(tab["run"]) == ["run0", "run1", "run2"]
    assert tab["k"].iloc[0] == pytest.approx(10.0, rel=0.03)
    assert tab["k_lo"].iloc[0] <= 10.0 <= tab["k_hi"].iloc[0]
    assert tab["k_xi_free"].iloc[0] == pytest.approx(10.0, rel=0.03)
    assert np.allclose(tab["xi"], 2.0, atol=0.15)
    for c, (_, row) in zip(CASES, tab.iterrows(), strict=True):
        assert row["z_s_over_H"] == pytest.approx(c["zs_H"], abs=0.03)
        # z0 is what the velocity pins; lambda absorbs the error of z_s
        assert row["z0_over_H"] == pytest.approx(c["zs_H"] + c["lam_H"], abs=0.02)
        assert row["lambda_over_H"] == pytest.approx(c["lam_H"], abs=0.04)
    assert fits["xi_fixed"].xi_fixed == 2.0 and fits["xi_free"].xi_fixed is None


def test_a_simulated_sweep_writes_one_k_for_its_runs(tmp_path):
    """simulate --shape-sweep's folder gets k_fit.csv / k_fit.json from its runs' files (the
    runs drawn here, k = 10): the paper's one k, where a sweep user looks for it."""
    import json

    import pandas as pd

    from drumpiv.campaign.simulate import _write_sweep_k

    names = []
    for i, c in enumerate(CASES):
        prof, geo = dem_profile(zs_H=c["zs_H"], lam_H=c["lam_H"], seed=10 + i, noise=0.003,
                                omega_rad_s=c["omega_rad_s"], theta_rad=c["theta_rad"])
        summ = {"H_m": geo["H_m"], "R_m": geo["R_m"], "d_m": geo["d_m"],
                "omega_rad_s": geo["omega_rad_s"], "theta_deg": math.degrees(geo["theta_rad"]),
                "r_mean_m": R_GRAIN, "slice_width_r": 40.0}
        folder = tmp_path / f"run{i}"
        folder.mkdir()
        (folder / "summary.json").write_text(json.dumps(summ))
        prof.to_csv(folder / "profiles.csv", index=False)
        names.append(folder.name)
    _write_sweep_k(tmp_path, names)
    rec = json.loads((tmp_path / "k_fit.json").read_text())
    assert "error" not in rec, rec
    assert rec["k_ci"][0] <= 10.0 <= rec["k_ci"][1] and rec["xi_fixed"] == 2.0
    tab = pd.read_csv(tmp_path / "k_fit.csv")
    assert list(tab["run"]) == names
