"""The bed found by what moves (drumpiv.surface.background, drumpiv.surface.choice).

The scenes are drawn by drumpiv.synthetic.labcam (its own grains, light, glare and flicker, and
its own truth: the chord of the tops of the top grains), apart from the detector.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.surface.background import (
    StillBackground,
    detect_moving_surface,
    moving_surface_and_refinement,
    still_background,
)
from drumpiv.surface.choice import (
    BAND_DECIDES,
    DISAGREE_DEG,
    band_motion_agreement,
    choose_detector,
)
from drumpiv.surface.detect import SurfaceLine, detect_surface
from drumpiv.synthetic.labcam import LabCamera, LabScene, lab_truth, write_lab_video

#: Issue #19's front-lit drum on a bad day: a grey back, grains barely brighter than it, a
#: soft glare spot and a reflection stripe on the glass above the bed, LED flicker.
BAD_LIGHT = dict(
    width_px=640, height_px=360, back_rgb=(0.35, 0.35, 0.35), grain_levels=(0.42, 0.62),
    glare_items=(("spot", -0.25, -0.35, 0.08, 1.0), ("stripe", 0.3, -0.5, 20.0, 0.01, 0.4, 1.0)),
    flicker=0.08, seed=5,
)


def _frames(scene: LabScene, n: int = 25, every_s: float = 0.1):
    cam = LabCamera(scene)
    truth = lab_truth(scene, cam)
    drum = DrumFrame(tuple(truth["center_px"]), truth["radius_px"], truth["m_per_px"])
    return [cam.frame(k * every_s, k) for k in range(n)], drum, truth


@pytest.fixture(scope="module")
def bad_light():
    return _frames(LabScene(duration_s=3.0, **BAD_LIGHT))


def _medians(lines):
    ok = [ln for ln in lines if ln.ok]
    return (len(ok), float(np.median([ln.theta_deg for ln in ok])),
            float(np.median([ln.H_sigma_m for ln in ok])))


def test_bad_light_surface_from_what_moves(bad_light):
    frames, drum, truth = bad_light
    d = truth["d_m"]
    bright = [detect_surface(f, drum, grain_diameter_m=d) for f in frames]
    bg = still_background(frames, drum, grain_diameter_m=d)
    moving = [detect_moving_surface(f, drum, bg, grain_diameter_m=d) for f in frames]
    n_ok, theta, H = _medians(moving)
    assert n_ok >= 0.8 * len(frames)
    # design.md's bars: theta within 0.3 deg; H_Sigma to a few per cent of H
    assert abs(theta - truth["theta_deg"]) <= 0.3
    assert abs(H - truth["H_sigma_m"]) <= 0.03 * truth["H_sigma_m"]
    assert bg.bright_bed  # lit grains, not silhouettes
    choice = choose_detector(bright, moving, bg)
    if sum(ln.ok for ln in bright) < len(frames) / 2:  # the brightness is blind here
        assert choice.method == "motion"
        assert [w["code"] for w in choice.warnings] == ["surface_from_motion"]
        assert choice.background is bg


def test_backlit_silhouettes_are_the_bed():
    frames, drum, truth = _frames(LabScene(duration_s=3.0, backlit=True, flicker=0.05, seed=3))
    bg = still_background(frames, drum, grain_diameter_m=truth["d_m"])
    assert not bg.bright_bed
    moving = [detect_moving_surface(f, drum, bg, grain_diameter_m=truth["d_m"]) for f in frames]
    n_ok, theta, H = _medians(moving)
    assert n_ok >= 0.8 * len(frames)
    assert abs(theta - truth["theta_deg"]) <= 0.3
    assert abs(H - truth["H_sigma_m"]) <= 0.03 * truth["H_sigma_m"]


def test_still_frames_under_flicker_hold_no_bed(bad_light):
    """A drum that does not turn: the same frame under a flickering light has no moving bed."""
    frames, drum, truth = bad_light
    rng = np.random.default_rng(0)
    still = [np.clip(frames[0] * (1 + 0.1 * rng.uniform(-1, 1)), 0, 255).astype(np.uint8)
             for _ in range(12)]
    bg = still_background(still, drum, grain_diameter_m=truth["d_m"])
    lines = [detect_moving_surface(f, drum, bg, grain_diameter_m=truth["d_m"]) for f in still]
    assert not any(ln.ok for ln in lines)
    choice = choose_detector([detect_surface(f, drum, grain_diameter_m=truth["d_m"])
                              for f in still], lines, bg)
    assert choice.method == "brightness"


def test_saturated_glare_is_never_bed(bad_light):
    """A saturated core does not scale with the light: the gain division would make it move."""
    frames, drum, truth = bad_light
    cx, cy = (int(round(v)) for v in truth["center_px"])
    r = int(0.5 * truth["radius_px"])
    hot = []
    for f in frames[:10]:
        g = f.copy()
        g[cy - r - 6 : cy - r + 6, cx - 6 : cx + 6] = 255
        hot.append(g)
    bg = still_background(hot, drum, grain_diameter_m=truth["d_m"])
    from drumpiv.surface.detect import _plan

    plan = _plan(drum, hot[0].shape, 120, truth["d_m"] / drum.m_per_px, 0.02)
    f = 2**plan.n_halvings
    i, j = (cy - r - plan.y0) // f, (cx - plan.x0) // f
    assert bg.never_bed[i, j]
    assert not bg.never_bed[(cy + r // 2 - plan.y0) // f, (cx - plan.x0) // f]


def test_grain_highlights_that_saturate_stay_bed():
    """Shiny grains whose highlights clip at 255 as they pass (drumpiv's own renders do): the
    bed still moves, so it is bed, and the surface from what moves is the true one. (A rule
    "saturated in any sampled frame is never bed" lost a third of the bed and put theta at
    55-67 deg for a true 30.)"""
    frames, drum, truth = _frames(LabScene(duration_s=3.0, width_px=640, height_px=360,
                                           grain_levels=(0.6, 0.9), seed=11))
    # the camera over-exposed 1.8x: the grains' centres clip, the back does not
    frames = [np.clip(f * 1.8, 0, 255).astype(np.uint8) for f in frames]
    assert np.mean([np.count_nonzero(f == 255) for f in frames]) > 2000
    d = truth["d_m"]
    bg = still_background(frames, drum, grain_diameter_m=d)
    from drumpiv.surface.detect import _plan

    plan = _plan(drum, frames[0].shape, 120, d / drum.m_per_px, 0.02)
    below = plan.interior & (plan.Y < -0.6 * truth["radius_px"])  # deep in the bed
    assert below.any()
    assert np.count_nonzero(bg.never_bed & below) <= 0.02 * np.count_nonzero(below)
    moving = [detect_moving_surface(f, drum, bg, grain_diameter_m=d) for f in frames]
    n_ok, theta, H = _medians(moving)
    assert n_ok >= 0.8 * len(frames)
    assert abs(theta - truth["theta_deg"]) <= 0.3
    assert abs(H - truth["H_sigma_m"]) <= 0.03 * truth["H_sigma_m"]


def _line(theta_deg: float, ok: bool = True) -> SurfaceLine:
    return SurfaceLine(math.radians(theta_deg), True, 0.01, 0.1, ok, 50, 0.5)


def test_choose_detector_rules():
    n = 10
    bright = [_line(30.0 + 0.05 * k) for k in range(n)]
    agree = [_line(30.3 + 0.05 * k) for k in range(n)]
    far = [_line(30.0 + 2 * DISAGREE_DEG + 0.01 * k) for k in range(n)]
    none = [_line(float("nan"), ok=False) for _ in range(n)]
    bg = object()
    assert choose_detector(bright, None, None).method == "brightness"
    c = choose_detector(bright, agree, bg)  # agreeing: the brightness, silently
    assert (c.method, c.warnings, c.background) == ("brightness", (), None)
    c = choose_detector(none, agree, bg)  # blind brightness: what moves, said
    assert c.method == "motion" and c.background is bg
    assert c.warnings[0]["code"] == "surface_from_motion"
    c = choose_detector(bright, far, bg)  # both, apart: what moves, and a warning
    assert c.warnings[0]["code"] == "surface_disagrees"
    assert c.method == "motion"
    assert f"{2 * DISAGREE_DEG + 0.045:.1f} deg" in c.warnings[0]["message"]
    # ... unless what moves jitters from frame to frame more than the brightness does: the
    # steadier one measures the median better (scatter 0.19 deg against 1.5)
    jittery = [_line(30.0 + 2 * DISAGREE_DEG + (1.0 if k % 2 else -1.0) * (1 + 0.1 * k))
               for k in range(n)]
    c = choose_detector(bright, jittery, bg)
    assert c.method == "brightness" and c.background is None
    assert c.warnings[0]["code"] == "surface_disagrees"
    assert "Kept: the brightness" in c.warnings[0]["message"]
    assert c.numbers["motion_theta_scatter_deg"] > 5 * c.numbers["brightness_theta_scatter_deg"]
    fewer = far[:4] + none[4:]  # ... or what moves has a surface in fewer than half the frames
    c = choose_detector(bright, fewer, bg)
    assert c.method == "brightness"
    c = choose_detector(bright, none, bg)  # nothing moves: the brightness
    assert c.method == "brightness" and c.warnings == ()


def _truth_line(truth, drum, turn_deg: float = 0.0) -> SurfaceLine:
    """labcam's chord, turned by ``turn_deg`` about its foot on Sigma (same height there)."""
    c = truth["chord"]["c_m"]
    rises = next(r for r in (True, False)
                 if SurfaceLine(0.5, r, c, 0.1, True, 50, 0.5).rotation == truth["rotation"])
    th = math.radians(truth["chord"]["theta_deg"] + turn_deg)
    # the foot of the perpendicular from the centre stays on the turned line: c * cos(turn)
    return SurfaceLine(th, rises, c * math.cos(math.radians(turn_deg)), drum.radius_m - c,
                       True, 50, 0.5)


def test_the_band_between_disagreeing_lines_decides(bad_light):
    """A line turned 1.5 deg off labcam's chord puts still drum in the bed on one side of
    their crossing and moving bed above it on the other: the band between the two lines sides
    with the true line, whichever detector gives it, and the choice keeps that one even where
    the misled line is the steadier (glare on Sigma, random scene 005)."""
    frames, drum, truth = bad_light
    bg = still_background(frames, drum, grain_diameter_m=truth["d_m"])
    n = len(frames)
    true = [_truth_line(truth, drum) for _ in range(n)]
    turned = [_truth_line(truth, drum, 1.5) for _ in range(n)]
    f_turned, n_px = band_motion_agreement(turned, true, bg)
    assert n_px > 0 and f_turned <= BAND_DECIDES
    f_true, _ = band_motion_agreement(true, turned, bg)
    assert f_true >= 1.0 - BAND_DECIDES
    jittery = [_truth_line(truth, drum, (0.4 if k % 2 else -0.4)) for k in range(n)]
    c = choose_detector(turned, jittery, bg)  # the misled brightness steadier: what moves
    assert c.method == "motion" and c.warnings[0]["code"] == "surface_disagrees"
    assert "bears out" in c.warnings[0]["message"]
    c = choose_detector(jittery, turned, bg)  # the misled motion steadier: the brightness
    assert c.method == "brightness"


def test_analyze_measures_the_bad_light_drum(tmp_path):
    """The whole command on the bad-light drum: the surface from what moves, and said so."""
    from typer.testing import CliRunner

    from drumpiv.cli import app

    scene = LabScene(duration_s=2.0, **BAD_LIGHT)
    video = tmp_path / "video.mp4"
    truth = write_lab_video(video, scene)
    out = tmp_path / "out"
    args = ["analyze", str(video), "--center-px", "{:.2f},{:.2f}".format(*truth["center_px"]),
            "--radius-px", f"{truth['radius_px']:.2f}", "--drum-diameter", "0.28",
            "--grain-diameter", f"{truth['d_m']:.5f}", "--omega-rpm", f"{truth['omega_rpm']}",
            "--roll-deg", "0", "--out", str(out), "--no-figures", "--jobs", "1"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    run = json.loads((out / "run.json").read_text())
    codes = [w["code"] for w in run["warnings"]]
    assert run["inputs"][0]["surface_detector"]["method"] == "motion", codes
    assert "surface_from_motion" in codes
    import pandas as pd

    srf = pd.read_csv(out / "surface.csv")
    ok = srf[srf["ok"]]
    assert len(ok) >= 0.8 * len(srf)
    assert abs(ok["theta_deg"].median() - truth["theta_deg"]) <= 0.3


def test_refinements_kept_are_those_the_samples_used():
    from drumpiv.surface.background import REFINEMENTS, refinements_kept

    assert refinements_kept(["alone"] * 20 + ["inside"] * 5) == ("inside",)
    assert refinements_kept(["plain"] + ["alone"] * 24) == ()  # 1 in 25: not worth a try
    assert refinements_kept(["inside", "plain"] * 5) == ("plain", "inside")  # the order kept
    assert refinements_kept([]) == REFINEMENTS


def test_the_pass_tries_only_what_the_samples_kept(bad_light):
    """On the bad-light drum the plain brightness is blind: the pass does not try it, and every
    frame gets the line the full sequence of tries gives."""
    from drumpiv.surface.background import (
        moving_surface_and_refinement,
        refinements_kept,
    )

    frames, drum, truth = bad_light
    d = truth["d_m"]
    bg = still_background(frames, drum, grain_diameter_m=d)
    found = [moving_surface_and_refinement(f, drum, bg, grain_diameter_m=d) for f in frames]
    refine = refinements_kept([w for _, w in found])
    assert "plain" not in refine
    for f, (line, _) in zip(frames, found, strict=True):
        short = detect_moving_surface(f, drum, bg, grain_diameter_m=d, refinements=refine)
        assert short == line
    alone = detect_moving_surface(frames[0], drum, bg, grain_diameter_m=d, refinements=())
    assert alone == detect_surface(frames[0], drum, grain_diameter_m=d, background=bg,
                                   refine_brightness=False)


def test_big_slow_grains_found_over_the_span():
    """Grains of 2.5 cm in a 2.4 rpm drum sampled over 1 s (random scene 011's): the rim moves
    1.4 grains, the bed near the centre half a grain, so a frame's grains against the darkest
    values leave holes where no grain has moved off yet, and the brightness is blind (the bad
    light); the bed's extent over the sampled frames (the range) still holds the bed.

    Not to design.md's 0.3 deg: the extent is the envelope of the top grains over the span
    (measured here 0.7 deg low); the choice says so in its warning. Held to 1 deg, a fifth of
    the angle one grain makes over the chord."""
    scene = LabScene(duration_s=1.0, **{**BAD_LIGHT, "grain_diameter_m": 0.025,
                                        "omega_rpm": 2.4, "theta_deg": 28.0})
    frames, drum, truth = _frames(scene, n=15, every_s=1.0 / 15)
    d = truth["d_m"]
    bright = [detect_surface(f, drum, grain_diameter_m=d) for f in frames]
    bg = still_background(frames, drum, grain_diameter_m=d)
    span = detect_surface(frames[0], drum, background=bg.span(), refine_brightness=False,
                          grain_diameter_m=d)
    assert span.ok
    found = [moving_surface_and_refinement(f, drum, bg, grain_diameter_m=d) for f in frames]
    moving = [ln for ln, _ in found]
    n_ok, theta, _ = _medians(moving)
    assert n_ok == len(frames)
    chord = 2 * math.sqrt(max(truth["R_m"] ** 2 - (truth["R_m"] - truth["H_m"]) ** 2, 0.0))
    assert abs(theta - truth["theta_deg"]) <= 0.2 * math.degrees(math.atan(d / chord))
    choice = choose_detector(bright, moving, bg, kept=[w for _, w in found])
    assert choice.method == "motion"
    codes = [w["code"] for w in choice.warnings]
    assert codes == ["surface_from_motion", "surface_from_span"]
    n_span = [w for _, w in found].count("span")
    assert n_span > 0
    assert f"in {n_span} of {len(frames)} sampled frames" in choice.warnings[1]["message"]
    assert choice.numbers["motion_span_frames"] == n_span


def test_a_curved_span_line_is_no_surface():
    """The span lines of random scenes 011 (straight: |H_sigma - H| 0.11 d, theta +0.10 deg)
    and 025 (curved: 0.53 d, theta +3.4 deg) either side of the bar; no grain size, no local
    height or no line: not taken."""
    from drumpiv.surface.background import SPAN_STRAIGHT_D, span_is_straight
    from drumpiv.surface.detect import SurfaceLine

    d = 0.02

    def line(dH_d, ok=True):
        return SurfaceLine(theta_rad=0.5, rises_to_the_right=True, c_m=0.0, H_m=0.14, ok=ok,
                           n_inliers=50, residual_px=1.0, H_sigma_m=0.14 + dH_d * d)

    assert span_is_straight(line(0.11), d) and span_is_straight(line(-0.11), d)
    assert not span_is_straight(line(0.53), d) and not span_is_straight(line(-0.53), d)
    assert span_is_straight(line(0.99 * SPAN_STRAIGHT_D), d)
    assert not span_is_straight(line(1.01 * SPAN_STRAIGHT_D), d)
    assert not span_is_straight(line(0.0), None)
    assert not span_is_straight(line(0.0, ok=False), d)
    assert not span_is_straight(line(float("nan")), d)


def test_refusal_names_what_failed_against_the_still_background():
    """When neither detection finds a surface, the refusal gives the still background's own
    failed tests (random-1070, 5.4 rpm and 11 px a frame, was told its grains "move too
    little between frames"), and says nothing of the grains' speed it did not measure."""
    from drumpiv.pipeline.measure import _motion_words

    n = 10
    none = [SurfaceLine(math.nan, True, 0.01, 0.1, False, 50, 0.5, bed_agreement=0.62)
            for _ in range(n)]
    z = np.zeros((4, 4), np.float32)
    bg = StillBackground(z, z, z.astype(bool), n, (None, (4, 4), 12.0, 120, 0.02))
    c = choose_detector(none, none, bg, kept=["span_curved"] * n)
    assert c.method == "brightness"
    assert "bed agreement" in c.numbers["motion_why"] and "0.62" in c.numbers["motion_why"]
    words = _motion_words(c)
    assert "0 of 10 frames: " + c.numbers["motion_why"] in words
    assert "curved in 10 of them" in words and "too little" not in words
    c = choose_detector(none, none, object())  # no still background: no words of it
    assert "motion_why" not in c.numbers
