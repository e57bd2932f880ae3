"""The drawing both renderers share: drum background, grain shading, frames to files.

:mod:`drumpiv.synthetic.synth` (the analytic field) and :mod:`drumpiv.dem.render` (a DEM run
as a camera sees it) draw the same way on purpose, so that a video of either is the same kind
of picture and the analyzer's accuracy on one says something about the other:

* :func:`render_background` -- the dark drum interior, the rim (lit or dark), the outside;
* :func:`shade` -- a grain's lit and specular shading (a numba device function, light
  :data:`LIGHT`, half vector :data:`HALF_VECTOR`);
* :func:`finish_frame` -- blur, noise and bit depth;
* :func:`write_frames` -- frames to a video (``.mp4`` with 'mp4v', ``.avi`` with 'MJPG', ...)
  or to a folder of images (png/tif, 8 or 16 bit), streamed frame by frame;
* :func:`write_exact_calibration`, :func:`calibration_path_for`, :func:`analyze_command` -- the
  calibration a drawn video has exactly, beside it, and the command that analyses it.

The lab-camera stressor scenes (:mod:`drumpiv.synthetic.labcam`) draw on their own and
import none of this, so that the analyzer is never checked only against its own drawing.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable
from pathlib import Path

import cv2
import numba
import numpy as np

from drumpiv.errors import InputError
from drumpiv.units import RAD_S_PER_RPM

__all__ = [
    "calibration_path_for",
    "write_exact_calibration",
    "analyze_command",
    "RIMS",
    "VIDEO_SUFFIXES",
    "render_background",
    "finish_frame",
    "write_frames",
]

RIMS = ("lit", "dark")
VIDEO_SUFFIXES = {".mp4": "mp4v", ".avi": "MJPG", ".mov": "mp4v", ".mkv": "mp4v"}
IMAGE_FORMATS = ("png", "tif")

# Grey levels (0..1) of the scene. The interior is dark as behind the drum's back glass; a lit rim
# is a bright ring on a dark housing, a dark rim a black ring on a lighter housing.
_LEVELS = {
    "lit": {"interior": 0.07, "rim": 0.80, "outside": 0.12},
    "dark": {"interior": 0.10, "rim": 0.01, "outside": 0.32},
}
_LIGHT = np.array([-0.35, 0.45, 0.82]) / np.linalg.norm([-0.35, 0.45, 0.82])
#: The half vector between the light and the camera (+z), for the highlight of :func:`shade`.
HALF_VECTOR = (_LIGHT + np.array([0.0, 0.0, 1.0])) / np.linalg.norm(_LIGHT + [0.0, 0.0, 1.0])
LIGHT = _LIGHT


# rendering


def render_background(
    shape: tuple[int, int],
    center_px: tuple[float, float],
    radius_px: float,
    *,
    rim: str = "lit",
    rim_width_px: float | None = None,
) -> np.ndarray:
    """The empty drum: dark interior, a rim ring (lit or dark), the housing outside.

    Returns a float32 image in 0..1; edges are anti-aliased (coverage of a 1 px ramp).
    """
    if rim not in RIMS:
        raise InputError(f"rim must be one of {RIMS}, got {rim!r}")
    lv = _LEVELS[rim]
    if rim_width_px is None:
        rim_width_px = _default_rim_width(radius_px)
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r = np.hypot(xx - np.float32(center_px[0]), yy - np.float32(center_px[1]))
    inner = np.clip(radius_px - r + 0.5, 0.0, 1.0)
    outer = np.clip(radius_px + rim_width_px - r + 0.5, 0.0, 1.0)
    # a faint vignetting of the interior, as under LED light
    interior = lv["interior"] * (1.0 - 0.25 * (r / radius_px) ** 2)
    img = lv["outside"] * (1.0 - outer) + lv["rim"] * (outer - inner) + interior * inner
    return img.astype(np.float32)


def _default_rim_width(radius_px: float) -> float:
    return max(3.0, 0.035 * radius_px)


@numba.njit(cache=True, inline="always")
def shade(nx, ny, nz, reflectance, lx, ly, lz, hx, hy, hz):  # pragma: no cover - numba
    """Brightness of a lit surface with unit normal ``n``: ambient + Lambert + a soft highlight.

    ``l`` is the direction to the light, ``h`` the half vector between light and camera; the
    same look for synth's spheres and the DEM renderer's disks and crosses.
    """
    lam = nx * lx + ny * ly + nz * lz
    if lam < 0.0:
        lam = 0.0
    sp = nx * hx + ny * hy + nz * hz
    if sp < 0.0:
        sp = 0.0
    sp = sp * sp
    sp = sp * sp
    sp = sp * sp
    sp = sp * sp  # ^16: a soft highlight
    return reflectance * (0.22 + 0.78 * lam) + 0.25 * sp


def finish_frame(
    img: np.ndarray,
    rng: np.random.Generator | None,
    *,
    blur_px: float = 0.0,
    noise: float = 0.0,
    bit_depth: int = 8,
) -> np.ndarray:
    """Optics and sensor: Gaussian blur (sigma, px), additive Gaussian noise (sigma, fraction of
    full scale), then quantisation to uint8 or uint16."""
    if bit_depth not in (8, 16):
        raise InputError(f"bit depth must be 8 or 16, got {bit_depth}")
    out = img
    if blur_px > 0:
        out = cv2.GaussianBlur(out, (0, 0), sigmaX=float(blur_px), sigmaY=float(blur_px))
    if noise > 0:
        if rng is None:
            raise ValueError("noise needs a random generator")
        out = out + rng.standard_normal(out.shape, dtype=np.float32) * np.float32(noise)
    full = 255.0 if bit_depth == 8 else 65535.0
    out = np.clip(out * np.float32(full) + np.float32(0.5), 0, full)
    return out.astype(np.uint8 if bit_depth == 8 else np.uint16)


# writers


def _to_8bit(frame: np.ndarray) -> np.ndarray:
    if frame.dtype == np.uint8:
        return frame
    if frame.dtype == np.uint16:
        return (frame >> 8).astype(np.uint8)
    raise InputError(f"frames must be uint8 or uint16, got {frame.dtype}")


def write_frames(
    path: str | os.PathLike,
    frames: Iterable[np.ndarray],
    *,
    fps: float,
    codec: str | None = None,
    quality: int | None = None,
    image_format: str = "png",
) -> tuple[Path, int]:
    """Stream grey frames to a video file or to a folder of images.

    Nothing is held in memory but the current frame. The output appears only when complete
    (written under a temporary name, then renamed).

    Parameters
    ----------
    path : path
        A video if the suffix is one of ``.mp4, .avi, .mov, .mkv``; otherwise a folder that
        receives ``frame_000000.png`` (or ``.tif``) ...
    frames : iterable of (h, w) uint8/uint16 arrays
        Videos are 8 bit (16-bit frames are reduced); image folders keep the frame's depth.
    fps : float
        Frame rate written in the video's header.
    codec : str, optional
        FourCC; default 'mp4v' for .mp4/.mov/.mkv, 'MJPG' for .avi.
    quality : int, optional
        Encoder quality 0-100 where the backend honours it (MJPG).
    image_format : {"png", "tif"}
        Image folder format.

    Returns
    -------
    (Path, int)
        The path written and the number of frames.
    """
    path = Path(path)
    if not (fps > 0 and math.isfinite(fps)):
        raise InputError(f"fps must be a positive number, got {fps}")
    suffix = path.suffix.lower()
    if suffix in VIDEO_SUFFIXES:
        path.parent.mkdir(parents=True, exist_ok=True)
        return _write_video(
            path, frames, fps=fps, codec=codec or VIDEO_SUFFIXES[suffix], quality=quality
        )
    if suffix:
        raise InputError(
            f"unknown video suffix {suffix!r} for {path}: use one of {sorted(VIDEO_SUFFIXES)} "
            "or a folder name without suffix for images"
        )
    if image_format not in IMAGE_FORMATS:
        raise InputError(f"image format must be one of {IMAGE_FORMATS}, got {image_format!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    return _write_folder(path, frames, image_format=image_format)


def _write_video(path: Path, frames, *, fps, codec, quality):
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    writer = None
    n = 0
    try:
        for frame in frames:
            f8 = _to_8bit(np.asarray(frame))
            if writer is None:
                h, w = f8.shape
                writer = cv2.VideoWriter(
                    str(tmp), cv2.VideoWriter_fourcc(*codec), float(fps), (w, h), isColor=False
                )
                if not writer.isOpened():
                    raise InputError(f"OpenCV cannot write a {codec!r} video to {path}")
                if quality is not None:
                    writer.set(cv2.VIDEOWRITER_PROP_QUALITY, float(quality))
            writer.write(f8)
            n += 1
        if writer is None:
            raise InputError(f"no frames to write to {path}")
        writer.release()
        writer = None
        os.replace(tmp, path)
    finally:
        if writer is not None:
            writer.release()
        if tmp.exists():
            tmp.unlink()
    return path, n


def _write_folder(path: Path, frames, *, image_format):
    import shutil

    tmp = path.with_name(f".{path.name}.partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    n = 0
    try:
        for frame in frames:
            frame = np.asarray(frame)
            if frame.dtype not in (np.uint8, np.uint16):
                raise InputError(f"frames must be uint8 or uint16, got {frame.dtype}")
            name = tmp / f"frame_{n:06d}.{image_format}"
            if not cv2.imwrite(str(name), frame):
                raise InputError(f"OpenCV could not write {name}")
            n += 1
        if n == 0:
            raise InputError(f"no frames to write to {path}")
        if path.exists():
            frame_name = re.compile(r"frame_\d{6}\.(png|tif)")
            others = [p for p in path.iterdir() if not frame_name.fullmatch(p.name)]
            if others:
                raise InputError(
                    f"{path} exists and holds other files than frames ({others[0].name}); "
                    "not overwriting it"
                )
            shutil.rmtree(path)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return path, n


# Beside a video whose camera is known exactly (drumpiv synth and drumpiv render)


def calibration_path_for(video_path: str | os.PathLike) -> Path:
    """Where the exact calibration of a made video goes: ``<video stem>.toml`` beside it.

    ``runs/drum.mp4`` -> ``runs/drum.toml``; an image folder ``runs/frames`` ->
    ``runs/frames.toml``. One file per video (not a shared ``calibration.toml``), so that
    several videos made into one folder keep their own camera.
    """
    p = Path(video_path)
    return p.with_name(p.stem + ".toml")


def write_exact_calibration(
    video_path: str | os.PathLike,
    *,
    center_px: tuple[float, float],
    radius_px: float,
    m_per_px: float,
    fps: float,
    image_size: tuple[int, int],
    rotation: str,
    theta_deg: float | None = None,
    written_by: str = "drumpiv",
) -> Path:
    """Write the calibration TOML of a made video (:func:`calibration_path_for`).

    The maker of the video placed the drum itself, so centre, radius, scale, frame rate and
    rotation are exact; ``drumpiv analyze --calibration FILE`` then uses them instead of
    detecting the rim, and the round trip measures the PIV and the surface, not the rim fit.

    Parameters
    ----------
    video_path : path
        The video (or image folder) the calibration belongs to.
    center_px : (float, float)
        Drum centre ``(x, y)`` in image pixels (y down).
    radius_px : float
        Inner rim radius, px.
    m_per_px : float
        Scale, metres per pixel; the drum diameter written is ``2 radius_px m_per_px``.
    fps : float
        Frame rate of the video.
    image_size : (int, int)
        ``(width, height)`` of the frames, px.
    rotation : {"cw", "ccw"}
        Rotation sense as the camera sees it.
    theta_deg : float, optional
        Mean true surface angle (information only).
    written_by : str
        The command that made the video (in the file's header).

    Returns
    -------
    Path
        The TOML written (atomically, checked by reading it back).
    """
    from drumpiv.camera.calibration import Calibration, write_calibration

    video = Path(video_path)
    cal = Calibration(
        center_px=(float(center_px[0]), float(center_px[1])),
        radius_px=float(radius_px),
        m_per_px=float(m_per_px),
        drum_diameter_m=2.0 * float(radius_px) * float(m_per_px),
        fps=float(fps),
        image_size=(int(image_size[0]), int(image_size[1])),
        rotation=str(rotation),
        source=video.name,
        theta_deg=None if theta_deg is None else float(theta_deg),
        # the made camera is level and square to the drum: said, so that analyze does not
        # warn that the roll is unknown
        roll_deg=0.0,
        roll_source="given",
        geometry_source="given",
    )
    header = (
        f"Written by {written_by} for {video.name}: the exact camera of the made video\n"
        "(the renderer placed the drum; nothing here was measured)."
    )
    return write_calibration(calibration_path_for(video), cal, header=header)


def analyze_command(
    video_path: str | os.PathLike,
    calibration_path: str | os.PathLike,
    *,
    grain_diameter_m: float,
    omega_rad_s: float,
    out_dir: str | os.PathLike | None = None,
    extra_args: Iterable[str] = (),
) -> str:
    """The ``drumpiv analyze`` command line that measures a made video against its truth.

    Parameters
    ----------
    video_path, calibration_path : path
        As they were given to the maker (relative paths stay relative to the directory it
        ran in, so the command works where it is printed).
    grain_diameter_m : float
        The grain diameter d the truth's Sigma (6 d wide) and z bins (d/2) were made with.
    omega_rad_s : float
        Drum speed magnitude (written in rpm, as ``analyze`` takes it).
    out_dir : path, optional
        Default ``<video stem>_analysis`` beside the video.
    extra_args : iterable of str
        Further options (e.g. the model's ``--k`` of a synthetic video, ``--fps`` of an image
        folder).

    Returns
    -------
    str
        A shell command (arguments quoted by :func:`shlex.join`; :func:`shlex.split` gives
        the argument list back).
    """
    import shlex

    video = Path(video_path)
    out = video.with_name(video.stem + "_analysis") if out_dir is None else Path(out_dir)
    rpm = float(omega_rad_s) / RAD_S_PER_RPM
    # 12 significant digits: exact for the values a user types (0.004, 15), and the float
    # noise of the rad/s -> rpm conversion (15.000000000000002) is not printed
    argv = [
        "drumpiv", "analyze", os.fspath(video),
        "--calibration", os.fspath(calibration_path),
        "--grain-diameter", f"{float(grain_diameter_m):.12g}",
        "--omega-rpm", f"{rpm:.12g}",
        *[str(a) for a in extra_args],
        "--out", os.fspath(out),
    ]
    return shlex.join(argv)
