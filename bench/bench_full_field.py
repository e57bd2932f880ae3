"""Cost and accuracy of ``analyze --full-field`` per pair at 720p, beside ``measure_slice``.

Run: ``.venv/bin/python bench/bench_full_field.py [--pairs 6]``

Pairs: consecutive frames of a 1280x720 60 fps ``drumpiv.synthetic.synth`` video (default
parameters:
half full, 27 px grains, 4 rpm). Prints CPU ms per pair of ``measure_slice`` (Sigma only) and of
``full_field.measure_full_field`` (the whole bed), the part of the latter spent resampling the
frames onto the drum-frame grid, the machine load, and the error of the full field against the
drum's rigid rotation ``Omega x r`` in the deep bed (where the synth's flow is the solid body
to < 0.5 % of Omega R, from its model). One process, one thread.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from drumpiv.camera.drum_frame import DrumFrame, surface_coordinates  # noqa: E402
from drumpiv.piv import full_field as full_field
from drumpiv.piv import strip as piv  # noqa: E402

cv2.setNumThreads(1)


def main():
    from drumpiv.synthetic.synth import SynthParams, iter_synth_frames, synth_truth

    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=6)
    ap.add_argument("--roll-deg", type=float, default=0.0, help="camera roll (the map's cost)")
    args = ap.parse_args()
    p = SynthParams(n_frames=args.pairs + 1, seed=2)
    frames = list(iter_synth_frames(p))
    truth = synth_truth(p)
    drum = DrumFrame(tuple(truth["center_px"]), truth["radius_px"], truth["m_per_px"],
                     roll_deg=args.roll_deg)
    pairs = list(zip(frames[:-1], frames[1:], strict=True))
    dt = 1.0 / p.fps
    kw = dict(drum=drum, theta_rad=p.theta_rad, rotation=p.rotation, c_m=p.c_m, dt_s=dt)
    settings = piv.PIVSettings()
    grid = full_field.make_grid(drum, frames[0].shape, settings, p.d_m / drum.m_per_px)
    load0 = os.getloadavg()

    def timed(fn):
        fn(*pairs[0])  # warm-up
        t = time.process_time()
        out = [fn(a, b) for a, b in pairs]
        return (time.process_time() - t) / len(pairs), out

    t_slice, _ = timed(lambda a, b: piv.measure_slice(
        a, b, **kw, d_m=p.d_m, slice_width_m=6 * p.d_m, settings=settings))
    t_full, fields = timed(lambda a, b: full_field.measure_full_field(a, b, grid=grid, **kw))
    t_res, _ = timed(lambda a, b: (full_field._resample(a, grid, cv2.INTER_LINEAR),
                                   full_field._resample(b, grid, cv2.INTER_LINEAR)))
    load1 = os.getloadavg()
    X, Y = grid.x_m[None, :], grid.y_m[:, None]
    sign = 1.0 if p.rotation == "ccw" else -1.0
    uT, vT = -sign * p.omega_rad_s * Y, sign * p.omega_rad_s * X
    _, z = surface_coordinates(X, Y, p.theta_rad, p.rotation, p.R_m)
    from drumpiv.model.equations import drum_velocity, velocity_profile

    # the synth's flow is the rotation plus v_r(z) along the surface: deep = where v_r is small
    v_r = velocity_profile(np.clip(z, 0, p.H_m), **p.model_kwargs()) - drum_velocity(
        np.clip(z, 0, p.H_m), p.omega_rad_s, p.R_m)
    deep = (np.abs(v_r) < 0.005 * p.omega_rad_s * p.R_m) & (np.hypot(X, Y) < p.R_m - p.d_m)
    deep &= z < p.H_m
    e, n_valid, n_deep = [], 0, 0
    for u, v, ok in fields:
        sel = ok & deep
        e.append(np.hypot(u - uT, v - vT)[sel])
        n_valid += int(sel.sum())
        n_deep += int(deep.sum())
    e = np.concatenate(e) / (p.omega_rad_s * p.R_m)
    print(f"machine load (1 min) before/after: {load0[0]:.2f} / {load1[0]:.2f}")
    print(f"{len(pairs)} pairs of synth 1280x720, d = {truth['d_px']:.0f} px, R = "
          f"{truth['radius_px']:.0f} px, roll {args.roll_deg:g} deg; grid {grid.shape}, nodes "
          f"{len(grid.y_m)}x{len(grid.x_m)}, windows {grid.settings.window_sizes}")
    print(f"measure_slice      : {t_slice * 1e3:7.1f} ms CPU/pair")
    print(f"measure_full_field : {t_full * 1e3:7.1f} ms CPU/pair "
          f"(of which resampling both frames {t_res * 1e3:.1f} ms)")
    print(f"deep bed vs Omega x r: valid {n_valid}/{n_deep}, |error| rms "
          f"{np.sqrt(np.mean(e**2)) * 100:.2f} %, max {e.max() * 100:.2f} % of Omega R")


if __name__ == "__main__":
    main()
