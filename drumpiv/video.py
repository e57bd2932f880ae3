"""Frame sources: video files and folders of images, streamed one grey frame at a time.

Nothing here holds a whole video: a :class:`FrameSource` knows the file, its metadata and the
selected frame range, and decodes frames on demand (sequentially, or by random access). It
pickles without its decoder, so each parallel worker reopens the file lazily and seeks to its
own chunk (:meth:`FrameSource.iter_range`, :meth:`FrameSource.chunks`).

Frame indices are always the **absolute** frame numbers of the file (frame 0 is the first frame
of the file, whatever ``start_s``), so ``time_s(index) = index / fps`` and every table written
downstream can be traced back to the file.
"""

from __future__ import annotations

import os

# FFmpeg prints its own low-level complaints (e.g. "moov atom not found") on stderr; drumpiv
# says what went wrong in its own words, so keep FFmpeg quiet unless the user asked otherwise.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")

import re  # noqa: E402
import warnings  # noqa: E402
from collections.abc import Iterator  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from drumpiv.errors import InputError  # noqa: E402

__all__ = [
    "FrameSource",
    "open_frames",
    "mean_image",
    "IMAGE_EXTENSIONS",
]

IMAGE_EXTENSIONS = (".tif", ".tiff", ".png", ".bmp", ".jpg", ".jpeg")
_SUPPORTED_DTYPES = (np.dtype(np.uint8), np.dtype(np.uint16))


def _natural_key(name: str):
    """Sort key such that ``img2`` comes before ``img10``."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def _to_grey(img: np.ndarray) -> np.ndarray:
    """Grey view/copy of an image as decoded by OpenCV (BGR, BGRA or grey), native dtype."""
    if img.ndim == 2:
        return img
    if img.shape[2] == 1:
        return img[:, :, 0].copy()
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


def _image_size(path: Path) -> tuple[int, int] | None:
    """(height, width) of an image from its header only (no decoding), or None if unknown."""
    try:
        from PIL import Image

        with Image.open(path) as im:
            w, h = im.size
        return h, w
    except Exception:  # PIL may not know a format OpenCV reads; the decoder will check it
        return None


class FrameSource:
    """A video file or an image folder, streamed as 2-D grey frames in their native dtype.

    Build it with :func:`open_frames`. Attributes (read-only by convention):

    Attributes
    ----------
    path : pathlib.Path
        The video file or the image folder.
    kind : str
        ``"video"`` or ``"images"``.
    fps : float
        Frames per second (from the metadata, or given).
    n_frames : int
        Number of decodable frames in the whole file (after a truncation, the good ones).
    shape : (int, int)
        Frame ``(height, width)`` in pixels.
    dtype : numpy.dtype
        ``uint8`` or ``uint16``.
    bit_depth : int
        8 or 16 (the container depth; a 12-bit camera stored in 16 bits reports 16).
    frame_indices : range
        The selected absolute frame indices (time range and stride applied).
    truncated : bool
        True when the file holds fewer frames than its header says (only with
        ``allow_truncated=True``; otherwise opening fails).

    Notes
    -----
    ``len(source)`` and iteration cover the selection; ``read(index)`` accepts any index of the
    file. Iteration yields ``(index, frame)``; every frame is a new array the caller may keep.
    """

    def __init__(
        self,
        path: Path,
        kind: str,
        fps: float,
        n_frames: int,
        shape: tuple[int, int],
        dtype: np.dtype,
        frame_indices: range,
        *,
        files: list[Path] | None = None,
        allow_truncated: bool = False,
        truncated: bool = False,
        header_frames: int | None = None,
    ):
        self.path = path
        self.kind = kind
        self.fps = float(fps)
        self.n_frames = int(n_frames)
        self.shape = (int(shape[0]), int(shape[1]))
        self.dtype = np.dtype(dtype)
        self.frame_indices = frame_indices
        self.files = files
        self.allow_truncated = allow_truncated
        self.truncated = truncated
        self.header_frames = header_frames
        self._cap = None
        self._pos = -1  # index of the frame the open decoder returns next
        self._buf = None  # the decoder's colour buffer, reused frame after frame

    # -- metadata ---------------------------------------------------------------------------
    @property
    def bit_depth(self) -> int:
        return 8 * self.dtype.itemsize

    @property
    def duration_s(self) -> float:
        """Duration of the whole file, ``n_frames / fps``."""
        return self.n_frames / self.fps

    @property
    def stride(self) -> int:
        return self.frame_indices.step

    def time_s(self, index):
        """Time of an absolute frame index (scalar or array), seconds from the file's start."""
        t = np.asarray(index, dtype=float) / self.fps
        return float(t) if t.ndim == 0 else t

    def __len__(self) -> int:
        return len(self.frame_indices)

    def __repr__(self) -> str:
        sel = self.frame_indices
        return (
            f"FrameSource({str(self.path)!r}, {self.kind}, {self.shape[1]}x{self.shape[0]} "
            f"{self.dtype.name}, fps={self.fps:g}, n_frames={self.n_frames}, "
            f"selection=range({sel.start}, {sel.stop}, {sel.step}))"
        )

    # -- pickling: never ship an open decoder to another process ----------------------------
    def __getstate__(self):
        state = self.__dict__.copy()
        state["_cap"] = None
        state["_pos"] = -1
        state["_buf"] = None
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)

    def close(self) -> None:
        """Release the decoder (it reopens on the next read)."""
        if self._cap is not None:
            self._cap.release()
        self._cap = None
        self._pos = -1
        self._buf = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- decoding ---------------------------------------------------------------------------
    def _capture(self):
        if self._cap is None:
            cap = cv2.VideoCapture(str(self.path))
            if not cap.isOpened():
                raise InputError(f"{self.path}: the video can no longer be opened")
            self._cap = cap
            self._pos = 0
        return self._cap

    def _stop(self, index: int, why: str) -> None:
        """A frame that should exist did not decode: error, or a warning when allowed."""
        msg = f"{self.path}: reading stopped at frame {index} of {self.n_frames} ({why})"
        if not self.allow_truncated:
            raise InputError(msg + "; use --allow-truncated to analyse up to the last good frame")
        warnings.warn(msg + "; analysing up to the last good frame", stacklevel=3)

    def _check_index(self, index: int) -> int:
        index = int(index)
        if not 0 <= index < self.n_frames:
            raise IndexError(f"frame {index} is outside 0..{self.n_frames - 1} of {self.path}")
        return index

    def _read_image(self, index: int) -> np.ndarray:
        f = self.files[index]
        img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise InputError(f"{f}: cannot decode image (frame {index} of {self.path})")
        img = _to_grey(img)
        if img.shape != self.shape:
            raise InputError(
                f"{f}: image size {img.shape[1]}x{img.shape[0]} differs from the first image's "
                f"{self.shape[1]}x{self.shape[0]} (frame {index} of {self.path})"
            )
        if img.dtype != self.dtype:
            raise InputError(
                f"{f}: {img.dtype.name} image among {self.dtype.name} ones "
                f"(frame {index} of {self.path})"
            )
        return img

    def _read_video(self, index: int) -> np.ndarray | None:
        cap = self._capture()
        if index != self._pos:
            cap.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, img = cap.read(self._buf)
        if not ok or img is None:
            self._pos = -1
            return None
        self._pos = index + 1
        self._buf = img
        return _to_grey(img).copy() if img.ndim == 2 else _to_grey(img)

    def read(self, index: int) -> np.ndarray:
        """Random access: the grey frame at absolute ``index`` (native dtype, a new array)."""
        index = self._check_index(index)
        if self.kind == "images":
            return self._read_image(index)
        img = self._read_video(index)
        if img is None:
            # Not a truncation the opening probe saw: always an error for random access.
            raise InputError(f"{self.path}: frame {index} of {self.n_frames} could not be decoded")
        return img

    def iter_range(self, start: int, stop: int, step: int = 1) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(index, frame)`` for absolute indices ``range(start, stop, step)``.

        Seeks once to ``start`` and then decodes forward, skipping the frames in between
        without converting them, so that a worker can stream its own chunk.
        """
        if step < 1:
            raise ValueError("step must be >= 1")
        stop = min(int(stop), self.n_frames)
        start = max(int(start), 0)
        if self.kind == "images":
            for i in range(start, stop, step):
                yield i, self._read_image(i)
            return
        for i in range(start, stop, step):
            cap = self._capture()
            if i != self._pos:
                if 0 <= self._pos < i and i - self._pos <= 64:
                    while self._pos < i and cap.grab():
                        self._pos += 1
                    if self._pos != i:
                        self._pos = -1
                        self._stop(i, "the decoder ran out of data")
                        return
                else:
                    cap.set(cv2.CAP_PROP_POS_FRAMES, i)
                    self._pos = i
            ok, img = cap.read(self._buf)
            if not ok or img is None:
                self._pos = -1
                self._stop(i, "the decoder ran out of data")
                return
            self._pos = i + 1
            self._buf = img
            # the grey frame is a new array (cvtColor allocates; a grey decode is copied)
            yield i, (_to_grey(img).copy() if img.ndim == 2 else _to_grey(img))

    def iter_positions(self, start: int, stop: int) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(index, frame)`` for the selection's positions ``start..stop-1``.

        Position ``k`` is the ``k``-th selected frame, absolute index
        ``frame_indices[k]`` (the same when the whole file is read with stride 1).
        """
        sub = self.frame_indices[int(start) : int(stop)]
        if len(sub):
            yield from self.iter_range(sub.start, sub.stop, sub.step)

    def __iter__(self) -> Iterator[tuple[int, np.ndarray]]:
        sel = self.frame_indices
        return self.iter_range(sel.start, sel.stop, sel.step)

    def chunks(self, n_chunks: int) -> list[range]:
        """Split the selection into ``n_chunks`` contiguous ranges of absolute indices.

        Each range keeps the stride, so ``source.iter_range(r.start, r.stop, r.step)`` in a
        worker streams its share. Empty ranges are dropped.
        """
        sel = self.frame_indices
        n = len(sel)
        bounds = np.linspace(0, n, max(int(n_chunks), 1) + 1).round().astype(int)
        return [sel[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


# -- opening --------------------------------------------------------------------------------
def _probe_video(path: Path, allow_truncated: bool):
    """Open a video, read its metadata and check that the frames the header announces decode."""
    with open(path, "rb") as fh:
        head = fh.read(64)
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        if len(head) == 0:
            why = "the file is empty"
        elif b"ftyp" in head[:12]:
            why = (
                "an MP4/MOV container without a readable index (moov atom): the recording was "
                "probably cut off before the camera finished writing it"
            )
        else:
            why = "OpenCV/FFmpeg cannot read it as a video (not a video, or an unknown codec)"
        raise InputError(f"{path}: cannot open video at frame 0: {why}")
    try:
        fps = cap.get(cv2.CAP_PROP_FPS)
        header = int(round(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
        ok, img = cap.read()
        if not ok or img is None:
            raise InputError(f"{path}: no frame could be decoded (reading stopped at frame 0)")
        grey = _to_grey(img)

        def decodes(i: int) -> bool:
            cap.set(cv2.CAP_PROP_POS_FRAMES, i)
            ok_i, im = cap.read()
            return bool(ok_i and im is not None)

        if header <= 0:
            # No count in the header (some raw streams): count by decoding forward once.
            cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            header = 0
            while cap.grab():
                header += 1
            n_good = header
        elif decodes(header - 1):
            n_good = header
        else:
            # Bisection on the last decodable frame: a few seeks instead of a full decode.
            lo, hi = 0, header - 1  # frame lo decodes, frame hi does not
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if decodes(mid):
                    lo = mid
                else:
                    hi = mid
            # The frame where the data ends decodes "successfully" from a partial packet
            # (FFmpeg conceals the missing part): it is not trustworthy, drop it.
            n_good = lo
    finally:
        cap.release()
    truncated = n_good < header
    if n_good == 0:
        raise InputError(f"{path}: truncated video: no complete frame (reading stopped at frame 0)")
    if truncated:
        msg = (
            f"{path}: truncated video: the header announces {header} frames but reading stopped "
            f"at frame {n_good}"
        )
        if not allow_truncated:
            raise InputError(msg + "; use --allow-truncated to analyse up to the last good frame")
        warnings.warn(msg + f"; analysing frames 0..{n_good - 1} only", stacklevel=3)
    return fps, n_good, header, grey.shape, grey.dtype, truncated


def _probe_images(path: Path):
    files = sorted(
        (
            p
            for p in path.iterdir()
            if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS and not p.name.startswith(".")
        ),
        key=lambda p: _natural_key(p.name),
    )
    if not files:
        raise InputError(
            f"{path}: folder holds no image ({', '.join(IMAGE_EXTENSIONS)}); nothing to read"
        )
    first = cv2.imread(str(files[0]), cv2.IMREAD_UNCHANGED)
    if first is None:
        raise InputError(f"{files[0]}: cannot decode image (frame 0 of {path})")
    first = _to_grey(first)
    if first.dtype not in _SUPPORTED_DTYPES:
        raise InputError(
            f"{files[0]}: {first.dtype.name} images are not supported (8- or 16-bit grey or colour)"
        )
    # Catch a mixed-size folder now from the headers alone, not an hour into the analysis.
    for i, f in enumerate(files[1:], start=1):
        hw = _image_size(f)
        if hw is not None and hw != first.shape:
            raise InputError(
                f"{f}: image size {hw[1]}x{hw[0]} differs from the first image's "
                f"{first.shape[1]}x{first.shape[0]} (reading stopped at frame {i} of {path})"
            )
    return files, first.shape, first.dtype


def open_frames(
    path: str | os.PathLike,
    *,
    fps: float | None = None,
    start_s: float = 0.0,
    duration_s: float | None = None,
    stride: int = 1,
    allow_truncated: bool = False,
) -> FrameSource:
    """Open a video file or a folder of images as a stream of grey frames.

    Parameters
    ----------
    path : str or path-like
        A video OpenCV/FFmpeg reads (mp4, avi, mov, mkv...) or a folder of images (tif, png,
        bmp, jpg; 8- or 16-bit; sorted naturally, so ``img2`` precedes ``img10``).
    fps : float, optional
        Frames per second. Overrides the video's metadata; required for an image folder
        (which has none: drumpiv never guesses a frame rate).
    start_s, duration_s : float, optional
        Time range to select, seconds from the start of the file (whole file by default).
    stride : int, optional
        Keep every ``stride``-th frame of the range.
    allow_truncated : bool, optional
        A video whose header announces more frames than decode is an error unless this is
        True; then the good frames are used and a warning says where reading stopped.

    Returns
    -------
    FrameSource

    Raises
    ------
    drumpiv.errors.InputError
        Missing, empty, unreadable or truncated file; image folder with no image, mixed sizes or
        an unsupported dtype; no fps; an empty time range.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file or folder")
    if stride < 1 or int(stride) != stride:
        raise InputError(f"stride must be a positive integer, got {stride!r}")
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise InputError(f"fps must be a positive number, got {fps!r}")
    files = None
    truncated = False
    header = None
    if p.is_dir():
        files, shape, dtype = _probe_images(p)
        n_frames = len(files)
        if fps is None:
            raise InputError(f"{p}: an image folder has no frame rate; give it (e.g. --fps 60)")
        kind = "images"
    else:
        if p.stat().st_size == 0:
            raise InputError(f"{p}: the file is empty (reading stopped at frame 0)")
        meta_fps, n_frames, header, shape, dtype, truncated = _probe_video(p, allow_truncated)
        if fps is None:
            if not (np.isfinite(meta_fps) and meta_fps > 0):
                raise InputError(f"{p}: the video does not state its frame rate; give it (--fps)")
            fps = meta_fps
        kind = "video"
    if dtype not in _SUPPORTED_DTYPES:
        raise InputError(f"{p}: {np.dtype(dtype).name} frames are not supported (8 or 16 bit)")
    if start_s < 0 or (duration_s is not None and duration_s <= 0):
        raise InputError(f"bad time range: start_s={start_s}, duration_s={duration_s}")
    first = int(round(start_s * fps))
    last = n_frames if duration_s is None else min(n_frames, first + int(round(duration_s * fps)))
    if first >= n_frames or last <= first:
        raise InputError(
            f"{p}: the time range start {start_s} s, duration {duration_s} s selects no frame "
            f"(the file holds {n_frames} frames, {n_frames / fps:.3g} s at {fps:g} fps)"
        )
    return FrameSource(
        p,
        kind,
        fps,
        n_frames,
        shape,
        dtype,
        range(first, last, int(stride)),
        files=files,
        allow_truncated=allow_truncated,
        truncated=truncated,
        header_frames=header,
    )


def mean_image(
    source: FrameSource, n_frames: int = 100, *, max_span_s: float | None = 10.0
) -> np.ndarray:
    """Time average of ``n_frames`` frames spread evenly over the selection (float32).

    Moving grains blur out while the rim, which does not move, stays sharp: this is the image on
    which the drum is found.

    Parameters
    ----------
    source : FrameSource
    n_frames : int
        How many frames to average (fewer if the selection is shorter).
    max_span_s : float or None
        Spread the frames over at most this many seconds from the start of the selection, so
        that a long video is not decoded end to end just to calibrate (the frames in between
        are decoded but not converted: ~2 s of CPU for 10 s of 720p). None: the whole
        selection. 10 s is a third to most of a revolution at the paper's speeds (2-5 rpm):
        enough for the grains to blur out.
    """
    sel = source.frame_indices
    if max_span_s is not None:
        n_span = max(1, int(round(max_span_s * source.fps / sel.step)))
        sel = sel[:n_span]
    n = max(1, min(int(n_frames), len(sel)))
    step = max(1, len(sel) // n)
    picked = sel[::step][:n]
    acc = np.zeros(source.shape, dtype=np.float64)
    count = 0
    for _, frame in source.iter_range(picked.start, picked.stop, picked.step):
        acc += frame
        count += 1
    if count == 0:
        raise InputError(f"{source.path}: no frame could be read to build the mean image")
    return (acc / count).astype(np.float32)
