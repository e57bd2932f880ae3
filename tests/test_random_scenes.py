"""The random stressor suite (issue #19): every stressor drawn at once, from fixed seeds.

The scenes are :func:`drumpiv.synthetic.labcam.random_scene`'s (drawn apart from drumpiv's
renderers); each runs ``calibrate`` then ``analyze`` as a new user would
(:func:`_robustness.run_case`) and is scored against its truth (:func:`_robustness.score`).
The acceptance of the issue -- at least 95 % of the scenes within every bar, none silently
wrong -- is not met by today's brightness-based surface detector; the acceptance tests are
strict xfails that record the measured verdicts, so that the detector that meets them turns
them into failures that ask for the mark to go.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from _robustness import (
    RANDOM_FAST,
    RANDOM_PASS_FRACTION,
    RANDOM_SLOW,
    describe,
    random_summary,
    run_case,
    score,
)

from drumpiv.synthetic.labcam import RANDOM_STRESSORS, LabCamera, random_scene


def test_a_seed_gives_one_scene():
    assert random_scene(7) == random_scene(7)
    assert random_scene(7) != random_scene(8)


def test_the_strengths_cover_the_space():
    """Over the slow suite's seeds every stressor is absent in some scenes and strong
    (>= 0.5) in several, and scenes hold several stressors at once."""
    scenes = [random_scene(c.seed, hd_fraction=c.hd_fraction) for c in RANDOM_SLOW]
    st = np.array([[s.extra["strengths"][k] for k in RANDOM_STRESSORS] for s in scenes])
    assert np.all((st >= 0) & (st <= 1 + 1e-9)), "strengths outside [0, 1]"
    strong = (st >= 0.5).sum(axis=0)
    absent = (st == 0).sum(axis=0)
    for name, n_strong, n_absent in zip(RANDOM_STRESSORS, strong, absent, strict=True):
        if name != "noise":  # the sensor always has some noise
            assert n_absent >= 10, f"{name} is nearly always present ({n_absent} absent)"
        assert n_strong >= 5, f"{name} is strong in only {n_strong} of {len(scenes)} scenes"
    assert np.median((st >= 0.5).sum(axis=1)) >= 3, "too few stressors at once"
    sizes = {(s.width_px, s.height_px) for s in scenes}
    assert sizes == {(640, 360), (1280, 720)}


def _bed_and_back(scene):
    """Mean grey (0..1) of the deep bed and of the empty back on one drawn frame, from the
    scene's own geometry (pixels well inside each region)."""
    cam = LabCamera(scene)
    f = cam.frame(0.0, 0).astype(float) / 255
    grey = f if f.ndim == 2 else f @ np.array([0.299, 0.587, 0.114])
    ez = cam.ez
    X = cam.xx - cam.cx
    Y = cam.cy - cam.yy
    zeta = X * ez[0] + Y * ez[1] + cam.R  # height above the wall along e_z
    H = scene.H_sigma_m * scene.px_per_m
    inside = cam.rr < 0.9 * cam.R
    d = scene.grain_diameter_m * scene.px_per_m
    bed = inside & (zeta < H - 3 * d)
    back = inside & (zeta > H + 2 * d)
    return float(grey[bed].mean()), float(grey[back].mean())


def test_grains_barely_brighter_than_the_back_are_drawn_so():
    """The bed's brightness above the back, measured on the frame's pixels (not read from the
    parameters), follows the drawn grain level above the back, down to low contrasts.
    Checked on glare-free, front-lit, evenly lit grey scenes."""
    drawn, measured = [], []
    for seed in range(300):
        sc = random_scene(seed)
        if (sc.glare_items or sc.backlit or sc.colour != "grey" or sc.light_gradient
                or sc.vignetting):
            continue
        bed, back = _bed_and_back(sc)
        back_level = float(np.mean(sc.back_rgb))
        lo, hi = sc.grain_levels
        assert bed - back > 0, f"seed {sc.seed}: the bed is not brighter than the back"
        # grains cover part of the bed, the rest shows the back; shading only darkens
        assert bed - back < hi - back_level + 0.05, f"seed {sc.seed}: bed brighter than drawn"
        drawn.append(0.5 * (lo + hi) - back_level)
        measured.append(bed - back)
        if len(drawn) >= 8:
            break
    assert len(drawn) >= 5
    assert np.corrcoef(drawn, measured)[0, 1] > 0.8, list(zip(drawn, measured, strict=True))


def _run_suite(cases, tmp_path_factory):
    rows = []
    for case in cases:
        work = tmp_path_factory.mktemp(case.name)
        r = score(case, run_case(case, work, jobs=1))
        rows.append(r)
    return rows, random_summary(rows)


def _acceptance(rows, summary):
    lines = [f"{r['case']}: {describe(r)[:200]}" for r in rows if r["verdict"] != "pass"]
    detail = (f"{summary['within_bars']} of {summary['n']} within the bars "
              f"({summary['within_bars_fraction']:.0%}), verdicts {summary['verdicts']}:\n"
              + "\n".join(lines))
    assert summary["silently_wrong"] == 0, "silently wrong or crashed:\n" + detail
    assert summary["within_bars_fraction"] >= RANDOM_PASS_FRACTION, detail
    assert not math.isnan(summary["within_bars_fraction"])


def _scored(fit_err: dict, warnings: list[str]) -> dict:
    """The score of a made-up run: the truth's own profile and rim, a fit off by ``fit_err``
    (z0/H added, lambda/H relative), and ``warnings``."""
    import pandas as pd

    H, d = 0.12, 0.012
    z = np.linspace(0.0, H, 121)
    v = 0.1 * (z / H - 0.7)
    truth = {"H_sigma_m": H, "H_m": H, "d_m": d, "R_m": 0.14, "theta_deg": 30.0,
             "theta_sigma_deg": 30.0, "z0_over_H": 0.88, "lambda_over_H": 0.4,
             "profile_z_m": list(z), "profile_vx_m_s": list(v), "center_px": [320.0, 180.0],
             "radius_px": 150.0, "roll_deg": 0.0, "width_px": 640, "height_px": 360,
             "n_frames": 90, "rim_ellipse": {"axis_ratio": 1.0}}
    zb = (np.arange(19) + 0.5) * 0.5 * d
    fit = {"theta_deg": 30.0, "H_m": H, "H_sigma_m": H,
           "z0_over_H": 0.88 + fit_err.get("z0", 0.0),
           "lambda_over_H": 0.4 * (1 + fit_err.get("lambda", 0.0))}
    res = {"truth": truth, "commands": [], "calibrate": {"exit": 0}, "analyze": {"exit": 0},
           "calibration": {"center_px": [320.0, 180.0], "radius_px": 150.0},
           "fit": fit, "profile": pd.DataFrame({"z_m": zb, "vx_m_s": 0.1 * (zb / H - 0.7)}),
           "run": {"warnings": [{"code": c, "message": ""} for c in warnings]}}
    return score(RANDOM_SLOW[0], res)


def test_fit_uncertain_excuses_the_fit_bars_only():
    """A z0/H or lambda/H off by more than the bars is warned when the analyzer said the fit
    does not pin them (fit_uncertain); it is still silent without, and fit_uncertain excuses
    no other bar (random-1014: z0/H +0.050 under z0/H +- 0.032, was FAIL)."""
    assert _scored({}, [])["verdict"] == "pass"
    assert _scored({"z0": 0.05}, [])["verdict"] == "FAIL"
    assert _scored({"z0": 0.05, "lambda": 0.25}, ["fit_uncertain"])["verdict"] == "warned"
    assert _scored({"z0": 0.05}, ["omega_mismatch"])["verdict"] == "FAIL"
    s = _scored({"z0": 0.05}, ["fit_uncertain"])
    assert s["failed_bars"] == ["fit"]


@pytest.mark.xfail(strict=True, reason=(
    "issue #19 open: measured 2026-12-25 (session 9) on these 30 seeds, 14 within the bars "
    "(13 and 8 earlier that day, 5 on 2026-12-24, 0 on 2026-12-22), 14 warned, 2 "
    "refused (005: too few bins for the fit, H = 3.4 d; 025: a curved envelope of grains that "
    "hardly move), none silently wrong: bench/robustness.md, 'Random scenes'; the bar is 95 %"))
def test_random_scenes_fast(tmp_path_factory):
    _acceptance(*_run_suite(RANDOM_FAST, tmp_path_factory))


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="issue #19 open (see test_random_scenes_fast)")
def test_random_scenes_slow(tmp_path_factory):
    _acceptance(*_run_suite(RANDOM_SLOW, tmp_path_factory))


def test_a_refusal_for_no_surface_names_the_measured_cause(tmp_path):
    """A drum with no bed in it (its rim and its back only, drawn here): the refusal says the
    drum was found and which of the detectors' tests failed by how much (issue #19, part 3),
    not "is the drum detected right?". (Random seed 3, the grey-backed drum this test used
    until 2026-12-25, is now measured: no scene of the suite is refused for want of a surface.)
    """
    import subprocess
    import sys

    import cv2
    from _videos import write_ffmpeg

    rng = np.random.default_rng(0)
    frames = []
    for _ in range(40):
        img = np.full((360, 640), 30, np.uint8)
        cv2.circle(img, (320, 180), 160, 200, 10)  # the rim
        cv2.circle(img, (320, 180), 150, 90, -1)  # the back of an empty drum
        frames.append(np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8))
    video = tmp_path / "empty.mp4"
    write_ffmpeg(video, frames, fps=30.0, codec="libx264", bitrate="8M")
    res = subprocess.run(
        [sys.executable, "-m", "drumpiv", "analyze", str(video), "--drum-diameter", "0.28",
         "--grain-diameter", "0.01", "--omega-rpm", "4", "--out", str(tmp_path / "out"),
         "--no-figures"], capture_output=True, text=True, timeout=300)
    msg = " ".join(res.stderr.split())
    assert res.returncode == 1, msg
    assert "no free surface" in msg
    assert "is the drum detected right" not in msg
    assert "the drum is in place" in msg and "Why: " in msg
    assert "bed agreement" in msg and "needed" in msg, msg
    assert "what does not move" in msg, msg  # the motion detector's own verdict is said too
