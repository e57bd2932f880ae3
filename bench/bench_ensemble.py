"""CPU cost per pair of drumpiv.piv.ensemble at 720p (synth video frames, d = 27 px), against
piv.measure_slice on the same pairs, and the profile error of both against the synth truth.

Run: ``PYTHONPATH=. .venv/bin/python bench/bench_ensemble.py [--pairs 30] [--band 3]``
One process, one thread. Prints ms CPU per pair for extraction and ``add`` (per pass), for
``ensemble_result``, and for measure_slice.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from drumpiv.camera.drum_frame import DrumFrame  # noqa: E402
from drumpiv.piv import ensemble as E  # noqa: E402
from drumpiv.piv import strip as piv  # noqa: E402
from drumpiv.piv.profile import bin_edges  # noqa: E402
from drumpiv.synthetic.synth import SynthParams, iter_synth_frames, synth_truth  # noqa: E402

cv2.setNumThreads(1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=30)
    ap.add_argument("--band", type=int, default=3)
    ap.add_argument("--no-auto", action="store_true")
    args = ap.parse_args()
    p = SynthParams(n_frames=args.pairs + 1, seed=4)
    frames = [f if f.ndim == 2 else cv2.cvtColor(f, cv2.COLOR_BGR2GRAY)
              for f in iter_synth_frames(p)]
    t = synth_truth(p)
    drum = DrumFrame(tuple(t["center_px"]), t["radius_px"], t["m_per_px"])
    H_m = drum.radius_m - p.c_m
    dt = 1.0 / p.fps
    pairs = list(zip(frames[:-1], frames[1:], strict=True))
    geom = E.ensemble_strip_geometry(drum, p.d_m, 6 * p.d_m, H_m + 0.5 * p.d_m)
    print(f"720p synth, d = {t['d_px']:.1f} px, strip {geom.n_rows}x{geom.n_cols}, "
          f"{len(pairs)} pairs, load {os.getloadavg()[0]:.1f}")
    pred = None
    for k, search in enumerate((E.FIRST_PASS_SEARCH, (4, 4), (4, 4))):
        acc = E.EnsembleAccumulator(geom, predictor=pred, search_px=search,
                                    auto=(k == 2) and not args.no_auto)
        te = ta = 0.0
        for a, b in pairs:
            c0 = time.process_time()
            s = E.extract_ensemble_strips(a, b, geom, p.theta_rad, p.rotation, H_m,
                                          predictor=acc.predictor)
            c1 = time.process_time()
            acc.add(*s)
            c2 = time.process_time()
            te += c1 - c0
            ta += c2 - c1
        c0 = time.process_time()
        f = E.ensemble_result(acc, args.band, dt, fluctuations=(k == 2) and not args.no_auto)
        tr = time.process_time() - c0
        pred = f.predictor()
        n = len(pairs)
        print(f"pass {k + 1} search {search} auto {acc.auto}: extract {1e3 * te / n:.2f} ms/pair, "
              f"add {1e3 * ta / n:.2f} ms/pair, result {1e3 * tr:.0f} ms (once)")
    zt, vt = np.asarray(t["profile_z_m"]), np.asarray(t["profile_vx_m_s"])
    vmax = np.abs(vt).max()
    e = bin_edges(H_m, p.d_m)
    prof = E.to_profile(f, e)
    err = (prof.vx_m_s - np.interp(prof.z_m, zt, vt)) / vmax
    zc = prof.z_m / H_m
    mid = (zc > 0.05) & (zc < 0.92)
    print(f"ensemble 0.5 d bins: RMS {100 * np.sqrt(np.nanmean(err[mid] ** 2)):.2f} % of max|v|, "
          f"top bins {np.round(100 * err[zc >= 0.92], 1)} %")
    # pair mode on the same pairs
    c0 = time.process_time()
    zs, vs = [], []
    for a, b in pairs:
        fl = piv.measure_slice(a, b, drum=drum, theta_rad=p.theta_rad, rotation=p.rotation,
                               c_m=p.c_m, d_m=p.d_m, dt_s=dt, slice_width_m=6 * p.d_m)
        zs.append(fl.z_m[fl.valid])
        vs.append(fl.vx_m_s[fl.valid])
    tp = (time.process_time() - c0) / len(pairs)
    z, v = np.concatenate(zs), np.concatenate(vs)
    idx = np.searchsorted(e, z) - 1
    vb = np.array([v[idx == i].mean() if np.any(idx == i) else np.nan for i in range(len(e) - 1)])
    errp = (vb - np.interp(prof.z_m, zt, vt)) / vmax
    print(f"pair mode measure_slice: {1e3 * tp:.1f} ms/pair; 0.5 d bins RMS "
          f"{100 * np.sqrt(np.nanmean(errp[mid] ** 2)):.2f} %, top bins "
          f"{np.round(100 * errp[zc >= 0.92], 1)} %")


if __name__ == "__main__":
    main()
