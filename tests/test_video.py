"""Frame sources: videos and image folders stream correctly; bad inputs give clear errors."""

import pickle
import warnings

import cv2
import numpy as np
import pytest
from _frames import drum_frame, truncated_mp4, write_images, write_video

from drumpiv.camera.video import mean_image, open_frames
from drumpiv.errors import InputError


def _frames(n=20, shape=(240, 320)):
    # distinct frames: a bright bar whose position encodes the frame number
    out = []
    for i in range(n):
        f = np.full(shape, 30, np.uint8)
        f[:, 10 + 12 * i : 18 + 12 * i] = 220
        out.append(f)
    return out


def _bar_index(frame):
    prof = frame.mean(axis=0)
    cols = np.nonzero(prof > 0.5 * (prof.min() + prof.max()))[0]
    return int(round((cols.mean() - 13.5) / 12))


@pytest.fixture(scope="module")
def mp4(tmp_path_factory):
    return write_video(tmp_path_factory.mktemp("v") / "run.mp4", _frames(), fps=25.0)


def test_video_metadata_and_stream(mp4):
    src = open_frames(mp4)
    assert (src.fps, src.n_frames, src.shape, src.dtype, src.bit_depth) == (
        25.0,
        20,
        (240, 320),
        np.uint8,
        8,
    )
    assert len(src) == 20 and src.duration_s == pytest.approx(0.8)
    got = [(i, _bar_index(f)) for i, f in src]
    assert got == [(i, i) for i in range(20)]
    assert src.time_s(5) == pytest.approx(0.2)


def test_random_access_matches_stream(mp4):
    src = open_frames(mp4)
    stream = dict(iter(src))
    for i in (13, 2, 19, 0, 7):
        np.testing.assert_array_equal(src.read(i), stream[i])
    with pytest.raises(IndexError):
        src.read(20)


def test_time_range_stride_and_chunks(mp4):
    src = open_frames(mp4, start_s=0.2, duration_s=0.4, stride=2)  # frames 5..14, every 2nd
    assert list(src.frame_indices) == [5, 7, 9, 11, 13]
    assert [_bar_index(f) for _, f in src] == [5, 7, 9, 11, 13]
    assert [i for i, _ in src.iter_positions(1, 3)] == [7, 9]
    chunks = src.chunks(2)
    assert sum(len(c) for c in chunks) == 5
    assert [i for c in chunks for i, _ in src.iter_range(c.start, c.stop, c.step)] == [
        5,
        7,
        9,
        11,
        13,
    ]


def test_fps_override_and_pickle_reopens(mp4):
    src = open_frames(mp4, fps=60.0)
    assert src.fps == 60.0
    src.read(3)  # opens the decoder
    clone = pickle.loads(pickle.dumps(src))
    assert clone._cap is None
    assert _bar_index(clone.read(11)) == 11


@pytest.mark.parametrize("bit_depth,ext", [(8, ".png"), (16, ".png"), (16, ".tif"), (8, ".bmp")])
def test_image_folder_native_dtype_natural_order(tmp_path, bit_depth, ext):
    frames = _frames(12)
    if bit_depth == 16:
        frames = [f.astype(np.uint16) * 257 for f in frames]
    folder = write_images(tmp_path / "imgs", frames, ext=ext)
    src = open_frames(folder, fps=50.0)
    assert src.dtype == (np.uint16 if bit_depth == 16 else np.uint8)
    assert src.bit_depth == bit_depth and src.n_frames == 12
    # natural sort: frame10 after frame9, not after frame1
    assert [_bar_index(f) for _, f in src] == list(range(12))
    np.testing.assert_array_equal(src.read(10), frames[10])


def test_colour_images_become_grey(tmp_path):
    folder = tmp_path / "rgb"
    folder.mkdir()
    for i, f in enumerate(_frames(3)):
        cv2.imwrite(str(folder / f"im{i}.jpg"), cv2.cvtColor(f, cv2.COLOR_GRAY2BGR))
    src = open_frames(folder, fps=10)
    assert src.read(0).ndim == 2


def test_image_folder_without_fps_is_an_error(tmp_path):
    folder = write_images(tmp_path / "imgs", _frames(3))
    with pytest.raises(InputError, match="fps"):
        open_frames(folder)


def test_missing_empty_and_text_files(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        open_frames(tmp_path / "nope.mp4")
    empty = tmp_path / "empty.mp4"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        open_frames(empty)
    text = tmp_path / "notes.mp4"
    text.write_text("this is not a video\n" * 50)
    with pytest.raises(InputError, match=r"notes\.mp4.*frame 0"):
        open_frames(text)
    with pytest.raises(InputError, match="no image"):
        open_frames(tmp_path, fps=10)


def test_mixed_sizes_named(tmp_path):
    folder = write_images(tmp_path / "imgs", _frames(4))
    cv2.imwrite(str(folder / "frame4.png"), np.zeros((100, 100), np.uint8))
    with pytest.raises(InputError, match=r"frame4\.png.*frame 4"):
        open_frames(folder, fps=10)


def test_truncated_mp4_error_then_allowed(tmp_path):
    path = truncated_mp4(tmp_path / "cut.mp4", _frames(20), keep=0.5)
    with pytest.raises(InputError, match=r"cut\.mp4.*20 frames.*stopped at frame \d+"):
        open_frames(path)
    with pytest.warns(UserWarning, match="stopped at frame"):
        src = open_frames(path, allow_truncated=True)
    assert 3 <= src.n_frames < 20 and src.truncated
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = [_bar_index(f) for _, f in src]
    assert got == list(range(src.n_frames))


def test_mp4_cut_before_its_index_is_unreadable(tmp_path, mp4):
    # cv2.VideoWriter puts the index (moov) last: cutting the file loses it altogether
    cut = tmp_path / "cut_end.mp4"
    cut.write_bytes(mp4.read_bytes()[:-500])
    with pytest.raises(InputError, match=r"cut_end\.mp4.*frame 0.*moov"):
        open_frames(cut)


def test_bad_time_range(mp4):
    with pytest.raises(InputError, match="selects no frame"):
        open_frames(mp4, start_s=5.0)


def test_mean_image_blurs_moving_content(tmp_path):
    frames = [drum_frame(theta_deg=30, seed=k) for k in range(6)]
    folder = write_images(tmp_path / "imgs", frames)
    m = mean_image(open_frames(folder, fps=30), n_frames=6)
    assert m.dtype == np.float32 and m.shape == (240, 320)
    np.testing.assert_allclose(m, np.mean(frames, axis=0), atol=1e-3)


def test_mean_image_one_sweep_equals_threads(mp4, monkeypatch):
    """One thread decodes the parts in one forward sweep (no seek): the same image and kept
    frames as the parts decoded on threads, each seeking to its own."""
    from drumpiv.camera import video

    seeks = []
    real_seek = video.FrameSource._seek
    monkeypatch.setattr(video.FrameSource, "_seek",
                        lambda self, cap, i: (seeks.append(i), real_seek(self, cap, i))[1])
    src = open_frames(mp4)
    keep1, keep2 = {"wanted": {0, 5, 13}}, {"wanted": {0, 5, 13}}
    one = mean_image(src, n_frames=20, threads=1, keep=keep1)
    assert seeks == [] and src._cap is None  # one sweep from frame 0, released after it
    two = mean_image(src, n_frames=20, threads=2, keep=keep2)
    np.testing.assert_array_equal(one, two)
    assert keep1.keys() == keep2.keys() == {"wanted", 0, 5, 13}
    for i in (0, 5, 13):
        np.testing.assert_array_equal(keep1[i], keep2[i])


def test_truncated_avi_is_caught_too(tmp_path):
    full = write_video(tmp_path / "full.avi", _frames(20), fps=25.0, fourcc="MJPG")
    cut = tmp_path / "cut.avi"
    cut.write_bytes(full.read_bytes()[: int(full.stat().st_size * 0.6)])
    with pytest.raises(InputError, match=r"cut\.avi.*stopped at frame \d+"):
        open_frames(cut)
    with pytest.warns(UserWarning):
        src = open_frames(cut, allow_truncated=True)
    assert 5 <= src.n_frames < 20
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert [_bar_index(f) for _, f in src] == list(range(src.n_frames))
