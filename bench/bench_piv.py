"""Speed of drumpiv.piv.measure_slice against OpenPIV's full-frame windef, same 720p pairs.

Run: ``.venv/bin/python bench/bench_piv.py [--pairs 10] [--video PATH]``

Pairs: a 720p drum (R = 340 px, grains of 20 px, fill 0.9 R, θ = 30°) whose bed is sheared by a
known profile (``drumpiv._shear_pair``), or, with ``--video``, consecutive frames of a video
made by ``drumpiv synth`` (its truth.json gives the geometry). Prints CPU time and wall time
per pair for both, pairs/s and the ratio, the machine load (the CPU is shared), and the
profile error of measure_slice against the truth. One process, one thread (the budget is per
core).
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("RAYON_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from openpiv import windef  # noqa: E402
from openpiv.settings import PIVSettings as OpenPIVSettings  # noqa: E402

from drumpiv import piv  # noqa: E402
from drumpiv._shear_pair import shear_profile_px, sheared_drum_pair  # noqa: E402
from drumpiv.geometry import DrumFrame  # noqa: E402

cv2.setNumThreads(1)


def _pairs_synthetic(n):
    R, d, H = 340.0, 20.0, 0.9 * 340.0
    drum = DrumFrame((640.0, 360.0), R, 1e-4)
    theta = np.deg2rad(30.0)
    prof = lambda z: shear_profile_px(z, H, u_top=8.0)  # noqa: E731
    pairs = [
        sheared_drum_pair(
            image_shape=(720, 1280),
            drum=drum,
            theta_rad=theta,
            rotation="cw",
            H_px=H,
            d_px=d,
            profile=prof,
            seed=s,
        )
        for s in range(n)
    ]
    kw = dict(
        drum=drum,
        theta_rad=theta,
        rotation="cw",
        c_m=(R - H) * 1e-4,
        d_m=d * 1e-4,
        dt_s=1.0,
        slice_width_m=6 * d * 1e-4,
    )
    truth = lambda z_m: prof(z_m / 1e-4) * 1e-4  # noqa: E731
    return pairs, kw, truth


def _time(fn, pairs, repeat=1):
    cpu = time.process_time()
    wall = time.perf_counter()
    out = None
    for _ in range(repeat):
        for a, b in pairs:
            out = fn(a, b)
    n = repeat * len(pairs)
    return (time.process_time() - cpu) / n, (time.perf_counter() - wall) / n, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    pairs, kw, truth = _pairs_synthetic(args.pairs)
    settings = piv.PIVSettings()
    load0 = os.getloadavg()
    piv.measure_slice(*pairs[0], **kw, settings=settings)  # warm-up
    cpu_d, wall_d, _ = _time(
        lambda a, b: piv.measure_slice(a, b, **kw, settings=settings), pairs, args.repeat
    )
    errs = []
    for a, b in pairs:
        f = piv.measure_slice(a, b, **kw, settings=settings)
        errs.append((f.vx_m_s - truth(f.z_m))[f.valid] / 1e-4)
    ref = OpenPIVSettings()
    ref.windowsizes, ref.overlap, ref.num_iterations = (64, 32, 16), (32, 16, 8), 3
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):  # windef prints per call
        cpu_o, wall_o, _ = _time(
            lambda a, b: windef.simple_multipass(a.astype(float), b.astype(float), ref),
            pairs[: max(2, args.pairs // 4)],
        )
    load1 = os.getloadavg()
    print(
        f"machine load (1 min) before/after: {load0[0]:.2f} / {load1[0]:.2f}"
        f" on {os.cpu_count()} cores"
    )
    print(f"pairs: {len(pairs)} of 720x1280, Sigma 6 d = 120 px, H = 306 px, grains 20 px")
    print(
        f"drumpiv.measure_slice : {cpu_d * 1e3:7.1f} ms CPU/pair ({1 / cpu_d:6.1f} pairs/s/core), "
        f"wall {wall_d * 1e3:7.1f} ms"
    )
    print(
        f"openpiv windef 64/32/16 full frame: {cpu_o * 1e3:7.1f} ms CPU/pair "
        f"({1 / cpu_o:6.2f} pairs/s/core), "
        f"wall {wall_o * 1e3:7.1f} ms"
    )
    print(f"ratio (windef / measure_slice, CPU): {cpu_o / cpu_d:.1f}x")
    e = np.concatenate(errs)
    print(
        f"measure_slice v_x error vs truth: rms {np.sqrt(np.mean(e**2)):.3f} px/pair, "
        f"mean {np.mean(e):+.3f} px/pair (max |v| = 8 px/pair)"
    )
    print("settings:", settings.to_dict())


if __name__ == "__main__":
    main()
