"""The surface detector on scenes drawn here from a known interface curve (tests/_frames.py).

Bright beds on dark drums and dark (back-lit) beds on bright ones, steep surfaces, S-shaped
surfaces whose local height and angle at Sigma differ from the chord's, a rolled camera, light
gradients and glare, and a drum whose empty part is as black as the background (no rim in
sight). The truth is the drawn curve: the chord angle of a straight scene is the drawn angle,
and at Sigma the height where the chord's perpendicular through the centre meets the curve
(:meth:`SurfaceScene.sigma_truth`), never anything the detector computed beyond that axis.
"""

import math

import numpy as np
import pandas as pd
import pytest
from _frames import surface_scene

from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.pipeline.measure import (
    CURVED_SURFACE_D,
    FEW_SURFACES_FRACTION,
    RAISED_END_D,
    RAISED_END_FRACTION,
    ROUGH_SURFACE_D,
    surface_warnings,
)
from drumpiv.surface.detect import detect_surface
from drumpiv.surface.series import series_frame, series_row

R_PX = 186.0
M_PER_PX = 0.021 / R_PX  # the reported case: a 42 mm drum on a 400x400 frame
CENTER = (200.3, 199.6)


def _detect(frame, grain_px, roll_deg=0.0, axis_ratio=1.0):
    drum = DrumFrame(CENTER, R_PX, M_PER_PX, roll_deg=roll_deg, axis_ratio=axis_ratio)
    return detect_surface(frame, drum, grain_diameter_m=grain_px * M_PER_PX)


def _errors(n_seeds=4, *, grain_px=8.0, drum_roll_deg=None, drum_axis_ratio=None, **scene):
    """Per seed: chord theta error (deg), chord H error, H_sigma error (grain diameters),
    theta_sigma error (deg), against the drawn truth."""
    out = []
    for seed in range(n_seeds):
        frame, sc = surface_scene(
            (400, 400), CENTER, R_PX, grain_px=grain_px, seed=seed, **scene
        )
        roll = scene.get("roll_deg", 0.0) if drum_roll_deg is None else drum_roll_deg
        q = scene.get("axis_ratio", 1.0) if drum_axis_ratio is None else drum_axis_ratio
        line = _detect(frame, grain_px, roll, q)
        assert line.ok, (scene, seed)
        assert line.rises_to_the_right == scene.get("rises_to_the_right", True)
        H_s, th_s = sc.sigma_truth(line.theta_deg, line.rises_to_the_right, 3.0 * grain_px)
        out.append(
            (
                line.theta_deg - scene["theta_deg"],
                (line.H_m / M_PER_PX - (R_PX - sc.c_px)) / grain_px,
                (line.H_sigma_m / M_PER_PX - H_s) / grain_px,
                line.theta_sigma_deg - th_s,
            )
        )
    return np.array(out)


STRAIGHT = {
    "bright bed, lit rim": dict(theta_deg=30.0),
    "dark bed, back-lit": dict(theta_deg=35.0, bed="dark", rim="dark"),
    "dark bed, no rim": dict(theta_deg=25.0, bed="dark", rim="none", c_px=-30.0),
    "steep 55, bright": dict(theta_deg=55.0, c_px=-10.0),
    "steep 60, bright, cw": dict(theta_deg=60.0, c_px=-20.0, rises_to_the_right=False),
    "steep 60, dark, no rim": dict(theta_deg=60.0, c_px=-20.0, bed="dark", rim="none"),
    "gradient and glare": dict(theta_deg=30.0, gradient=0.3, glare=60.0),
    # one threshold would tilt these by 0.4-0.6 deg: the threshold follows the light
    "ramp +-50 % and strong glare": dict(theta_deg=30.0, gradient=0.5, glare=120.0),
    "back-light falloff +-50 %, dark bed": dict(
        theta_deg=30.0, bed="dark", rim="none", gradient=0.5
    ),
    "glass beads, no rim": dict(
        theta_deg=32.0, rim="none", background=15.0, grain_style="specular", c_px=30.0
    ),
}


@pytest.mark.parametrize("name", list(STRAIGHT))
def test_straight_surfaces_any_polarity_and_steepness(name):
    """Chord theta within 0.3 deg per frame (the design bar), H and H_sigma within 0.15 d,
    theta_sigma within 2 deg per frame (six grains in the window: their roughness)."""
    e = _errors(**STRAIGHT[name])
    assert np.abs(e[:, 0]).max() < 0.3, e[:, 0]
    assert np.abs(e[:, 1]).max() < 0.15, e[:, 1]
    assert np.abs(e[:, 2]).max() < 0.15, e[:, 2]
    assert np.abs(e[:, 3]).max() < 2.0, e[:, 3]


def test_rolled_camera_theta_against_gravity():
    """A camera rolled by 2 deg: with the roll in the DrumFrame theta is within 0.1 deg of the
    angle to gravity (mean of 6 frames; per frame within 0.2 deg); without it, 2 deg off."""
    scene = dict(theta_deg=30.0, roll_deg=2.0, grain_px=6.0)
    e = _errors(6, **scene)
    assert abs(e[:, 0].mean()) < 0.1, e[:, 0]
    assert np.abs(e[:, 0]).max() < 0.2, e[:, 0]
    assert np.abs(e[:, 2]).max() < 0.15, e[:, 2]  # H_sigma too
    e_level = _errors(2, drum_roll_deg=0.0, **scene)
    assert e_level[:, 0].mean() == pytest.approx(2.0, abs=0.2)
    # the other sense: the roll adds to a surface rising to the left
    e_cw = _errors(3, rises_to_the_right=False, **scene)
    assert abs(e_cw[:, 0].mean()) < 0.1, e_cw[:, 0]


def test_rim_ellipse_of_a_tilted_camera_is_corrected():
    """A camera tilted by 18 deg (rim axis ratio 0.95): with the ellipse in the DrumFrame theta
    is within 0.2 deg and H within 0.15 d; ignoring it, theta is ~1.1 deg off."""
    scene = dict(theta_deg=30.0, axis_ratio=0.95, roll_deg=1.0, c_px=10.0)
    e = _errors(3, **scene)
    assert np.abs(e[:, 0]).max() < 0.2, e[:, 0]
    assert np.abs(e[:, 2]).max() < 0.15, e[:, 2]
    e_circle = _errors(1, drum_axis_ratio=1.0, **scene)
    assert abs(e_circle[0, 0]) > 0.8, e_circle


def _s_curve(amplitude_px, sag_px):
    """An S-shaped surface (cohesive or fast drums): convex uphill, concave downhill, plus a
    sag of the middle that the chord's upper fit bridges (the envelope of the ends)."""
    return lambda s: amplitude_px * np.sin(np.pi * s / 170.0) + sag_px * (s / 170.0) ** 2


@pytest.mark.parametrize(
    "bed, amplitude_px, grain_px",
    [("dark", 12.0, 8.0), ("bright", 12.0, 8.0), ("bright", 20.0, 4.5), ("dark", 20.0, 4.5)],
)
def test_s_shaped_surface_local_height_at_sigma(bed, amplitude_px, grain_px):
    """On an S-shaped surface the chord's height at Sigma is off by a fraction of a grain to
    three grain diameters (the real back-lit case: 5.5 % of R); H_sigma is within 0.25 d of
    the drawn curve on Sigma's axis and theta_sigma within 1.5 deg of its local slope. A strongly
    curved surface of fine grains (20 px = 11 % of R, d = 4.5 px) is still found: its
    roughness about a smooth curve is small, whatever its distance to the chord."""
    rim = "none" if bed == "dark" else "lit"
    e = _errors(
        3,
        grain_px=grain_px,
        theta_deg=30.0,
        bed=bed,
        rim=rim,
        height=_s_curve(amplitude_px, 0.8 * amplitude_px),
    )
    # the chord (the smooth curve's least-squares line) is far from the bed at Sigma on the
    # strong S (0.27 d on the 12 px one, 1.5 d before the chord followed the curve) ...
    assert np.abs(e[:, 1]).min() > (0.9 if amplitude_px >= 20 else 0.2)
    assert np.abs(e[:, 2]).max() < 0.25, e[:, 2]  # ... the local height is not
    assert np.abs(e[:, 3]).max() < 1.5, e[:, 3]


def test_no_rim_sequence_bright_bed_on_black():
    """The reported case: a 400x400 sequence of a 42 mm drum, bright bed on black, the empty
    drum as black as the background (no rim), a strongly curved surface of fine grains. The
    interior comes from the DrumFrame and the curvature is not roughness: every frame has a
    surface (the detector before this change found none in these frames)."""
    rows = []
    for k in range(12):
        frame, sc = surface_scene(
            (400, 400),
            CENTER,
            R_PX,
            theta_deg=32.0 + 0.3 * math.sin(k),
            c_px=30.0,
            height=_s_curve(20.0, 16.0),
            grain_px=4.5,
            rim="none",
            background=15.0,
            noise=4.0,
            seed=100 + k,
        )
        line = _detect(frame, 4.5)
        H_s, _ = sc.sigma_truth(line.theta_deg, line.rises_to_the_right, 13.5)
        assert abs(line.H_sigma_m / M_PER_PX - H_s) < 0.25 * 4.5
        rows.append(series_row(k, k / 100.0, line))
    surface = series_frame(rows)
    assert surface["ok"].mean() == 1.0
    # and the run says the chord misses the bed at Sigma
    codes = [w["code"] for w in surface_warnings(surface, 4.5 * M_PER_PX)]
    assert codes == ["surface_curved"]


def test_surface_warnings_thresholds():
    """few_surfaces below FEW_SURFACES_FRACTION of the frames, surface_curved beyond
    CURVED_SURFACE_D grain diameters between H_sigma and the chord's H (either sign)."""
    d = 1e-3
    n = 20
    base = pd.DataFrame(
        {
            "ok": [True] * n,
            "H_m": np.full(n, 0.05),
            "H_sigma_m": np.full(n, 0.05 + 0.4 * d),
            "theta_sigma_deg": np.full(n, 30.0),
        }
    )
    assert surface_warnings(base, d) == []
    few = base.copy()
    few.loc[: int(n * (1 - FEW_SURFACES_FRACTION)) + 1, "ok"] = False
    w = surface_warnings(few, d)
    assert [x["code"] for x in w] == ["few_surfaces"]
    assert "of 20 frames" in w[0]["message"]
    sag = base.copy()
    sag["H_sigma_m"] = 0.05 - (CURVED_SURFACE_D + 0.1) * d
    w = surface_warnings(sag, d)
    assert [x["code"] for x in w] == ["surface_curved"] and "below" in w[0]["message"]
    # surface_rough: the median roughness (px, with the scale) beyond ROUGH_SURFACE_D d
    m_per_px = 0.1 * d
    smooth = base.assign(roughness_px=np.full(n, 0.12 * d / m_per_px))
    assert surface_warnings(smooth, d, m_per_px) == []
    holes = smooth.copy()
    holes.loc[: n // 2 + 1, "roughness_px"] = (ROUGH_SURFACE_D + 0.1) * d / m_per_px
    w = surface_warnings(holes, d, m_per_px)
    assert [x["code"] for x in w] == ["surface_rough"] and "0.40 d" in w[0]["message"]
    assert surface_warnings(holes, d) == []  # no scale given: roughness in px is not judged
    few_holes = smooth.copy()  # a few rough frames do not move the median
    few_holes.loc[: n // 2 - 2, "roughness_px"] = 0.9 * d / m_per_px
    assert surface_warnings(few_holes, d, m_per_px) == []
    # surface_curved from the raised ends: bed above the line over RAISED_END_D in more than
    # RAISED_END_FRACTION of the frames; it explains the roughness (no surface_rough then)
    n_raised = int(RAISED_END_FRACTION * n) + 1
    raised = holes.assign(above_px=0.0)
    raised.loc[: n_raised - 1, "above_px"] = (RAISED_END_D + 0.1) * d / m_per_px
    w = surface_warnings(raised, d, m_per_px)
    assert [x["code"] for x in w] == ["surface_curved"] and "grain row" in w[0]["message"]
    raised.loc[: n_raised - 1, "above_px"] = (RAISED_END_D - 0.1) * d / m_per_px  # too short
    assert [x["code"] for x in surface_warnings(raised, d, m_per_px)] == ["surface_rough"]
    raised.loc[: n_raised - 2, "above_px"] = (RAISED_END_D + 0.1) * d / m_per_px
    raised.loc[n_raised - 1, "above_px"] = 0.0  # in too few frames
    assert [x["code"] for x in surface_warnings(raised, d, m_per_px)] == ["surface_rough"]


def test_no_rim_image_sequence_through_measure_video(tmp_path):
    """The reported case end to end: an image folder (400x400, 100 fps, a 42 mm drum, bright bed
    on black, no rim) with a hand-written calibration. Every pair gets a surface and a PIV field
    (it was 7 of 199), the surface table carries the local surface, and the run warns that the
    chord misses the bed at Sigma."""
    from _frames import write_images

    from drumpiv.pipeline.measure import measure_video
    from drumpiv.pipeline.settings import AnalyzeSettings

    still = surface_scene(
        (400, 400),
        CENTER,
        R_PX,
        theta_deg=32.0,
        c_px=30.0,
        height=_s_curve(20.0, 16.0),
        grain_px=4.5,
        rim="none",
        background=15.0,
        seed=7,  # one packing: the bed is still, PIV gives zeros, the surface is the point
    )[0]
    # the camera's own noise differs from frame to frame (identical frames would be repeats,
    # which the pipeline rightly skips)
    rng = np.random.default_rng(3)
    frames = [
        np.clip(still + rng.normal(0.0, 3.0, still.shape), 0, 255).astype(np.uint8)
        for _ in range(8)
    ]
    folder = write_images(tmp_path / "seq", frames)
    cal = tmp_path / "cal.toml"
    cal.write_text(
        "drum_diameter_m = 0.042\n"
        f"center_px = [{CENTER[0]}, {CENTER[1]}]\n"
        f"radius_px = {R_PX}\n"
        f"m_per_px = {M_PER_PX!r}\n"
        "fps = 100.0\nimage_width_px = 400\nimage_height_px = 400\n"
    )
    s = AnalyzeSettings(
        grain_diameter_m=4.5 * M_PER_PX,
        omega_rad_s=1.0,
        calibration=str(cal),
        fps=100.0,
        jobs=1,
    )
    r = measure_video(folder, s)
    assert r.n_pairs == 7 and r.n_pairs_skipped == 0
    assert r.surface["ok"].all()
    assert {"theta_sigma_deg", "H_sigma_m"} <= set(r.surface.columns)
    # the hand-written calibration has no camera roll: said once, beside the curvature; the
    # frames are one still picture with noise, so the given speed cannot be checked on the
    # deep bed (issue #20): said too
    assert sorted(w["code"] for w in r.warnings) == ["level_unknown", "omega_unmeasured",
                                                     "surface_curved"]


def _chord_truth(sc, fraction=0.8, n=4001):
    """The design's chord angle of a drawn curve, computed apart from the detector: the
    orthogonal least-squares line of the curve's points whose projection falls in the central
    ``fraction`` of that line's chord (the line meeting the drum wall at its ends), refitted
    until it stops moving. Degrees against the true horizontal."""
    s = np.linspace(-sc.radius, sc.radius, n)
    P = sc.point(s).T
    P = P[np.hypot(P[:, 0], P[:, 1]) < sc.radius]
    p0, u = -sc.c_px * sc.n, sc.t.copy()
    for _ in range(200):
        b = float(p0 @ u)
        disc = math.sqrt(b * b - (float(p0 @ p0) - sc.radius**2))
        t0, t1 = -b - disc, -b + disc
        t = (P - p0) @ u
        pad = (1 - fraction) / 2 * (t1 - t0)
        sel = P[(t >= t0 + pad) & (t <= t1 - pad)]
        q0 = sel.mean(axis=0)
        v = np.linalg.svd(sel - q0)[2][0]
        v = v if v @ u > 0 else -v
        moved = float(np.hypot(*(v - u))) + abs(float((q0 - p0) @ np.array([-u[1], u[0]])))
        p0, u = q0 - (q0 @ v) * v, v
        if moved < 1e-12:
            break
    return math.degrees(math.atan2(abs(u[1]), abs(u[0])))


@pytest.mark.parametrize("bed", ["bright", "dark"])
def test_s_shaped_surface_chord_angle(bed):
    """The chord angle theta of an S-shaped surface is the least-squares line of the surface
    over the central 80 % of its chord (the design's, the paper's <theta>), within 0.3 deg.
    A Tukey line takes the S's ends for outliers (-1.3 to -1.5 deg here until the chord of a
    curved interface became the least-squares line of its smooth curve)."""
    rim = "none" if bed == "dark" else "lit"
    errs = []
    for seed in range(3):
        frame, sc = surface_scene(
            (400, 400), CENTER, R_PX, grain_px=8.0, seed=seed, theta_deg=30.0, bed=bed,
            rim=rim, height=_s_curve(12.0, 9.6),
        )
        line = _detect(frame, 8.0)
        assert line.ok
        errs.append(line.theta_deg - _chord_truth(sc))
    errs = np.array(errs)
    assert abs(errs.mean()) <= 0.3, errs


def test_steep_cascading_surface_is_found_in_every_frame():
    """Issue #19 part 2: a steep (57 deg chord), strongly bowed surface, as the GranuDrum
    digital twin shows at 30 rpm (400x400 px, bright bed on black, no rim). Its chord leaves
    bed above and drum below it (the line's bed agreement is at the 0.85 bar: 0.851-0.860,
    under it before the chord of a curved interface followed the smooth curve), yet a person
    draws the surface in every frame: the detector checks it against the smooth interface."""
    from drumpiv.synthetic.labcam import LabCamera, LabScene, lab_truth

    d = 0.28 * 0.025
    sc = LabScene(width_px=400, height_px=400, radius_frac=0.5, duration_s=1.0, theta_deg=60.0,
                  h_over_r=1.0, omega_rpm=10, grain_diameter_m=d, curve_bow_m=8 * d,
                  curve_s_m=3 * d, rim="none", fps=100, seed=2)
    cam = LabCamera(sc)
    truth = lab_truth(sc, cam)
    drum = DrumFrame(tuple(truth["center_px"]), truth["radius_px"], truth["m_per_px"])
    lines = [detect_surface(cam.frame(k * 0.05, k), drum, grain_diameter_m=d) for k in range(12)]
    assert all(ln.ok for ln in lines)
    assert np.median([ln.bed_agreement for ln in lines]) < 0.87  # the chord alone is marginal
    H = np.array([ln.H_sigma_m for ln in lines])
    assert np.all(np.abs(H - truth["H_sigma_m"]) < 0.03 * truth["H_sigma_m"])
    rows = [series_row(k, k / sc.fps, ln) for k, ln in enumerate(lines)]
    codes = [w["code"] for w in surface_warnings(series_frame(rows), d)]
    assert "surface_curved" in codes  # the summary flags the shape


@pytest.mark.parametrize("theta_deg, bow_d, s_d", [(65.0, 8.0, 3.0), (60.0, 2.0, 6.0)],
                         ids=["steeper-bow", "s-shape"])
def test_steeper_and_s_shaped_surfaces_are_found_in_every_frame(theta_deg, bow_d, s_d):
    """Issue #19 part 2: steeper (65 deg on Sigma) with the same 8 d bow, and an S of 6 d (2 d
    of bow): a surface in every frame, H_Sigma within 3 % of labcam's truth, flagged curved.
    The chord angle is not asserted: on these it is 1-2 deg off lab_truth's (63.5 against
    62.2, 51.8 against 53.7 in the frames measured)."""
    from drumpiv.synthetic.labcam import LabCamera, LabScene, lab_truth

    d = 0.28 * 0.025
    sc = LabScene(width_px=400, height_px=400, radius_frac=0.5, duration_s=1.0,
                  theta_deg=theta_deg, h_over_r=1.0, omega_rpm=10, grain_diameter_m=d,
                  curve_bow_m=bow_d * d, curve_s_m=s_d * d, rim="none", fps=100, seed=2)
    cam = LabCamera(sc)
    truth = lab_truth(sc, cam)
    drum = DrumFrame(tuple(truth["center_px"]), truth["radius_px"], truth["m_per_px"])
    lines = [detect_surface(cam.frame(k * 0.05, k), drum, grain_diameter_m=d) for k in range(12)]
    assert all(ln.ok for ln in lines)
    H = np.array([ln.H_sigma_m for ln in lines])
    assert np.all(np.abs(H - truth["H_sigma_m"]) < 0.03 * truth["H_sigma_m"])
    rows = [series_row(k, k / sc.fps, ln) for k, ln in enumerate(lines)]
    codes = [w["code"] for w in surface_warnings(series_frame(rows), d)]
    assert "surface_curved" in codes


def test_fine_powder_keeps_the_local_surface():
    """Issue #19: a powder finer than a pixel (the real GranuDrum image, 0.15 mm) must not
    lose theta_Sigma and H_Sigma: the window around Sigma does not shrink below 0.1 R."""
    from drumpiv.synthetic.synth import drum_frame

    frame, truth = drum_frame((480, 640), theta_deg=30, rotation="ccw", h_over_r=0.9,
                              grain_diameter_px=2.5, seed=1)
    drum = DrumFrame(truth.center_px, truth.radius_px, 1e-3)
    for given_px in (2.5, 0.5):  # the grains as drawn, and a powder's true size
        line = detect_surface(frame, drum, grain_diameter_m=given_px * 1e-3)
        assert line.ok and line.n_sigma >= 20
        assert abs(line.theta_sigma_deg - 30.0) < 1.0
        assert abs(line.H_sigma_m / 1e-3 - truth.H_px) < 1.0
