"""CI regression suite: the whole pipeline on short videos whose truth is known.

Each case writes a small video (~1.5 s, 480x360 or 480x400 px) and its ``truth.json``, runs
``drumpiv analyze`` on it and holds the result to the design's bars (tests/_accuracy.py):
theta within 0.3 deg, v_x RMS error <= 5 % of max|v| over 0.05 H <= z <= 0.92 H, and for the
prescribed-field videos z0/H within 0.03 and lambda/H within 20 % after the fit with the true k.

The synthetic cases are a half fraction of the 2x2x2 design (rotation sense x fill x frame
rate): every pair of levels of any two factors appears once, in four videos instead of eight.
The DEM case films a short run of the built-in solver (made by the test, ~20 s of CPU).
"""

from __future__ import annotations

import math

import pytest
from _accuracy import (
    DEM_PROFILE_RMS_TOL,
    DemCase,
    SynthCase,
    failures,
    make_video,
    run_analyze,
    score,
)

from drumpiv.errors import InputError

SYNTH_CI = [
    SynthCase("ccw-half-60fps", rotation="ccw", h_over_r=1.0, fps=60.0),
    SynthCase("cw-half-30fps", rotation="cw", h_over_r=1.0, fps=30.0),
    SynthCase("ccw-below-30fps", rotation="ccw", h_over_r=0.75, fps=30.0),
    SynthCase("cw-below-60fps", rotation="cw", h_over_r=0.75, fps=60.0),
]

# A 1 s film of a disk run (R = 40 r, ~650 grains, 15 rpm: a continuous flow) from t = 1.5 s,
# once the surface has tilted.
DEM_CI = DemCase("dem-disks-ci", eta=0.0, omega_rpm=15.0, rotation="cw", drum_radius_grains=40,
                 simulate_s=2.5, film_start_s=1.5, width_px=480, height_px=480)
# CI bar of the DEM case: the 8 % (see test_dem_rendered_video_matches_the_dem_profile).
DEM_CI_PROFILE_RMS_TOL = DEM_PROFILE_RMS_TOL


@pytest.mark.parametrize("case", SYNTH_CI, ids=lambda c: c.name)
def test_synth_video_meets_the_design_bars(tmp_path, case):
    video, truth = make_video(case, tmp_path)
    assert truth["rotation"] == case.rotation and truth["fps"] == case.fps
    fit, prof = run_analyze(video, truth, tmp_path / "out")
    assert fit["rotation"] == case.rotation  # read from the tilt
    s = score(fit, prof, truth)
    bad = failures(s)
    assert not bad, f"{case.name}: " + "; ".join(bad) + f"  (scores {s})"


def test_dem_rendered_video_matches_the_dem_profile(tmp_path):
    """The profile measured on a filmed DEM run against the DEM's own v_x(z) in Sigma.

    The CI film is short (1 s, 60 frames of a 650-grain drum), but the truth is computed over
    the same frames as the measurement, so the flow's own fluctuations (the truth's standard
    error is a few % of max|v| near the surface) are common to both and largely cancel: the
    issue's 8 % holds here too (measured: 2.1-2.3 %, |theta err| < 0.15 deg, 14 Dec 2026). theta
    is held to the design's 0.3 deg against the grains' upper boundary in the same frames.
    """
    video, truth = make_video(DEM_CI, tmp_path)
    assert truth["frame_source"] == "saved states" and truth["n_frames"] >= 55
    _assert_grain_diameter_read(video, truth)
    fit, prof = run_analyze(video, truth, tmp_path / "out", include_non_rolling=True)
    assert fit["rotation"] == DEM_CI.rotation
    s = score(fit, prof, truth)
    bad = failures(s, profile_tol=DEM_CI_PROFILE_RMS_TOL, model=False)
    assert not bad, f"{DEM_CI.name}: " + "; ".join(bad) + f"  (scores {s})"


def _assert_grain_diameter_read(video, truth):
    """The grain diameter estimated from the film's bed texture (issue #20: within 10 %)."""
    from drumpiv.camera.calibration import read_calibration
    from drumpiv.camera.video import open_frames
    from drumpiv.surface.detect import detect_surface
    from drumpiv.surface.grain_size import estimate_grain_diameter

    drum = read_calibration(truth["calibration"]).drum
    src = open_frames(video)
    frames = [src.read(i) for i in range(0, 32, 4)]
    est = estimate_grain_diameter(
        frames, drum, [detect_surface(f, drum, grain_diameter_m=None) for f in frames])
    err = est.d_m / truth["d_m"] - 1
    assert abs(err) <= 0.10, f"grain diameter off by {100 * err:+.1f} %"


# --------------------------------------------------------------------------------------------
# bad input: the synthetic generator refuses what has no truth to test against


def test_synth_refuses_a_drum_with_no_flowing_layer():
    from drumpiv.synthetic.synth import SynthParams

    # z_s above the surface and a thin tanh: the bed moves with the drum up to the surface
    with pytest.raises(InputError, match="no flowing layer"):
        SynthParams(width_px=320, height_px=240, zs_over_h=1.6, lambda_over_h=0.05)
    # a flowing layer so weak that the surface moves uphill with the drum
    with pytest.raises(InputError, match="no flowing layer"):
        SynthParams(width_px=320, height_px=240, k=5000.0, omega_rad_s=10 * 2 * math.pi / 60)


@pytest.mark.parametrize("h_over_r", [0.0, 2.0, 2.5, -0.3])
def test_synth_refuses_a_surface_outside_the_drum(h_over_r):
    from drumpiv.synthetic.synth import SynthParams

    with pytest.raises(InputError, match="outside the drum"):
        SynthParams(width_px=320, height_px=240, h_over_r=h_over_r)


@pytest.mark.parametrize(
    "args,reason",
    [
        (["--zs-over-h", "1.6", "--lambda-over-h", "0.05"], "no flowing layer"),
        (["--fill", "2.3"], "outside the drum"),
    ],
)
def test_synth_command_refuses_them_with_the_reason_and_writes_nothing(tmp_path, capsys, args,
                                                                        reason):
    from drumpiv.cli import main

    out = tmp_path / "v" / "video.mp4"
    code = main(["synth", "--out", str(out), "--width", "320", "--height", "240", *args])
    assert code == 1
    assert reason in " ".join(capsys.readouterr().err.split())
    assert not out.exists() and not (out.parent / "truth.json").exists()
