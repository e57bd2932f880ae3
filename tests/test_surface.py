"""Free surface per frame, rotation sense, regime: known truth recovered on synthetic frames."""

import math

import numpy as np
import pandas as pd
import pytest
from _frames import drum_frame as lattice_frame
from _frames import write_images

from drumpiv.camera.drum_frame import DrumFrame, rotation_from_rise, surface_coordinates
from drumpiv.camera.video import open_frames
from drumpiv.errors import InputError
from drumpiv.figures.surface import plot_theta
from drumpiv.surface.detect import chord_px, detect_surface
from drumpiv.surface.regime import classify_regime
from drumpiv.surface.series import rotation_sense, surface_series
from drumpiv.synthetic.synth import drum_frame

R_M = 0.14  # the paper's drum radius: only sets the scale


def _drum(truth):
    return DrumFrame(truth.center_px, truth.radius_px, R_M / truth.radius_px)


@pytest.mark.parametrize("rotation", ["ccw", "cw"])
@pytest.mark.parametrize("h_over_r", [0.7, 1.3])
@pytest.mark.parametrize("theta_deg", [15.0, 25.0, 35.0, 45.0])
def test_theta_within_0p3_deg_and_H(theta_deg, h_over_r, rotation):
    """Ten frames (ten packings, as in a short video) of a random bed of shaded grains with
    d/R = 0.076 (the paper's drum has 0.086): the mean angle is within 0.3 deg; one frame alone
    scatters by ~0.4 deg RMS, the roughness of the grains' top layer."""
    errs, dH = [], []
    for seed in range(10):
        frame, truth = drum_frame(
            (240, 320),
            theta_deg=theta_deg,
            rotation=rotation,
            h_over_r=h_over_r,
            grain_diameter_px=8.0,
            seed=1000 + seed + int(10 * theta_deg),
        )
        d = _drum(truth)
        line = detect_surface(frame, d, grain_diameter_m=8.0 * d.m_per_px)
        assert line.ok
        assert line.rotation == rotation
        errs.append(line.theta_deg - theta_deg)
        dH.append(line.H_m / d.m_per_px - truth.H_px)
    assert abs(np.mean(errs)) < 0.3, errs
    assert np.sqrt(np.mean(np.square(errs))) < 0.8, errs
    # H: the line rests on the top grains, as the truth's line does (within 0.15 d)
    assert abs(np.mean(dH)) < 0.15 * 8.0, dH


@pytest.mark.parametrize("bit_depth", [8, 16])
def test_single_frame_within_0p3_deg_with_finer_grains(bit_depth):
    """One frame alone is within 0.3 deg when grains are finer (d/R = 0.038, 480x640)."""
    for theta, rot, h in [(18.0, "ccw", 0.8), (41.0, "cw", 1.2), (30.0, "cw", 0.7)]:
        frame, truth = drum_frame(
            (480, 640),
            theta_deg=theta,
            rotation=rot,
            h_over_r=h,
            grain_diameter_px=8.0,
            seed=1,
            bit_depth=bit_depth,
        )
        assert frame.dtype == (np.uint16 if bit_depth == 16 else np.uint8)
        d = _drum(truth)
        line = detect_surface(frame, d, grain_diameter_m=8.0 * d.m_per_px)
        assert line.ok and line.rotation == rot
        assert line.theta_deg == pytest.approx(theta, abs=0.3)


def test_lone_grains_above_the_surface_are_ignored():
    center, radius = (161.3, 118.7), 101.4
    d = DrumFrame(center, radius, R_M / radius)
    for rises in (True, False):
        frame = lattice_frame(
            center=center,
            radius=radius,
            theta_deg=33.0,
            rises_to_the_right=rises,
            c_px=15.0,
            grain_px=6.0,
            lone_grains=12,
            seed=5,
        )
        line = detect_surface(frame, d, grain_diameter_m=6.0 * d.m_per_px)
        assert line.ok and line.rises_to_the_right == rises
        assert line.theta_deg == pytest.approx(33.0, abs=0.3)
        assert line.c_m / d.m_per_px == pytest.approx(15.0, abs=1.0)
        assert line.H_m == pytest.approx(d.radius_m - line.c_m)


def test_signs_c_and_H_follow_the_conventions():
    for h_over_r in (0.6, 1.4):
        frame, truth = drum_frame(
            (240, 320),
            theta_deg=30.0,
            rotation="ccw",
            h_over_r=h_over_r,
            grain_diameter_px=6.0,
            seed=1,
        )
        d = _drum(truth)
        line = detect_surface(frame, d, grain_diameter_m=6.0 * d.m_per_px)
        assert np.sign(line.c_m) == np.sign(1.0 - h_over_r)  # c > 0 below half full
        # the chord's end points lie on the rim and on the surface z = H of geometry's frame
        for x, y in chord_px(line, d):
            X, Y = d.to_drum(x, y)
            assert math.hypot(X, Y) == pytest.approx(d.radius_m, rel=1e-6)
            _, z = surface_coordinates(X, Y, line.theta_rad, line.rotation, d.radius_m)
            assert z == pytest.approx(line.H_m, abs=1e-9)


def test_empty_or_blank_frame_is_not_ok():
    frame, truth = drum_frame((240, 320), seed=0)
    d = _drum(truth)
    assert not detect_surface(np.zeros_like(frame), d).ok
    noise = np.random.default_rng(0).integers(0, 255, frame.shape, dtype=np.uint8)
    assert not detect_surface(noise, d).ok


def test_series_from_an_image_folder_and_rotation(tmp_path):
    frames, truths = zip(
        *[
            drum_frame(
                (240, 320),
                theta_deg=30.0 + k,
                rotation="cw",
                h_over_r=0.9,
                grain_diameter_px=6.0,
                seed=k,
            )
            for k in range(6)
        ],
        strict=True,
    )
    src = open_frames(write_images(tmp_path / "imgs", frames), fps=20.0)
    d = _drum(truths[0])
    df = surface_series(src, d, grain_diameter_m=6.0 * d.m_per_px)
    assert list(df.columns[:5]) == ["frame", "time_s", "theta_deg", "H_m", "ok"]
    assert df["frame"].tolist() == list(range(6))
    np.testing.assert_allclose(df["time_s"], np.arange(6) / 20.0)
    np.testing.assert_allclose(df["theta_deg"], [30.0 + k for k in range(6)], atol=0.8)
    assert df["ok"].all() and df.attrs["units"]["theta_deg"] == "deg"
    assert rotation_sense(df) == "cw"
    assert rotation_sense(df, "ccw") == "ccw"  # forced
    part = surface_series(src, d, frames=range(2, 5))
    assert part["frame"].tolist() == [2, 3, 4]
    out = plot_theta(df, tmp_path / "theta.png")
    assert out.stat().st_size > 1000


def test_rotation_sense_needs_a_surface():
    df = pd.DataFrame({"ok": [False, False], "rises_to_the_right": [True, False]})
    with pytest.raises(InputError, match="no frame"):
        rotation_sense(df)
    df = pd.DataFrame({"ok": [True, True], "rises_to_the_right": [True, False]})
    with pytest.raises(InputError, match="--rotation"):
        rotation_sense(df)
    assert rotation_from_rise(True) == "ccw"


# -- regime ---------------------------------------------------------------------------------
FPS = 60.0


def _t(n=1200):
    return np.arange(n) / FPS


def test_sawtooth_is_slumping():
    t = _t()
    rng = np.random.default_rng(0)
    period = 0.8  # s: slow rise by 4 deg, sudden drop
    theta = 32.0 + 4.0 * ((t / period) % 1.0) + rng.normal(0, 0.2, t.size)
    v = classify_regime(theta, t)
    assert v.regime == "slumping", v
    assert v.period_s == pytest.approx(period, rel=0.1)
    assert v.sawtooth_skew < -1.0
    assert v.theta_mean_deg == pytest.approx(34.0, abs=0.2)


def test_steady_is_rolling():
    t = _t()
    rng = np.random.default_rng(1)
    theta = 30.0 + rng.normal(0, 0.6, t.size)
    # with slow smooth wander too (a real surface breathes)
    theta += 0.4 * np.sin(2 * np.pi * t / 7.0)
    v = classify_regime(theta, t)
    assert v.regime == "rolling", v
    assert v.theta_std_deg == pytest.approx(0.6, abs=0.2)


def test_a_periodic_but_symmetric_wave_is_not_slumping():
    t = _t()
    theta = 30.0 + 2.0 * np.sin(2 * np.pi * t / 0.8)
    assert classify_regime(theta, t).regime != "slumping"


def test_unsteady_and_cataracting():
    t = _t()
    rng = np.random.default_rng(2)
    wild = 35.0 + np.cumsum(rng.normal(0, 0.6, t.size))  # random walk: large, aperiodic
    assert classify_regime(wild, t).regime == "unsteady"
    mostly_missing = np.where(rng.random(t.size) < 0.7, np.nan, 30.0)
    assert classify_regime(mostly_missing, t).regime == "unsteady"
    steady = 30.0 + rng.normal(0, 0.3, t.size)
    v = classify_regime(steady, t, R_m=0.14, omega_rad_s=10.0)  # Froude 1.4
    assert v.regime == "cataracting" and v.froude > 1
    curved = classify_regime(steady, t, curvature_1_m=np.full(t.size, 8.0), R_m=0.14)
    assert curved.regime == "cataracting" and curved.curvature_R == pytest.approx(1.12)


def test_a_curved_surface_of_a_slow_drum_is_rolling_and_flagged():
    """|k| R = 1.1 (an S or a bow) at Froude 0.009 (0.78 rad/s, R = 0.14 m): grains are not
    thrown at such speeds (cataracting sets in near 0.1), the flow rolls on a curved surface:
    flagged, not refused."""
    t = _t()
    steady = 30.0 + np.random.default_rng(5).normal(0, 0.3, t.size)
    v = classify_regime(steady, t, curvature_1_m=np.full(t.size, 8.0), R_m=0.14,
                        omega_rad_s=0.78)
    assert v.froude < 0.01
    assert v.regime == "rolling" and v.curved, v
    assert "curved" in v.reason and "1.12" in v.reason


def _resolved_sawtooth(fps, R=0.14, omega=0.05, drop_deg=4.0, drop_s=0.15, n_periods=6):
    """theta of a slumping drum as physics allows it: the bed rises with the drum at Omega,
    then avalanches down by ``drop_deg`` over ``drop_s`` (grains accelerate from rest)."""
    rise_s = math.radians(drop_deg) / omega
    period = rise_s + drop_s
    t = np.arange(0.0, n_periods * period, 1.0 / fps)
    ph = t % period
    theta = np.where(ph < rise_s, 32.0 + np.degrees(omega * ph),
                     32.0 + drop_deg * (1.0 - (ph - rise_s) / drop_s))
    return t, theta, period


def test_slumping_needs_drops_grains_can_make():
    """A saw-tooth whose drops are resolved (4 deg over 0.15 s at 60 fps) is slumping with R
    and Omega given; the same saw-tooth with each drop in one frame (7 deg: the chord's end
    moves 17 mm in 1/60 s, free fall from rest 1.4 mm) is the detector's steps, no flow's."""
    t, theta, period = _resolved_sawtooth(60.0)
    rng = np.random.default_rng(6)
    noisy = theta + rng.normal(0, 0.1, t.size)
    v = classify_regime(noisy, t, R_m=0.14, omega_rad_s=0.05)
    assert v.regime == "slumping", v
    assert v.n_jumps == 0 and v.period_s == pytest.approx(period, rel=0.1)
    # 60 frames of a rolling surface whose detector steps down by 7 deg and creeps back
    t1 = np.arange(60) / 60.0
    th = 40.0 + rng.normal(0, 0.2, 60)
    for k0 in (12, 30, 48):
        th[k0:k0 + 10] -= 7.0 * (1.0 - np.arange(10) / 10.0)
    old = classify_regime(th, t1)  # no drum: no test of the grains' speed
    assert old.regime == "slumping", old
    v = classify_regime(th, t1, R_m=0.14, omega_rad_s=0.43, H_m=np.full(60, 0.12))
    assert v.regime == "rolling" and v.n_jumps == 3, v
    assert v.jump_max_deg == pytest.approx(7.0, abs=1.0)
    assert "faster than grains can move" in v.reason


def test_series_from_a_compressed_mp4_with_time_range(tmp_path):
    """mp4 compression (mp4v) and a time range: absolute frame indices, theta still recovered."""
    from drumpiv.synthetic.drawing import write_frames

    truths = []

    def frames():
        for k in range(20):
            f, t = drum_frame(
                (240, 320),
                theta_deg=28.0,
                rotation="ccw",
                h_over_r=1.15,
                grain_diameter_px=8.0,
                seed=100 + k,
            )
            truths.append(t)
            yield f

    path, _ = write_frames(tmp_path / "run.mp4", frames(), fps=25.0)
    src = open_frames(path, start_s=0.2, duration_s=0.6)  # frames 5..19
    d = _drum(truths[0])
    df = surface_series(src, d, grain_diameter_m=8.0 * d.m_per_px)
    assert df["frame"].tolist() == list(range(5, 20))
    np.testing.assert_allclose(df["time_s"], np.arange(5, 20) / 25.0)
    assert df["ok"].all()
    assert df["theta_deg"].mean() == pytest.approx(28.0, abs=0.3)
    assert rotation_sense(df) == "ccw"
    v = classify_regime(
        df["theta_deg"],
        df["time_s"],
        ok=df["ok"],
        curvature_1_m=df["curvature_1_m"],
        R_m=d.radius_m,
    )
    assert v.curvature_R < 0.5  # a straight surface is not mistaken for a cataracting one


def test_dark_grains_on_a_bright_drum():
    """A back-lit drum (dark bed, bright empty part) is read the same, by default."""
    frame, truth = drum_frame(
        (480, 640), theta_deg=27.0, rotation="cw", h_over_r=0.9, grain_diameter_px=8.0, seed=2
    )
    d = _drum(truth)
    kw = {"grain_diameter_m": 8.0 * d.m_per_px}
    lit, backlit = detect_surface(frame, d, **kw), detect_surface(255 - frame, d, **kw)
    assert backlit.ok and backlit.rotation == "cw"
    assert backlit.theta_deg == pytest.approx(lit.theta_deg, abs=0.05)
    assert backlit.theta_deg == pytest.approx(27.0, abs=0.3)
    assert not detect_surface(255 - frame, d, bed="bright", **kw).ok


def test_regime_through_the_detector(tmp_path):
    """Frames whose surface angle follows a saw-tooth (slumping) or stays put (rolling),
    measured by detect_surface frame by frame, then classified."""
    fps, n = 30.0, 36
    t = np.arange(n) / fps
    series = {
        "slumping": 31.0 + 5.0 * ((t / 0.4) % 1.0),  # slow rise, sudden avalanche, 0.4 s
        "rolling": np.full(n, 33.0),
    }
    for expected, theta in series.items():
        rows = []
        for k, th in enumerate(theta):
            frame, truth = drum_frame(
                (240, 320),
                theta_deg=float(th),
                rotation="ccw",
                h_over_r=0.9,
                grain_diameter_px=6.0,
                seed=k,
            )
            d = _drum(truth)
            rows.append(detect_surface(frame, d, grain_diameter_m=6.0 * d.m_per_px).theta_deg)
        v = classify_regime(np.array(rows), t)
        assert v.regime == expected, v


def test_a_short_noisy_series_is_not_slumping():
    """Half a second (30 frames) of a rolling surface of coarse grains, theta as the detector
    measured it on the synthetic video of test_analyze: grain-scale noise gives an
    autocorrelation peak of 0.31, which a 30-sample estimate cannot tell from 0 (its scatter
    is ~0.18); a real saw-tooth over the same 30 frames still is slumping."""
    theta = np.array(
        [32.64, 32.19, 31.87, 32.25, 32.55, 31.51, 31.93, 31.48, 31.85, 32.14, 32.39, 32.84,
         32.41, 31.42, 32.15, 32.84, 31.16, 31.48, 31.8, 31.97, 32.31, 31.82, 32.52, 32.39,
         32.05, 32.11, 31.96, 31.97, 32.25, 30.49]
    )
    t = np.arange(theta.size) / 60.0
    v = classify_regime(theta, t)
    assert v.autocorr_peak > 0.3 and abs(v.sawtooth_skew) > 1.0  # the old rule's slumping
    assert v.regime == "rolling", v
    rng = np.random.default_rng(4)
    saw = 32.0 + 4.0 * ((np.arange(30) / 10.0) % 1.0) + rng.normal(0, 0.2, 30)
    assert classify_regime(saw, t).regime == "slumping"


def test_why_no_surface_names_the_failed_tests_and_their_measures():
    """issue #19, part 3: the refusal names which test failed and by how much."""
    from drumpiv.surface.detect import SurfaceLine, why_no_surface

    def line(**kw):
        base = dict(theta_rad=0.5, rises_to_the_right=True, c_m=0.0, H_m=0.1, ok=False,
                    n_inliers=40, residual_px=1.0, bed_agreement=0.95, roughness_px=2.0)
        return SurfaceLine(**{**base, **kw})

    grey_back = [line(bed_agreement=a) for a in (0.38, 0.40, 0.42)]
    msg = why_no_surface(grey_back, grain_px=20.0)
    assert "bed agreement" in msg and "0.40 in 3 of 3 frames, 0.85 needed" in msg
    assert "roughness" not in msg and "columns" not in msg
    rough = [line(roughness_px=60.0), line(n_inliers=0, bed_agreement=float("nan"))]
    msg = why_no_surface(rough, grain_px=20.0)
    assert "roughness 3.0 d in 1 of 2 frames, 1.5 d allowed" in msg
    assert "no bed edge was found across the drum in 1 of 2 frames" in msg
    assert "columns" not in why_no_surface([line(n_inliers=30)], grain_px=20.0)
    assert "5 interface columns" in why_no_surface([line(n_inliers=5)], grain_px=20.0)


def _labcam_thetas(scene, n_frames, **kw):
    """Per-frame theta error (deg) of the detector on ``n_frames`` of a labcam scene, against
    labcam's own chord, on the drum and glare mask its truth gives (as the analysis would)."""
    from drumpiv.surface.glare import static_glare
    from drumpiv.synthetic.labcam import LabCamera, lab_truth

    cam = LabCamera(scene)
    tr = lab_truth(scene, cam)
    frames = [np.asarray(cam.frame(i / scene.fps, i)) for i in range(0, 4 * n_frames, 4)]
    frames = [f if f.ndim == 2 else f.mean(axis=2).astype(np.uint8) for f in frames]
    el = tr["rim_ellipse"]
    drum = DrumFrame(tuple(tr["center_px"]), tr["radius_px"], tr["m_per_px"],
                     roll_deg=tr["roll_deg"], axis_ratio=el["axis_ratio"],
                     ellipse_angle_deg=el["angle_deg"])
    excl = static_glare(frames, drum, tr["d_px"])
    lines = [detect_surface(f, drum, grain_diameter_m=tr["d_m"], mask=excl, **kw)
             for f in frames]
    return np.array([ln.theta_deg - tr["theta_deg"] for ln in lines if ln.ok])


@pytest.mark.parametrize("seed", [10, 28])
def test_grains_of_unequal_brightness_do_not_tilt_the_line(seed):
    """Random scenes 010 and 028 (labcam: 13-20 px grains of levels drawn over 0.4-0.85 on a
    grey back, 1 s): their top row's dimmer grains stay gathered at one end, and one
    threshold crosses a dim grain's edge lower, which tilts the line (15 frames over the
    second, median against labcam's chord: 010 -0.45 deg, 028 +0.28). Each grain's own edge
    (``edge_fraction``) gives the chord's slope; the bench's bar on theta is 0.3 deg."""
    from drumpiv.synthetic.labcam import random_scene

    scene = random_scene(seed)
    err = _labcam_thetas(scene, 15)
    assert len(err) >= 10
    assert abs(np.median(err)) <= 0.3
    if seed == 10:  # the case is about it: the threshold alone tilts the line past the bar
        assert abs(np.median(_labcam_thetas(scene, 15, edge_fraction=None))) > 0.3
