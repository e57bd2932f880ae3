"""Frame sources: video files, image folders, TIFF stacks and Phantom ``.cine`` files, streamed
one grey frame at a time.

Nothing here holds a whole video: a :class:`FrameSource` knows the file, its metadata and the
selected frame range, and decodes frames on demand (sequentially, or by random access). It
pickles without its decoder, so each parallel worker reopens the file lazily and seeks to its
own chunk (:meth:`FrameSource.iter_range`, :meth:`FrameSource.chunks`).

Frame indices are always the **absolute** frame numbers of the file (frame 0 is the first frame
of the file, whatever ``start_s``), so every table written downstream can be traced back to the
file. Times come from the container: a file whose timestamps are regular (every interval within
1 % of a frame of ``1 / fps``) keeps ``time_s(index) = index / fps``; a variable-frame-rate file,
or one with gaps (dropped frames), uses its own presentation timestamps (read once at opening,
one float per frame) and says so in :meth:`FrameSource.timing_warnings`.

Colour is turned into grey with one fixed linear combination of the channels per video
(:func:`grey_weights`), chosen on a few frames at opening: the Rec. 601 luma unless the colour
carries texture the luma loses (grains of different colours but equal brightness).
"""

from __future__ import annotations

import os

# FFmpeg prints its own low-level complaints (e.g. "moov atom not found") on stderr; drumpiv
# says what went wrong in its own words, so keep FFmpeg quiet unless the user asked otherwise.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")

import math  # noqa: E402
import re  # noqa: E402
import subprocess  # noqa: E402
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
    "grey_weights",
    "IMAGE_EXTENSIONS",
    "TIFF_EXTENSIONS",
    "CINE_EXTENSIONS",
]

IMAGE_EXTENSIONS = (".tif", ".tiff", ".png", ".bmp", ".jpg", ".jpeg")
TIFF_EXTENSIONS = (".tif", ".tiff")  # a single file of these is a stack of pages, one per frame
CINE_EXTENSIONS = (".cine",)
# Regular timing: every frame interval within 1 % of a frame of the nominal one.
_JITTER_TOL = 0.01
# An interval longer than 1.5 nominal frames is a gap: at least one frame is missing there.
_GAP_FACTOR = 1.5
_SUPPORTED_DTYPES = (np.dtype(np.uint8), np.dtype(np.uint16))


def _natural_key(name: str):
    """Sort key such that ``img2`` comes before ``img10``."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def _to_grey(img: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Grey view/copy of an image as decoded by OpenCV (BGR, BGRA or grey), native dtype.

    ``weights`` is None (OpenCV's Rec. 601 luma) or the 1x4 matrix ``[w_b, w_g, w_r, offset]``
    of :func:`grey_weights`, applied as ``w . (b, g, r) + offset`` and saturated to the dtype.
    """
    if img.ndim == 2:
        return img
    if img.shape[2] == 1:
        return img[:, :, 0].copy()
    if weights is not None:
        return cv2.transform(np.ascontiguousarray(img[:, :, :3]), weights)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


# Rec. 601 luma in B, G, R order (what cv2.COLOR_BGR2GRAY computes).
_LUMA_BGR = np.array([0.114, 0.587, 0.299])


def _highpass_pixels(
    frames_bgr: list[np.ndarray], max_px: int = 1 << 20
) -> tuple[np.ndarray, np.ndarray]:
    """High-passed and raw colour pixels (N x 3, float each) of the central part of a few frames.

    The centre (the middle 60 % of each side) is where the drum and its grains are; the
    high-pass (the frame minus its Gaussian blur, sigma 3 px) keeps the grain texture and drops
    the lighting, so the statistics describe what the PIV correlates.
    """
    out, raw = [], []
    per = max(1, max_px // max(len(frames_bgr), 1))
    for f in frames_bgr:
        h, w = f.shape[:2]
        crop = f[int(0.2 * h) : int(0.8 * h) + 1, int(0.2 * w) : int(0.8 * w) + 1, :3]
        crop = crop.astype(np.float32)
        hp = crop - cv2.GaussianBlur(crop, (0, 0), 3.0)
        hp = hp.reshape(-1, 3)
        step = max(1, len(hp) // per)
        out.append(hp[::step])
        raw.append(crop.reshape(-1, 3)[::step])
    return np.concatenate(out).astype(np.float64), np.concatenate(raw).astype(np.float64)


def grey_weights(frames_bgr: list[np.ndarray], max_value: float = 255.0) -> dict:
    """One linear colour-to-grey mapping for a whole video, chosen on a few of its frames.

    The candidates are ``w(beta) = y + beta * c``: ``y`` the Rec. 601 luma, ``c`` the colour
    direction (orthogonal to ``y``, of the same norm) along which the high-passed pixels vary
    most, ``0 <= beta <= 1``. Each maps the colour cube onto ``[0, max_value]``; its texture
    contrast is the standard deviation of the high-passed grey. The luma is kept (exactly
    ``cv2.COLOR_BGR2GRAY``) unless the best candidate keeps at least 1.25 times its contrast:
    grains of several colours with equal luma vanish in the luma but not along ``c``, while the
    luma part keeps the bed brighter or darker than the empty drum as before.

    Parameters
    ----------
    frames_bgr : list of (H, W, 3 or 4) arrays
        Colour frames as OpenCV decodes them (B, G, R order).
    max_value : float
        Full scale of the dtype (255 or 65535).

    Returns
    -------
    dict
        ``method`` ("luma" or "luma+chroma"), ``weights_bgr`` (3 floats, applied to 0..full-scale
        channels), ``offset`` (added after), ``matrix`` (the 1x4 float array for
        :func:`cv2.transform`, None for the luma), ``contrast_luma`` and ``contrast`` (texture
        contrast in grey levels of the luma and of the chosen mapping), ``beta``.

    Notes
    -----
    One mapping per video, not per frame: a flickering light must not change how colours turn
    into grey from one frame of a pair to the next.
    """
    hp, raw = _highpass_pixels(frames_bgr)
    cov = hp.T @ hp / max(len(hp), 1)
    y = _LUMA_BGR
    # colour directions: the plane orthogonal to the luma; c = its direction of most variance
    proj = np.eye(3) - np.outer(y, y) / (y @ y)
    evals, evecs = np.linalg.eigh(proj @ cov @ proj)
    c = evecs[:, int(np.argmax(evals))]
    c = c / np.linalg.norm(c) * np.linalg.norm(y)
    cross = c @ cov @ y
    if abs(cross) > 0.1 * np.sqrt(max((c @ cov @ c) * (y @ cov @ y), 0.0)):
        if cross < 0:  # the sign that adds to the luma's texture, not against it
            c = -c
    else:
        # The luma does not say which colour is "bright" (grains of equal luma): take the sign
        # that gives a positively skewed picture, few bright things on a dark ground, as a lit
        # bed in a dark drum looks; the rim and surface detectors see the usual contrast.
        u = raw @ c
        u = u - u.mean()
        if np.mean(u**3) < 0:
            c = -c

    def mapping(beta):
        w = y + beta * c
        lo = max_value * np.minimum(w, 0).sum()
        hi = max_value * np.maximum(w, 0).sum()
        scale = max_value / (hi - lo)
        return w * scale, -lo * scale

    def contrast(beta):
        w, _ = mapping(beta)
        return float(np.sqrt(max(w @ cov @ w, 0.0)) * 255.0 / max_value)

    betas = np.linspace(0.0, 1.0, 21)
    contrasts = np.array([contrast(b) for b in betas])
    best = int(np.argmax(contrasts))
    c_luma = float(np.sqrt(max(y @ cov @ y, 0.0)) * 255.0 / max_value)
    if best == 0 or contrasts[best] < 1.25 * contrasts[0]:
        return {
            "method": "luma",
            "weights_bgr": [float(v) for v in y],
            "offset": 0.0,
            "matrix": None,
            "beta": 0.0,
            "contrast_luma": c_luma,
            "contrast": c_luma,
        }
    w, off = mapping(betas[best])
    return {
        "method": "luma+chroma",
        "weights_bgr": [float(v) for v in w],
        "offset": float(off),
        "matrix": np.array([[w[0], w[1], w[2], off]], dtype=np.float32),
        "beta": float(betas[best]),
        "contrast_luma": c_luma,
        "contrast": float(contrasts[best]),
    }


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
        ``"video"``, ``"images"`` (a folder), ``"tiff"`` (a multi-page TIFF stack) or ``"cine"``.
    fps : float
        Frames per second (from the metadata, or given): the nominal rate.
    timestamps_s : numpy.ndarray or None
        Per-frame presentation times (seconds from frame 0) when the container's timestamps are
        not regular (variable frame rate, gaps); None when ``index / fps`` describes them.
    timing : dict
        What the timestamps say: ``source`` (``"container"``, ``"nominal"``, ``"given"``),
        ``jitter_frames`` (largest deviation of an interval from the nominal one, in frames),
        ``n_gaps`` and ``n_missing`` (intervals of more than 1.5 frames, frames missing there).
    colour : dict or None
        How colour frames become grey (:func:`grey_weights`); None for grey files.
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
        timestamps_s: np.ndarray | None = None,
        timing: dict | None = None,
        colour: dict | None = None,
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
        self.timestamps_s = None if timestamps_s is None else np.asarray(timestamps_s, float)
        self.timing = timing or {"source": "nominal"}
        self.colour = colour
        self._grey_m = None if colour is None else colour.get("matrix")
        self._reader = None  # an open tifffile.TiffFile or pims Cine (tiff/cine kinds)
        self._cap = None
        self._pos = -1  # index of the frame the open decoder returns next
        self._buf = None  # the decoder's colour buffer, reused frame after frame

    # -- metadata ---------------------------------------------------------------------------
    @property
    def bit_depth(self) -> int:
        return 8 * self.dtype.itemsize

    @property
    def duration_s(self) -> float:
        """Duration of the whole file, ``n_frames / fps`` (timestamps: last one + a frame)."""
        if self.timestamps_s is not None:
            return float(self.timestamps_s[-1]) + 1.0 / self.fps
        return self.n_frames / self.fps

    @property
    def regular_timing(self) -> bool:
        """True when ``time_s(index) = index / fps`` (no variable rate, no gap)."""
        return self.timestamps_s is None

    @property
    def stride(self) -> int:
        return self.frame_indices.step

    def time_s(self, index):
        """Time of an absolute frame index (scalar or array), seconds from the file's start.

        The container's presentation time where the timestamps are irregular, else
        ``index / fps``.
        """
        if self.timestamps_s is not None:
            t = self.timestamps_s[np.asarray(index, dtype=int)]
        else:
            t = np.asarray(index, dtype=float) / self.fps
        return float(t) if t.ndim == 0 else t

    def timing_warnings(self) -> list[dict]:
        """``{"code", "message"}`` dicts for what the timestamps say (empty when regular)."""
        tm = self.timing
        out = []
        if tm.get("n_gaps", 0):
            out.append(
                {
                    "code": "dropped_frames",
                    "message": (
                        f"{tm['n_gaps']} gap(s) in the timestamps (intervals over 1.5 usual "
                        f"frames), about {tm['n_missing']} frame(s) missing (dropped by the "
                        "camera, or a slower rate there): each pair's real time interval is used"
                    ),
                }
            )
        if tm.get("irregular"):
            out.append(
                {
                    "code": "timestamps_irregular",
                    "message": (
                        "variable frame rate: intervals between frames differ from the usual "
                        f"1/{self.fps:g} s by up to {tm['jitter_frames']:.2g} frame; the "
                        "container's timestamps are used for every pair's time interval"
                    ),
                }
            )
        return out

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
        state["_reader"] = None
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)

    def close(self) -> None:
        """Release the decoder (it reopens on the next read)."""
        if self._cap is not None:
            self._cap.release()
        if self._reader is not None:
            self._reader.close()
        self._reader = None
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
        img = _to_grey(img, self._grey_m)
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

    def _read_stack(self, index: int) -> np.ndarray:
        """One frame of a TIFF stack or a cine file, grey, native dtype (a new array)."""
        if self._reader is None:
            self._reader = _open_stack_reader(self.path, self.kind)
        try:
            img = _stack_frame(self._reader, self.kind, index)
        except Exception as exc:  # a damaged page: name it, in drumpiv's words
            raise InputError(f"{self.path}: frame {index} cannot be read ({exc})") from None
        img = _to_grey(img, self._grey_m)
        return np.array(img, copy=True) if img.base is not None else img

    def _seek(self, cap, index: int) -> None:
        """Position the decoder so that its next read returns frame ``index``.

        OpenCV seeks by frame number through one constant rate: right for a constant-rate
        file, the wrong frame (or past the end) in a variable-rate one. There, seek a little
        early, then grab forward until the frame before ``index`` by its own timestamp.
        """
        if self.timestamps_s is None or index == 0:
            cap.set(cv2.CAP_PROP_POS_FRAMES, index)
            return
        ts = self.timestamps_s
        target = float(ts[index - 1])
        tol = 0.25 * float(np.min(np.diff(ts)))
        cv_fps = float(self.timing.get("header_fps", self.fps))
        t0_ms = float(self.timing.get("cv_t0_ms", 0.0))
        back = 2
        while True:
            guess = max(0, int(np.floor(target * cv_fps)) - back)
            cap.set(cv2.CAP_PROP_POS_FRAMES, guess)
            while cap.grab():
                t = (cap.get(cv2.CAP_PROP_POS_MSEC) - t0_ms) / 1000.0
                if abs(t - target) <= tol:
                    return
                if t > target + tol:
                    break  # landed past it: seek earlier
            if guess == 0:
                raise InputError(f"{self.path}: frame {index} cannot be found by its timestamp")
            back *= 8

    def _read_video(self, index: int) -> np.ndarray | None:
        cap = self._capture()
        if index != self._pos:
            self._seek(cap, index)
        ok, img = cap.read(self._buf)
        if not ok or img is None:
            self._pos = -1
            return None
        self._pos = index + 1
        self._buf = img
        return _to_grey(img).copy() if img.ndim == 2 else _to_grey(img, self._grey_m)

    def read(self, index: int) -> np.ndarray:
        """Random access: the grey frame at absolute ``index`` (native dtype, a new array)."""
        index = self._check_index(index)
        if self.kind == "images":
            return self._read_image(index)
        if self.kind in ("tiff", "cine"):
            return self._read_stack(index)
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
        if self.kind in ("images", "tiff", "cine"):
            read = self._read_image if self.kind == "images" else self._read_stack
            for i in range(start, stop, step):
                yield i, read(i)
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
                    self._seek(cap, i)
                    self._pos = i
            ok, img = cap.read(self._buf)
            if not ok or img is None:
                self._pos = -1
                self._stop(i, "the decoder ran out of data")
                return
            self._pos = i + 1
            self._buf = img
            # the grey frame is a new array (cvtColor allocates; a grey decode is copied)
            yield i, (_to_grey(img).copy() if img.ndim == 2 else _to_grey(img, self._grey_m))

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
def _is_colour(img: np.ndarray) -> bool:
    """A 3/4-channel frame whose channels differ (a grey picture stored as BGR is not colour)."""
    if img.ndim != 3 or img.shape[2] < 3:
        return False
    b, g, r = (img[::4, ::4, k].astype(np.int32) for k in range(3))
    # compression leaves the channels of a grey picture a level or so apart
    return max(np.abs(b - g).mean(), np.abs(g - r).mean()) > 1.0


def _colour_mapping(frames: list[np.ndarray]) -> dict | None:
    """The grey mapping of a colour file (:func:`grey_weights`), None for a grey one."""
    frames = [f for f in frames if f is not None and f.ndim == 3 and f.shape[2] >= 3]
    if not frames or not any(_is_colour(f) for f in frames):
        return None
    full = 65535.0 if frames[0].dtype == np.uint16 else 255.0
    return grey_weights(frames, max_value=full)


def _ffmpeg_exe() -> str | None:
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except Exception:  # not installed, or no binary for this platform
        return None


def _packets(path: Path) -> tuple[np.ndarray, bool] | None:
    """The video packets' presentation times (s, display order) and whether all read cleanly.

    Listed with the bundled FFmpeg (``-c copy -f framecrc``: the packets are read, not
    decoded: ~0.4 s for 2 s of 4K, I/O-bound), so the frame count and the timestamps of a
    long or large file cost no decoding. None when FFmpeg is missing or gives no time.
    """
    exe = _ffmpeg_exe()
    if exe is None:
        return None
    cmd = [exe, "-nostdin", "-v", "error", "-i", str(path), "-map", "0:v:0", "-c", "copy"]
    cmd += ["-f", "framecrc", "-"]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    num = den = None
    pts = []
    for line in out.stdout.splitlines():
        if line.startswith("#tb 0:"):
            num, den = (int(v) for v in line.split(":", 1)[1].strip().split("/"))
        elif line and not line.startswith("#"):
            parts = [v.strip() for v in line.split(",")]
            if len(parts) >= 3 and parts[0] == "0":
                try:
                    pts.append(int(parts[2]))
                except ValueError:  # NOPTS: no time for this packet
                    return None
    if not num or not den or not pts:
        return None
    t = np.sort(np.asarray(pts, dtype=np.int64))
    clean = out.returncode == 0 and not out.stderr.strip()
    return (t - t[0]) * (num / den), clean


def _container_times_s(packets, n_frames: int) -> np.ndarray | None:
    """Presentation times of the first ``n_frames`` frames (s, from frame 0), or None.

    Sorted into display order (B-frames are stored out of order). None without a packet list,
    or when it holds fewer packets than frames (then ``index / fps`` is all there is).
    """
    if packets is None or len(packets[0]) < n_frames:
        return None
    t = packets[0][:n_frames]
    return t - t[0]


def _timing(times_s: np.ndarray | None, fps: float) -> tuple[np.ndarray | None, dict]:
    """Judge the container's timestamps against the nominal rate.

    Returns ``(timestamps_s or None, timing dict)``: None (``index / fps``) when every interval
    is within 1 % of a frame of ``1 / fps``, so that a constant-rate file is analysed exactly
    as before; else the timestamps, with the gaps (intervals over 1.5 usual frames) counted,
    and ``timing["fps"]``, the usual rate (1 / the median interval: a header's average rate
    counts the gaps in, so two repeats of one camera setting would disagree).
    """
    if times_s is None or len(times_s) < 2:
        return None, {"source": "nominal"}
    frame = 1.0 / fps
    dt = np.diff(times_s)
    if np.any(dt <= 0):
        # two frames at one time: the timestamps are not usable as they stand
        return None, {"source": "nominal", "non_increasing": int(np.sum(dt <= 0))}
    dev = np.abs(dt - frame) / frame
    jitter = float(dev.max())
    if jitter < _JITTER_TOL:
        return None, {"source": "container", "jitter_frames": jitter, "n_gaps": 0}
    # the rate the file really runs at: the usual interval, not the header's average
    usual = float(np.median(dt))
    gaps = dt > _GAP_FACTOR * usual
    n_missing = int(np.sum(np.round(dt[gaps] / usual) - 1))
    rest = dt[~gaps]
    jitter_rest = float(np.max(np.abs(rest - usual) / usual)) if rest.size else 0.0
    tm = {
        "source": "container",
        "fps": float(np.round(1.0 / usual, 6)),
        "header_fps": float(fps),
        "jitter_frames": jitter_rest,
        "n_gaps": int(gaps.sum()),
        "n_missing": max(n_missing, int(gaps.sum())),
        "irregular": jitter_rest >= _JITTER_TOL,
        "median_interval_s": usual,
    }
    return np.asarray(times_s, dtype=float), tm


def _open_stack_reader(path: Path, kind: str):
    if kind == "tiff":
        import tifffile

        return tifffile.TiffFile(path)
    try:
        from pims import Cine
    except ImportError:
        raise InputError(
            f"{path}: reading Phantom .cine files needs the 'pims' package (pip install pims); "
            "or export the recording as a TIFF stack or image folder with the camera's software "
            "(PCC)"
        ) from None
    return Cine(str(path))


def _stack_frame(reader, kind: str, index: int) -> np.ndarray:
    """Frame ``index`` of a TIFF stack / cine reader, as OpenCV would decode it (BGR order)."""
    if kind == "tiff":
        img = reader.series[0].asarray(key=index)
    else:
        img = np.asarray(reader.get_frame(index))
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = np.ascontiguousarray(img[:, :, [2, 1, 0]])  # RGB -> BGR, as cv2 decodes
    return img


def _tiff_fps(tf) -> float | None:
    """Frame rate stated in a TIFF's metadata: ImageJ ``finterval``/``fps``, OME TimeIncrement."""
    ij = tf.imagej_metadata or {}
    for key, invert in (("finterval", True), ("fps", False)):
        try:
            v = float(ij[key])
        except (KeyError, TypeError, ValueError):
            continue
        if v > 0:
            return 1.0 / v if invert else v
    if tf.is_ome:
        m = re.search(r'TimeIncrement="([0-9.eE+-]+)"', tf.ome_metadata or "")
        if m and float(m.group(1)) > 0:
            unit = re.search(r'TimeIncrementUnit="(\w+)"', tf.ome_metadata or "")
            scale = {"ms": 1e-3, "us": 1e-6, "µs": 1e-6}.get(unit.group(1) if unit else "s", 1.0)
            return 1.0 / (float(m.group(1)) * scale)
    return None


def _probe_stack(path: Path, kind: str):
    """Frames, shape, dtype, fps, times and the first colour frames of a TIFF stack / cine."""
    try:
        reader = _open_stack_reader(path, kind)
    except InputError:
        raise
    except Exception as exc:
        what = "a TIFF stack" if kind == "tiff" else "a Phantom cine file"
        raise InputError(
            f"{path}: cannot open it as {what} ({exc}) (reading stopped at frame 0)"
        ) from None
    try:
        times = None
        if kind == "tiff":
            if not reader.series or len(reader.pages) == 0:
                raise InputError(
                    f"{path}: not a readable TIFF stack: it holds no image page "
                    "(reading stopped at frame 0)"
                )
            series = reader.series[0]
            shape = series.shape
            # pages x rows x columns (x 3/4 colours); one page is one frame
            colour = len(shape) >= 3 and shape[-1] in (3, 4) and series.keyframe.samplesperpixel > 1
            frame_dims = 3 if colour else 2
            if len(shape) < frame_dims or len(shape) > frame_dims + 1:
                raise InputError(
                    f"{path}: a TIFF of shape {tuple(shape)} is not a stack of frames "
                    "(expected pages x height x width, grey or RGB)"
                )
            n = int(shape[0]) if len(shape) == frame_dims + 1 else 1
            fps = _tiff_fps(reader)
        else:
            n = len(reader)
            fps = float(reader.frame_rate) if reader.frame_rate else None
            try:
                # the camera's own clock per frame (seconds relative to trigger)
                times = np.array([reader.get_time_to_trigger(i) for i in range(n)], float)
                times = times - times[0]
            except Exception:  # older files without the time block: the nominal rate
                times = None
        picks = sorted({0, min(8, n - 1), min(16, n - 1)})
        samples = [_stack_frame(reader, kind, i) for i in picks]
    except InputError:
        reader.close()
        raise
    except Exception as exc:
        reader.close()
        raise InputError(
            f"{path}: cannot read its frames ({exc}) (reading stopped at frame 0)"
        ) from None
    reader.close()
    first = _to_grey(samples[0])
    return n, first.shape, first.dtype, fps, times, samples


def _header_counts_time_slots(packets, header: int, fps: float) -> bool:
    """Whether a clean packet list shorter than the header's count still reaches its end.

    AVI has no timestamps of its own: FFmpeg writes a variable-rate stream at a fine time base
    and counts the empty slots between frames in the header (a 1.5 s clip at 1/600 s: 906
    announced, 90 packets). A file cut short ends its packets early; this one does not.
    """
    if packets is None or not packets[1] or len(packets[0]) < 2 or not fps > 0:
        return False
    t = packets[0]
    end_s = float(t[-1] + np.median(np.diff(t)))  # the last frame's slot ends one usual frame on
    return end_s >= (header - 1) / fps


def _probe_video(path: Path, allow_truncated: bool, packets=None):
    """Open a video, read its metadata and check that the frames the header announces decode.

    ``packets`` (:func:`_packets`): when FFmpeg read at least as many packets as the header
    announces, cleanly, the frames are all in the file and the decode of the last one (a
    decode from its key frame: 10 s for a 4K file with a long GOP) is skipped.
    """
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
        t0_ms = float(cap.get(cv2.CAP_PROP_POS_MSEC))  # frame 0's time, as OpenCV counts it
        grey = _to_grey(img)
        # a few more frames for the colour mapping: forward from frame 0 (no seek, so cheap)
        samples = [img.copy()]
        if _is_colour(img):
            for k in range(1, 25):
                if not cap.grab():
                    break
                if k % 8 == 0:
                    ok_k, im_k = cap.retrieve()
                    if ok_k:
                        samples.append(im_k.copy())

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
        elif packets is not None and packets[1] and len(packets[0]) >= header:
            n_good = header
        elif _header_counts_time_slots(packets, header, fps):
            # A variable-rate file in a container that counts time slots (AVI at a fine time
            # base, 1/600 s: 906 "frames" for 90): every packet read cleanly and they reach the
            # header's end, so the file is whole and holds one frame per packet.
            n_good = header = len(packets[0])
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
    return fps, n_good, header, grey.shape, grey.dtype, truncated, samples, t0_ms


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
    raw = cv2.imread(str(files[0]), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise InputError(f"{files[0]}: cannot decode image (frame 0 of {path})")
    first = _to_grey(raw)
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
    samples = [raw]
    if _is_colour(raw):
        for f in files[8:17:8]:
            im = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
            if im is not None and im.shape == raw.shape:
                samples.append(im)
    return files, first.shape, first.dtype, samples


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
        A video OpenCV/FFmpeg reads (mp4, avi, mov, mkv...), a multi-page TIFF stack
        (``.tif``/``.tiff``, one page per frame, read with tifffile), a Phantom ``.cine`` file
        (read with pims), or a folder of images (tif, png, bmp, jpg; 8- or 16-bit; sorted
        naturally, so ``img2`` precedes ``img10``). Grey or colour (see :func:`grey_weights`).
    fps : float, optional
        Frames per second. Overrides the file's metadata and timestamps (the user says what
        the camera ran at); required for an image folder and for a TIFF stack whose metadata
        states no rate (drumpiv never guesses a frame rate). Without it, a video's per-frame
        timestamps are read from the container, and used where they are not regular.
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
    times = None
    timing = {"source": "given"} if fps is not None else {"source": "nominal"}
    if p.is_dir():
        files, shape, dtype, samples = _probe_images(p)
        n_frames = len(files)
        if fps is None:
            raise InputError(f"{p}: an image folder has no frame rate; give it (e.g. --fps 60)")
        kind = "images"
    else:
        if p.stat().st_size == 0:
            raise InputError(f"{p}: the file is empty (reading stopped at frame 0)")
        suffix = p.suffix.lower()
        if suffix in TIFF_EXTENSIONS or suffix in CINE_EXTENSIONS:
            kind = "tiff" if suffix in TIFF_EXTENSIONS else "cine"
            n_frames, shape, dtype, meta_fps, stack_times, samples = _probe_stack(p, kind)
            if fps is None:
                if meta_fps is None:
                    raise InputError(
                        f"{p}: the TIFF stack does not state its frame rate; give it (--fps)"
                    )
                fps = meta_fps
                times, timing = _timing(stack_times, fps)
                fps = timing.get("fps", fps)
                if stack_times is not None:
                    timing["source"] = "camera"
        else:
            packets = _packets(p)
            meta_fps, n_frames, header, shape, dtype, truncated, samples, t0_ms = _probe_video(
                p, allow_truncated, packets
            )
            if fps is None:
                if not (np.isfinite(meta_fps) and meta_fps > 0):
                    raise InputError(
                        f"{p}: the video does not state its frame rate; give it (--fps)"
                    )
                fps = meta_fps
                times, timing = _timing(_container_times_s(packets, n_frames), fps)
                fps = timing.get("fps", fps)
                timing["cv_t0_ms"] = t0_ms
            kind = "video"
    if dtype not in _SUPPORTED_DTYPES:
        raise InputError(f"{p}: {np.dtype(dtype).name} frames are not supported (8 or 16 bit)")
    if start_s < 0 or (duration_s is not None and duration_s <= 0):
        raise InputError(f"bad time range: start_s={start_s}, duration_s={duration_s}")
    if times is None:
        first = int(round(start_s * fps))
        last = n_frames
        if duration_s is not None:
            last = min(n_frames, first + int(round(duration_s * fps)))
    else:
        # the frames whose own time lies in [start, start + duration) (to 1 % of a frame)
        eps = _JITTER_TOL / fps
        first = int(np.searchsorted(times, start_s - eps))
        last = n_frames
        if duration_s is not None:
            last = int(np.searchsorted(times, start_s + duration_s - eps))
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
        timestamps_s=times,
        timing=timing,
        colour=_colour_mapping(samples),
    )


def mean_image(
    source: FrameSource,
    n_frames: int = 100,
    *,
    max_span_s: float | None = 10.0,
    threads: int = 1,
    keep: dict | None = None,
    extremes: dict | None = None,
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
    threads : int
        Decode the span in :data:`MEAN_PARTS` parts on this many threads, each with its own
        decoder seeking to its part (OpenCV releases the GIL while it decodes). The parts are
        the same however many threads decode them, and summed in the same order, so the image
        is too. One thread (the default) decodes them with one decoder in one forward sweep,
        seeking nowhere: a seek decodes again from the key frame before the part (OpenCV's
        FFmpeg decoder already spreads one stream's decoding over the cores), so on a short
        span the parts on threads decoded up to 2.5 times the frames (100 consecutive frames
        in four parts, one key frame at the start: 250 frames decoded).
    keep : dict, optional
        Filled with ``{index: frame}`` for the frames among those decoded that are wanted
        elsewhere: ``keep["wanted"]`` (a set of absolute indices) says which. This saves a
        second decode of the frames the analysis samples before its pass.
    extremes : dict, optional
        Filled with ``"min"`` and ``"max"``: the darkest and brightest value of each pixel
        over every :data:`EXTREMES_EVERY`-th frame averaged (float32). Ribs on the wall turn
        with the drum: in the mean image they blur into a ring of their own, in the extreme
        image on the interior's side they vanish (:func:`drumpiv.camera.rim.wall_behind_ribs`).
    """
    picked = mean_image_frames(source, n_frames, max_span_s)
    n_parts = min(max(MEAN_PARTS, math.ceil(len(picked) / 256)), len(picked))
    bounds = np.linspace(0, len(picked), n_parts + 1).round().astype(int)
    parts = [picked[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]
    wanted = frozenset(keep.get("wanted", ())) if keep is not None else frozenset()
    ext = extremes is not None
    if threads <= 1:
        try:  # one decoder, forward: each part starts where the one before it ended
            sums = [_frame_sum(source, p, wanted, ext, close=False) for p in parts]
        finally:
            source.close()
    else:
        import copy
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=int(threads)) as pool:
            # each part its own decoder: a copy of the source opens its own (see __getstate__)
            sums = list(pool.map(lambda p: _frame_sum(copy.deepcopy(source), p, wanted, ext),
                                 parts))
    acc = np.zeros(source.shape, dtype=np.float64)
    count = 0
    for part_sum, part_count, kept, lo_hi in sums:  # float32 parts: exact below 256 frames
        acc += part_sum
        count += part_count
        if keep is not None:
            keep.update(kept)
        if ext and lo_hi is not None:
            if "min" in extremes:
                np.minimum(extremes["min"], lo_hi[0], out=extremes["min"])
                np.maximum(extremes["max"], lo_hi[1], out=extremes["max"])
            else:
                extremes["min"], extremes["max"] = lo_hi
    if count == 0:
        raise InputError(f"{source.path}: no frame could be read to build the mean image")
    return (acc / count).astype(np.float32)


#: Parts the span of :func:`mean_image` is decoded in (fixed: the same image however many
#: workers decode them).
MEAN_PARTS = 4


#: The extremes of :func:`mean_image` are taken over every this-many-th frame averaged: the
#: ribs' gaps pass every pixel many times over the span, and a min/max costs a pass per frame.
EXTREMES_EVERY = 4


def _frame_sum(source: FrameSource, frames: range, wanted=frozenset(), extremes=False, *,
               close: bool = True):
    """Sum (float64) and number of the frames ``frames`` (absolute indices, one stride),
    ``{index: frame}`` of those in ``wanted``, and (with ``extremes``) the per-pixel min and
    max over every :data:`EXTREMES_EVERY`-th of them (else None); the decoder is released
    after them unless ``close`` is False (the next part follows on it).

    The sum is float32 (half the memory of four parts of a 1080p frame): integers up to 2^24
    are exact in it, so up to 256 frames of 16 bits sum without rounding (a part holds 25).
    """
    if len(frames) > 256:
        raise ValueError("a part of the mean image sums at most 256 frames (float32 exact)")
    acc = np.zeros(source.shape, dtype=np.float32)
    count = 0
    kept = {}
    lo = hi = None
    for k, (i, frame) in enumerate(source.iter_range(frames.start, frames.stop, frames.step)):
        acc += frame
        count += 1
        if i in wanted:
            kept[i] = frame
        if extremes and k % EXTREMES_EVERY == 0:
            if lo is None:
                lo, hi = frame.astype(np.float32), frame.astype(np.float32)
            else:
                np.minimum(lo, frame, out=lo)
                np.maximum(hi, frame, out=hi)
    if close:
        source.close()
    return acc, count, kept, (None if lo is None else (lo, hi))


def mean_image_frames(source: FrameSource, n_frames: int = 100,
                      max_span_s: float | None = 10.0) -> range:
    """The absolute indices :func:`mean_image` decodes (its span and step)."""
    sel = source.frame_indices
    if max_span_s is not None:
        n_span = max(1, int(round(max_span_s * source.fps / sel.step)))
        sel = sel[:n_span]
    n = max(1, min(int(n_frames), len(sel)))
    step = max(1, len(sel) // n)
    return sel[::step][:n]
