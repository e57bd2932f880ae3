"""`drumpiv analyze` end to end: the output contract, parallel == serial, and bad input.

Accuracy against known truth is held by tests/test_regression.py; here the question is whether
every file of the design's contract is there, readable by pandas/xarray, and consistent, and whether
a run that cannot produce a profile leaves no result behind.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pandas as pd
import pytest
import xarray as xr
from _videos import small_synth_params

from drumpiv.cli import main
from drumpiv.pipeline.run import analyze
from drumpiv.pipeline.settings import AnalyzeSettings
from drumpiv.synthetic.synth import drum_frame, write_synth_video

RPM = 2 * math.pi / 60
D_M = 0.012


def _params(**kw):
    return small_synth_params(d_m=D_M, omega_rad_s=4 * RPM, **kw)


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    path = tmp_path_factory.mktemp("synth") / "run.mp4"
    truth = write_synth_video(path, _params())
    return path, truth


def _args(videos, out, *extra):
    return ["analyze", *map(str, videos), "--out", str(out), "--drum-diameter", "0.28",
            "--grain-diameter", str(D_M), "--omega-rpm", "4", *extra]


def test_contract_files(video, tmp_path):
    path, truth = video
    out = tmp_path / "out"
    assert main(_args([path], out, "--jobs", "1")) == 0
    prof = pd.read_csv(out / "profile.csv")
    assert list(prof.columns[:5]) == ["z_m", "vx_m_s", "vx_std_m_s", "vx_sem_m_s", "n"]
    assert (prof["n"] > 0).all() and prof["z_m"].is_monotonic_increasing
    surf = pd.read_csv(out / "surface.csv")
    assert list(surf.columns[:5]) == ["frame", "time_s", "theta_deg", "H_m", "ok"]
    assert len(surf) == truth["n_frames"]
    fit = json.loads((out / "fit.json").read_text())
    for key in ["theta_deg", "H_m", "R_m", "d_m", "omega_rad_s", "rotation", "k", "xi", "z_s_m",
                "lambda_m", "z0_m", "l_m", "lambda_over_H", "z0_over_H", "rmse_m_s", "regime"]:
        assert key in fit, key
    assert fit["rotation"] == truth["rotation"]
    assert fit["regime"] == "rolling"
    assert abs(fit["theta_deg"] - truth["theta_deg"]) < 0.5
    assert math.isclose(fit["z0_m"], fit["z_s_m"] + fit["lambda_m"], rel_tol=1e-9)
    ds = xr.open_dataset(out / "analysis.nc", engine="h5netcdf")
    assert ds["z"].attrs["units"] == "m" and ds["vx"].attrs["units"] == "m s-1"
    np.testing.assert_allclose(ds["vx"].values, prof["vx_m_s"].values, rtol=1e-6)
    ds.close()
    run = json.loads((out / "run.json").read_text())
    assert run["inputs"][0]["sha256"] and run["settings"]["grain_diameter_m"] == D_M
    assert run["timings"]["pairs"] == truth["n_frames"] - 1
    for fig in ["profile.png", "theta.png", "frame_overlay.png", "vector_field.png"]:
        assert (out / "figures" / fig).stat().st_size > 5000, fig


def test_parallel_equals_serial(video):
    path, _ = video
    base = dict(grain_diameter_m=D_M, omega_rad_s=4 * RPM, drum_diameter_m=0.28)
    serial = analyze([path], AnalyzeSettings(jobs=1, **base), checksums=False)
    parallel = analyze([path], AnalyzeSettings(jobs=2, **base), checksums=False)
    a, b = serial.condition.profile, parallel.condition.profile
    np.testing.assert_allclose(a.vx_m_s, b.vx_m_s, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(a.n, b.n)
    pd.testing.assert_frame_equal(serial.condition.runs[0].surface,
                                  parallel.condition.runs[0].surface)


def test_repeats_are_combined(video, tmp_path):
    path, _ = video
    other = tmp_path / "repeat2.mp4"
    write_synth_video(other, _params(seed=11))
    out = tmp_path / "out"
    assert main(_args([path, other], out, "--jobs", "1")) == 0
    fit = json.loads((out / "fit.json").read_text())
    assert fit["n_repeats"] == 2
    surf = pd.read_csv(out / "surface.csv")
    assert set(surf["repeat"]) == {0, 1}


def _assert_no_result(out):
    assert not (out / "fit.json").exists()
    assert not (out / "profile.csv").exists()
    assert not (out / "run.json").exists()


def test_not_rolling_refuses_the_profile_but_keeps_the_surface(video, tmp_path, monkeypatch,
                                                               capsys):
    """The regime gate is for the model: a run refused as not rolling still writes the surface
    of every frame (issue #19), and no profile or fit."""
    from dataclasses import replace

    import drumpiv.surface.regime as regime

    real = regime.classify_regime

    def slumping(*a, **kw):
        return replace(real(*a, **kw), regime="slumping", reason="drawn for the test")

    monkeypatch.setattr(regime, "classify_regime", slumping)
    path, truth = video
    out = tmp_path / "out"
    assert main(_args([path], out, "--jobs", "1")) == 1
    err = capsys.readouterr().err
    assert "not in the rolling regime" in err and "surface.csv" in err
    assert "drawn for the test" in err, "the refusal names the measured cause of the verdict"
    _assert_no_result(out)
    srf = pd.read_csv(out / "surface.csv")
    assert len(srf) == truth["n_frames"] and srf["ok"].all()
    assert abs(srf["theta_deg"].median() - truth["theta_deg"]) < 0.3
    rec = json.loads((out / "regime.json").read_text())
    assert rec["videos"][0]["regime"]["regime"] == "slumping"


def test_missing_video_is_exit_1(tmp_path):
    out = tmp_path / "out"
    assert main(_args([tmp_path / "nope.mp4"], out)) == 1
    _assert_no_result(out)


def test_not_a_video_is_exit_1(tmp_path):
    bad = tmp_path / "notes.mp4"
    bad.write_text("this is not a video\n")
    out = tmp_path / "out"
    assert main(_args([bad], out)) == 1
    _assert_no_result(out)


def test_repeats_with_different_fps_are_refused(video, tmp_path):
    path, _ = video
    other = tmp_path / "slow.mp4"
    write_synth_video(other, _params(fps=30, duration_s=1.0))
    out = tmp_path / "out"
    assert main(_args([path, other], out, "--jobs", "1")) == 1
    _assert_no_result(out)


def test_solid_body_rotation_has_no_flowing_layer(tmp_path):
    """A bed turning with the drum as a rigid body: no flowing layer, so no fit and exit 1."""
    full, truth = drum_frame((400, 400), theta_deg=32, rotation="ccw", h_over_r=1.9,
                             grain_diameter_px=24, seed=5)
    empty, bed_truth = drum_frame((400, 400), theta_deg=32, rotation="ccw", h_over_r=0.9,
                                  grain_diameter_px=24, seed=5)
    cx, cy = truth.center_px
    ys, xs = np.mgrid[0:400, 0:400]
    below = ys > bed_truth.surface_y_px(xs)
    inside = (xs - cx) ** 2 + (ys - cy) ** 2 < (0.97 * truth.radius_px) ** 2
    bed = below & inside
    path = tmp_path / "solid.avi"
    fps, omega = 60.0, 4 * RPM
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (400, 400), False)
    for i in range(40):
        # a full drum of grains turned rigidly, seen only through the fixed bed of a 0.9 fill;
        # ccw as the camera sees it is a positive angle for cv2 (y down)
        m = cv2.getRotationMatrix2D((cx, cy), math.degrees(omega * i / fps), 1.0)
        turned = cv2.warpAffine(full, m, (400, 400), flags=cv2.INTER_LINEAR)
        writer.write(np.where(bed, turned, empty).astype(np.uint8))
    writer.release()
    out = tmp_path / "out"
    code = main(_args([path], out, "--jobs", "1", "--rotation", "ccw", "--include-non-rolling"))
    assert code == 1
    _assert_no_result(out)


def test_time_range_reads_the_right_frames(video, tmp_path):
    """With --start-s the frames analysed are the file's frames from that time on."""
    from drumpiv.camera.calibration import Calibration, write_calibration

    path, truth = video
    cal = tmp_path / "cal.toml"  # the same drum for both runs, so theta can be compared exactly
    write_calibration(cal, Calibration(
        center_px=tuple(truth["center_px"]), radius_px=truth["radius_px"],
        m_per_px=1 / truth["px_per_m"], drum_diameter_m=2 * truth["R_m"], fps=truth["fps"],
        image_size=(400, 400)))
    base = dict(grain_diameter_m=D_M, omega_rad_s=4 * RPM, calibration=str(cal), jobs=1)
    full = analyze([path], AnalyzeSettings(**base), checksums=False).condition.runs[0].surface
    part = analyze([path], AnalyzeSettings(start_s=0.5, **base), checksums=False)
    surf = part.condition.runs[0].surface
    first = int(round(0.5 * truth["fps"]))
    assert surf["frame"].iloc[0] == first and surf["time_s"].iloc[0] == pytest.approx(0.5)
    assert len(surf) == truth["n_frames"] - first
    assert part.timings["pairs"] == len(surf) - 1
    same = full.set_index("frame").loc[surf["frame"], "theta_deg"].to_numpy()
    np.testing.assert_allclose(surf["theta_deg"].to_numpy(), same, rtol=0, atol=1e-9)


def test_contradictory_options_are_usage_errors(video, tmp_path):
    path, _ = video
    out = tmp_path / "out"
    assert main(_args([path], out, "--rotation", "up")) == 2
    assert main(["analyze", str(path), "--out", str(out), "--grain-diameter", "0.012",
                 "--omega-rpm", "4"]) == 2  # neither a drum diameter nor a calibration
    _assert_no_result(out)
