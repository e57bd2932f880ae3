"""Synthetic drum frames and videos: the truth they carry is the truth they show."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from drumpiv.errors import InputError
from drumpiv.synth import drum_frame, write_frames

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
        half_chord = keep * math.sqrt(max(R**2 - (np.hypot(*(p0 - (cx, cy))))**2, 0.0))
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
    frame, truth = drum_frame((360, 480), theta_deg=30, h_over_r=0.9, grain_diameter_px=12.0,
                              seed=1, rim="lit", measure_area_fraction=True)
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
    frames = [drum_frame((100, 120), grain_diameter_px=5.0, seed=s, bit_depth=bit_depth)[0]
              for s in range(3)]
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
