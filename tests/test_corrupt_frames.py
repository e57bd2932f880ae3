"""Damaged frames are found, named and left out (issue #22).

A 720p H.264 video of a 2 rpm drum drawn by :mod:`drumpiv.synthetic.labcam` (apart from
drumpiv's renderers) gets 200 bytes overwritten in the middle third of the file, as an SD card
or a bad copy would. Which frames that damaged is found independently of drumpiv, by decoding
both files and comparing them; ``analyze`` must name those frames (``corrupt_frames``), leave
them out of the surface series, and meet the same bars as on the whole file.
"""

from __future__ import annotations

import json
import shutil
import types

import cv2
import numpy as np
import pandas as pd
import pytest
from _accuracy import failures, run_analyze, score

from drumpiv.camera.damage import still_reference
from drumpiv.errors import InputError
from drumpiv.pipeline._damage import _corrupt_frames_warnings


def _grey_frames(path):
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, f = cap.read()
        if not ok:
            return out
        out.append(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY))


def damage(src, dst, *, n_bytes=200, seed=0):
    """``src`` copied to ``dst`` with ``n_bytes`` random bytes written somewhere in the middle
    third of the file."""
    data = bytearray(src.read_bytes())
    rng = np.random.default_rng(seed)
    pos = int(rng.integers(len(data) // 3, 2 * len(data) // 3 - n_bytes))
    data[pos:pos + n_bytes] = rng.integers(0, 256, n_bytes, dtype=np.uint8).tobytes()
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(bytes(data))
    return dst


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    from drumpiv.synthetic.labcam import LabScene, write_lab_video

    root = tmp_path_factory.mktemp("corrupt")
    scene = LabScene(width_px=1280, height_px=720, fps=60.0, duration_s=2.0, omega_rpm=2.0)
    whole = root / "whole" / "drum.mp4"
    truth = write_lab_video(whole, scene)
    broken = damage(whole, root / "broken" / "drum.mp4")
    shutil.copy(whole.parent / "truth.json", broken.parent / "truth.json")
    a, b = _grey_frames(whole), _grey_frames(broken)
    assert len(a) == len(b) == truth["n_frames"]
    # the truth of the damage, without drumpiv: frames that decode differently
    hit = [i for i, (x, y) in enumerate(zip(a, b, strict=True))
           if np.count_nonzero(cv2.absdiff(x, y) > 20) > 1e-4 * x.size]
    assert hit, "the damage changed no frame: the test would test nothing"
    return whole, broken, truth, hit


@pytest.mark.parametrize("which", ["whole", "broken"])
def test_a_damaged_video_is_measured_on_its_whole_frames_and_says_which_are_not(
        videos, tmp_path, which):
    whole, broken, truth, hit = videos
    out = tmp_path / "out"
    fit, prof = run_analyze(whole if which == "whole" else broken, truth, out)
    s = score(fit, prof, truth)
    assert not failures(s), (which, failures(s), s)  # the same bars, damaged or not
    warnings = {w["code"]: w["message"] for w in json.loads((out / "run.json").read_text())
                ["warnings"]}
    frames = pd.read_csv(out / "surface.csv")["frame"].to_numpy()
    if which == "whole":
        assert "corrupt_frames" not in warnings  # no false alarm on the whole file
        assert len(frames) == truth["n_frames"]
        return
    msg = warnings["corrupt_frames"]
    assert msg.startswith(f"{len(hit)} of {truth['n_frames']} frames are damaged"), msg
    t0, t1 = hit[0] / truth["fps"], hit[-1] / truth["fps"]
    assert f"{t0:.3f}" in msg and f"{t1:.3f}" in msg  # the time range, as the file's clock
    # left out of the surface series: exactly the damaged frames
    assert sorted(set(range(truth["n_frames"])) - set(frames)) == hit


def _scene(n=12, seed=0):
    """Still background with a moving textured band (the 'bed'), 8-bit."""
    rng = np.random.default_rng(seed)
    back = rng.integers(40, 90, (240, 320)).astype(np.uint8)
    back = cv2.GaussianBlur(back, (5, 5), 0)
    tex = rng.integers(0, 255, (100, 2000)).astype(np.uint8)
    frames = []
    for t in range(n):
        f = back.copy()
        f[120:220, 40:280] = tex[:, 13 * t:13 * t + 240]  # moves 13 px per frame
        frames.append(f)
    return frames


def test_the_still_reference_sees_damage_and_not_flow_nor_flicker():
    frames = _scene()
    ref = still_reference(frames[:10], margin_px=8)
    assert ref is not None
    nxt = _scene(14)[13]
    assert not ref.damaged(nxt)  # the band moved on: flow, not damage
    assert not ref.damaged(np.clip(nxt.astype(int) + 20, 0, 255).astype(np.uint8))  # flicker
    broken = nxt.copy()
    broken[16:48, 96:] = 128  # two macroblock rows to the end of the slice, concealed grey
    assert ref.damaged(broken)


def test_a_video_mostly_damaged_is_refused_as_damaged_not_as_unsteady():
    src = types.SimpleNamespace(time_s=lambda i: i / 60.0)
    res = [types.SimpleNamespace(corrupt_frames=list(range(10, 80)), n_pairs_corrupt=71)]
    with pytest.raises(InputError, match="the file is damaged: 70 of 100 frames"):
        _corrupt_frames_warnings("v.mp4", src, res, 100)
    warn, info = _corrupt_frames_warnings("v.mp4", src, [types.SimpleNamespace(
        corrupt_frames=[3, 4, 5, 50], n_pairs_corrupt=5)], 100)
    assert [w["code"] for w in warn] == ["corrupt_frames"]
    assert info["corrupt_time_ranges_s"] == [[3 / 60, 5 / 60], [50 / 60, 50 / 60]]
