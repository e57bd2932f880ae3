"""The lab-camera generator's own correctness (drumpiv.synthetic.labcam), checked by independent
means.

Each truth the generator claims is measured back on what it drew or wrote: the rim's step edge
on radial intensity profiles, the grains' displacement between two frames by cross-correlation
along a row, the level edge's angle from its pixels, the container timestamps read back by
OpenCV, the isoluminant colours through OpenCV's own grey conversion, the model profile
against the paper's equation written out again here.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import cv2
import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from drumpiv.synthetic.labcam import (
    ISOLUMINANT_RGB,
    LabCamera,
    LabScene,
    chord_line,
    model_profile,
    stressor_scene,
    write_lab_video,
)

BASE = LabScene(width_px=640, height_px=360, duration_s=0.5, noise=0.0)
DESIGN_KEYS = ("theta_deg", "H_m", "R_m", "omega_rad_s", "rotation", "px_per_m", "center_px",
               "radius_px", "fps", "profile_z_m", "profile_vx_m_s", "k", "xi", "z_s_m",
               "lambda_m", "z0_over_H", "lambda_over_H", "drum_diameter_m", "d_m")


def _grey(frame):
    return frame if frame.ndim == 2 else cv2.cvtColor(frame[..., ::-1], cv2.COLOR_BGR2GRAY)


def _edge_radius(img, c, phi, r0, r1, lo, hi, n=400):
    """Radius where the profile along angle ``phi`` (image coordinates) crosses (lo + hi)/2."""
    r = np.linspace(r0, r1, n)
    x = c[0] + r * math.cos(phi)
    y = c[1] + r * math.sin(phi)
    p = map_coordinates(img.astype(float), [y, x], order=1)
    half = (lo + hi) / 2
    s = np.sign(p - half)
    i = np.flatnonzero(np.diff(s) != 0)[0]
    return r[i] + (half - p[i]) / (p[i + 1] - p[i]) * (r[i + 1] - r[i])


def _upper_angles(n=24):
    # rays through the empty upper part of the drum (the bed lies below), y down
    return np.linspace(-math.pi * 0.85, -math.pi * 0.15, n)


@pytest.mark.parametrize("rim", ["bright", "dark", "ribs"])
def test_rim_step_edge_is_at_the_true_radius(rim):
    sc = replace(BASE, rim=rim, rib_height_m=0.002, edge_blur_px=1.0)
    cam = LabCamera(sc)
    img = _grey(cam.frame(0.0, 0)).astype(float)
    out_l, ring_l, in_l = (np.array(v) * 255 for v in
                           {"bright": (0.18, 0.78, 0.06), "dark": (0.42, 0.03, 0.14),
                            "ribs": (0.16, 0.62, 0.06)}[rim])
    R = sc.radius_px
    c = sc.center_px
    if rim == "ribs":
        # measure in the gaps between the teeth (the wall at the teeth's base is the radius):
        # a tooth spans the first half of each period, rotating with the drum (t = 0 here)
        period = 2 * math.pi / sc.rib_count
        phis = [-(period * (k + 0.75)) for k in range(8, 22)]  # gap centres, Y-up angle
        phis = [p for p in phis if -math.pi * 0.85 < p < -math.pi * 0.15]
    else:
        phis = _upper_angles()
    radii = [_edge_radius(img, c, p, R - 6, R + 4, in_l, ring_l) for p in phis]
    assert abs(np.mean(radii) - R) < 0.3, (np.mean(radii), R)
    assert np.ptp(radii) < 0.6


def test_ellipse_rim_follows_the_true_axes():
    sc = stressor_scene(BASE, "ellipse", 2)
    cam = LabCamera(sc)
    img = _grey(cam.frame(0.0, 0)).astype(float)
    from drumpiv.synthetic.labcam import lab_truth

    t = lab_truth(sc, cam)
    e = t["rim_ellipse"]
    a, b = e["semi_major_px"], e["semi_minor_px"]
    assert abs(b / a - 0.98) < 1e-9 and abs(e["angle_deg"] % 180) < 1e-6  # major axis along x
    for phi in _upper_angles(12):
        # polar radius of an ellipse with its major axis along x
        r_true = a * b / math.hypot(b * math.cos(phi), a * math.sin(phi))
        r = _edge_radius(img, e["center_px"], phi, r_true - 6, r_true + 4, 0.06 * 255,
                         0.78 * 255)
        assert abs(r - r_true) < 0.35, (phi, r, r_true)


def test_truth_profile_is_the_papers_model():
    sc = BASE
    t = stressor_scene(sc, "clean", 0)
    from drumpiv.synthetic.labcam import lab_truth

    truth = lab_truth(t)
    assert all(k in truth for k in DESIGN_KEYS)
    v = np.asarray(truth["profile_vx_m_s"])
    H, R, d, Om = truth["H_m"], truth["R_m"], truth["d_m"], truth["omega_rad_s"]
    th = math.radians(truth["theta_deg"])
    assert v[0] == pytest.approx(-Om * R, abs=1e-12)  # the wall moves uphill
    # the paper's shear rate in excess of the rotation, written out again
    zs, lam, xi, k = truth["z_s_m"], truth["lambda_m"], truth["xi"], truth["k"]

    def A(zz):
        return (1 / (2 * k * d) * np.sqrt(9.81 * (H**2 - zz**2) / (2 * H) * math.sin(th))
                * (1 + np.tanh(xi * (zz - zs) / lam - xi)))

    # up to 0.95 H: A's square root turns vertical at H, finite differences lose it there
    zz = np.linspace(0.0, 0.95 * H, 2000)
    vv = model_profile(zz, theta_rad=th, H_m=H, R_m=R, d_m=d, omega_rad_s=Om, k=k, xi=xi,
                       z_s_m=zs, lambda_m=lam, n_steps=20000)
    dv = np.gradient(vv, zz)
    assert np.allclose(dv[1:-1] - Om, A(zz)[1:-1], rtol=1e-3, atol=1e-3)
    # deep down the solid-body line -Omega (R - z)
    deep = zz < 0.1 * H
    assert np.allclose(vv[deep], -Om * (R - zz[deep]), atol=0.005 * Om * R)
    # looks like a real run
    assert 0.85 <= truth["z0_over_H"] <= 0.92 and 0.3 <= truth["lambda_over_H"] <= 0.5
    assert 1.5 < truth["max_speed_px_per_frame"] < 8


@pytest.mark.parametrize("rotation", ["ccw", "cw"])
def test_grains_move_at_the_truth_profile_on_sigma(rotation):
    """Displacement along a grain row near Sigma between two frames, by cross-correlation of
    the intensity sampled along the row, against v_x(zeta) dt."""
    sc = replace(BASE, rotation=rotation, edge_blur_px=0.0)
    cam = LabCamera(sc)
    dt = 1 / sc.fps
    f0 = _grey(cam.frame(0.2, 0)).astype(float)
    f1 = _grey(cam.frame(0.2 + dt, 1)).astype(float)
    th = math.radians(sc.theta_deg)
    c, s = math.cos(th), math.sin(th)
    ex, ez = (np.array([-c, -s]), np.array([-s, c])) if rotation == "ccw" else (
        np.array([c, -s]), np.array([s, c]))
    R, ppm = sc.radius_px, sc.px_per_m
    rows = np.unique(cam.g_zeta)
    kw = cam.model_kwargs()
    for zeta in rows[[1, len(rows) // 2, -2]]:  # deep, middle, near the top
        u = np.arange(-40.0, 40.0, 0.25)  # along e_x, px, centred on Sigma
        P = u[:, None] * ex + (zeta - R) * ez
        x, y = sc.center_px[0] + P[:, 0], sc.center_px[1] - P[:, 1]
        a = map_coordinates(f0, [y, x], order=1)
        b = map_coordinates(f1, [y, x], order=1)
        a, b = a - a.mean(), b - b.mean()
        lags = np.arange(-48, 49)  # quarter-pixel lags
        cc = [np.dot(a[max(0, -m): len(a) - max(0, m)], b[max(0, m): len(b) - max(0, -m)])
              for m in lags]
        i = int(np.argmax(cc))
        y0, y1, y2 = cc[i - 1], cc[i], cc[i + 1]
        shift = (lags[i] + 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2)) * 0.25
        expect = model_profile(zeta / ppm, **kw) * ppm * dt
        assert shift == pytest.approx(expect, abs=0.08), (zeta / ppm, shift, expect)


def test_rolled_frame_level_edge_is_at_roll_deg():
    sc = stressor_scene(BASE, "roll", 2)
    cam = LabCamera(sc)
    from drumpiv.synthetic.labcam import lab_truth

    t = lab_truth(sc, cam)
    assert t["roll_deg"] == pytest.approx(3.0, abs=1e-9)
    img = _grey(cam.frame(0.0, 0)).astype(float)
    x1, y1, x2, y2 = t["level_line_px"]
    # the bar's bright pixels in its corner, weighted by brightness: principal direction
    win = img[: int(0.15 * sc.height_px), : int(x2 + 15)]
    yy, xx = np.nonzero(win > 160)
    w = win[yy, xx]
    mx, my = np.average(xx, weights=w), np.average(yy, weights=w)
    cov = np.cov(np.vstack([xx - mx, yy - my]), aweights=w)
    vec = np.linalg.eigh(cov)[1][:, -1]
    angle = math.degrees(math.atan2(-vec[1], vec[0]))
    angle = (angle + 90) % 180 - 90
    assert angle == pytest.approx(t["roll_deg"], abs=0.15)
    # the truth's two points lie on the bar's centre line
    n = np.array([-vec[1], vec[0]])
    for px, py in ((x1, y1), (x2, y2)):
        assert abs((px - mx) * n[0] + (py - my) * n[1]) < 0.5


def test_isoluminant_colours_have_equal_opencv_grey():
    bgr = np.array([[c[::-1] for c in ISOLUMINANT_RGB]], np.uint8)
    g = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)[0]
    assert g[0] == g[1]
    assert np.abs(np.diff(np.asarray(ISOLUMINANT_RGB, int), axis=0)).max() > 90
    # in a drawn frame, the grey texture of an isoluminant bed is far weaker than its colour
    sc = stressor_scene(replace(BASE, edge_blur_px=0.0), "colour", 2)
    cam = LabCamera(sc)
    rgb = cam.frame(0.0, 0).astype(float)
    grey = _grey(cam.frame(0.0, 0)).astype(float)
    cx, cy = sc.center_px
    patch = (slice(int(cy + 0.45 * sc.radius_px), int(cy + 0.75 * sc.radius_px)),
             slice(int(cx - 0.2 * sc.radius_px), int(cx + 0.2 * sc.radius_px)))
    inside = grey[patch] > 80  # on the grains, not in the dark gaps
    assert np.std(grey[patch][inside]) < 0.25 * np.std(rgb[patch][..., 0][inside])


def _surface_px(sc, s_m):
    """The scene's surface curve (its definition, written out again) in image pixels."""
    th = math.radians(sc.theta_deg)
    ex = np.array([-math.cos(th), -math.sin(th)]) if sc.rotation == "ccw" else np.array(
        [math.cos(th), -math.sin(th)])
    ez = np.array([-math.sin(th), math.cos(th)]) if sc.rotation == "ccw" else np.array(
        [math.sin(th), math.cos(th)])
    s_e = math.sqrt(sc.R_m**2 - (sc.H_sigma_m - sc.R_m) ** 2)
    zeta = sc.H_sigma_m + sc.curve_bow_m * (s_m / s_e) ** 2 + sc.curve_s_m * (s_m / s_e) ** 3
    P = (s_m[:, None] * ex + (zeta - sc.R_m)[:, None] * ez) * sc.px_per_m
    return sc.center_px[0] + P[:, 0], sc.center_px[1] - P[:, 1], ex, ez


@pytest.mark.parametrize("rotation", ["ccw", "cw"])
def test_curved_surface_is_drawn_and_its_chord_is_the_central_fit(rotation):
    flat = chord_line(BASE)
    assert flat["theta_deg"] == pytest.approx(BASE.theta_deg, abs=1e-9)
    assert flat["H_m"] == pytest.approx(BASE.H_sigma_m, abs=1e-12)
    sc = replace(stressor_scene(BASE, "curved", 2), rotation=rotation, edge_blur_px=0.0)
    ch = chord_line(sc)
    d_px = sc.grain_diameter_m * sc.px_per_m
    # the ends curl up (bow > 0): the chord line sits above the bed on Sigma by > 0.5 d
    assert ch["zeta_at_sigma_m"] - sc.H_sigma_m > 0.5 * sc.grain_diameter_m
    assert abs(ch["theta_deg"] - sc.theta_deg) > 1.5  # the S-shape tilts the chord
    # 1. the drawn bed's top follows the curve: top-most bed pixel per column in the middle,
    # against the same measure on the flat surface (a column's top lies below the envelope of
    # the grains, between them and off their centres: that bias is common to both)
    def top_offsets(scene):
        cam = LabCamera(scene)
        img = _grey(cam.frame(0.0, 0)).astype(float)
        cx, cy = scene.center_px
        x_c, y_c, _, _ = _surface_px(scene, np.linspace(-0.12, 0.12, 4001))
        keep = np.hypot(x_c - cx, y_c - cy) < scene.radius_px - 2 * d_px
        cols = np.arange(int(x_c[keep].min()), int(x_c[keep].max()))
        bed = (img > 60) & (np.hypot(cam.xx - cx, cam.yy - cy) < scene.radius_px - 1.5)
        tops = np.array([np.flatnonzero(bed[:, j])[0] - 0.5 for j in cols])
        order = np.argsort(x_c[keep])
        curve = np.interp(cols, x_c[keep][order], y_c[keep][order])
        return cols - cx, (curve - tops) / d_px  # > 0: the drawn top lies below the curve

    _, off_flat = top_offsets(replace(sc, curve_bow_m=0.0, curve_s_m=0.0))
    x_off, off = top_offsets(sc)
    assert abs(np.mean(off) - np.mean(off_flat)) < 0.15, (np.mean(off), np.mean(off_flat))
    assert np.sqrt(np.mean((off - np.mean(off_flat)) ** 2)) < 0.6
    near = np.abs(x_off) < 1.5 * d_px  # on Sigma the top row touches the surface, as if flat
    assert abs(np.mean(off[near]) - np.mean(off_flat)) < 0.25
    # 2. the chord is a fixed point: in its own frame, the central 80 % of the surface inside
    # the drum has zero mean slope and sits at the line (an independent least-squares fit)
    cx, cy = sc.center_px
    x_c, y_c, _, _ = _surface_px(sc, np.linspace(-0.2, 0.2, 20001))
    X, Y = (x_c - cx) / sc.px_per_m, (cy - y_c) / sc.px_per_m
    inside = np.hypot(X, Y) < sc.R_m
    X, Y = X[inside], Y[inside]
    th = math.radians(ch["theta_deg"])
    u = np.array([math.cos(th), math.sin(th) if rotation == "ccw" else -math.sin(th)])
    nrm = np.array([-u[1], u[0]])
    t, n = X * u[0] + Y * u[1], X * nrm[0] + Y * nrm[1]
    c = ch["c_m"]
    half = math.sqrt(sc.R_m**2 - c**2)
    sel = np.abs(t) <= 0.8 * half
    slope, icpt = np.polyfit(t[sel], n[sel], 1)
    # (to the sampling of the curve: 1e-4 rad is 0.006 deg)
    assert abs(slope) < 1e-4 and icpt == pytest.approx(-c, abs=1e-5)


def _drawn_top_tilt_deg(sc, times):
    """The tilt (deg) of the drawn bed's top against the surface curve, both fitted by straight
    lines over the central 80 % of the curve's columns: the top-most bed pixel per column,
    mean over the frames at ``times``."""
    cam = LabCamera(sc)
    cx, cy = sc.center_px
    x_c, y_c, _, _ = _surface_px(sc, np.linspace(-0.2, 0.2, 8001))
    inside = np.hypot(x_c - cx, y_c - cy) < sc.radius_px
    x_c, y_c = x_c[inside], y_c[inside]
    pad = 0.1 * (x_c.max() - x_c.min())
    cols = np.arange(int(x_c.min() + pad), int(x_c.max() - pad))
    order = np.argsort(x_c)
    k_curve = np.polyfit(cols, np.interp(cols, x_c[order], y_c[order]), 1)[0]
    tilts = []
    for t in times:
        img = _grey(cam.frame(t, 0)).astype(float)
        bed = (img > 60) & (np.hypot(cam.xx - cx, cam.yy - cy) < sc.radius_px - 1.5)
        tops = np.array([np.flatnonzero(bed[:, j])[0] - 0.5 for j in cols])
        tilts.append(math.degrees(math.atan(np.polyfit(cols, tops, 1)[0]) - math.atan(k_curve)))
    return float(np.mean(tilts))


@pytest.mark.parametrize("rotation", ["ccw", "cw"])
@pytest.mark.parametrize("shape", ["curved-2", "shallow"])
def test_curved_surface_drawn_chord_is_the_truths(rotation, shape):
    """The bed's drawn top has the chord the truth gives it (within the suite's theta bar of
    0.3 deg, against the same measure on the flat surface): rows drawn in whole steps round a
    curve that rises only 0.6-3 d at the ends showed a staircase tilted 0.5-0.8 deg here."""
    d = BASE.grain_diameter_m
    base = replace(BASE, rotation=rotation, edge_blur_px=0.0)
    if shape == "curved-2":
        sc = replace(stressor_scene(BASE, "curved", 2), rotation=rotation, edge_blur_px=0.0)
    else:  # random scene 012's curve and fill: the staircase's chord was 2.2 deg off there
        sc = replace(base, curve_bow_m=1.1 * d, curve_s_m=0.25 * d, h_over_r=0.69)
    times = [0.0, 0.5, 1.0, 1.5]
    flat = _drawn_top_tilt_deg(replace(sc, curve_bow_m=0.0, curve_s_m=0.0), times)
    assert abs(_drawn_top_tilt_deg(sc, times) - flat) < 0.3


def test_written_timestamps_read_back(tmp_path):
    vfr = stressor_scene(BASE, "vfr", 2)
    t = write_lab_video(tmp_path / "vfr" / "video.mp4", vfr)
    read = np.asarray(t["frame_times_read_s"])
    stamps = np.asarray(t["frame_times_s"])
    assert len(read) == len(stamps) == t["n_frames"]
    assert np.allclose(read, stamps, atol=2e-5)
    dt = np.diff(read)
    assert dt.std() > 0.1 / vfr.fps and dt.min() > 0  # the rate really varies
    assert json.loads((tmp_path / "vfr" / "truth.json").read_text())["stressor"] == "vfr"
    dup = stressor_scene(BASE, "duplicated", 1)
    t = write_lab_video(tmp_path / "dup" / "video.mp4", replace(dup, duplicated_frames=(10,)))
    st = np.asarray(t["scene_times_s"])
    assert np.count_nonzero(np.diff(st) == 0) == 1 and t["n_frames"] == len(st)
    assert np.allclose(np.diff(t["frame_times_read_s"]), 1 / dup.fps, atol=1e-6)
    cap = cv2.VideoCapture(str(tmp_path / "dup" / "video.mp4"))
    frames = [cap.read()[1].astype(float) for _ in range(13)]
    cap.release()
    d = [np.abs(frames[i + 1] - frames[i]).mean() for i in range(12)]
    assert d[10] < 0.2 * np.median(d)  # frame 11 repeats frame 10
    drop = write_lab_video(tmp_path / "drop" / "video.avi",
                           replace(stressor_scene(BASE, "dropped", 1), dropped_frames=(10,),
                                   codec="mjpeg"))
    st = np.asarray(drop["scene_times_s"])
    assert np.isclose(np.diff(st), 2 / BASE.fps).sum() == 1
    assert drop["n_frames"] == round(BASE.duration_s * BASE.fps) - 1


def test_lens_turn_of_a_corner_level_line_is_the_bad_day_roll_error():
    """bad_day's theta error (-0.46 deg) is the roll read off a level bar in the image corner
    under the lens's 1 % barrel, not the order of roll and tilt: the bar seen on screen is
    turned by 2 k x y / r_n^2 on top of the camera's roll (1.0 deg drawn, 1.36 deg read), the
    amount lens_turn_of_line_deg predicts; on the image's middle row it is not turned."""
    from drumpiv.camera.calibration import lens_turn_of_line_deg, roll_from_level_line
    from drumpiv.synthetic.labcam import LabCamera, LabScene, world_to_screen

    scene = LabScene(width_px=1280, height_px=720, roll_deg=1.0, barrel=0.01, level_mark=True)
    x0, x1, yb = LabCamera(scene).level_bar_world()
    inset = 0.1 * (x1 - x0)
    bar = world_to_screen(np.array([[x0 + inset, yb], [x1 - inset, yb]]), scene).ravel()
    read = roll_from_level_line(bar)
    turn = lens_turn_of_line_deg(bar, (1280, 720), k=0.01)
    assert turn > 0.2
    assert abs((read - 1.0) - turn) < 0.03, (read, turn)
    # the same bar on the image's middle row: no turn, the roll is read right
    mid = np.array([[500.0, 359.5], [600.0, 359.5]])
    bar_mid = world_to_screen(mid, replace(scene, roll_deg=0.0)).ravel()
    assert abs(roll_from_level_line(bar_mid)) < 0.01
    assert lens_turn_of_line_deg(bar_mid, (1280, 720)) < 0.01


@pytest.mark.parametrize("corner", ["top-left", "top-right", "bottom-right"])
@pytest.mark.parametrize("barrel", [0.007, -0.006])
def test_a_level_or_plumb_line_read_through_the_lens_gives_the_camera_roll(corner, barrel):
    """With the lens's coefficient known (labcam's own barrel convention), a level bar and a
    plumb line in any corner give the camera's roll (1.5 deg drawn) to 0.01 deg, where read
    off the screen they are turned by the signed amount lens_turn_of_line_deg predicts
    (opposite signs for the level and the plumb line, and with the corner)."""
    from drumpiv.camera.calibration import (
        lens_turn_of_line_deg,
        roll_from_level_line,
        roll_from_line,
        roll_from_plumb_line,
    )
    from drumpiv.synthetic.labcam import LabScene, world_to_screen

    scene = LabScene(width_px=640, height_px=360, roll_deg=1.5, barrel=barrel)
    size = (640, 360)
    x = {"top-left": 40.0, "top-right": 560.0, "bottom-right": 560.0}[corner]
    y = {"top-left": 30.0, "top-right": 30.0, "bottom-right": 330.0}[corner]
    level = world_to_screen(np.array([[x - 25, y], [x + 25, y]]), scene).ravel()
    plumb = world_to_screen(np.array([[x, y + 25], [x, y - 25]]), scene).ravel()
    for pts, kind, plain in ((level, "level", roll_from_level_line),
                             (plumb, "plumb", roll_from_plumb_line)):
        seen = plain(pts)
        turn = lens_turn_of_line_deg(pts, size, k=barrel, line=kind)
        assert abs(turn) > 0.15, (kind, turn)
        assert abs((seen - 1.5) - turn) < 0.03, (kind, seen, turn)
        assert abs(roll_from_line(pts, kind, size, barrel) - 1.5) < 0.01, kind
        assert roll_from_line(pts, kind) == plain(pts)  # no coefficient: read as seen


def test_the_lens_warning_fires_off_the_middle_only_without_a_coefficient():
    """level_line_lens: a corner level line read without the lens's coefficient is warned,
    with the turn per 1 % of barrel; the same line with a coefficient (even 0) or a line on the
    image's middle row is not."""
    from drumpiv.camera.calibration import Calibration, lens_warning

    base = Calibration(center_px=(320.0, 180.0), radius_px=150.0, m_per_px=0.28 / 300,
                       drum_diameter_m=0.28, fps=60.0, image_size=(640, 360), roll_deg=1.0,
                       roll_source="level-line", roll_line_px=(18.7, 34.4, 64.1, 31.8))
    w = lens_warning(base)
    assert w is not None and w["code"] == "level_line_lens"
    assert "+0.35 deg" in w["message"] and "--lens-k" in w["message"]
    assert lens_warning(replace(base, lens_k=0.0)) is None
    assert lens_warning(replace(base, roll_line_px=(100.0, 180.5, 540.0, 178.0))) is None
    assert lens_warning(replace(base, roll_source="given", roll_line_px=None)) is None


def test_an_h264_scene_encodes_to_the_same_file_every_time(tmp_path):
    """The lab-camera videos are reproducible: x264 on one thread (issue #22; with frame threads
    and a bitrate, each encode of the bad_day scene was another file)."""
    import hashlib

    from drumpiv.synthetic.labcam import LabScene, write_lab_video

    scene = LabScene(width_px=320, height_px=180, duration_s=0.5, bitrate_mbit_s=0.5, gop=600,
                     flicker=0.05, glare=1)
    digests = set()
    for k in range(3):
        path = tmp_path / f"v{k}.mp4"
        write_lab_video(path, scene, truth_path=tmp_path / f"t{k}.json")
        digests.add(hashlib.sha1(path.read_bytes()).hexdigest())
    assert len(digests) == 1


def test_a_level_line_seen_through_a_tilted_camera_gives_the_camera_roll():
    """On a tilted camera (rim ellipse) the squeeze turns the level line on screen: its angle is
    not the camera's roll (random scene 016: 0.22 deg apart, and theta off by as much). Turned
    back through the measured ellipse, it is; and the drum frame built with that roll maps a
    level line of the world (two points at one height) back to one height."""
    from drumpiv.camera.calibration import roll_from_level_line, roll_through_ellipse
    from drumpiv.camera.drum_frame import DrumFrame
    from drumpiv.synthetic.labcam import lab_truth, world_to_screen

    for roll, ratio, angle in ((0.0, 0.988, 70.0), (-2.5, 0.985, 20.0), (1.5, 0.99, 135.0)):
        sc = replace(BASE, roll_deg=roll, axis_ratio=ratio, ellipse_angle_deg=angle,
                     level_mark=True)
        t = lab_truth(sc)
        seen = roll_from_level_line(t["level_line_px"])
        ell = t["rim_ellipse"]
        phi = (-ell["angle_deg"]) % 180.0  # the truth's is clockwise on screen, drumpiv's CCW
        assert abs(seen - roll) > 0.1  # the squeeze turns the line
        got = roll_through_ellipse(seen, ell["axis_ratio"], phi)
        assert got == pytest.approx(roll, abs=0.01)
        drum = DrumFrame(tuple(t["center_px"]), t["radius_px"], 1e-3, roll_deg=got,
                         axis_ratio=ell["axis_ratio"], ellipse_angle_deg=phi)
        cx, cy = sc.center_px
        level = world_to_screen(np.array([[cx - 100.0, cy + 40.0], [cx + 100.0, cy + 40.0]]), sc)
        X, Y = drum.to_drum(level[:, 0], level[:, 1])
        assert math.degrees(math.atan2(Y[1] - Y[0], X[1] - X[0])) == pytest.approx(0.0, abs=0.01)
    with pytest.raises(ValueError):
        roll_through_ellipse(1.0, 0.99, 0.0, "diagonal")


def test_a_tilted_rim_through_a_barrel_lens_has_its_semi_major_axis_as_truth():
    """The truth's rim radius is the shown rim's semi-major axis with or without a lens: a
    lens that vanishes gives the lens-free truth (radius_px S[0]), and with a lens it is the
    largest distance of the shown rim from its centre (random-1048: the circle through the
    rim, 0.27 % short of it at axis ratio 0.9945, failed calibrate's right radius)."""
    from drumpiv.synthetic.labcam import lab_truth, world_to_screen

    tilted = replace(BASE, axis_ratio=0.985, ellipse_angle_deg=40.0)
    no_lens = lab_truth(tilted)
    tiny_lens = lab_truth(replace(tilted, barrel=1e-9))
    assert tiny_lens["radius_px"] == pytest.approx(no_lens["radius_px"], abs=1e-3)
    assert tiny_lens["center_px"] == pytest.approx(no_lens["center_px"], abs=1e-3)
    lens = replace(tilted, barrel=0.008)
    t = lab_truth(lens)
    ang = np.linspace(0, 2 * np.pi, 20000, endpoint=False)
    rim = world_to_screen(np.asarray(lens.center_px) + lens.radius_px
                          * np.column_stack([np.cos(ang), np.sin(ang)]), lens)
    farthest = float(np.max(np.hypot(*(rim - np.asarray(t["center_px"])).T)))
    assert t["radius_px"] == pytest.approx(farthest, abs=0.02)
    assert t["radius_px"] < no_lens["radius_px"]  # barrel pulls the rim in
