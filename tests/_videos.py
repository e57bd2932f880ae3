"""Test helpers: videos written with the FFmpeg that imageio-ffmpeg ships (H.264, MJPEG,
variable frame rate, colour), as cameras and phones write them. No network.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np


def ffmpeg_exe() -> str:
    import imageio_ffmpeg

    return imageio_ffmpeg.get_ffmpeg_exe()


def write_ffmpeg(path, frames, *, fps=30.0, codec="libx264", bitrate="5M", gop=250, keep=None,
                 tick_fps=None):
    """Encode grey (H, W) or BGR (H, W, 3) uint8 frames with the bundled FFmpeg.

    Parameters
    ----------
    frames : list of arrays
        Every frame on a regular clock of ``tick_fps`` (default ``fps``).
    codec : str
        ``libx264`` (yuv420p, ``bitrate``, a GOP of ``gop`` frames) or ``mjpeg``.
    keep : array of int, optional
        Indices of the frames to keep: the others are left out of the file *with their time
        slot* (``-fps_mode passthrough``), which makes a variable-frame-rate file whose true
        presentation times are ``keep / tick_fps``.
    """
    frames = list(frames)
    h, w = frames[0].shape[:2]
    pix = "gray" if frames[0].ndim == 2 else "bgr24"
    tick = float(tick_fps or fps)
    cmd = [ffmpeg_exe(), "-y", "-v", "error", "-f", "rawvideo", "-pix_fmt", pix, "-s", f"{w}x{h}",
           "-r", f"{tick}", "-i", "-"]
    if keep is not None:
        # the frames left out, as ranges (an expression per frame grows too long for FFmpeg)
        out = np.setdiff1d(np.arange(len(frames)), keep)
        runs = np.split(out, np.nonzero(np.diff(out) != 1)[0] + 1) if out.size else []
        sel = "not(" + "+".join(f"between(n\\,{r[0]}\\,{r[-1]})" for r in runs) + ")"
        sel = sel if runs else "1"
        cmd += ["-vf", f"select='{sel}'", "-fps_mode", "passthrough",
                "-video_track_timescale", str(int(round(tick * 100)))]
    if codec == "libx264":
        # one encoder thread: x264's frame threads under rate control are not reproducible
        cmd += ["-c:v", "libx264", "-b:v", bitrate, "-g", str(gop), "-pix_fmt", "yuv420p",
                "-preset", "veryfast", "-threads", "1"]
    else:
        cmd += ["-c:v", codec, "-q:v", "3", "-pix_fmt", "yuvj420p"]
    cmd.append(str(path))
    subprocess.run(cmd, input=b"".join(np.ascontiguousarray(f).tobytes() for f in frames),
                   check=True, capture_output=True)
    return Path(path)


#: The small synthetic drum the end-to-end analyze tests share (400x400, 1 s at 60 fps, 12 mm
#: grains, 4 rpm, ccw, H/R = 0.9, seed 3).
SMALL_SYNTH = dict(width_px=400, height_px=400, fps=60, duration_s=1.0, d_m=0.012, theta_deg=32,
                   rotation="ccw", h_over_r=0.9, omega_rad_s=4 * 2 * 3.141592653589793 / 60,
                   seed=3)


def small_synth_params(**overrides):
    """:data:`SMALL_SYNTH` as :class:`drumpiv.synthetic.synth.SynthParams`, with ``overrides``."""
    from drumpiv.synthetic.synth import SynthParams

    return SynthParams(**{**SMALL_SYNTH, **overrides})

