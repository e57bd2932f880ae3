"""Frames whose surface the detector was misled in are set aside (``surface.series.theta_gate``).

The scenes are drawn by drumpiv.synthetic.labcam (its own grains, glare and truth); one test
paints a bright wedge over the empty drum that leans on the bed (the brightness detector takes
it for bed and tilts its line by degrees while the bed check still passes: a person would not
draw that line).
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.cli import main
from drumpiv.surface.detect import SurfaceLine, detect_surface
from drumpiv.surface.series import THETA_GATE_MIN_DEG, theta_gate
from drumpiv.synthetic.labcam import LabCamera, LabScene, lab_truth


def _line(theta_deg: float, ok: bool = True) -> SurfaceLine:
    return SurfaceLine(theta_rad=math.radians(theta_deg), rises_to_the_right=True, c_m=0.01,
                       H_m=0.1, ok=ok, n_inliers=50, residual_px=1.0)


def test_gate_is_the_median_give_or_take():
    lines = [_line(t) for t in (30.0, 30.2, 29.9, 30.1, 30.0, 21.0, 30.3)] + [_line(5.0, False)]
    gate = theta_gate(lines)
    assert gate.n_samples == 7  # the line that is not ok does not count
    assert gate.theta_ref_deg == pytest.approx(30.0)
    assert gate.tol_deg == pytest.approx(THETA_GATE_MIN_DEG)  # the samples hardly spread
    assert gate.admits(_line(32.5)) and gate.admits(_line(27.1))
    assert not gate.admits(_line(21.0)) and not gate.admits(_line(33.5))
    assert theta_gate(lines[:4]) is None  # too few samples: no gate


def test_gate_lets_a_slumping_saw_tooth_through():
    """A slumping drum's angle climbs by 8 deg and drops: every frame of the cycle is a real
    surface, and the gate (3 x the samples' interquartile range) keeps them all."""
    t = np.linspace(0.0, 3.0, 25, endpoint=False)
    saw = 30.0 + 8.0 * (t % 1.0)
    gate = theta_gate([_line(x) for x in saw])
    cycle = 30.0 + 8.0 * np.linspace(0.0, 1.0, 200, endpoint=False)
    assert all(gate.admits(_line(x)) for x in cycle)


def _flash(frame: np.ndarray, truth: dict, lean_deg: float, level: int = 150) -> np.ndarray:
    """A bright wedge between the true chord and the chord turned by ``lean_deg`` about its
    lower end (image coordinates; the wedge lies over the empty drum)."""
    cx, cy = truth["center_px"]
    R = truth["radius_px"]
    th = math.radians(truth["theta_deg"])
    c = R - truth["H_m"] / truth["m_per_px"]  # the chord's distance below the centre
    # labcam's default rotation (ccw): the surface rises to the right on screen (y down)
    e = np.array([math.cos(th), -math.sin(th)])  # up the slope
    n_up = np.array([-math.sin(th), -math.cos(th)])  # towards the empty drum
    foot = np.array([cx, cy]) - c * n_up
    half = math.sqrt(max(R * R - c * c, 0.0)) * 0.85
    low, high = foot - half * e, foot + half * e
    turned = low + 2 * half * (e * math.cos(math.radians(lean_deg))
                               + n_up * math.sin(math.radians(lean_deg)))
    out = frame.copy()
    cv2.fillConvexPoly(out, np.round([low, high, turned]).astype(np.int32), level)
    return out


@pytest.fixture(scope="module")
def flash_frames():
    scene = LabScene(width_px=480, height_px=360, duration_s=0.5, seed=21)
    cam = LabCamera(scene)
    truth = lab_truth(scene, cam)
    frames = []
    for k in range(0, 30, 6):
        f = cam.frame(k / scene.fps, k)
        frames.append(f if f.ndim == 2 else cv2.cvtColor(f, cv2.COLOR_RGB2GRAY))
    return frames, truth


def test_a_bright_wedge_misleads_the_brightness(flash_frames):
    """The premise of the gate: a wedge as bright as the grains over the empty drum, leaning on
    the bed, passes the bed check and tilts the plain detector's line by ~6 deg. (Painted on
    a few frames of a video, the damage check already sets such frames aside: their still
    pixels changed. The gate is for what is still and misleads only in some frames.)"""
    frames, truth = flash_frames
    drum = DrumFrame(tuple(truth["center_px"]), truth["radius_px"], truth["m_per_px"])
    for f in frames:
        clean = detect_surface(f, drum, grain_diameter_m=truth["d_m"])
        assert clean.ok and abs(clean.theta_deg - truth["theta_deg"]) <= 0.5
        s = detect_surface(_flash(f, truth, 6.0, 130), drum, grain_diameter_m=truth["d_m"])
        assert s.ok and abs(s.theta_deg - truth["theta_deg"]) > THETA_GATE_MIN_DEG
        gate = theta_gate([detect_surface(g, drum, grain_diameter_m=truth["d_m"])
                           for g in frames])
        assert gate.admits(clean) and not gate.admits(s)


def test_analyze_sets_the_misled_frames_aside(tmp_path):
    """Issue #19's random scene 10 (glare spots at the surface on the glass and on Sigma, a
    light ramp, dropped frames): in 8 of its 57 frames the glare's halo joins the bed and the
    line lies 3-11 deg low, ok by the bed check. Averaged in, theta was 1.64 deg off with no
    warning; set aside, the mean is the sampled frames' (-0.6 deg, -0.86 since the chord of a
    curved interface: the glare on Sigma bends the interface the detector sees, and moves the
    lines of most frames alike; the warning names it)."""
    from drumpiv.synthetic.labcam import random_scene, write_lab_video

    scene = random_scene(10)
    video = tmp_path / "video" / "video.mp4"
    truth = write_lab_video(video, scene)
    out = tmp_path / "out"
    code = main(["analyze", str(video), "--out", str(out), "--drum-diameter",
                 repr(2 * truth["R_m"]), "--center-px",
                 f"{truth['center_px'][0]},{truth['center_px'][1]}", "--radius-px",
                 repr(truth["radius_px"]), "--roll-deg", repr(truth["roll_deg"]),
                 "--grain-diameter", repr(truth["d_m"]), "--omega-rpm",
                 repr(truth["omega_rpm"]), "--no-figures", "--jobs", "1"])
    assert code == 0
    run = json.loads((out / "run.json").read_text())
    gate = run["inputs"][0]["theta_gate"]
    assert gate["n_frames_set_aside"] >= 3
    assert "surface_outliers" in {w["code"] for w in run["warnings"]}
    surface = json.loads((out / "fit.json").read_text())
    assert abs(surface["theta_deg"] - truth["theta_deg"]) <= 1.0  # 1.64 with those frames
    assert surface["theta_std_deg"] <= 1.5  # the misled frames spread it to 2.8 deg
