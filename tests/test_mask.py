"""--mask: excluded pixels are neither bed for the surface detector nor correlated by the PIV."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from _frames import drum_frame

from drumpiv.camera.drum_frame import DrumFrame, drum_coordinates
from drumpiv.camera.mask import read_mask, warp_mask
from drumpiv.errors import InputError
from drumpiv.piv._shear_pair import shear_profile_px, sheared_drum_pair
from drumpiv.piv.strip import measure_slice
from drumpiv.surface.detect import detect_surface


def _disc(shape, cx, cy, r):
    yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]]
    return np.hypot(xx - cx, yy - cy) <= r


def test_read_mask_nonzero_is_excluded_and_size_must_match(tmp_path):
    m = np.zeros((40, 60, 4), np.uint8)
    m[5:10, 20:30, 3] = 255  # painted on a transparent layer: alpha only
    cv2.imwrite(str(tmp_path / "m.png"), m)
    ex = read_mask(tmp_path / "m.png", (40, 60))
    assert ex.sum() == 50 and ex[5:10, 20:30].all()
    with pytest.raises(InputError, match="60x40 px but the frames are 64x48 px"):
        read_mask(tmp_path / "m.png", (48, 64))
    with pytest.raises(InputError, match="no such file"):
        read_mask(tmp_path / "none.png")


def test_warp_mask_keeps_every_pixel_a_bilinear_resampling_touches():
    ex = np.zeros((20, 20), bool)
    ex[10, 10] = True
    M = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.0]])  # half a pixel along x
    out = warp_mask(ex, M, (20, 20))
    assert out[10, 9] and out[10, 10] and out.sum() == 2


def test_glare_touching_the_surface_tilts_the_line_unless_masked():
    shape, c, R = (240, 320), (161.3, 118.7), 101.4
    img = drum_frame(shape, c, R, theta_deg=30, c_px=20.0, grain_px=9.0, lone_grains=0)
    drum = DrumFrame(c, R, 1e-3)
    # a glare spot on the glass just above the surface, left of the centre, touching the bed
    t = math.tan(math.radians(30))
    gx = c[0] - 40
    gy = c[1] + 20 / math.cos(math.radians(30)) + 40 * t - 16
    glare = _disc(shape, gx, gy, 14)
    img[glare] = 250
    plain = detect_surface(img, drum, grain_diameter_m=9e-3)
    masked = detect_surface(img, drum, grain_diameter_m=9e-3, mask=glare)
    # truth: the frame was drawn with theta = 30 deg, c = 20 px
    assert abs(plain.theta_deg - 30.0) > 5.0  # the glare counts as bed and drags the line
    assert masked.ok
    assert abs(masked.theta_deg - 30.0) < 0.3
    assert abs(masked.c_m / 1e-3 - 20.0) < 0.5


def test_glare_inside_the_bed_biases_the_profile_unless_masked():
    R, H, d = 200.0, 180.0, 20.0
    drum = DrumFrame((240.0, 240.0), R, 5e-4)
    theta, rot = math.radians(30), "ccw"
    mpp = drum.m_per_px

    def prof(z):
        return shear_profile_px(z, H)

    # the glare sits on Sigma's axis at half height, the same in both frames (it is on the glass)
    X, Y = drum_coordinates(np.array([0.0]), np.array([0.5 * H]), theta, rot, R)
    glare = _disc((480, 480), drum.center_px[0] + X[0], drum.center_px[1] - Y[0], 25)
    errs = {}
    for name, ex in (("plain", None), ("masked", glare)):
        e = []
        for seed in (1, 2):
            a, b = sheared_drum_pair(
                drum=drum, theta_rad=theta, rotation=rot, H_px=H, d_px=d, profile=prof, seed=seed
            )
            a[glare] = b[glare] = 255
            f = measure_slice(
                a, b, drum=drum, theta_rad=theta, rotation=rot, c_m=(R - H) * mpp, d_m=d * mpp,
                dt_s=1.0, slice_width_m=6 * d * mpp, excluded=ex,
            )
            z = f.z_m / mpp
            near = f.valid & (np.abs(z - 0.5 * H) < 30)  # the rows the glare covers
            assert near.sum() >= 8
            e.append(f.vx_m_s[near] / mpp - prof(z[near]))
        errs[name] = np.concatenate(e)
    # measured: +0.24 px mean without the mask (the static glare pulls towards 0), 0.005 with
    assert errs["plain"].mean() > 0.15
    assert abs(errs["masked"].mean()) < 0.05
    assert np.abs(errs["masked"]).max() < 0.15


def test_calibrate_and_analyze_take_a_mask_of_the_frames_size(tmp_path, capsys):
    from drumpiv.cli import main
    from drumpiv.synthetic.drawing import write_frames
    from drumpiv.synthetic.synth import drum_frame as synth_frame

    shape = (240, 320)
    glare = _disc(shape, 90, 60, 12)

    def frames():
        for k in range(12):
            f = synth_frame(shape, theta_deg=30.0, rotation="ccw", h_over_r=0.85,
                            grain_diameter_px=8.0, seed=k)[0]
            f[glare] = 255
            yield f

    video, _ = write_frames(tmp_path / "run.mp4", frames(), fps=30.0)
    cv2.imwrite(str(tmp_path / "mask.png"), glare.astype(np.uint8) * 255)
    out = tmp_path / "lab.toml"
    assert main(["calibrate", str(video), "--drum-diameter", "0.28", "--out", str(out),
                 "--mask", str(tmp_path / "mask.png")]) == 0
    assert out.with_suffix(".png").stat().st_size > 5000
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((100, 100), np.uint8))
    capsys.readouterr()
    for cmd in (
        ["calibrate", str(video), "--drum-diameter", "0.28", "--out", str(tmp_path / "b.toml")],
        ["analyze", str(video), "--out", str(tmp_path / "o"), "--calibration", str(out),
         "--grain-diameter", "0.01", "--omega-rpm", "4", "--jobs", "1"],
    ):
        assert main([*cmd, "--mask", str(tmp_path / "small.png")]) == 1
        err = " ".join(capsys.readouterr().err.split())
        assert "100x100 px but the frames are 320x240 px" in err
    assert not (tmp_path / "b.toml").exists() and not (tmp_path / "o").exists()


# -- fixed glare found automatically (drumpiv.surface.glare.static_glare)
# -------------------------------
_GLARE_BLOBS = [(120, 60, 9), (190, 45, 7), (215, 95, 6), (150, 95, 8), (240, 70, 5), (100, 100, 6)]
_GLARE_STREAKS = [(110, 150, 230, 40), (150, 120, 250, 110)]  # from the surface up to the rim


def _fixed_glare(shape):
    """Saturating blobs and streaks on the glass, the same in every frame (drawn here)."""
    yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]].astype(float)
    g = np.zeros(shape)
    for x, y, s in _GLARE_BLOBS:
        g += 280.0 * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * s * s))
    for x0, y0, x1, y1 in _GLARE_STREAKS:
        L = math.hypot(x1 - x0, y1 - y0)
        tx, ty = (x1 - x0) / L, (y1 - y0) / L
        u = (xx - x0) * tx + (yy - y0) * ty
        v = -(xx - x0) * ty + (yy - y0) * tx
        g += 280.0 * np.exp(-v * v / (2 * 1.5**2)) * ((u > 0) & (u < L))
    return g


def _glare_video(n=12):
    """Frames whose grains change from frame to frame (another shading each) under fixed glare."""
    g = _fixed_glare((240, 320))
    return [
        np.clip(drum_frame(theta_deg=30, c_px=20.0, grain_px=9.0, lone_grains=0, seed=k) + g,
                0, 255).astype(np.uint8)
        for k in range(n)
    ]


_GLARE_DRUM = DrumFrame(center_px=(161.3, 118.7), radius_px=101.4, m_per_px=1e-3)


def test_static_glare_is_found_and_excluded_so_the_surface_holds():
    from drumpiv.surface.glare import static_glare

    frames = _glare_video()
    plain = detect_surface(frames[0], _GLARE_DRUM, grain_diameter_m=9e-3)
    assert not plain.ok or abs(plain.theta_deg - 30.0) > 5.0  # the glare passes for bed
    glare = static_glare(frames, _GLARE_DRUM, 9.0)
    assert glare is not None
    for x, y, _ in _GLARE_BLOBS:
        assert glare[y, x]
    # theta's bar (0.3 deg) is the video's, on the median of its frames; a single frame of
    # 9 px grains scatters by a few tenths about it (the chord's slope from each top grain's
    # edge, since 2026-12-25: frames -0.37..+0.17 deg here, median -0.03), so each frame is
    # held to 0.5 deg and their median to the bar
    err = []
    for f in frames[:8]:
        line = detect_surface(f, _GLARE_DRUM, grain_diameter_m=9e-3, mask=glare)
        assert line.ok
        err.append(line.theta_deg - 30.0)
        assert abs(err[-1]) < 0.5
        assert abs(line.c_m / 1e-3 - 20.0) < 0.5
    assert abs(np.median(err)) < 0.3, err


def test_static_glare_leaves_a_moving_bed_and_a_still_video_alone():
    from drumpiv.surface.glare import static_glare

    moving = [drum_frame(theta_deg=30, c_px=20.0, grain_px=9.0, seed=k) for k in range(12)]
    assert static_glare(moving, _GLARE_DRUM, 9.0) is None
    # the same frame repeated: nothing moves, so nothing tells glass from a still bed
    assert static_glare([moving[0]] * 12, _GLARE_DRUM, 9.0) is None
    assert static_glare(moving[:3], _GLARE_DRUM, 9.0) is None  # too few frames to judge


def test_glare_warning_names_the_fraction_of_the_drum_excluded():
    from drumpiv.pipeline.locate import glare_warning

    assert glare_warning(None, _GLARE_DRUM) == ([], None)
    ex = np.zeros((240, 320), bool)
    ex[100:110, 150:160] = True
    warns, info = glare_warning(ex, _GLARE_DRUM)
    assert [w["code"] for w in warns] == ["glare"]
    assert info["n_px"] == 100
    assert info["drum_fraction"] == pytest.approx(100 / (math.pi * 101.4**2), abs=1e-4)
