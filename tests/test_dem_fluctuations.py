"""The slice fluctuation truth (drumpiv/dem/fluctuations.py) on states drawn with a known std."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from drumpiv.dem.fluctuations import SliceFluctuations
from drumpiv.errors import InputError

R = 0.1  # drum radius, m
r = 0.002  # grain radius, m
D = 2 * r
HALF_W = 3 * D  # Sigma 6 d wide
DT = 1 / 60


def _acc():
    return SliceFluctuations(R, HALF_W, "cw", np.arange(0, 20 * D + 1e-12, 0.1 * D),
                             np.arange(0, 20 * D + 1e-12, 0.5 * D))


def _grains(rng, n=600):
    """Centres drawn uniformly over Sigma widened by a radius, z in [0, 20 d] (theta = 0, cw:
    e_x = X, z = Y + R), drawn again for every pair: the samples are independent."""
    xs = rng.uniform(-HALF_W - r, HALF_W + r, n)
    z = rng.uniform(0, 20 * D, n)
    return xs, z - R


def _add(acc, xs, y, u, v_inst=None):
    vx = None if v_inst is None else v_inst
    acc.add_pair(xs, y, xs + u * DT, y, r, 0.0, DT, vx, None if vx is None else 0 * vx)


def _middle(df):
    z = df["z_m"].to_numpy()
    return df[(z > 3 * D) & (z < 17 * D)]  # away from the ends, where rows lack neighbours


def test_per_grain_noise_is_the_texture_std_and_averages_out_of_the_window():
    rng = np.random.default_rng(1)
    acc = _acc()
    sigma = 0.02
    for _ in range(300):
        xs, y = _grains(rng)
        u = 0.1 + rng.normal(0, sigma, xs.size)
        _add(acc, xs, y, u, v_inst=u + rng.normal(0, sigma, xs.size))
    rows = _middle(acc.rows())
    np.testing.assert_allclose(rows["std_texture_m_s"], sigma, rtol=0.08)
    np.testing.assert_allclose(rows["mean_m_s"], 0.1, atol=0.003)
    # no mean gradient: what is left is the sampling noise of <u>(z_c) per 0.1 d centre row
    assert rows["std_shear_m_s"].max() < 0.1 * sigma
    # the window holds ~12 grains per 0.1 d row: its mean varies ~sigma / sqrt(n_eff)
    assert (rows["std_window_m_s"] < 0.5 * sigma).all()
    np.testing.assert_allclose(rows["std_texture_m_s"] ** 2,
                               rows["std_window_m_s"] ** 2 + rows["std_within_m_s"] ** 2,
                               rtol=1e-9)
    bins = _middle(acc.bins())
    np.testing.assert_allclose(bins["grain_std_disp_m_s"], sigma, rtol=0.1)
    np.testing.assert_allclose(bins["grain_std_inst_m_s"], sigma * math.sqrt(2), rtol=0.1)
    np.testing.assert_allclose(bins["std_texture_m_s"], sigma, rtol=0.06)


def test_a_common_shift_per_pair_is_the_window_std():
    rng = np.random.default_rng(2)
    acc = _acc()
    s_common, s_grain = 0.03, 0.005
    for _ in range(400):
        xs, y = _grains(rng)
        u = rng.normal(0, s_common) + rng.normal(0, s_grain, xs.size)
        _add(acc, xs, y, u)
    bins = _middle(acc.bins())
    # every row and bin sees the same draws: the temporal std of the window mean is the
    # common std (within the sampling of 400 draws), the spread within a pair the grains'
    np.testing.assert_allclose(bins["std_window_m_s"], s_common, rtol=0.12)
    np.testing.assert_allclose(bins["window_std_centres_m_s"], s_common, rtol=0.12)
    np.testing.assert_allclose(bins["std_within_m_s"], s_grain, rtol=0.15)
    total = math.hypot(s_common, s_grain)
    np.testing.assert_allclose(bins["std_texture_m_s"], total, rtol=0.12)


def test_a_mean_shear_spreads_the_texture_by_the_disk_size():
    # u = gamma z_c, no fluctuation: a row's texture comes from centres up to r away, with
    # the chord as weight, whose variance about the row is r^2 / 4: std = gamma r / 2
    rng = np.random.default_rng(3)
    acc = _acc()
    gamma = 20.0  # 1/s
    for _ in range(200):
        xs, y = _grains(rng)
        _add(acc, xs, y, gamma * (y + R))
    rows = _middle(acc.rows())
    np.testing.assert_allclose(rows["std_texture_m_s"], gamma * r / 2, rtol=0.08)
    np.testing.assert_allclose(rows["std_shear_m_s"], gamma * r / 2, rtol=0.08)
    assert rows["std_window_m_s"].max() < 0.25 * gamma * r / 2  # the same in every pair


def test_theta_and_rotation_turn_the_frame():
    # the same grains seen in a tilted ccw frame: moving along that frame's e_x, u is the
    # speed along it and z the height from the wall on Sigma
    from drumpiv.camera.drum_frame import drum_coordinates, surface_basis

    rng = np.random.default_rng(4)
    th = math.radians(25)
    acc = SliceFluctuations(R, HALF_W, "ccw", np.arange(0, 20 * D + 1e-12, 0.1 * D),
                            np.arange(0, 20 * D + 1e-12, 0.5 * D))
    e_x, _ = surface_basis(th, "ccw")
    for _ in range(100):
        xs = rng.uniform(-HALF_W - r, HALF_W + r, 600)
        z = rng.uniform(0, 20 * D, 600)
        X, Y = drum_coordinates(xs, z, th, "ccw", R)
        u = 0.2 + rng.normal(0, 0.01, 600)
        acc.add_pair(X, Y, X + e_x[0] * u * DT, Y + e_x[1] * u * DT, r, th, DT)
    rows = _middle(acc.rows())
    np.testing.assert_allclose(rows["mean_m_s"], 0.2, atol=0.002)
    np.testing.assert_allclose(rows["std_texture_m_s"], 0.01, rtol=0.1)


def test_refuses_bad_input():
    with pytest.raises(InputError):
        SliceFluctuations(R, HALF_W, "up", [0, 1], [0, 1])
    with pytest.raises(InputError):
        SliceFluctuations(R, HALF_W, "cw", [0, 0], [0, 1])
    with pytest.raises(InputError):
        _acc().rows()
    with pytest.raises(InputError):
        _acc().add_pair([0.0], [0.0], [0.0], [0.0], r, 0.0, 0.0)


# --------------------------------------------------------------------------------------------
# The whole chain (bench/ensemble_vs_dem.py) on a smaller drum: DEM, film, analyze both modes

_BENCH = Path(__file__).resolve().parents[1] / "bench" / "ensemble_vs_dem.py"


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    spec = importlib.util.spec_from_file_location("ensemble_vs_dem", _BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    work = tmp_path_factory.mktemp("ens-dem")
    out = work / "result.json"
    # R = 40 r at 15 rpm flows steadily (tests/_accuracy.py); d = 10.6 px as the bench, so the
    # surface moves < 1.2 d per frame (the ensemble's first-pass search)
    assert mod.main(["--workdir", str(work), "--out", str(out), "--drum-radius-grains", "40",
                     "--omega-rpm", "15", "--simulate-s", "4", "--film-start-s", "2",
                     "--size", "480"]) == 0
    rec = json.loads(out.read_text())
    import pandas as pd

    return rec, pd.DataFrame(rec["bins"])


@pytest.mark.slow
def test_pair_std_is_the_window_mean_std_of_the_dem(chain):
    rec, t = chain
    sel = (t["z_over_H"] > 0.1) & (t["z_over_H"] < 0.9)
    ratio = (t["pairs_std_m_s"] / t["window_std_m_s"])[sel].dropna()
    # measured: median 1.01 here, 1.02 on the 60 r bench
    assert 0.8 <= ratio.median() <= 1.25, ratio.describe()


@pytest.mark.slow
def test_wide_check_follows_the_texture_std_in_the_flowing_layer(chain):
    rec, t = chain
    sel = (t["zone"] != "bed") & (t["z_over_H"] > 0.45) & (t["z_over_H"] < 0.95)
    ratio = t["ratio_wide_texture"][sel].dropna()
    # measured: median 1.19 here; 1.15 on the 60 r bench where the standard RMS is capped
    assert 0.8 <= ratio.median() <= 1.5, ratio.describe()


@pytest.mark.slow
def test_ensemble_rms_has_no_ceiling(chain):
    """The RMS fit's bound follows the fluctuations (final_pass_plan): in the flowing layer
    the ensemble RMS reads what the wide check (+-10 px, 6 factors) reads, above the old
    1 px-per-frame bound where the truth is, and a bin at the fit's bound is NaN."""
    rec, t = chain
    px = rec["summary"]["px_per_frame_m_s"]
    sel = (t["zone"] != "bed") & (t["z_over_H"] > 0.45) & (t["z_over_H"] < 0.95)
    ratio = (t["ens_rms_m_s"] / t["ens_wide_rms_m_s"])[sel].dropna()
    assert 0.85 <= ratio.median() <= 1.15, ratio.describe()
    fast = sel & (t["texture_std_m_s"] > 1.2 * px)
    assert fast.sum() >= 3
    assert (t["ens_rms_m_s"][fast].dropna() > px).mean() >= 0.8
    assert (t["censored"].astype(bool) <= t["ens_rms_m_s"].isna()).all()


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=(
    "no longer the 1 px ceiling (0.70 of the truth with it): with the planned search the "
    "ensemble RMS reads 1.27 of the DEM's texture std here (median over 0.45-0.95 H; the "
    "wide check 1.19), 1.21 on the 60 r bench: the ~0.3 px noise floor in quadrature and the "
    "texture-vs-per-grain question of docs/ensemble.md keep it above the 1.25 bar"))
def test_ensemble_rms_follows_the_texture_std_in_the_flowing_layer(chain):
    rec, t = chain
    sel = (t["zone"] != "bed") & (t["z_over_H"] > 0.45) & (t["z_over_H"] < 0.95)
    ratio = t["ratio_texture"][sel].dropna()
    assert 0.8 <= ratio.median() <= 1.25, ratio.describe()
