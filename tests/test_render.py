"""`drumpiv render`: DEM states drawn as a camera sees them, and the truth of the frames."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
import xarray as xr
from _demfake import linear_profile, make_states, write_run

from drumpiv.cli import main
from drumpiv.dem.render import (
    RenderSettings,
    SliceTruth,
    draw_grains,
    open_run,
    plan_frames,
    render_video,
    state_at,
)
from drumpiv.dem.shapes import cross_contains, cross_shape
from drumpiv.errors import InputError

# --------------------------------------------------------------------------------------------
# drawing


def _coverage(x, y, angle, half_length, r0, shape=(48, 48)):
    """Exact coverage of one grain: drawn on black and on white, the difference is 1 - a."""
    black = np.zeros(shape, np.float32)
    white = np.ones(shape, np.float32)
    for img in (black, white):
        draw_grains(img, [x], [y], [angle], [half_length], [r0], [0.8], mark=0.0)
    return 1.0 - (white - black)


def _centroid(a):
    yy, xx = np.mgrid[0 : a.shape[0], 0 : a.shape[1]]
    return (a * xx).sum() / a.sum(), (a * yy).sum() / a.sum()


def test_disk_is_drawn_at_its_subpixel_centre_with_its_area():
    a = _coverage(20.3, 17.6, 0.0, 0.0, 6.0)
    cx, cy = _centroid(a)
    assert abs(cx - 20.3) < 0.02 and abs(cy - 17.6) < 0.02
    assert a.sum() == pytest.approx(math.pi * 36.0, rel=0.01)
    b = _coverage(20.6, 17.45, 0.0, 0.0, 6.0)  # a move of (0.3, -0.15) px is drawn as such
    bx, by = _centroid(b)
    assert bx - cx == pytest.approx(0.3, abs=0.02)
    assert by - cy == pytest.approx(-0.15, abs=0.02)


def test_a_grain_without_a_finite_position_is_not_drawn():
    img = np.zeros((32, 32), np.float32)
    draw_grains(img, [np.nan, 10.0], [5.0, np.inf], [0.0, 0.0], [0.0, 0.0], [4.0, 4.0],
                [0.8, 0.8])
    assert not img.any()
    draw_grains(img, [np.nan, 10.0], [5.0, 12.0], [0.0, 0.0], [0.0, 0.0], [4.0, 4.0],
                [0.8, 0.8])
    assert img[12, 10] > 0.2


@pytest.mark.parametrize("eta", [0.5, 0.9])
def test_cross_is_drawn_with_its_shape_area_and_orientation(eta):
    r = 14.0
    shape = cross_shape(eta, r)
    angle = 0.3
    a = _coverage(23.4, 24.2, angle, shape.half_length_m, shape.r0_m)
    assert a.sum() == pytest.approx(shape.area_m2, rel=0.03)
    yy, xx = np.mgrid[0:48, 0:48]
    X, Y = xx - 23.4, -(yy - 24.2)  # the drum frame has Y up

    def iou(ang):
        ref = cross_contains(X, Y, eta, r, ang)
        drawn = a > 0.5
        return (ref & drawn).sum() / (ref | drawn).sum()

    assert iou(angle) > 0.9
    # the same cross turned by 45 degrees (its symmetry is 90 degrees) is another image
    assert iou(angle + math.pi / 4) < iou(angle) - 0.15


# --------------------------------------------------------------------------------------------
# time


def test_frames_fall_on_saved_states_at_the_save_rate_and_its_divisors():
    t = np.arange(31) / 60.0
    p = plan_frames(t)
    assert p.source == "saved states" and len(p) == 31
    assert np.array_equal(p.i0, np.arange(31)) and np.all(p.w == 0)
    p = plan_frames(t, fps=30.0)
    assert p.source == "saved states" and len(p) == 16
    assert np.array_equal(np.where(p.w > 0, p.i1, p.i0), np.arange(0, 31, 2))


def test_other_rates_interpolate_between_the_bracketing_states():
    t = np.arange(31) / 60.0
    p = plan_frames(t, fps=45.0, start_s=0.1, duration_s=0.3)
    assert p.source == "linear interpolation"
    assert len(p) == round(0.3 * 45)
    assert np.allclose(np.diff(p.time_s), 1 / 45.0)
    at = t[p.i0] * (1 - p.w) + t[p.i1] * p.w
    assert np.allclose(at, p.time_s)
    with pytest.raises(InputError):
        plan_frames(t, start_s=2.0)
    with pytest.raises(InputError):
        plan_frames(t[:1])


def test_interpolated_state_is_linear_and_turns_the_short_way():
    ds = make_states(n_states=3, spin_rad_s=0.0)
    ds["angle_rad"][0] = np.full(ds.sizes["grain"], math.pi - 0.1)
    ds["angle_rad"][1] = np.full(ds.sizes["grain"], -math.pi + 0.1)
    mid = state_at(ds, 0, 1, 0.5)
    x0, x1 = ds["x_m"][0].values, ds["x_m"][1].values
    assert np.allclose(mid["x_m"], 0.5 * (x0 + x1))
    assert np.allclose(np.cos(mid["angle_rad"]), -1.0)  # through pi, not through 0
    quarter = state_at(ds, 0, 1, 0.25)
    assert np.allclose(np.angle(np.exp(1j * quarter["angle_rad"])), math.pi - 0.05)


# --------------------------------------------------------------------------------------------
# truth


def test_slice_truth_bins_like_the_pipeline_and_reads_the_wall_speed():
    # solid-body rotation: v_x(z) = -Omega (R - z) exactly at every x_s (design conventions)
    R, d, omega = 0.05, 0.002, 0.8
    rng = np.random.default_rng(3)
    X, Y = rng.uniform(-R, R, (2, 20000))
    inside = np.hypot(X, Y) < R
    X, Y = X[inside], Y[inside]
    for rotation, sign in (("ccw", 1.0), ("cw", -1.0)):
        w = sign * omega  # ccw positive
        tr = SliceTruth(R, d)
        tr.add(X, Y, -w * Y, w * X, math.radians(28.0), rotation, 0.0)
        tr.add(X, Y, -w * Y, w * X, math.radians(28.0), rotation, 0.0)
        p = tr.profile()
        z = p["profile_z_m"]
        assert np.allclose(np.diff(z), 0.5 * d) and z[0] == pytest.approx(0.25 * d)
        err = p["profile_vx_m_s"] - (-omega * (R - z))
        assert np.all(np.abs(err) <= omega * 0.25 * d + 1e-12)


def test_slice_truth_standard_error_is_that_of_the_mean_over_frames():
    # grains at the bin centres on Sigma's axis; each frame gives each bin an independent
    # velocity error of sigma: the mean of n frames has the standard error sigma / sqrt(n)
    from drumpiv.camera.drum_frame import drum_coordinates, surface_basis

    R, d, theta, sigma, n_frames = 0.05, 0.002, math.radians(30.0), 0.01, 400
    zc = (np.arange(40) + 0.5) * 0.5 * d
    X, Y = drum_coordinates(np.zeros_like(zc), zc, theta, "cw", R)
    e_x, _ = surface_basis(theta, "cw")
    rng = np.random.default_rng(5)
    tr = SliceTruth(R, d, n_frames=n_frames, n_blocks=10)
    for _ in range(n_frames):
        v = 0.1 + sigma * rng.standard_normal(zc.size)
        tr.add(X, Y, v * e_x[0], v * e_x[1], theta, "cw", 0.0)
    p = tr.profile()
    assert np.allclose(p["profile_z_m"], zc)
    ratio = p["profile_vx_sem_m_s"] / (sigma / math.sqrt(n_frames))
    assert 0.85 < np.mean(ratio) < 1.15  # 40 bins of 10 blocks: the mean ratio is within 4 %
    assert np.all((ratio > 0.3) & (ratio < 2.0))


@pytest.mark.parametrize("rotation,eta,h_over_r", [("ccw", 0.0, 1.0), ("cw", 0.5, 0.8)])
def test_render_truth_recovers_the_prescribed_field(tmp_path, rotation, eta, h_over_r):
    R, r_mean, omega, shear = 0.04, 1.0e-3, 0.5, 1.2
    theta_deg = 31.0
    run, _ = write_run(tmp_path / "run", eta=eta, R_m=R, r_mean_m=r_mean, rotation=rotation,
                       theta_deg=theta_deg, h_over_r=h_over_r, omega_rad_s=omega, n_states=24,
                       vx_of_z=linear_profile(omega, R, shear))
    ds = open_run(run.parent)
    truth = render_video(ds, tmp_path / "v" / "video.mp4", RenderSettings(width=320, height=240))
    ds.close()
    on_disk = json.loads((tmp_path / "v" / "truth.json").read_text())
    for key in ("theta_deg", "H_m", "R_m", "omega_rad_s", "rotation", "px_per_m", "center_px",
                "fps", "profile_z_m", "profile_vx_m_s", "profile_vx_sem_m_s", "d_m",
                "omega_rpm"):
        assert key in on_disk
    assert on_disk["rotation"] == rotation
    assert on_disk["d_m"] == pytest.approx(2 * r_mean)
    assert on_disk["omega_rpm"] == pytest.approx(omega * 60 / (2 * math.pi))
    assert on_disk["fps"] == pytest.approx(60.0)
    assert on_disk["px_per_m"] == pytest.approx(0.44 * 240 / R)
    # the surface through the grains' upper boundary: the tops of the fake bed touch the line,
    # but its loose packing (random sequential addition, phi ~ 0.55) leaves gaps between them,
    # so the fitted line sits somewhat lower than the line the tops touch
    assert abs(truth["theta_deg"] - theta_deg) < 1.0
    assert -2 * r_mean < truth["H_m"] - h_over_r * R < 0.1 * r_mean
    # the profile: every bin mean is v at a height within the bin (plus the z shift from the
    # per-frame line's tilt error across Sigma)
    z = np.array(truth["profile_z_m"])
    v = np.array(truth["profile_vx_m_s"])
    dtheta = np.radians(np.max(np.abs(np.array(truth["frames_theta_deg"]) - theta_deg)))
    bound = shear * (0.5 * truth["bin_m"] + 0.5 * truth["slice_width_m"] * dtheta) + 1e-9
    exact = -omega * R + shear * z
    assert np.all(np.abs(v - exact) <= bound)
    assert np.sqrt(np.mean((v - exact) ** 2)) < 0.5 * bound
    sem = np.array(truth["profile_vx_sem_m_s"])
    assert np.all(np.isfinite(sem[np.array(truth["profile_n"]) > 40]))


# --------------------------------------------------------------------------------------------
# the video


def test_video_has_the_frames_size_and_rate_asked_and_shows_the_bed(tmp_path):
    run, ds = write_run(tmp_path / "run", rotation="ccw", n_states=30, theta_deg=30.0)
    out = tmp_path / "out" / "drum.mp4"
    code = main(["render", str(run.parent), "--out", str(out), "--width", "320", "--height",
                 "256", "--fps", "30", "--px-per-m", "2800", "--seed", "4", "--start-s", "0"])
    assert code == 0
    truth = json.loads((out.parent / "truth.json").read_text())
    assert truth["n_frames"] == 15 and truth["frame_source"] == "saved states"
    cap = cv2.VideoCapture(str(out))
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(30.0)
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY).astype(float))
    cap.release()
    assert len(frames) == 15 and frames[0].shape == (256, 320)
    # bed below the line (rises to the right for ccw) is bright, the empty part dark
    cx, cy = truth["center_px"]
    Rpx = truth["radius_px"]
    yy, xx = np.mgrid[0:256, 0:320]
    X, Y = xx - cx, cy - yy
    inside = X**2 + Y**2 < (0.8 * Rpx) ** 2
    th = math.radians(truth["theta_deg"])
    height = Y - math.tan(th) * X  # above the line > 0 (ccw: rises to the right)
    bed = inside & (height < -0.15 * Rpx)
    empty = inside & (height > 0.15 * Rpx)
    assert frames[0][bed].mean() > frames[0][empty].mean() + 40
    # grains move between frames: the bed changes, the empty drum does not
    diff = np.abs(frames[1] - frames[0])
    assert diff[bed].mean() > 3 * diff[empty].mean()


def test_video_frames_are_drawn_one_at_a_time(tmp_path):
    from drumpiv.dem.render import iter_rendered_frames

    ds = make_states(n_states=6)
    it = iter_rendered_frames(ds, RenderSettings(width=160, height=128))
    first = next(it)  # a generator: nothing is drawn before it is asked for
    assert first.shape == (128, 160) and first.dtype == np.uint8
    assert sum(1 for _ in it) == 5


# --------------------------------------------------------------------------------------------
# bad input


def test_render_refuses_what_is_not_a_dem_run(tmp_path, capsys):
    out = tmp_path / "o" / "v.mp4"
    assert main(["render", str(tmp_path / "missing"), "--out", str(out)]) == 1
    (tmp_path / "empty").mkdir()
    assert main(["render", str(tmp_path / "empty"), "--out", str(out)]) == 1
    assert "no dem.nc" in capsys.readouterr().err
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "dem.nc").write_bytes(b"not a netcdf file")
    assert main(["render", str(bad), "--out", str(out)]) == 1
    partial = tmp_path / "partial"
    partial.mkdir()
    xr.Dataset({"x_m": (("time", "grain"), np.zeros((3, 4)))},
               coords={"time_s": ("time", np.arange(3.0))}).to_netcdf(
        partial / "dem.nc", engine="h5netcdf")
    assert main(["render", str(partial), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "not a DEM run" in err and "y_m" in err
    assert not out.exists() and not (out.parent / "truth.json").exists()


def test_render_refuses_a_drum_that_does_not_fit_the_image(tmp_path):
    run, _ = write_run(tmp_path / "run", n_states=4)
    ds = open_run(run)
    with pytest.raises(InputError, match="do not fit"):
        render_video(ds, tmp_path / "v.mp4", RenderSettings(width=200, height=200,
                                                            px_per_m=5000.0))
    ds.close()
    assert not (tmp_path / "v.mp4").exists()
    with pytest.raises(InputError):
        RenderSettings(fps=-1)


def test_truth_profile_is_the_dem_analysis_profile_of_the_rendered_states(tmp_path):
    # the same states through the DEM analysis (its own Sigma and layers set to 6 d and d/2)
    # give the same v_x(z) as the renderer's truth: one definition of the DEM's profile
    import warnings

    from drumpiv.dem.analysis import analyze_states, surface_series

    run, ds = write_run(tmp_path / "run", eta=0.5, n_states=12, rotation="cw", h_over_r=0.9)
    settings = RenderSettings(width=200, height=160)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the analysis' fits complain on this fake bed
        dem = analyze_states(ds, slice_width_r=12.0, layer_r=1.0, t_start_s=0.0,
                             fit_velocity=False)  # the analysis' default chord
    states = open_run(run)
    truth = render_video(states, tmp_path / "v.mp4", settings)
    states.close()
    assert truth["theta_deg"] == pytest.approx(dem.summary["theta_deg"], abs=1e-9)
    own = surface_series(ds)["theta_deg"].mean()
    assert truth["theta_deg"] == pytest.approx(own, abs=1e-9)  # one chord for all
    p = dem.profiles
    v_dem = np.interp(truth["profile_z_m"], p["z_m"], p["vx_m_s"])
    assert np.allclose(truth["profile_vx_m_s"], v_dem, rtol=0, atol=1e-12)
    assert len(truth["profile_z_m"]) == len(p)


def test_render_reports_progress_per_frame(tmp_path):
    ds = make_states(n_states=12)
    calls = []
    truth = render_video(ds, tmp_path / "v.avi", RenderSettings(width=160, height=120),
                         progress=lambda done, total: calls.append((done, total)))
    n = truth["n_frames"]
    assert calls == [(i, n) for i in range(1, n + 1)]
