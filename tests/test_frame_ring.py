"""The pass's single decoder (drumpiv.camera.frame_ring): frames as OpenCV decodes them, slots
reused only after release, a worker process reading them in place, errors raised to the reader."""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import time

import cv2
import numpy as np
import pytest
from _videos import write_ffmpeg

from drumpiv.camera.frame_ring import FrameRing
from drumpiv.camera.video import open_frames
from drumpiv.errors import InputError


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    rng = np.random.default_rng(7)
    frames = [rng.integers(0, 255, (48, 64), dtype=np.uint8) for _ in range(30)]
    path = tmp_path_factory.mktemp("ring") / "noise.mp4"
    write_ffmpeg(path, frames, fps=30.0, codec="libx264", bitrate="20M")
    return path, frames


def _reference(path):
    """Every frame as plain OpenCV decodes it (grey), independent of drumpiv.camera.video."""
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, img = cap.read()
        if not ok:
            return out
        out.append(img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))


@pytest.mark.parametrize("shared", [False, True])
def test_frames_are_the_decoders_and_slots_wait_for_release(video, shared):
    path, _ = video
    ref = _reference(path)
    src = open_frames(path)
    with FrameRing(src, 0, len(src), n_slots=4, shared=shared) as ring:
        for i in range(4):
            np.testing.assert_array_equal(ring.frame(i), ref[i])
        time.sleep(0.3)
        assert ring.n_decoded == 4  # four slots, none released: the decoder waits
        ring.release(2)
        with pytest.raises(IndexError):
            ring.frame(1)  # released: its slot may hold another frame now
        np.testing.assert_array_equal(ring.frame(5), ref[5])  # the freed slots were reused
        for i in range(2, len(src)):
            np.testing.assert_array_equal(ring.frame(i), ref[i])
            ring.release(i)
        assert not ring.wait_for(len(src))  # the end of the video, not a hang


def _sum_in_worker(ref_handle, index):
    return int(np.asarray(ref_handle.frame(index), dtype=np.int64).sum())


def test_a_worker_process_reads_the_shared_slots_in_place(video):
    path, _ = video
    ref = _reference(path)
    src = open_frames(path)
    ctx = multiprocessing.get_context("forkserver")
    with FrameRing(src, 0, len(src), n_slots=8, shared=True) as ring, \
            cf.ProcessPoolExecutor(1, mp_context=ctx) as ex:
        ring.wait_for(5)
        got = ex.submit(_sum_in_worker, ring.ref(), 5).result()
    assert got == int(ref[5].astype(np.int64).sum())


def _shared_in_worker(ref_handle, index):
    import os

    got = ref_handle.shared()
    return (os.getpid(), id(got), float(got["levels"].sum()), got["name"],
            int(np.asarray(ref_handle.frame(index), dtype=np.int64).sum()))


def test_the_pass_values_are_shared_once_beside_the_slots(video):
    """Values every chunk needs go once into the ring's block: a worker reads them (unpickled
    once per pass, the same object for every later chunk) beside the frames, and the handle
    that goes with each chunk stays small."""
    import pickle

    path, _ = video
    ref = _reference(path)
    src = open_frames(path)
    levels = np.arange(200_000, dtype=np.float32)  # 0.8 MB: what must not travel per chunk
    ctx = multiprocessing.get_context("forkserver")
    with FrameRing(src, 0, len(src), n_slots=8, shared=True,
                   shared_values={"levels": levels, "name": "still"}) as ring, \
            cf.ProcessPoolExecutor(1, mp_context=ctx) as ex:
        ring.wait_for(6)
        assert len(pickle.dumps(ring.ref())) < 1000
        a = ex.submit(_shared_in_worker, ring.ref(), 5).result()
        b = ex.submit(_shared_in_worker, ring.ref(), 6).result()
        assert ring.shared()["name"] == "still"
    assert a[0] == b[0] and a[1] == b[1]  # one worker, one unpickled copy for both chunks
    assert a[2] == float(levels.sum()) and a[3] == "still"
    assert a[4] == int(ref[5].astype(np.int64).sum())  # the frames are untouched by them
    assert b[4] == int(ref[6].astype(np.int64).sum())


class _BrokenSource:
    """A source whose decoder fails after ``good`` frames (as a file cut mid-stream does)."""

    shape, dtype = (8, 8), np.uint8

    def __init__(self, good):
        self.good = good

    def iter_range(self, start, stop):
        for i in range(start, stop):
            if i >= self.good:
                raise InputError(f"frame {i} could not be decoded")
            yield i, np.full(self.shape, i, np.uint8)


def test_a_decoder_error_reaches_the_reader_of_the_missing_frame():
    with FrameRing(_BrokenSource(good=5), 0, 10, n_slots=16, shared=False) as ring:
        assert int(ring.frame(4)[0, 0]) == 4  # the good frames are served
        with pytest.raises(InputError, match="frame 5"):
            ring.frame(5)


def test_the_end_of_the_video_is_not_a_hang():
    with FrameRing(_BrokenSource(good=100), 0, 6, n_slots=16, shared=False) as ring:
        assert ring.wait_for(5) and not ring.wait_for(6)
        assert ring.n_decoded == 6
