"""Omega read from the video (issue #20): the deep bed turns with the drum.

The truth is each video's own ``truth.json`` (its ``omega_rad_s``), written by the generator:
drumpiv's synthetic drums (:mod:`drumpiv.synthetic.synth`, a rigid deep bed) at three speeds,
and the lab-camera scenes (:mod:`drumpiv.synthetic.labcam`, drawn apart: its grains slide in
rows, not as a rigid body). The issue's bar is 1 % at 1-10 rpm.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from _videos import small_synth_params

from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.camera.video import open_frames
from drumpiv.piv import drum_speed as ds

RPM = 2 * math.pi / 60
BAR = 0.01


def _measure(video, truth, drum=None):
    from drumpiv.pipeline.drum_speed import measure_drum_speed
    from drumpiv.surface.detect import detect_surface

    src = open_frames(video)
    if drum is None:
        drum = DrumFrame(tuple(truth["center_px"]), truth["radius_px"], truth["m_per_px"])
    line = detect_surface(src.read(0), drum, grain_diameter_m=truth["d_m"])
    return measure_drum_speed(src, drum, theta_rad=line.theta_rad, rotation=truth["rotation"],
                              H_m=line.H_m, d_m=truth["d_m"])


def test_band_slide_is_exact_for_a_known_shift():
    """The registration alone: a blurred random texture shifted by a known sub-pixel amount."""
    rng = np.random.default_rng(1)
    a = cv2.GaussianBlur(rng.random((40, 300)).astype(np.float32), (0, 0), 2)
    for shift in (3.3, -2.4, 10.75):
        warp = np.float32([[1, 0, shift], [0, 1, 0.3]])
        b = cv2.warpAffine(a, warp, (300, 40), flags=cv2.INTER_CUBIC)
        dx, peak = ds.band_slide_px(a, b, template_cols=(100, 200))
        assert peak > 0.9
        assert dx == pytest.approx(shift, abs=0.01)


def test_a_rigid_turn_of_a_picture_gives_its_angle():
    """A frame turned about the drum centre by alpha: the band's slide is alpha (R - z)."""
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.random((400, 400)).astype(np.float32), (0, 0), 3)
    drum = DrumFrame((200.0, 200.0), 180.0, 0.14 / 180)
    d_m = 0.012
    (zb,) = ds.bed_bands(d_m, 0.14)
    z_c = 0.5 * (zb[0] + zb[1])
    for alpha in (0.05, 0.1):
        turn = cv2.getRotationMatrix2D((200, 200), math.degrees(alpha), 1.0)
        b = cv2.warpAffine(img, turn, (400, 400), flags=cv2.INTER_CUBIC)
        span, cols = ds.strip_layout(drum, d_m, zb, alpha * (0.14 - z_c))
        strips = [ds.bed_strip(f, drum, theta_rad=0.5, rotation="ccw", z_m=zb, x_s_m=span)
                  for f in (img, b)]
        dx, _ = ds.band_slide_px(*strips, template_cols=cols, turn_rad=alpha)
        assert abs(dx) * drum.m_per_px / (0.14 - z_c) == pytest.approx(alpha, rel=0.005)


@pytest.mark.parametrize("rpm", [1.0, 4.0, 10.0])
def test_omega_of_a_synthetic_drum(tmp_path, rpm):
    from drumpiv.synthetic.synth import write_synth_video

    video = tmp_path / "run.mp4"
    truth = write_synth_video(video, small_synth_params(omega_rad_s=rpm * RPM, duration_s=1.5))
    speed = _measure(video, truth)
    assert speed is not None
    err = speed.omega_rad_s / truth["omega_rad_s"] - 1
    assert abs(err) <= BAR, f"{rpm} rpm: Omega off by {100 * err:+.2f} %"
    # the standard error covers the error (it carries the method's own 1 %)
    assert abs(speed.omega_rad_s - truth["omega_rad_s"]) <= 2 * speed.omega_err_rad_s


@pytest.mark.parametrize("rpm", [
    pytest.param(1.0, marks=pytest.mark.xfail(
        strict=True, reason="issue #20: -1.3 % at 1 rpm; the scene's deep flowing layer "
        "(z_s = 0.48 H, lambda = 0.4 H, k = 2) creeps down to the wall, where its grains slide "
        "in rows")),
    4.0, 10.0])
def test_omega_of_a_lab_camera_drum(tmp_path, rpm):
    """A drum drawn apart from drumpiv's renderer, its rim found by drumpiv."""
    from drumpiv.camera.rim import detect_drum
    from drumpiv.camera.video import mean_image
    from drumpiv.synthetic.labcam import LabScene, write_lab_video

    video = tmp_path / "lab.mp4"
    truth = write_lab_video(video, LabScene(omega_rpm=rpm, duration_s=1.5))
    drum = detect_drum(mean_image(open_frames(video), max_span_s=2.0),
                       drum_diameter_m=truth["drum_diameter_m"])
    speed = _measure(video, truth, drum)
    err = speed.omega_rad_s / truth["omega_rad_s"] - 1
    assert abs(err) <= BAR, f"{rpm} rpm: Omega off by {100 * err:+.2f} %"


def test_a_still_drum_gives_no_speed(tmp_path):
    """A video of a drum that does not turn: no slide to follow, no Omega made up."""
    from drumpiv.synthetic.drawing import write_frames
    from drumpiv.synthetic.synth import drum_frame

    frame, t = drum_frame((360, 480), theta_deg=30.0, rotation="ccw", h_over_r=1.0,
                          grain_diameter_px=14.0, seed=2)
    video = tmp_path / "still.avi"
    write_frames(video, [frame] * 40, fps=30.0)
    truth = {"center_px": t.center_px, "radius_px": t.radius_px, "m_per_px": 0.14 / t.radius_px,
             "d_m": 14.0 * 0.14 / t.radius_px, "rotation": "ccw"}
    speed = _measure(video, truth)
    assert speed is None or speed.omega_rad_s < 1e-3


def test_frame_intervals_from_the_slides():
    assert list(ds.frame_intervals([1.0, 1.02, 2.01, 0.98, 0.0, 1.0])) == [1, 1, 2, 1, 0, 1]
    assert ds.frame_intervals([1.0, 1.5, 1.0, 1.0]) is None  # ambiguous: timestamps stand
    assert ds.frame_intervals([0.0, 0.0, 0.0]) is None  # no motion to tell by


@pytest.mark.parametrize("kind", ["dropped", "duplicated"])
def test_omega_across_dropped_or_repeated_frames(tmp_path, kind):
    """Frames dropped or written twice in a constant-rate file (3 in 90): most long-baseline
    pairs span one, and their gap is off by a frame interval unless the bed's own motion
    retimes them (-6 % and +6 % before it did)."""
    from dataclasses import replace

    from drumpiv.camera.rim import detect_drum
    from drumpiv.camera.video import mean_image
    from drumpiv.synthetic.labcam import LabScene, write_lab_video

    scene = replace(LabScene(duration_s=1.5), **{f"{kind}_frames": (20, 45, 70)})
    video = tmp_path / "lab.mp4"
    truth = write_lab_video(video, scene)
    drum = detect_drum(mean_image(open_frames(video), max_span_s=2.0),
                       drum_diameter_m=truth["drum_diameter_m"])
    speed = _measure(video, truth, drum)
    assert speed.n_frames_retimed >= 1
    assert speed.omega_rad_s == pytest.approx(truth["omega_rad_s"], rel=BAR)


def test_each_frame_is_decoded_once_and_the_mean_images_are_reused(tmp_path, monkeypatch):
    """The measurement decodes each of its frames once (the first estimate's serve the long
    baseline), none that the mean image handed over, and measures the same Omega."""
    from drumpiv.camera import video as V
    from drumpiv.pipeline.drum_speed import frames_to_keep, measure_drum_speed
    from drumpiv.surface.detect import detect_surface
    from drumpiv.synthetic.synth import write_synth_video

    video = tmp_path / "run.mp4"
    truth = write_synth_video(video, small_synth_params(omega_rad_s=4 * RPM, duration_s=1.5))
    drum = DrumFrame(tuple(truth["center_px"]), truth["radius_px"], truth["m_per_px"])
    decoded = []
    iter_range = V.FrameSource.iter_range

    def counted(self, start, stop, step=1):
        for i, frame in iter_range(self, start, stop, step):
            decoded.append(i)
            yield i, frame

    def measure(src, frames=None):
        line = detect_surface(src.read(0), drum, grain_diameter_m=truth["d_m"])
        decoded.clear()
        return measure_drum_speed(src, drum, theta_rad=line.theta_rad,
                                  rotation=truth["rotation"], H_m=line.H_m, d_m=truth["d_m"],
                                  frames=frames)

    monkeypatch.setattr(V.FrameSource, "iter_range", counted)
    alone = measure(open_frames(video))
    assert alone is not None and len(decoded) == len(set(decoded))
    src = open_frames(video)
    keep = {"wanted": set(frames_to_keep(src, V.mean_image_frames(src, max_span_s=2.0)))}
    V.mean_image(src, max_span_s=2.0, keep=keep)
    frames = {i: f for i, f in keep.items() if i != "wanted"}
    assert len(frames) >= 24
    reused = measure(src, frames)
    assert reused == alone
    assert not set(decoded) & set(frames)
