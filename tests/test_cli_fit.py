"""`drumpiv fit` end to end on CSV profiles made by the model."""

import json
import math

import numpy as np
import pandas as pd
import pytest

from drumpiv.cli import main
from drumpiv.model import equations as m

THETA_DEG, H, R, D, RPM = 31.0, 0.1, 0.14, 0.003, 4.0
ZS, LAM, K = 0.06, 0.018, 1.0


def _args(csv, out, *extra):
    return ["fit", str(csv), "--theta-deg", str(THETA_DEG), "--height-m", str(H),
            "--drum-radius-m", str(R), "--grain-diameter", str(D), "--omega-rpm", str(RPM),
            "--out", str(out), *extra]


def _write_profile(path, noise=0.003, seed=0, k=K, sem=True, n_empty=0):
    z = np.linspace(0.002, 0.098, 49)
    v = m.velocity_profile(z, theta_rad=math.radians(THETA_DEG), H_m=H, R_m=R, d_m=D,
                           omega_rad_s=RPM * 2 * math.pi / 60, k=k, xi=2.0, z_s_m=ZS,
                           lambda_m=LAM)
    s = noise * np.max(np.abs(v))
    v = v + s * np.random.default_rng(seed).standard_normal(z.size)
    df = pd.DataFrame({"z_m": z, "vx_m_s": v, "vx_std_m_s": s * 5, "n": 25})
    if sem:
        df["vx_sem_m_s"] = s
    if n_empty:
        df.loc[df.index[-n_empty:], ["vx_m_s", "vx_std_m_s", "vx_sem_m_s", "n"]] = [
            np.nan, np.nan, np.nan, 0]
    df.to_csv(path, index=False)
    return path


def test_fit_recovers_a_known_profile(tmp_path, capsys):
    csv = _write_profile(tmp_path / "profile.csv")
    out = tmp_path / "fit"
    assert main(_args(csv, out)) == 0
    d = json.loads((out / "fit.json").read_text())
    assert d["z_s_m"] == pytest.approx(ZS, rel=0.02)
    assert d["lambda_m"] == pytest.approx(LAM, rel=0.03)
    assert d["z0_over_H"] == pytest.approx((ZS + LAM) / H, rel=0.01)
    assert d["omega_rad_s"] == pytest.approx(RPM * 2 * math.pi / 60)
    assert d["theta_deg"] == pytest.approx(THETA_DEG)
    for key in ["H_m", "R_m", "d_m", "rotation", "k", "xi", "z0_m", "l_m", "lambda_over_H",
                "rmse_m_s", "regime"]:
        assert key in d
    assert d["weighted"] is True
    printed = capsys.readouterr().out
    assert "lambda" in printed and "RMSE" in printed


def test_fit_with_compare_and_empty_bins(tmp_path, capsys):
    csv = _write_profile(tmp_path / "profile.csv", n_empty=3)
    out = tmp_path / "fit"
    assert main(_args(csv, out, "--compare", "--k", "1.0")) == 0
    d = json.loads((out / "fit.json").read_text())
    assert d["n_points"] == 46
    assert d["model_comparison"][0]["model"].startswith("fluidity")
    assert "empty bin" in capsys.readouterr().err


def test_fit_k_on_one_profile_warns(tmp_path, capsys):
    csv = _write_profile(tmp_path / "profile.csv", k=1.5, noise=0.002)
    out = tmp_path / "fit"
    assert main(_args(csv, out, "--fit-k")) == 0
    d = json.loads((out / "fit.json").read_text())
    assert d["k"] == pytest.approx(1.5, rel=0.1)
    lo, hi = d["k_fit"]["k_ci"]
    assert lo < 1.5 < hi
    assert "pins k poorly" in capsys.readouterr().err


def test_k_and_fit_k_together_is_a_usage_error(tmp_path):
    csv = _write_profile(tmp_path / "profile.csv")
    out = tmp_path / "fit"
    assert main(_args(csv, out, "--k", "1", "--fit-k")) == 2
    assert not out.exists()


@pytest.mark.parametrize("bad", ["missing_column", "nan", "not_csv", "missing_file", "solid"])
def test_bad_csv_exits_1_and_writes_nothing(tmp_path, capsys, bad):
    csv = tmp_path / "profile.csv"
    if bad == "missing_column":
        pd.DataFrame({"z_m": [0.0, 0.01], "v": [1.0, 2.0]}).to_csv(csv, index=False)
    elif bad == "nan":
        _write_profile(csv, sem=False)
        df = pd.read_csv(csv).drop(columns="n")
        df.loc[3, "vx_m_s"] = np.nan
        df.to_csv(csv, index=False)
    elif bad == "not_csv":
        csv.write_bytes(b"\x00\x01\x02 not a table \xff")
    elif bad == "solid":
        z = np.linspace(0.001, 0.099, 30)
        vd = m.drum_velocity(z, RPM * 2 * math.pi / 60, R)
        pd.DataFrame({"z_m": z, "vx_m_s": vd}).to_csv(csv, index=False)
    else:
        csv = tmp_path / "nope.csv"
    out = tmp_path / "fit"
    assert main(_args(csv, out)) == 1
    assert not out.exists()
    assert list(tmp_path.rglob("*.part")) == [] and list(tmp_path.rglob(".fit.json*")) == []
    err = capsys.readouterr().err
    assert "error" in err and "Traceback" not in err


def test_out_is_a_folder_with_fit_json_and_the_figure(tmp_path):
    csv = _write_profile(tmp_path / "profile.csv")
    out = tmp_path / "res"
    assert main(_args(csv, out)) == 0
    assert sorted(p.name for p in out.iterdir()) == ["fit.json", "profile_fit.png"]
    from PIL import Image

    with Image.open(out / "profile_fit.png") as im:
        assert im.size[0] > 200 and im.size[1] > 200
    assert json.loads((out / "fit.json").read_text())["quality"] == "ok"


def test_a_json_out_path_still_works_with_a_deprecation_warning(tmp_path, capsys):
    csv = _write_profile(tmp_path / "profile.csv")
    out = tmp_path / "old" / "my_fit.json"
    assert main(_args(csv, out)) == 0
    assert json.loads(out.read_text())["z_s_m"] == pytest.approx(ZS, rel=0.02)
    assert (out.parent / "profile_fit.png").is_file()
    assert "deprecated" in capsys.readouterr().err


def test_z0_above_the_surface_is_not_quality_ok(tmp_path, capsys):
    """A thick flowing layer (k = 10, as in the paper's 2D simulations) fitted with k = 1: the
    fit puts z0 above the free surface; it must say so, not report "ok"."""
    R_, D_, H_, RPM_ = 0.12, 0.003, 0.11, 11.6  # 3 mm beads, 24 cm drum, 11.6 rpm
    geo = dict(theta_rad=math.radians(30.0), H_m=H_, R_m=R_, d_m=D_,
               omega_rad_s=RPM_ * 2 * math.pi / 60)
    z = np.linspace(0.02 * H_, 0.95 * H_, 40)
    v = m.velocity_profile(z, **geo, k=10.0, xi=2.0, z_s_m=0.5 * H_, lambda_m=0.2 * H_)
    v = v + 0.005 * np.abs(v).max() * np.random.default_rng(0).standard_normal(z.size)
    csv = tmp_path / "rpt.csv"
    pd.DataFrame({"z_m": z, "vx_m_s": v}).to_csv(csv, index=False)
    out = tmp_path / "fit"
    assert main(["fit", str(csv), "--theta-deg", "30", "--height-m", str(H_),
                 "--drum-radius-m", str(R_), "--grain-diameter", str(D_), "--omega-rpm",
                 str(RPM_), "--k", "1", "--out", str(out)]) == 0
    d = json.loads((out / "fit.json").read_text())
    assert d["z0_over_H"] > 1.0
    assert d["quality"] == "z0_above_surface"
    assert any("above the free surface" in r for r in d["quality_reasons"])
    assert "z0_above_surface" in capsys.readouterr().err


def test_json_prints_fit_json_as_one_object_and_nothing_else(tmp_path, capsys):
    """issue #22: a script reads `fit --json` with json.loads, never a table."""
    csv = _write_profile(tmp_path / "p.csv")
    out = tmp_path / "o"
    assert main(_args(csv, out, "--json", "--fit-k")) == 0
    stdout = capsys.readouterr().out
    assert stdout.count("\n") == 1, stdout
    got = json.loads(stdout)
    written = json.loads((out / "fit.json").read_text())
    assert {k: got[k] for k in written} == written
    assert [w["code"] for w in got["warnings"]] == ["k_single_profile"]
    assert got["lambda_m"] == pytest.approx(LAM, rel=0.2)
