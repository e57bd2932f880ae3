"""`drumpiv analyze --mode ensemble` end to end (issue #15): the outputs, accuracy on a small
synthetic video, parallel == serial, agreement with pair mode, and the usage errors.

The numerics of the ensemble correlation are tested in tests/test_ensemble.py; here the
question is what the command gives. The video is test_analyze's (400 px, d = 17 px, 1 s).
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pandas as pd
import pytest
from _videos import small_synth_params, write_ffmpeg

from drumpiv.cli import main
from drumpiv.pipeline.run import analyze
from drumpiv.pipeline.settings import AnalyzeSettings
from drumpiv.synthetic.synth import write_synth_video

RPM = 2 * math.pi / 60
D_M = 0.012
BAND = (0.05, 0.92)
BASE = dict(grain_diameter_m=D_M, omega_rad_s=4 * RPM, drum_diameter_m=0.28)

# Measured on this video (seed 3): v_x RMS against the truth 2.8 % of max|v| in ensemble mode
# (3.4 % in pair mode; bar of the design 5 %). Ensemble minus pairs: RMS 1.3 %, worst bin
# 4.4 % of max|v| over 0.05-0.92 H; the bars below leave ~2x margin.
ENS_VS_PAIRS_RMS = 0.03
ENS_VS_PAIRS_WORST = 0.08


def _params(**kw):
    return small_synth_params(d_m=D_M, omega_rad_s=4 * RPM, **kw)


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    path = tmp_path_factory.mktemp("synth") / "run.mp4"
    truth = write_synth_video(path, _params())
    return path, truth


@pytest.fixture(scope="module")
def serial(video):
    return analyze([video[0]], AnalyzeSettings(jobs=1, mode="ensemble", **BASE), checksums=False)


def _args(videos, out, *extra):
    return ["analyze", *map(str, videos), "--out", str(out), "--drum-diameter", "0.28",
            "--grain-diameter", str(D_M), "--omega-rpm", "4", *extra]


def _band(z, H):
    return (z >= BAND[0] * H) & (z <= BAND[1] * H)


def _vmax(truth):
    H = truth["H_m"]
    z, v = np.asarray(truth["profile_z_m"]), np.asarray(truth["profile_vx_m_s"])
    ok = np.isfinite(v) & _band(z, H)
    return float(np.max(np.abs(v[ok])))


def _rms_vs_truth(z, v, truth):
    """v_x RMS error over 0.05-0.92 H as a fraction of max|v| (tests/_accuracy.py's score)."""
    H = truth["H_m"]
    zt, vt = np.asarray(truth["profile_z_m"]), np.asarray(truth["profile_vx_m_s"])
    ok = np.isfinite(vt)
    b = _band(z, H) & np.isfinite(v)
    err = v[b] - np.interp(z[b], zt[ok], vt[ok])
    return float(np.sqrt(np.mean(err**2))) / _vmax(truth), int(b.sum())


def test_cli_outputs_and_accuracy(video, tmp_path):
    path, truth = video
    out = tmp_path / "out"
    assert main(_args([path], out, "--jobs", "1", "--mode", "ensemble")) == 0
    prof = pd.read_csv(out / "profile.csv")
    assert list(prof.columns[:5]) == ["z_m", "vx_m_s", "vx_std_m_s", "vx_sem_m_s", "n"]
    assert prof["z_m"].is_monotonic_increasing
    bands = pd.read_csv(out / "profile_bands.csv")
    for col in ["z_m", "vx_m_s", "vz_m_s", "vx_rms_m_s", "vz_rms_m_s", "n_pairs", "valid"]:
        assert col in bands, col
    # 0.1 d bands: several per 0.5 d bin of profile.csv
    assert len(bands) > 3 * len(prof) and bands["z_m"].is_monotonic_increasing
    fit = json.loads((out / "fit.json").read_text())
    assert fit["regime"] == "rolling"
    assert abs(fit["theta_deg"] - truth["theta_deg"]) < 0.3
    run = json.loads((out / "run.json").read_text())
    assert run["mode"] == "ensemble" and run["settings"]["mode"] == "ensemble"
    (rec,) = run["ensemble"]
    assert [p["pass"] for p in rec["passes"]] == [1, 2, 3]
    assert rec["passes"][-1]["pairs"] == truth["n_frames"] - 1  # the last pass: every pair
    assert all(p["pairs"] <= 60 for p in rec["passes"][:2])  # the predictor passes: a pilot
    assert rec["band_px"] >= 1 and "bands" not in rec and "field" not in rec
    assert "profile_bands.csv" in run["outputs"]
    rms, nb = _rms_vs_truth(prof["z_m"].to_numpy(), prof["vx_m_s"].to_numpy(), truth)
    assert nb >= 15 and rms <= 0.05, rms
    # the fine bands themselves are as good (each one noisier; same bar)
    ok = bands["valid"].astype(bool).to_numpy()
    rms_b, _ = _rms_vs_truth(bands["z_m"].to_numpy()[ok], bands["vx_m_s"].to_numpy()[ok], truth)
    assert rms_b <= 0.05, rms_b
    for fig in ["profile.png", "theta.png", "frame_overlay.png", "profile_bands.png"]:
        assert (out / "figures" / fig).stat().st_size > 5000, fig
    assert not (out / "figures" / "vector_field.png").exists()  # no per-pair field


def test_parallel_equals_serial(video, serial):
    parallel = analyze([video[0]], AnalyzeSettings(jobs=2, mode="ensemble", **BASE),
                       checksums=False)
    a, b = serial.condition.profile, parallel.condition.profile
    np.testing.assert_array_equal(a.vx_m_s, b.vx_m_s)
    np.testing.assert_array_equal(a.vx_std_m_s, b.vx_std_m_s)
    np.testing.assert_array_equal(a.n, b.n)
    ba = serial.condition.runs[0].ensemble["bands"]
    bb = parallel.condition.runs[0].ensemble["bands"]
    for key in ("z_m", "vx_m_s", "vz_m_s", "vx_rms_m_s", "vz_rms_m_s", "n_pairs"):
        np.testing.assert_array_equal(ba[key], bb[key], err_msg=key)
    pd.testing.assert_frame_equal(serial.condition.runs[0].surface,
                                  parallel.condition.runs[0].surface)


def test_ensemble_agrees_with_pairs(video, serial):
    path, truth = video
    pairs = analyze([path], AnalyzeSettings(jobs=1, mode="pairs", **BASE), checksums=False)
    m = pairs.condition.profile.to_frame().merge(serial.condition.profile.to_frame(), on="z_m",
                                                 suffixes=("_p", "_e"))
    z = m["z_m"].to_numpy()
    d = (m["vx_m_s_e"] - m["vx_m_s_p"]).to_numpy()[_band(z, truth["H_m"])]
    assert d.size >= 15 and np.isfinite(d).all()
    vmax = _vmax(truth)
    assert np.sqrt(np.mean(d**2)) / vmax <= ENS_VS_PAIRS_RMS
    assert np.max(np.abs(d)) / vmax <= ENS_VS_PAIRS_WORST
    # the same surfaces: the mode changes the profile only
    assert serial.condition.theta_deg == pairs.condition.theta_deg


def test_usage_errors(video, tmp_path, capsys):
    path, _ = video
    out = tmp_path / "out"
    assert main(_args([path], out, "--mode", "bogus")) == 2
    assert "--mode must be one of pairs, ensemble" in capsys.readouterr().err
    assert main(_args([path], out, "--mode", "ensemble", "--full-field")) == 2
    assert "--full-field needs --mode pairs" in capsys.readouterr().err
    assert not (out / "run.json").exists() and not (out / "profile.csv").exists()


def test_irregular_timestamps_are_refused(video, tmp_path, capsys):
    """A variable-frame-rate file: ensemble sums displacements over one interval, so it is
    refused with the cause (exit 1, no result); pair mode handles it."""
    path, _ = video
    cap = cv2.VideoCapture(str(path))
    frames = []
    while len(frames) < 40:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY))
    cap.release()
    keep = np.r_[0:15, 17:30, 31:len(frames)]  # two frames left out with their time slots
    vfr = write_ffmpeg(tmp_path / "vfr.mp4", frames, fps=60, keep=keep, gop=10)
    out = tmp_path / "out"
    assert main(_args([vfr], out, "--jobs", "1", "--mode", "ensemble", "--no-figures")) == 1
    err = capsys.readouterr().err
    assert "irregular" in err and "--mode pairs" in err
    assert not (out / "run.json").exists() and not (out / "profile.csv").exists()


def test_a_surface_faster_than_the_first_search_is_measured(tmp_path, monkeypatch):
    """The failure class of issue #21's 960 px DEM film on a small synth video (13 fps: the
    surface moves ~27 px = 1.8 d per frame): pass 1 (+-21 px) misses the top bands, pass 2
    finds them up to 4 px further, and that predictor plus the last pass's search left the
    grid's margins ("search (4, 4) px plus the predictor leaves the strip's margins"). Now
    the last pass's grid holds it."""
    path = tmp_path / "fast.mp4"
    write_synth_video(path, _params(fps=13.0, duration_s=2.0))
    settings = AnalyzeSettings(jobs=1, mode="ensemble", **BASE)
    res = analyze([path], settings, checksums=False)
    rec = res.condition.runs[0].ensemble
    assert rec["passes"][-1]["margins_px"][1] > rec["geometry_px"][1]
    assert np.isfinite(res.condition.profile.vx_m_s).sum() >= 10
    # the grid as it was (fixed margins, the +-4 px last pass): the refusal, reproduced
    import drumpiv.piv.ensemble as E

    monkeypatch.setattr(E, "fit_geometry", lambda g, p, s: (g, p))
    monkeypatch.setattr(E, "final_pass_plan", lambda f, d, b=(4, 4): {
        "search_px": (4, 4), "rms_taps": (2, 2), "width_var_px2": (0.0, 0.0),
        "censored": (0, 0), "capped": (False, False)})
    with pytest.raises(Exception, match=r"search \(4, 4\) px plus the predictor"):
        analyze([path], settings, checksums=False)
