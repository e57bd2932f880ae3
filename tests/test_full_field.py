"""--full-field: the whole-bed field per pair (full_field.nc), its mean, the figure; off by
default."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
import xarray as xr

from drumpiv.camera.drum_frame import DrumFrame, surface_coordinates
from drumpiv.cli import main
from drumpiv.model.equations import drum_velocity, velocity_profile
from drumpiv.piv import full_field as full_field
from drumpiv.piv._shear_pair import grain_texture
from drumpiv.piv.strip import PIVSettings
from drumpiv.synthetic.synth import SynthParams, write_synth_video
from drumpiv.units import rpm_to_rad_s

D_M = 0.012


def _pair(shape, transform):
    tex = grain_texture(shape, 16.0, np.random.default_rng(0))
    return tex, cv2.warpAffine(tex, transform, shape[::-1], flags=cv2.INTER_CUBIC)


@pytest.mark.parametrize("roll_deg", [0.0, 4.0])
def test_uniform_image_shift_is_the_drum_frame_velocity(roll_deg):
    # truth written out here: an image shift (dx, dy) (y down) seen by a camera rolled by rho is
    # the drum-frame displacement Rot(-rho) (dx, -dy)
    shape, (cx, cy), R = (360, 400), (200.3, 180.6), 160.0
    dx, dy = 2.3, -1.2
    a, b = _pair(shape, np.array([[1.0, 0, dx], [0, 1.0, dy]]))
    drum = DrumFrame((cx, cy), R, 1e-3, roll_deg=roll_deg)
    grid = full_field.make_grid(drum, shape, PIVSettings(), 16.0)
    u, v, ok = full_field.measure_full_field(
        a, b, grid=grid, drum=drum, theta_rad=0.3, rotation="ccw", c_m=-0.5 * R * 1e-3, dt_s=0.5
    )
    r = math.radians(roll_deg)
    uT = (math.cos(r) * dx + math.sin(r) * -dy) * 1e-3 / 0.5
    vT = (-math.sin(r) * dx + math.cos(r) * -dy) * 1e-3 / 0.5
    assert ok.sum() > 0.8 * np.isfinite(u).sum() > 50
    # 0.07 px: the bilinear symmetric deformation's own bias on a uniform 2.3 px shift is
    # 0.047 px (docs/piv.md); a wrong roll (4 deg) would be 0.16 px off
    assert np.nanmedian(np.abs(u - uT)) < 0.07 * 1e-3 / 0.5
    assert np.nanmedian(np.abs(v - vT)) < 0.07 * 1e-3 / 0.5
    # nodes outside the rim or above the surface line give no vector
    X, Y = np.meshgrid(grid.x_m, grid.y_m)
    assert not ok[np.hypot(X, Y) > R * 1e-3].any()
    assert grid.x_px.shape == u.shape


def test_rigid_rotation_and_a_masked_bolt():
    shape, (cx, cy), R = (360, 400), (200.0, 180.0), 160.0
    om_dt = math.radians(0.6)  # frame B: frame A turned counter-clockwise on screen
    a, b = _pair(shape, cv2.getRotationMatrix2D((cx, cy), math.degrees(om_dt), 1.0))
    drum = DrumFrame((cx, cy), R, 1e-3)
    grid = full_field.make_grid(drum, shape, PIVSettings(), 16.0)
    bolt = np.zeros(shape, bool)
    bolt[200:240, 150:190] = True
    u, v, ok = full_field.measure_full_field(
        a, b, grid=grid, drum=drum, theta_rad=0.5, rotation="ccw", c_m=0.0, dt_s=1.0,
        excluded=bolt,
    )
    X, Y = np.meshgrid(grid.x_m, grid.y_m)
    err = np.hypot(u - (-om_dt * Y), v - om_dt * X) / 1e-3  # px per pair
    inner = ok & (np.hypot(X, Y) < 0.85 * R * 1e-3)
    assert inner.sum() > 40
    assert np.sqrt(np.mean(err[inner] ** 2)) < 0.15
    # no vector whose window centre lies on the bolt
    assert not ok[(np.abs(grid.x_px - 170) < 12) & (np.abs(grid.y_px - 220) < 12)].any()


def test_large_grains_are_measured_on_a_coarser_grid():
    # 4K-like grains (60 px): a rigid rotation of 3x the pixels is measured on a grid of
    # ~28 px grains, as Sigma is; at full resolution the peaks are too broad for the PIV's
    # pixel constants (docs/piv.md, "Large grains in pixels")
    shape, (cx, cy), R, d = (1080, 1200), (600.0, 540.0), 480.0, 60.0
    tex = grain_texture(shape, d, np.random.default_rng(1))
    om_dt = math.radians(0.6)
    b = cv2.warpAffine(tex, cv2.getRotationMatrix2D((cx, cy), math.degrees(om_dt), 1.0),
                       shape[::-1], flags=cv2.INTER_CUBIC)
    drum = DrumFrame((cx, cy), R, 1e-3)
    grid = full_field.make_grid(drum, shape, PIVSettings(), d)
    assert grid.scale == pytest.approx(28.0 / d)
    u, v, ok = full_field.measure_full_field(
        tex, b, grid=grid, drum=drum, theta_rad=0.5, rotation="ccw", c_m=0.0, dt_s=1.0
    )
    X, Y = np.meshgrid(grid.x_m, grid.y_m)
    inner = np.hypot(X, Y) < 0.85 * R * 1e-3
    lower = inner & (Y < -0.1 * R * 1e-3)  # well in the bed (at full resolution: 7 % valid)
    assert ok[lower].mean() > 0.75
    err = np.hypot(u - (-om_dt * Y), v - om_dt * X) / 1e-3  # image px per pair
    assert np.sqrt(np.mean(err[ok & inner] ** 2)) < 0.3


def _params():
    return SynthParams(width_px=400, height_px=400, fps=60, duration_s=0.5, d_m=D_M,
                       theta_deg=32, rotation="ccw", h_over_r=0.9, omega_rad_s=rpm_to_rad_s(4),
                       seed=3)


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    path = tmp_path_factory.mktemp("synth_ff") / "run.mp4"
    p = _params()
    return path, write_synth_video(path, p), p


def _args(video, out, *extra):
    return ["analyze", str(video), "--out", str(out), "--drum-diameter", "0.28",
            "--grain-diameter", str(D_M), "--omega-rpm", "4", "--jobs", "1", *extra]


def test_full_field_files_mean_field_and_pivpy(video, tmp_path):
    path, truth, p = video
    out = tmp_path / "out"
    assert main(_args(path, out, "--full-field", "--full-field-every", "3")) == 0
    n_pairs = truth["n_frames"] - 1
    with xr.open_dataset(out / "full_field.nc") as ds:
        assert ds.attrs["Conventions"] == "CF-1.10"
        assert ds["u"].dims == ("pair", "y", "x") and ds.sizes["pair"] == len(range(0, n_pairs, 3))
        assert ds["u"].attrs["units"] == ds["v"].attrs["units"] == "m s-1"
        assert ds["x"].attrs["units"] == ds["y"].attrs["units"] == "m"
        assert ds["time"].attrs["units"] == "s" and ds["valid"].dtype == np.int8
        assert {"x_px", "y_px"} <= set(ds.coords)
        np.testing.assert_allclose(np.diff(ds["time"].values), 3 / p.fps, rtol=1e-6)
        ok = ds["valid"].values.astype(bool)
        assert np.isnan(ds["u"].values[~ok]).all() and ok.mean() > 0.2
        from pivpy.schema import validate

        pv = full_field.to_pivpy(ds)
        validate(pv)
        assert pv["u"].dims == ("y", "x", "t") and pv.sizes["t"] == ds.sizes["pair"]
    with xr.open_dataset(out / "analysis.nc", engine="h5netcdf") as an:
        um, vm, n = an["u_mean"].values, an["v_mean"].values, an["n_valid"].values
        assert an["u_mean"].attrs["units"] == "m s-1" and an["x"].attrs["units"] == "m"
        X, Y = np.meshgrid(an["x"].values, an["y"].values)
    # truth: the synth's flow is the drum's rotation plus v_r(z) along the surface; where its
    # model gives v_r < 0.5 % of Omega R the mean field must be Omega x r (ccw: (-Omega Y, Omega X))
    _, z = surface_coordinates(X, Y, p.theta_rad, p.rotation, p.R_m)
    zc = np.clip(z, 0, p.H_m)
    v_r = velocity_profile(zc, **p.model_kwargs()) - drum_velocity(zc, p.omega_rad_s, p.R_m)
    wall = p.omega_rad_s * p.R_m
    deep = (np.abs(v_r) < 0.005 * wall) & (z < p.H_m) & (np.hypot(X, Y) < p.R_m - p.d_m)
    deep &= n > 0
    assert deep.sum() > 15
    err = np.hypot(um + p.omega_rad_s * Y, vm - p.omega_rad_s * X)[deep] / wall
    assert np.sqrt(np.mean(err**2)) < 0.06  # measured 2.3 % here, 3.1 % at 720p (bench)
    assert (out / "figures" / "full_field.png").stat().st_size > 10_000
    run = json.loads((out / "run.json").read_text())
    assert run["full_field"][0]["pairs"] == len(range(0, n_pairs, 3))


def test_off_by_default(video, tmp_path):
    path, _, _ = video
    out = tmp_path / "out"
    assert main(_args(path, out, "--no-figures")) == 0
    assert not (out / "full_field.nc").exists()
    with xr.open_dataset(out / "analysis.nc", engine="h5netcdf") as an:
        assert "u_mean" not in an
    assert json.loads((out / "run.json").read_text())["full_field"] is None
