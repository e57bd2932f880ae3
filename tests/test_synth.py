"""Synthetic drum frames and videos: the truth they carry is the truth they show."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from drumpiv.errors import InputError
from drumpiv.synthetic.drawing import write_frames
from drumpiv.synthetic.synth import drum_frame

# ---------------------------------------------------------------------------------------------
# helpers: measure the image independently of the generator


def _bed_edge_theta(frame, truth, keep=0.7):
    """Fit a line to the upper envelope of the bright bed over the central part of the chord.

    Returns (theta_deg, rises_to_the_right, offset in px of the fitted line from truth's line
    at the drum centre). Only the drum circle of the truth is used, not its line: a first
    line comes from the top-most bright pixel per column; then, repeatedly, the bed pixels are
    cut in windows of two grain diameters along that line and the highest pixel of each
    window (the grains that touch the surface) is refitted.
    """
    img = frame.astype(float) / (255.0 if frame.dtype == np.uint8 else 65535.0)
    cx, cy = truth.center_px
    R = truth.radius_px
    h, w = img.shape
    yy, xx = np.mgrid[0:h, 0:w]
    bright = (img > 0.35) & (np.hypot(xx - cx, yy - cy) < R - 2)
    by, bx = np.nonzero(bright)
    has = bright.any(axis=0)
    cols = np.nonzero(has & (np.abs(np.arange(w) - cx) < 0.5 * R))[0]
    slope, icpt = np.polyfit(cols, np.argmax(bright[:, cols], axis=0), 1)
    step = 2 * truth.grain_diameter_px
    for _ in range(4):
        ang = math.atan(slope)
        u = np.array([math.cos(ang), math.sin(ang)])  # along the line (image frame)
        n = np.array([math.sin(ang), -math.cos(ang)])  # normal, pointing up in the image
        p0 = np.array([cx, slope * cx + icpt])
        along = (bx - p0[0]) * u[0] + (by - p0[1]) * u[1]
        height = (bx - p0[0]) * n[0] + (by - p0[1]) * n[1]
        half_chord = keep * math.sqrt(max(R**2 - (np.hypot(*(p0 - (cx, cy)))) ** 2, 0.0))
        pts = []
        for a in np.arange(-half_chord, half_chord - step, step):
            m = (along >= a) & (along < a + step)
            if m.any():
                i = np.argmax(np.where(m, height, -np.inf))
                pts.append((bx[i], by[i]))
        pts = np.asarray(pts, float)
        slope, icpt = np.polyfit(pts[:, 0], pts[:, 1], 1)
    theta = math.degrees(math.atan(abs(slope)))
    rises_right = slope < 0  # y down: rising to the right means y decreasing with x
    offset = (slope * cx + icpt) - truth.surface_y_px(cx)
    return theta, rises_right, float(offset)


# ---------------------------------------------------------------------------------------------
# static frames


@pytest.mark.parametrize(
    ("theta_deg", "rotation", "h_over_r", "bit_depth", "rim"),
    [
        (15.0, "ccw", 0.8, 8, "lit"),
        (30.0, "cw", 1.0, 16, "dark"),
        (45.0, "ccw", 1.25, 8, "dark"),
        (22.0, "cw", 0.7, 16, "lit"),
    ],
)
def test_static_frame_shows_its_true_surface(theta_deg, rotation, h_over_r, bit_depth, rim):
    frame, truth = drum_frame(
        (600, 800),
        theta_deg=theta_deg,
        rotation=rotation,
        h_over_r=h_over_r,
        grain_diameter_px=8.0,
        bit_depth=bit_depth,
        rim=rim,
        seed=3,
    )
    assert frame.dtype == (np.uint8 if bit_depth == 8 else np.uint16)
    assert frame.shape == (600, 800)
    theta, rises_right, offset = _bed_edge_theta(frame, truth)
    assert abs(theta - theta_deg) < 0.3
    assert rises_right == (rotation == "ccw")
    # the bed's top edge is on the line (grain tops touch it), within a grain
    assert abs(offset) < truth.grain_diameter_px
    assert truth.H_px == pytest.approx(truth.radius_px * h_over_r)


def test_static_frame_is_lab_like():
    frame, truth = drum_frame(
        (360, 480),
        theta_deg=30,
        h_over_r=0.9,
        grain_diameter_px=12.0,
        seed=1,
        rim="lit",
        measure_area_fraction=True,
    )
    img = frame.astype(float) / 255
    cx, cy = truth.center_px
    R = truth.radius_px
    yy, xx = np.mgrid[0 : frame.shape[0], 0 : frame.shape[1]]
    r = np.hypot(xx - cx, yy - cy)
    # dense bed of lit grains
    assert 0.6 <= truth.area_fraction <= 0.85
    # empty part of the drum (well above the line) is dark; the lit rim is bright
    above = (r < R - 5) & (yy < truth.surface_y_px(xx) - 20)
    assert img[above].mean() < 0.15
    ring = (r > R + 1) & (r < R + truth.radius_px * 0.035 - 1)
    assert img[ring].mean() > 0.6
    assert img[r > R + 0.1 * R].mean() < 0.2  # a dark outside
    # shading: grains are not flat disks
    bed = (r < R - 10) & (yy > truth.surface_y_px(xx) + 20)
    assert np.std(img[bed]) > 0.15


def test_same_seed_same_frame_other_seed_other_frame():
    a, _ = drum_frame((200, 240), grain_diameter_px=8.0, seed=5)
    b, _ = drum_frame((200, 240), grain_diameter_px=8.0, seed=5)
    c, _ = drum_frame((200, 240), grain_diameter_px=8.0, seed=6)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"theta_deg": 0.0},
        {"theta_deg": 95.0},
        {"rotation": "up"},
        {"h_over_r": 0.0},
        {"h_over_r": 2.0},
        {"c_px": 500.0},
        {"grain_diameter_px": 80.0},
        {"grain_diameter_px": 1.0},
        {"radius_px": 150.0},
        {"bit_depth": 12},
        {"rim": "shiny"},
        {"shape": (8, 8)},
    ],
)
def test_static_frame_bad_parameters_raise_input_error(kwargs):
    kw = {"shape": (240, 320), "grain_diameter_px": 10.0}
    kw.update(kwargs)
    shape = kw.pop("shape")
    with pytest.raises(InputError):
        drum_frame(shape, **kw)


# ---------------------------------------------------------------------------------------------
# writers


def test_write_video_and_read_back(tmp_path):
    frames = [drum_frame((120, 160), grain_diameter_px=6.0, seed=s)[0] for s in range(4)]
    path, n = write_frames(tmp_path / "v.mp4", iter(frames), fps=30.0)
    assert n == 4 and path.exists()
    cap = cv2.VideoCapture(str(path))
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(30.0)
    ok, got = cap.read()
    assert ok
    grey = cv2.cvtColor(got, cv2.COLOR_BGR2GRAY) if got.ndim == 3 else got
    assert np.mean(np.abs(grey.astype(float) - frames[0])) < 6  # lossy but the same picture
    path, n = write_frames(tmp_path / "v.avi", iter(frames), fps=60.0, quality=95)
    assert n == 4 and cv2.VideoCapture(str(path)).get(cv2.CAP_PROP_FPS) == pytest.approx(60.0)
    assert not list(tmp_path.glob(".*partial*"))


@pytest.mark.parametrize(("fmt", "bit_depth"), [("png", 16), ("tif", 8), ("tif", 16)])
def test_write_image_folder_keeps_depth(tmp_path, fmt, bit_depth):
    frames = [
        drum_frame((100, 120), grain_diameter_px=5.0, seed=s, bit_depth=bit_depth)[0]
        for s in range(3)
    ]
    path, n = write_frames(tmp_path / "frames", frames, fps=30.0, image_format=fmt)
    files = sorted(path.iterdir())
    assert n == 3 and [f.suffix for f in files] == [f".{fmt}"] * 3
    back = cv2.imread(str(files[1]), cv2.IMREAD_UNCHANGED)
    assert back.dtype == frames[1].dtype
    assert np.array_equal(back, frames[1])


def test_writer_bad_input(tmp_path):
    f = drum_frame((100, 120), grain_diameter_px=5.0)[0]
    with pytest.raises(InputError):
        write_frames(tmp_path / "v.xyz", [f], fps=30)
    with pytest.raises(InputError):
        write_frames(tmp_path / "v.mp4", [f], fps=0)
    with pytest.raises(InputError):
        write_frames(tmp_path / "v.mp4", [], fps=30)
    assert not (tmp_path / "v.mp4").exists()
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    with pytest.raises(InputError):
        write_frames(other, [f], fps=30)
    assert (other / "notes.txt").exists()


# ---------------------------------------------------------------------------------------------
# moving grains: the prescribed field and its truth

from drumpiv.camera.drum_frame import surface_basis  # noqa: E402
from drumpiv.model.equations import velocity_profile  # noqa: E402
from drumpiv.synthetic.drawing import render_background  # noqa: E402
from drumpiv.synthetic.synth import (  # noqa: E402
    SynthParams,
    iter_synth_frames,
    render_grains,
    synth_truth,
    write_synth_video,
)

SMALL = {"width_px": 360, "height_px": 270, "fps": 30.0, "duration_s": 0.5, "seed": 4}


def _surface_xz(snap, p):
    e_x, e_z = surface_basis(snap.theta_rad, p.rotation)
    xs = snap.X_m * e_x[0] + snap.Y_m * e_x[1]
    z = snap.X_m * e_z[0] + snap.Y_m * e_z[1] + p.R_m
    return xs, z


def test_truth_profile_is_the_model_on_sigma():
    p = SynthParams(**SMALL, h_over_r=0.8, k=2.0, zs_over_h=0.5, lambda_over_h=0.35)
    t = synth_truth(p)
    z = np.asarray(t["profile_z_m"])
    assert z[0] == 0.0 and z[-1] == pytest.approx(p.H_m)
    assert np.allclose(np.diff(z)[:-1], 0.25 * p.d_m)
    expected = velocity_profile(
        z,
        theta_rad=math.radians(t["theta_deg"]),
        H_m=t["H_m"],
        R_m=t["R_m"],
        d_m=t["d_m"],
        omega_rad_s=t["omega_rad_s"],
        k=t["k"],
        xi=t["xi"],
        z_s_m=t["z_s_m"],
        lambda_m=t["lambda_m"],
    )
    assert np.allclose(t["profile_vx_m_s"], expected, rtol=0, atol=1e-12)
    assert t["profile_vx_m_s"][0] == pytest.approx(-p.omega_rad_s * p.R_m)
    assert t["z0_over_H"] == pytest.approx(0.85) and t["lambda_over_H"] == pytest.approx(0.35)
    assert t["H_m"] == pytest.approx(0.8 * 0.14)


@pytest.mark.parametrize("rotation", ["ccw", "cw"])
def test_grains_on_sigma_move_with_the_true_profile(rotation):
    p = SynthParams(**SMALL, rotation=rotation, h_over_r=0.9)
    it = iter_synth_frames(p, grains=True)
    (_, s0), (_, s1) = next(it), next(it)
    _, i0, i1 = np.intersect1d(s0.ids, s1.ids, return_indices=True)
    xs0, z0 = _surface_xz(s0, p)
    xs1, z1 = _surface_xz(s1, p)
    xs0, z0, xs1, z1 = xs0[i0], z0[i0], xs1[i1], z1[i1]
    on_sigma = s0.visible[i0] & (np.abs(xs0) < 3 * p.d_m)
    assert on_sigma.sum() > 20
    v = (xs1 - xs0)[on_sigma] / p.dt_s
    zm = 0.5 * (z0 + z1)[on_sigma]
    truth = np.interp(zm, synth_truth(p)["profile_z_m"], synth_truth(p)["profile_vx_m_s"])
    v_max = np.max(np.abs(synth_truth(p)["profile_vx_m_s"]))
    # interpolating the truth grid at d/4 is the only approximation here
    assert np.max(np.abs(v - truth)) < 0.01 * v_max
    exact = velocity_profile(zm, **p.model_kwargs())
    assert np.max(np.abs(v - exact)) < 2e-3 * v_max
    # and the flow is parallel to the surface on Sigma: z barely changes (only by Omega x_s dt)
    reach = np.maximum(np.abs(xs0), np.abs(xs1))[on_sigma]
    assert np.all(np.abs(z1 - z0)[on_sigma] <= p.omega_rad_s * reach * p.dt_s * 1.001)


def test_bed_density_in_the_centre_stays_constant():
    p = SynthParams(**{**SMALL, "duration_s": 4.0, "fps": 20.0}, d_m=0.008, h_over_r=0.9)
    counts = []
    for _, snap in iter_synth_frames(p, grains=True):
        xs, z = _surface_xz(snap, p)
        central = snap.visible & (np.abs(xs) < 0.35 * p.R_m) & (z > 0.1 * p.H_m)
        central &= z < 0.9 * p.H_m
        counts.append(central.sum())
    counts = np.asarray(counts, float)
    assert counts[0] > 100
    late = counts[-20:].mean()
    assert abs(late / counts[0] - 1) < 0.08  # no voids open, no grains pile up
    # and the image of the bed stays a dense one, sheared as it is
    from drumpiv.synthetic.synth import _coverage_fraction

    s = p.px_per_m
    v = snap.visible
    _, e_z = surface_basis(p.theta_rad, p.rotation)
    cover = _coverage_fraction(snap.X_m[v] * s, snap.Y_m[v] * s, np.full(v.sum(), p.d_px / 2),
                               R=p.radius_px, c=p.c_m * s, e_z=e_z, step=1.0)  # fmt: skip
    assert 0.6 <= cover <= 0.8


@pytest.mark.parametrize("rotation", ["ccw", "cw"])
def test_grains_spin_with_the_flow(rotation):
    from drumpiv.synthetic.synth import GrainFlow

    p = SynthParams(**SMALL, rotation=rotation)
    flow = GrainFlow(p)
    ids0, a0 = flow.ids.copy(), flow.angle.copy()
    xs, z = _surface_xz(flow.snapshot(), p)
    flow.step()
    _, i0, i1 = np.intersect1d(ids0, flow.ids, return_indices=True)
    spin = (flow.angle[i1] - a0[i0]) / p.dt_s
    xs, z = xs[i0], z[i0]
    sense = 1.0 if rotation == "ccw" else -1.0  # counter-clockwise positive, as the camera sees
    deep = z < 0.3 * p.H_m
    assert np.mean(spin[deep]) == pytest.approx(sense * p.omega_rad_s, rel=0.02)
    # the flowing layer rolls: faster on top, so it spins the way the drum turns, much faster
    top = (z > 0.85 * p.H_m) & (z < p.H_m) & (np.abs(xs) < 3 * p.d_m)
    assert sense * np.mean(spin[top]) > 3 * p.omega_rad_s


@pytest.mark.parametrize(("dx", "dy"), [(0.3, 0.0), (0.0, -0.3), (0.1, 0.2)])
def test_subpixel_shift_is_rendered(dx, dy):
    from skimage.registration import phase_cross_correlation

    from drumpiv.synthetic.drawing import finish_frame

    rng = np.random.default_rng(0)
    n = 400
    x = rng.uniform(10, 246, n)
    y = rng.uniform(10, 246, n)
    rad = np.full(n, 6.0)
    b = rng.uniform(0.6, 0.95, n)
    ang = rng.uniform(0, 6.28, n)
    frames = []
    for sx, sy in [(0.0, 0.0), (dx, dy)]:
        img = np.full((256, 256), 0.07, np.float32)
        render_grains(img, x + sx, y + sy, rad, b, angle_rad=ang, mark=0.25)
        frames.append(
            finish_frame(
                img, np.random.default_rng(1 + len(frames)), blur_px=0.7, noise=0.01
            ).astype(float)
        )
    shift, _, _ = phase_cross_correlation(frames[0], frames[1], upsample_factor=100)
    # skimage returns the shift that registers the moving image onto the reference: (-dy, -dx)
    assert shift[1] == pytest.approx(-dx, abs=0.05)
    assert shift[0] == pytest.approx(-dy, abs=0.05)


# ---------------------------------------------------------------------------------------------
# the grain truth (truth_centres_*, truth_texture_*): what the video's grains do in Sigma


def _bin_mean(edges, z, v, w=None):
    """Weighted mean of v per bin of z (NaN where empty), by the test's own binning."""
    w = np.ones_like(v) if w is None else w
    n, _ = np.histogram(z, edges, weights=w)
    s, _ = np.histogram(z, edges, weights=w * v)
    with np.errstate(invalid="ignore", divide="ignore"):
        return s / n, n


def test_grain_truth_is_the_drawn_grains_of_the_video(tmp_path):
    """Recomputed from the frames' snapshots (the test's own binning): the centre truth is the
    mean velocity of the drawn grains in Sigma per bin, the same in truth.json."""
    import json

    from drumpiv.synthetic.synth import GrainTruth, grain_truth

    p = SynthParams(**SMALL, rotation="cw", h_over_r=0.9, theta_jitter_deg=0.5)
    snaps = [s for _, s in iter_synth_frames(p, grains=True)]
    g = grain_truth(p)
    edges = np.asarray(g["truth_z_edges_m"])
    n_bins = int(round(p.H_m / (0.5 * p.d_m)))
    assert np.allclose(edges, np.linspace(0, p.H_m, n_bins + 1))  # analyze's bins on true H
    assert g["truth_n_pairs"] == p.frames - 1
    zs, vxs = [], []
    for a, b in zip(snaps[:-1], snaps[1:], strict=True):
        _, i0, i1 = np.intersect1d(a.ids, b.ids, return_indices=True)
        e_x, e_z = surface_basis(0.5 * (a.theta_rad + b.theta_rad), p.rotation)
        P0 = np.column_stack([a.X_m[i0], a.Y_m[i0]])
        P1 = np.column_stack([b.X_m[i1], b.Y_m[i1]])
        mid, vel = 0.5 * (P0 + P1), (P1 - P0) * p.fps
        keep = a.visible[i0] & b.visible[i1] & (np.abs(mid @ e_x) <= 3 * p.d_m)
        zs.append(mid[keep] @ e_z + p.R_m)
        vxs.append(vel[keep] @ e_x)
    mean, n = _bin_mean(edges, np.concatenate(zs), np.concatenate(vxs))
    assert np.array_equal(n, g["truth_centres_n"])
    defined = np.isfinite(g["truth_centres_vx_m_s"])
    assert defined.sum() >= n_bins - 2
    assert np.allclose(np.asarray(g["truth_centres_vx_m_s"])[defined], mean[defined],
                       rtol=0, atol=1e-12)  # fmt: skip
    # truth.json holds the same (written from the snapshots of the frames it draws)
    write_synth_video(tmp_path / "v.mp4", p)
    saved = json.loads((tmp_path / "truth.json").read_text())
    for key in (
        "truth_centres_vx_m_s",
        "truth_texture_vx_m_s",
        "truth_centres_fine_vx_m_s",
        "truth_texture_fine_vx_m_s",
        "truth_texture_rolling_vx_m_s",
    ):
        a = np.asarray(saved[key], dtype=float)
        b = np.asarray(g[key], dtype=float)
        assert np.allclose(a, b, rtol=0, atol=1e-12, equal_nan=True), key
    assert "top-most drawn grain" in saved["truth_grains_definition"]
    assert GrainTruth(p).half_width_m == pytest.approx(3 * p.d_m)


@pytest.fixture(scope="module")
def half_full_truth():
    from drumpiv.synthetic.synth import grain_truth

    p = SynthParams(**{**SMALL, "duration_s": 2.0}, rotation="ccw")
    return p, grain_truth(p)


def test_grain_truth_is_solid_body_in_the_deep_bed(half_full_truth):
    p, g = half_full_truth
    v_max = float(np.max(np.abs(synth_truth(p)["profile_vx_m_s"])))
    for fine in ("", "_fine"):
        z = np.asarray(g[f"truth_centres{fine}_z_m"])
        # the model is rigid there: v_x - v_d < 5e-4 max|v| below 0.3 H
        deep = (z > 0.1 * p.H_m) & (z < 0.3 * p.H_m)
        zc = np.asarray(g[f"truth_centres{fine}_z_mean_m"])[deep]
        v_c = np.asarray(g[f"truth_centres{fine}_vx_m_s"])[deep]
        # each grain turns with the drum: its velocity is -Omega (R - z) at its own centre
        assert np.allclose(v_c, -p.omega_rad_s * (p.R_m - zc), rtol=0, atol=1e-3 * v_max)
        # the texture of a rigidly turning bed (shading carried, marks spinning at Omega):
        # -Omega (R - z) at every point
        v_roll = np.asarray(g[f"truth_texture{fine}_rolling_vx_m_s"])[deep]
        assert np.allclose(v_roll, -p.omega_rad_s * (p.R_m - z[deep]), rtol=0,
                           atol=1e-3 * v_max)  # fmt: skip
        v_t = np.asarray(g[f"truth_texture{fine}_vx_m_s"])[deep]
        assert np.allclose(v_t, -p.omega_rad_s * (p.R_m - z[deep]), rtol=0, atol=3e-3 * v_max)


def test_texture_truth_reads_low_at_the_surface(half_full_truth):
    """Where the profile is about linear texture and centre truths agree; at the top, the
    line z sees only the upper parts of grains centred lower, which move slower: the texture
    reads low against the field, as docs/piv.md measures for PIV."""
    p, g = half_full_truth
    v_max = float(np.max(np.abs(synth_truth(p)["profile_vx_m_s"])))
    z = np.asarray(g["truth_centres_z_m"])
    v_c = np.asarray(g["truth_centres_vx_m_s"])
    v_t = np.asarray(g["truth_texture_vx_m_s"])
    linear = (z > 0.1 * p.H_m) & (z < 0.5 * p.H_m)
    assert np.max(np.abs(v_t - v_c)[linear]) < 0.005 * v_max
    # the grains' centres follow the field (the model at their mean height)
    zc = np.asarray(g["truth_centres_z_mean_m"])
    ok = np.isfinite(v_c)
    model_c = velocity_profile(zc[ok], **p.model_kwargs())
    assert np.max(np.abs(v_c[ok] - model_c)) < 0.01 * v_max
    # the top bin: only the few grains smaller than d have their centre in it
    assert np.isnan(v_c[-1]) and g["truth_centres_n"][-1] < 0.1 * np.median(g["truth_centres_n"])
    assert g["truth_texture_coverage"][-1] < 0.3 < g["truth_texture_coverage"][len(z) // 2]
    edges = np.asarray(g["truth_z_edges_m"])
    top_model = float(
        np.mean(velocity_profile(np.linspace(edges[-2], edges[-1], 201), **p.model_kwargs()))
    )
    assert v_t[-1] < top_model - 0.05 * v_max
    # it holds the upper halves of grains centred 1/2 d lower (the bin below): between those
    # grains' speed and the field's
    assert v_c[-2] < v_t[-1]
    # rolling (the whole image turning with each grain) would lift it, not past the field
    v_r = np.asarray(g["truth_texture_rolling_vx_m_s"])
    assert v_t[-1] < v_r[-1] < top_model


def test_theta_jitter_moves_the_surface_and_is_in_the_truth(tmp_path):
    p = SynthParams(**{**SMALL, "duration_s": 1.0}, theta_jitter_deg=1.0, theta_jitter_time_s=0.2)
    thetas = []
    for _, snap in iter_synth_frames(p, grains=True):
        thetas.append(snap.theta_rad)
        # drawn grains lie below that frame's own line
        _, e_z = surface_basis(snap.theta_rad, p.rotation)
        h = snap.X_m * e_z[0] + snap.Y_m * e_z[1]
        assert np.all(h[snap.visible] <= -snap.c_m + 1e-12)
    th = np.degrees(thetas)
    assert np.mean(th) == pytest.approx(p.theta_deg, abs=1e-9)
    assert 0.2 < np.std(th) < 3.0
    truth = write_synth_video(tmp_path / "j.mp4", p)
    assert np.allclose(truth["theta_deg_per_frame"], th)
    assert len(truth["H_m_per_frame"]) == p.frames


@pytest.mark.parametrize(
    ("kwargs", "reason"),
    [
        ({"h_over_r": 2.2}, "outside the drum"),
        ({"h_over_r": 0.0}, "outside the drum"),
        ({"zs_over_h": 1.5, "lambda_over_h": 0.05}, "no flowing layer"),
        ({"k": 500.0}, "no flowing layer"),
        ({"d_m": 0.05}, "do not fit"),
        ({"fps": 0.0}, "fps"),
        ({"fps": float("nan")}, "finite"),
        ({"width_px": 10}, "image size"),
        ({"duration_s": 0.01}, "frames"),
        ({"theta_deg": 90.0}, "theta"),
        ({"rotation": "left"}, "rotation"),
        ({"omega_rad_s": -1.0}, "magnitude"),
        ({"drum_diameter_px": 400.0}, "does not fit"),
        ({"fps": 1.0, "duration_s": 5.0, "k": 0.1}, "quarter"),
        ({"bit_depth": 10}, "bit depth"),
    ],
)
def test_bad_parameters_raise_input_error_with_the_reason(kwargs, reason):
    with pytest.raises(InputError, match=reason):
        SynthParams(**{**SMALL, **kwargs})


def test_write_synth_video_and_truth(tmp_path):
    import json

    p = SynthParams(**SMALL)
    truth = write_synth_video(tmp_path / "out" / "demo.mp4", p)
    video = tmp_path / "out" / "demo.mp4"
    saved = json.loads((tmp_path / "out" / "truth.json").read_text())
    for key in (
        "theta_deg H_m R_m omega_rad_s rotation px_per_m center_px radius_px fps n_frames d_m "
        "profile_z_m profile_vx_m_s k xi z_s_m lambda_m z0_over_H lambda_over_H"
    ).split():
        assert key in saved, key
    assert saved["n_frames"] == p.frames == truth["n_frames"]
    # the bed's drawn edge near Sigma: below the line, within a grain of it
    assert p.H_m - p.d_m < saved["H_grain_tops_m"] <= p.H_m + 1e-12
    cap = cv2.VideoCapture(str(video))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == p.frames
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(p.fps)
    assert int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)) == p.width_px
    # the same parameters give the same frames
    a = next(iter_synth_frames(p))
    b = next(iter_synth_frames(p))
    assert np.array_equal(a, b)


def test_write_synth_image_folder_16bit(tmp_path):
    p = SynthParams(**{**SMALL, "duration_s": 0.2}, bit_depth=16, image_format="tif", rim="dark")
    write_synth_video(tmp_path / "frames", p)
    files = sorted((tmp_path / "frames").iterdir())
    assert len(files) == p.frames
    img = cv2.imread(str(files[0]), cv2.IMREAD_UNCHANGED)
    assert img.dtype == np.uint16 and img.shape == (p.height_px, p.width_px)
    assert (tmp_path / "truth.json").exists()


def test_compression_options_change_frames_not_the_picture(tmp_path):
    p = SynthParams(**{**SMALL, "duration_s": 0.2})
    pj = SynthParams(**{**SMALL, "duration_s": 0.2}, jpeg_quality=30)
    a, b = next(iter_synth_frames(p)), next(iter_synth_frames(pj))
    assert not np.array_equal(a, b)
    assert np.corrcoef(a.ravel(), b.ravel())[0, 1] > 0.97  # artefacts, same scene
    truth = write_synth_video(
        tmp_path / "m.avi", SynthParams(**{**SMALL, "duration_s": 0.2}, quality=50)
    )
    cap = cv2.VideoCapture(truth["video"])
    assert cap.get(cv2.CAP_PROP_FOURCC) == cv2.VideoWriter_fourcc(*"MJPG")
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == truth["n_frames"]


def test_background_levels_by_rim():
    lit = render_background((64, 64), (31.5, 31.5), 25.0, rim="lit")
    dark = render_background((64, 64), (31.5, 31.5), 25.0, rim="dark")
    assert lit[31, 31 + 26] > 0.5 > lit[31, 31]  # a bright ring around a dark interior
    assert dark[31, 31 + 26] < 0.05 < dark[31, 2]  # a black ring on a lighter housing


# ---------------------------------------------------------------------------------------------
# the command line


def test_cli_writes_video_and_truth(tmp_path, capsys):
    import json

    from drumpiv.cli import main

    out = tmp_path / "demo" / "synth.mp4"
    args = ["synth", "--out", str(out), "--width", "320", "--height", "240", "--fps", "30",
            "--duration-s", "0.4", "--rotation", "cw", "--fill", "0.85", "--omega-rpm", "6",
            "--theta-deg", "28", "--seed", "2"]  # fmt: skip
    assert main(args) == 0
    assert out.exists()
    truth = json.loads((out.parent / "truth.json").read_text())
    assert truth["rotation"] == "cw" and truth["n_frames"] == 12
    assert truth["omega_rad_s"] == pytest.approx(6 * 2 * math.pi / 60)
    assert truth["H_m"] == pytest.approx(0.85 * 0.14)
    assert truth["theta_deg"] == 28
    printed = capsys.readouterr().out
    assert str(out) in printed and "truth.json" in printed


@pytest.mark.parametrize(
    "bad",
    [
        ["--fill", "2.5"],
        ["--zs-over-h", "1.8", "--lambda-over-h", "0.05"],
        ["--grain-diameter", "0.2"],
        ["--fps", "-3"],
        ["--rotation", "sideways"],
        ["--out-suffix", ".xyz"],
    ],
)
def test_cli_bad_input_exit_1_and_nothing_written(tmp_path, capsys, bad):
    from drumpiv.cli import main

    out = tmp_path / "v.mp4"
    if bad[0] == "--out-suffix":
        out, bad = tmp_path / "v.xyz", []
    args = ["synth", "--out", str(out), "--width", "320", "--height", "240",
            "--duration-s", "0.2", *bad]  # fmt: skip
    assert main(args) == 1
    assert "error" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def _analyze_params(command: str) -> dict:
    """The options of a printed ``drumpiv analyze`` command as analyze parses them."""
    import shlex

    import typer

    from drumpiv.cli._app import app

    argv = shlex.split(command)
    assert argv[:2] == ["drumpiv", "analyze"]
    return typer.main.get_command(app).commands["analyze"].make_context(
        "analyze", argv[2:]).params


@pytest.mark.parametrize("suffix", [".mp4", ""])
def test_cli_writes_the_exact_calibration_and_prints_the_analyze_command(tmp_path, capsys,
                                                                         suffix):
    import json

    from drumpiv.camera.calibration import read_calibration
    from drumpiv.cli import main

    out = tmp_path / "demo" / f"synth{suffix}"
    args = ["synth", "--out", str(out), "--width", "320", "--height", "240", "--fps", "30",
            "--duration-s", "0.2", "--rotation", "cw", "--omega-rpm", "6", "--k", "2.5",
            "--drum-diameter", "0.2", "--grain-diameter", "0.01"]  # fmt: skip
    assert main(args) == 0
    truth = json.loads((out.parent / "truth.json").read_text())
    cal_path = tmp_path / "demo" / "synth.toml"
    assert truth["calibration"] == str(cal_path)
    cal = read_calibration(cal_path)
    assert cal.center_px == tuple(truth["center_px"]) and cal.radius_px == truth["radius_px"]
    assert cal.m_per_px == pytest.approx(truth["m_per_px"], rel=1e-15)
    assert cal.drum_diameter_m == pytest.approx(0.2, rel=1e-12)
    assert cal.fps == 30.0 and cal.image_size == (320, 240) and cal.rotation == "cw"
    cal.check_frame_shape((240, 320))
    printed = capsys.readouterr().out
    command = [ln.strip() for ln in printed.splitlines() if "drumpiv analyze" in ln]
    assert command == [truth["analyze_command"]]
    p = _analyze_params(truth["analyze_command"])
    assert [str(v) for v in p["videos"]] == [str(out)] and p["videos"][0].exists()
    assert p["calibration"] == cal_path
    assert p["grain_diameter"] == truth["d_m"] == 0.01
    assert p["omega_rpm"] == pytest.approx(6.0, rel=1e-12)
    assert p["k"] == truth["k"] == 2.5 and p["xi"] == truth["xi"]  # the fit compares with truth
    # an image folder has no frame rate of its own: the command gives it
    assert p["fps"] == (None if suffix else 30.0)


def test_top_bin_scores_of_a_profile_against_each_truth(half_full_truth):
    """tests/_accuracy.py's top-bin score: a profile equal to one truth scores ~0 against it,
    the others are what lies between the truths; a DEM truth has centres only."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from _accuracy import top_bin_errors

    p, g = half_full_truth
    truth = {**synth_truth(p), **g}
    z = np.asarray(g["truth_texture_z_m"])
    s = top_bin_errors(z, np.asarray(g["truth_texture_vx_m_s"]), truth)
    assert s["top_bins_vmax_m_s"] == pytest.approx(np.max(np.abs(truth["profile_vx_m_s"])))
    assert np.allclose(np.asarray(s["top_bins_z_m"]) / p.H_m, z[z >= 0.92 * p.H_m] / p.H_m)
    assert np.max(np.abs(s["top_bins_err_texture"])) < 0.005
    assert s["top_bin_worst_err_model"] < -0.05  # the texture reads low against the field
    assert np.isnan(s["top_bins_err_centres"][-1])  # no grain centres in the top bin
    edges = np.asarray(g["truth_z_edges_m"])
    model = [np.mean(velocity_profile(np.linspace(a, b, 201), **p.model_kwargs()))
             for a, b in zip(edges[:-1], edges[1:], strict=True)]  # fmt: skip
    s = top_bin_errors(z, np.asarray(model), truth)
    assert np.max(np.abs(s["top_bins_err_model"])) < 1e-3
    assert s["top_bin_worst_err_texture"] > 0.05
    # a DEM truth: its own grain-centre profile is the centre truth; no model, no texture
    dem = {"H_m": p.H_m, "d_m": p.d_m, "bin_m": 0.5 * p.d_m, "profile_method":
           "mean v_x of the grain centres in Sigma per z bin", "profile_z_m": z,
           "profile_vx_m_s": np.asarray(model), "profile_n": np.full(z.size, 50)}  # fmt: skip
    s = top_bin_errors(z, np.asarray(model) + 0.01, dem)
    assert np.allclose(s["top_bins_err_centres"], 0.01 / np.max(np.abs(model)))
    assert np.isnan(s["top_bin_worst_err_model"]) and np.isnan(s["top_bin_worst_err_texture"])
