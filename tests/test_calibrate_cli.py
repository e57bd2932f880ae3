"""`drumpiv calibrate` end to end, and the calibration file's checks."""

import tomllib

import numpy as np
import pytest
from _frames import truncated_mp4, write_images

from drumpiv.camera.calibration import (
    Calibration,
    read_calibration,
    validate_calibration,
    write_calibration,
)
from drumpiv.cli import main
from drumpiv.errors import InputError
from drumpiv.synthetic.drawing import write_frames
from drumpiv.synthetic.synth import drum_frame

SHAPE = (240, 320)


def _frames(n=20, rotation="ccw", **kw):
    for k in range(n):
        yield drum_frame(
            SHAPE,
            theta_deg=30.0 + 0.2 * k,
            rotation=rotation,
            h_over_r=0.85,
            grain_diameter_px=8.0,
            seed=k,
            **kw,
        )[0]


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    path, n = write_frames(tmp_path_factory.mktemp("cal") / "run.mp4", _frames(), fps=30.0)
    assert n == 20
    return path


def test_calibrate_writes_toml_and_overlay(video, tmp_path, capsys):
    out = tmp_path / "calibration" / "lab.toml"
    assert main(["calibrate", str(video), "--drum-diameter", "0.28", "--out", str(out)]) == 0
    assert out.exists() and out.with_suffix(".png").stat().st_size > 5000
    cal = read_calibration(out)
    truth = drum_frame(SHAPE, h_over_r=0.85, grain_diameter_px=8.0, seed=0)[1]
    R = truth.radius_px
    assert np.hypot(*np.subtract(cal.center_px, truth.center_px)) < 0.005 * R
    assert cal.radius_px == pytest.approx(R, rel=0.005)
    assert 2 * cal.radius_px * cal.m_per_px == pytest.approx(0.28)
    assert (cal.fps, cal.image_size, cal.rotation, cal.source) == (
        30.0,
        (320, 240),
        "ccw",
        "run.mp4",
    )
    assert cal.theta_deg == pytest.approx(31.9, abs=0.5)
    assert "rotation ccw" in capsys.readouterr().out
    # the file a person reads is plain TOML with comments
    text = out.read_text()
    assert text.startswith("# Calibration") and "m_per_px" in text


def test_calibrate_rotation_forced_and_image_folder(tmp_path):
    folder = write_images(tmp_path / "imgs", list(_frames(6, rotation="cw", bit_depth=16)))
    out = tmp_path / "f.toml"
    assert main(["calibrate", str(folder), "--drum-diameter", "0.28", "--out", str(out)]) == 1
    assert not out.exists()  # no fps for an image folder: error, nothing written
    args = ["calibrate", str(folder), "--drum-diameter", "0.28", "--out", str(out), "--fps", "60"]
    assert main(args) == 0
    assert read_calibration(out).rotation == "cw"
    assert main(args + ["--rotation", "ccw"]) == 0
    assert read_calibration(out).rotation == "ccw"


def test_bad_inputs_exit_1_and_write_nothing(tmp_path, video):
    out = tmp_path / "x.toml"
    text = tmp_path / "notes.mp4"
    text.write_text("not a video\n" * 100)
    mixed = write_images(tmp_path / "mixed", list(_frames(3)))
    write_images(mixed, [np.zeros((100, 120), np.uint8)], name="frame9")
    nodrum = write_images(tmp_path / "nodrum", [np.full(SHAPE, 40, np.uint8)] * 3)
    cut = truncated_mp4(tmp_path / "cut.mp4", list(_frames(20)), keep=0.5)
    for bad in [tmp_path / "missing.mp4", text, mixed, nodrum, cut]:
        args = ["calibrate", str(bad), "--drum-diameter", "0.28", "--out", str(out), "--fps", "30"]
        assert main(args) == 1, bad
        assert not out.exists() and not out.with_suffix(".png").exists()
    # a truncated video is usable when asked
    args = [
        "calibrate",
        str(cut),
        "--drum-diameter",
        "0.28",
        "--out",
        str(out),
        "--allow-truncated",
    ]
    with pytest.warns(UserWarning, match="stopped at frame"):
        assert main(args) == 0
    assert out.exists()


def test_usage_errors_exit_2(video, tmp_path):
    base = ["calibrate", str(video), "--drum-diameter", "0.28"]
    assert main(base + ["--out", str(tmp_path / "a.toml"), "--rotation", "up"]) == 2
    assert main(base + ["--out", str(tmp_path / "a.json")]) == 2
    assert main(["calibrate", str(video), "--out", str(tmp_path / "a.toml")]) == 2  # no diameter


GOOD = {
    "format": "drumpiv-calibration-1",
    "drum_diameter_m": 0.28,
    "center_px": [640.0, 360.0],
    "radius_px": 330.0,
    "m_per_px": 0.28 / 660.0,
    "fps": 60.0,
    "image_width_px": 1280,
    "image_height_px": 720,
    "rotation": "ccw",
}


@pytest.mark.parametrize(
    "change,key",
    [
        ({"radius_px": None}, "radius_px"),
        ({"fps": None}, "fps"),
        ({"center_px": None}, "center_px"),
        ({"radius_px": -330.0}, "radius_px"),
        ({"fps": 0}, "fps"),
        ({"m_per_px": 0.001}, "m_per_px"),  # 2 R m/px != diameter
        ({"drum_diameter_m": 0.3}, "drum_diameter_m"),
        ({"center_px": [2000.0, 10.0]}, "center_px"),
        ({"center_px": [1.0]}, "center_px"),
        ({"image_width_px": 12.5}, "image_width_px"),
        ({"rotation": "left"}, "rotation"),
        ({"radius_pix": 3.0}, "radius_pix"),  # a typo
        ({"format": "other"}, "format"),
    ],
)
def test_inconsistent_or_missing_keys_are_named(change, key, tmp_path):
    data = {**GOOD, **change}
    data = {k: v for k, v in data.items() if v is not None}
    with pytest.raises(InputError, match=f"'{key}'"):
        validate_calibration(data)


def test_round_trip_and_file_errors(tmp_path):
    cal = validate_calibration(GOOD)
    assert cal.drum.radius_m == pytest.approx(0.14)
    assert cal.image_shape == (720, 1280)
    path = write_calibration(tmp_path / "c.toml", cal, header="test\nsecond line")
    back = read_calibration(path)
    assert back == cal
    assert tomllib.loads(path.read_text())["radius_px"] == 330.0
    cal.check_frame_shape((720, 1280))
    with pytest.raises(InputError, match="1280x720"):
        cal.check_frame_shape((480, 640))
    with pytest.raises(InputError, match="no such calibration"):
        read_calibration(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("radius_px = = 3\n")
    with pytest.raises(InputError, match="not a valid TOML"):
        read_calibration(bad)
    assert isinstance(back, Calibration)


def test_shipped_calibrations_are_valid():
    from pathlib import Path

    folder = Path(__file__).resolve().parent.parent / "calibration"
    # drumpiv.example.toml is a set-up file, not a calibration (tests/test_setup.py reads it)
    files = sorted(f for f in folder.glob("*.toml") if not f.name.startswith("drumpiv."))
    assert files, "calibration/ ships at least the paper's drum"
    for f in files:
        cal = read_calibration(f)
        assert cal.drum_diameter_m > 0
    paper = read_calibration(folder / "paper_28cm_drum.toml")
    assert paper.drum_diameter_m == 0.28 and paper.fps == 60.0


def test_calibrate_a_moving_synth_video(tmp_path):
    """Grains moving in the drum (drumpiv synth): they keep off the wall, leaving a dark moat
    inside the lit rim; the inner rim is still the one found, at its true radius."""
    from drumpiv.synthetic.synth import SynthParams, write_synth_video

    truth = write_synth_video(
        tmp_path / "s.mp4",
        # 1.5 s of flow: the time average shows the moat (fewer frames do not)
        SynthParams(width_px=640, height_px=480, n_frames=90, theta_deg=31.0, h_over_r=0.9),
    )
    out = tmp_path / "s.toml"
    assert (
        main(["calibrate", str(tmp_path / "s.mp4"), "--drum-diameter", "0.28", "--out", str(out)])
        == 0
    )
    cal = read_calibration(out)
    assert cal.radius_px == pytest.approx(truth["radius_px"], rel=0.005)
    assert np.hypot(*np.subtract(cal.center_px, truth["center_px"])) < 0.005 * truth["radius_px"]
    assert cal.rotation == truth["rotation"]
    assert cal.theta_deg == pytest.approx(31.0, abs=0.5)


def test_calibrate_json_is_one_object_with_the_toml_and_the_warnings(video, tmp_path, capsys):
    """issue #22: `calibrate --json` prints what the TOML says, warnings with codes, one line."""
    out = tmp_path / "lab.toml"
    assert main(["calibrate", str(video), "--drum-diameter", "0.28", "--out", str(out),
                 "--json"]) == 0
    import json

    stdout = capsys.readouterr().out
    assert stdout.count("\n") == 1, stdout
    got = json.loads(stdout)
    assert got["calibration"] == tomllib.loads(out.read_text())
    assert got["outputs"] == [str(out), str(out.with_suffix(".png"))]
    assert [w["code"] for w in got["warnings"]] == ["level_unknown"]  # no roll given


def test_a_corner_level_line_is_read_through_the_lens_or_warned(video, tmp_path, capsys):
    """--lens-k: a level bar drawn in the top-left corner of the 320x240 frames, as a 1 %
    barrel shows a bar tilted 1.0 deg (labcam's convention), gives the roll 1.0 deg to
    0.01 deg and is stored with the coefficient; without it the line's angle on screen is the
    roll, warned level_line_lens (calibrate's JSON and run-time check alike)."""
    import json
    import math

    from drumpiv.camera.calibration import lens_warning
    from drumpiv.synthetic.labcam import LabScene, world_to_screen

    scene = LabScene(width_px=320, height_px=240, roll_deg=1.0, barrel=0.01)
    bar = world_to_screen(np.array([[15.0, 15.0], [75.0, 15.0]]), scene).ravel()
    line = ",".join(f"{v:.4f}" for v in bar)
    seen = math.degrees(math.atan2(-(bar[3] - bar[1]), bar[2] - bar[0]))
    assert seen - 1.0 > 0.2  # the lens's turn, what is read without the coefficient
    base = ["calibrate", str(video), "--drum-diameter", "0.28", "--level-line", line, "--json"]
    out = tmp_path / "lens.toml"
    assert main(base + ["--out", str(out), "--lens-k", "0.01"]) == 0
    got = json.loads(capsys.readouterr().out)
    cal = read_calibration(out)
    assert cal.roll_deg == pytest.approx(1.0, abs=0.01)
    assert cal.lens_k == 0.01 and cal.roll_line_px == pytest.approx(tuple(bar), abs=1e-3)
    assert "level_line_lens" not in [w["code"] for w in got["warnings"]]
    plain = tmp_path / "plain.toml"
    assert main(base + ["--out", str(plain)]) == 0
    got = json.loads(capsys.readouterr().out)
    cal = read_calibration(plain)
    assert cal.roll_deg == pytest.approx(seen, abs=0.01) and cal.lens_k is None
    assert "level_line_lens" in [w["code"] for w in got["warnings"]]
    assert lens_warning(cal)["code"] == "level_line_lens"  # what analyze repeats
    assert main(base + ["--out", str(tmp_path / "x.toml"), "--lens-k", "0.5"]) == 2
