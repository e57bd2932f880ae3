"""Frame timing, colour and stack inputs: VFR timestamps, repeated frames, isoluminant colour,
TIFF stacks, .cine, natural order. Files are written here with the bundled FFmpeg and tifffile.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from _videos import write_ffmpeg

from drumpiv.camera.video import grey_weights, open_frames
from drumpiv.errors import InputError


def _bars(n, shape=(96, 128), step=2):
    """Frames whose bright bar position encodes the frame number (tick)."""
    out = []
    for i in range(n):
        f = np.full(shape, 30, np.uint8)
        x = (i * step) % (shape[1] - 6)
        f[:, x : x + 4] = 220
        out.append(f)
    return out


def _bar_x(frame):
    prof = frame.astype(float).mean(axis=0)
    cols = np.nonzero(prof > 0.5 * (prof.min() + prof.max()))[0]
    return cols.mean() - 1.5


# -- timestamps ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def vfr(tmp_path_factory):
    # a 120 Hz clock: 60 fps, then 120 fps, then 30 fps, a gap, then 60 fps again
    keep = np.r_[np.arange(0, 40, 2), np.arange(40, 60), np.arange(60, 80, 4), 84,
                 np.arange(90, 120, 2)]
    # a short GOP, so that reading a frame is a real seek (OpenCV's frame-number seek goes
    # wrong on a variable rate: drumpiv seeks by timestamp)
    path = write_ffmpeg(tmp_path_factory.mktemp("vfr") / "vfr.mp4", _bars(120, step=1),
                        fps=120, keep=keep, gop=7)
    return path, keep


def test_vfr_timestamps_are_the_containers(vfr):
    path, keep = vfr
    src = open_frames(path)
    assert src.n_frames == len(keep) and not src.regular_timing
    true_s = (keep - keep[0]) / 120.0
    got = src.time_s(np.arange(src.n_frames))
    assert np.max(np.abs(got - true_s)) < 1e-6
    # the decoded frame k is the one shown at that time (bar position = tick)
    for k in (50, 5, 33, 47, 58, 21, 44, 60, 1, 0):
        assert _bar_x(src.read(k)) == pytest.approx(keep[k], abs=0.6)
    for a, b in [(30, 40), (52, 61)]:  # a worker's chunk: one seek, then forward
        src.close()
        got = [(i, round(_bar_x(f))) for i, f in src.iter_range(a, b)]
        assert got == [(i, keep[i]) for i in range(a, b)]
    codes = {w["code"] for w in src.timing_warnings()}
    assert codes == {"timestamps_irregular", "dropped_frames"}


def test_vfr_time_range_uses_timestamps(vfr):
    path, keep = vfr
    true_s = (keep - keep[0]) / 120.0
    src = open_frames(path, start_s=0.4, duration_s=0.2)
    sel = np.asarray(src.frame_indices)
    assert np.all((true_s[sel] > 0.4 - 1e-3) & (true_s[sel] < 0.6 + 1e-3))
    assert len(sel) == np.count_nonzero((true_s > 0.4 - 1e-3) & (true_s < 0.6 - 1e-3))


def test_given_fps_overrides_timestamps(vfr):
    src = open_frames(vfr[0], fps=50.0)
    assert src.regular_timing and src.time_s(10) == pytest.approx(0.2)
    assert src.timing["source"] == "given" and src.timing_warnings() == []


@pytest.mark.parametrize("codec,ext", [("libx264", ".mp4"), ("mjpeg", ".avi")])
def test_constant_rate_keeps_index_over_fps(tmp_path, codec, ext):
    path = write_ffmpeg(tmp_path / f"cfr{ext}", _bars(30), fps=30, codec=codec)
    src = open_frames(path)
    assert src.regular_timing and src.timing["source"] == "container"
    assert src.timing["jitter_frames"] < 0.01
    idx = np.arange(src.n_frames)
    np.testing.assert_array_equal(src.time_s(idx), idx / 30.0)  # bitwise what it was
    assert src.timing_warnings() == []


# -- repeated frames -----------------------------------------------------------------------
@pytest.mark.parametrize("codec,bitrate", [("libx264", "2M"), ("libx264", "10M"), ("mjpeg", None)])
def test_repeated_frame_detected_after_compression(tmp_path, codec, bitrate):
    from drumpiv.pipeline._pairs import _repeats_previous

    rng = np.random.default_rng(1)
    tex = (rng.uniform(0, 1, (240, 700)) > 0.5).astype(np.float32)
    import cv2

    tex = (cv2.GaussianBlur(tex, (0, 0), 2.0) * 200 + 30).astype(np.uint8)
    frames = [np.ascontiguousarray(tex[:, i : i + 320]) for i in range(0, 40, 2)]  # 2 px/frame
    frames.insert(8, frames[7].copy())  # the camera repeats frame 7
    ext = ".mp4" if codec == "libx264" else ".avi"
    path = write_ffmpeg(tmp_path / f"dup{ext}", frames, fps=30, codec=codec,
                        bitrate=bitrate or "5M")
    src = open_frames(path)
    prev, flagged = None, []
    for i, f in src:
        if _repeats_previous(prev, f):
            flagged.append(i)
        prev = f
    assert flagged == [8]


# -- colour --------------------------------------------------------------------------------
def _isoluminant_grains(seed, shape=(200, 260), grain_px=9):
    """BGR frame: a black empty drum over a packed bed of red and green grains of equal Rec. 601
    luma (overlapping disks, so no dark gap between grains tells them apart in grey)."""
    import cv2

    rng = np.random.default_rng(seed)
    img = np.zeros((*shape, 3), np.uint8)
    r_val = 200
    g_val = int(round(0.299 * r_val / 0.587))  # same luma as the red
    img[int(0.3 * shape[0]) :, :] = (0, 0, r_val)
    for _ in range(1500):
        x, y = rng.uniform(0, shape[1]), rng.uniform(0.3 * shape[0], shape[0])
        col = (0, 0, r_val) if rng.uniform() < 0.5 else (0, g_val, 0)
        cv2.circle(img, (int(x), int(y)), grain_px // 2, col, -1)
    return img


def _texture(grey):
    import cv2

    g = grey.astype(np.float32)
    hp = g - cv2.GaussianBlur(g, (0, 0), 3.0)
    return float(hp[70:, :].std())  # inside the bed


def test_isoluminant_colours_keep_their_texture(tmp_path):
    import cv2

    frames = [_isoluminant_grains(s) for s in range(30)]
    luma = cv2.cvtColor(frames[0], cv2.COLOR_BGR2GRAY)
    path = write_ffmpeg(tmp_path / "colour.mp4", frames, fps=30, bitrate="10M")
    src = open_frames(path)
    assert src.colour is not None and src.colour["method"] == "luma+chroma"
    grey = src.read(0)
    assert grey.ndim == 2 and grey.dtype == np.uint8
    # Rec. 601 luma leaves almost nothing of the grains; the chosen mapping keeps them
    assert _texture(grey) > 4 * _texture(luma)
    # the bed stays brighter than the empty (black) part above it: the surface survives
    assert grey[120:, :].mean() > grey[:30, :].mean() + 10
    # one mapping for the whole video: a frame read later uses the same weights
    w = np.asarray(src.colour["weights_bgr"])
    dec = cv2.VideoCapture(str(path))
    for _ in range(20):
        ok, bgr = dec.read()
    expect = np.clip(bgr.astype(float) @ w + src.colour["offset"], 0, 255)
    assert np.abs(src.read(19).astype(float) - expect).max() <= 1.0


def test_colour_with_luma_texture_keeps_luma(tmp_path):
    import cv2

    rng = np.random.default_rng(0)
    grey = cv2.GaussianBlur(rng.uniform(0, 255, (120, 160)).astype(np.float32), (0, 0), 2)
    bgr = np.clip(np.dstack([grey * 0.6, grey * 0.9, grey]), 0, 255).astype(np.uint8)
    res = grey_weights([bgr])
    assert res["method"] == "luma" and res["matrix"] is None
    # a grey video stored in colour: no mapping at all, as before
    path = write_ffmpeg(tmp_path / "g.mp4", _bars(10), fps=30)
    assert open_frames(path).colour is None


# -- TIFF stacks, cine, natural sort --------------------------------------------------------
def test_tiff_stack_is_a_frame_source(tmp_path):
    import tifffile

    frames = np.stack(_bars(12))
    path = tmp_path / "stack.tif"
    tifffile.imwrite(path, frames, imagej=True, metadata={"finterval": 0.002, "axes": "TYX"})
    src = open_frames(path)
    assert src.kind == "tiff" and src.n_frames == 12 and src.fps == pytest.approx(500.0)
    np.testing.assert_array_equal(src.read(7), frames[7])
    assert [i for i, _ in src.iter_range(2, 6)] == [2, 3, 4, 5]
    got = np.stack([f for _, f in src])
    np.testing.assert_array_equal(got, frames)
    assert open_frames(path, fps=60).fps == 60.0
    # 16-bit RGB pages without metadata: --fps needed, then read in colour -> grey
    rgb = np.stack([np.dstack([f, f, f]).astype(np.uint16) * 257 for f in _bars(5)])
    p2 = tmp_path / "rgb16.tiff"
    tifffile.imwrite(p2, rgb, photometric="rgb")
    with pytest.raises(InputError, match=r"rgb16\.tiff.*--fps"):
        open_frames(p2)
    src2 = open_frames(p2, fps=100)
    assert src2.dtype == np.uint16 and src2.read(3).shape == (96, 128)


def test_damaged_tiff_named(tmp_path):
    path = tmp_path / "bad.tif"
    path.write_bytes(b"II*\x00" + b"\x00" * 40)
    with pytest.raises(InputError, match=r"bad\.tif.*TIFF stack"):
        open_frames(path, fps=10)


def test_cine_without_reader_says_what_to_do(tmp_path, monkeypatch):
    import builtins

    real = builtins.__import__

    def no_pims(name, *a, **k):
        if name == "pims" or name.startswith("pims."):
            raise ImportError("no pims")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_pims)
    path = tmp_path / "run.cine"
    path.write_bytes(b"CI" + b"\x00" * 100)
    with pytest.raises(InputError, match=r"run\.cine.*pims.*TIFF"):
        open_frames(path)


def test_cine_frames_and_camera_clock(tmp_path, monkeypatch):
    from drumpiv.camera import video as video

    frames = _bars(10)
    clock = np.r_[np.arange(6), np.arange(7, 11)] / 1000.0  # 1 kHz, one frame lost

    class FakeCine:  # pims.Cine's interface, as drumpiv uses it
        frame_rate = 1000

        def __len__(self):
            return len(frames)

        def get_frame(self, i):
            return frames[i]

        def get_time_to_trigger(self, i):
            return -0.5 + clock[i]

        def close(self):
            pass

    monkeypatch.setattr(video, "_open_stack_reader", lambda p, kind: FakeCine())
    path = tmp_path / "run.cine"
    path.write_bytes(b"CI")
    src = open_frames(path)
    assert src.kind == "cine" and src.fps == 1000 and src.n_frames == 10
    np.testing.assert_allclose(src.time_s(np.arange(10)), clock, atol=1e-12)
    assert [w["code"] for w in src.timing_warnings()] == ["dropped_frames"]
    np.testing.assert_array_equal(src.read(4), frames[4])


def test_vector_files_natural_order(tmp_path):
    from drumpiv.pipeline.vectors import vector_files

    for i in (10, 2, 1, 33, 3):
        (tmp_path / f"B{i:d}.vec").write_text("x")
    assert [f.name for f in vector_files(tmp_path)] == [f"B{i}.vec" for i in (1, 2, 3, 10, 33)]


# -- the pipeline's use of them ------------------------------------------------------------
def test_pair_dt_from_timestamps_only_when_irregular(vfr, tmp_path):
    from types import SimpleNamespace

    from drumpiv.pipeline._pairs import _pair_dt_s

    src = open_frames(vfr[0])
    task = SimpleNamespace(source=src, dt_s=1 / src.fps)
    assert _pair_dt_s(task, 38, 39) == pytest.approx(1 / 120)  # in the 120 fps part
    assert _pair_dt_s(task, 10, 11) == pytest.approx(1 / 60)
    cfr = open_frames(write_ffmpeg(tmp_path / "c.mp4", _bars(10), fps=30))
    task = SimpleNamespace(source=cfr, dt_s=1 / 30)
    assert _pair_dt_s(task, 3, 4) == 1 / 30  # the constant itself, bit for bit


def test_fast_pairs_excluded_when_rare_merged_back_when_the_rule():
    from types import SimpleNamespace

    from drumpiv.pipeline._pairs import _too_fast
    from drumpiv.pipeline.measure import _frame_warnings
    from drumpiv.pipeline.settings import AnalyzeSettings

    assert _too_fast(2.0, 1) and not _too_fast(1.05, 1) and not _too_fast(float("nan"), 1)
    assert _too_fast(1.3, 2) and not _too_fast(1.2, 2)  # halfway to 1.5

    class Acc:
        def __init__(self):
            self.merged = 0

        def merge(self, other):
            self.merged += 1

    src = SimpleNamespace(timing_warnings=lambda: [], colour=None)
    st = AnalyzeSettings(grain_diameter_m=0.01, omega_rad_s=0.4, drum_diameter_m=0.2)

    def results(n_fast):
        return [SimpleNamespace(n_pairs_duplicate=1, n_pairs_fast=n_fast, n_pairs=100,
                                fast_accumulator=object() if n_fast else None, n_pairs_still=0,
                                still_accumulator=None,
                                motion_ratios=[1.0] * (100 - n_fast) + [2.0] * n_fast)]

    acc = Acc()
    warn, excluded = _frame_warnings(src, results(3), acc, st)
    assert excluded == 3 and acc.merged == 0
    assert {w["code"] for w in warn} == {"dropped_frames", "duplicate_frames"}
    acc = Acc()
    warn, excluded = _frame_warnings(src, results(60), acc, st)
    assert excluded == 0 and acc.merged == 1
    assert "omega_mismatch" in {w["code"] for w in warn}


def test_still_pairs_excluded_when_rare_merged_back_when_the_rule():
    """A repeated frame drawn with fresh noise: its pair's bed hardly moves (ratio ~0 at gap 1,
    ~1/2 at gap 2); a few such pairs are excluded with duplicate_frames, many merged back."""
    from types import SimpleNamespace

    from drumpiv.pipeline._pairs import _too_still
    from drumpiv.pipeline.measure import _frame_warnings
    from drumpiv.pipeline.settings import AnalyzeSettings

    assert _too_still(0.02, 1) and not _too_still(0.9, 1) and not _too_still(float("nan"), 1)
    assert _too_still(0.7, 2) and not _too_still(0.8, 2)  # halfway to 1/2

    class Acc:
        merged = 0

        def merge(self, other):
            self.merged += 1

    src = SimpleNamespace(timing_warnings=lambda: [], colour=None)
    st = AnalyzeSettings(grain_diameter_m=0.01, omega_rad_s=0.4, drum_diameter_m=0.2)

    def results(n_still):
        return [SimpleNamespace(n_pairs_duplicate=0, n_pairs_fast=0, n_pairs=100,
                                fast_accumulator=None, n_pairs_still=n_still,
                                still_accumulator=object() if n_still else None,
                                motion_ratios=[1.0] * (100 - n_still) + [0.0] * n_still)]

    acc = Acc()
    warn, excluded = _frame_warnings(src, results(3), acc, st)
    assert excluded == 3 and acc.merged == 0
    assert [w["code"] for w in warn] == ["duplicate_frames"]
    acc = Acc()
    warn, excluded = _frame_warnings(src, results(40), acc, st)
    assert excluded == 0 and acc.merged == 1 and warn == []
    warn, excluded = _frame_warnings(src, results(0), Acc(), st)
    assert excluded == 0 and warn == []


def test_vfr_avi_is_whole_not_truncated(tmp_path):
    # AVI keeps no timestamps: a variable-rate stream is written at the clock's rate with the
    # empty slots counted in the header (random-1013: 906 announced for 90 frames). Every
    # frame is there; it must not be called truncated, and each frame is read at its time.
    keep = np.r_[np.arange(0, 30, 2), np.arange(30, 40), np.arange(40, 60, 4), 66,
                 np.arange(70, 96, 2)]
    path = write_ffmpeg(tmp_path / "vfr.avi", _bars(96, step=1), fps=120, keep=keep,
                        codec="mjpeg")
    import cv2

    cap = cv2.VideoCapture(str(path))
    announced = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    assert announced > len(keep)  # the case: the header counts the slots
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        src = open_frames(path)
    assert src.n_frames == len(keep) and not src.truncated
    got = src.time_s(np.arange(src.n_frames))
    assert np.max(np.abs(got - (keep - keep[0]) / 120.0)) < 1e-6
    for k in (20, 3, 31, 0, len(keep) - 1):
        assert _bar_x(src.read(k)) == pytest.approx(keep[k], abs=0.6)


def test_cut_vfr_avi_is_still_truncated(tmp_path):
    keep = np.r_[np.arange(0, 40, 2), np.arange(40, 96)]
    full = write_ffmpeg(tmp_path / "vfr.avi", _bars(96, step=1), fps=120, keep=keep,
                        codec="mjpeg")
    cut = tmp_path / "cut.avi"
    cut.write_bytes(full.read_bytes()[: int(full.stat().st_size * 0.6)])
    with pytest.raises(InputError, match="truncated"):
        open_frames(cut)
