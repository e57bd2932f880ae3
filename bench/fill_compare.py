"""The two fillings side by side on small drums: cost (steps, particle-steps, CPU) and packing.

For each concavity, method and seed: ``fill_drum`` on one thread, then the particle-steps of
the filling (steps times the grains stepped), its CPU time (``time.process_time``: the
load of a shared machine does not enter it), the packing fraction of the bed's core (area of
the grains whose centre is in the box ``|x| < 0.5 R``, ``-0.85 R < y < -0.25 R``, over the
box) and the settled bed height (the top grain centre per column of width 2 r̄ over the
central 60 % of the chord, mean, over R). Small drums only: a 150 r fill is for an idle
machine (``bench/paper_queue.py``).

Run: ``PYTHONPATH=. .venv/bin/python bench/fill_compare.py --radius-grains 16 --seeds 3``.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from drumpiv.dem import solver as dem
from drumpiv.dem.shapes import cross_shape


def measure(eta: float, method: str, seed: int, radius_grains: float) -> dict:
    cfg = dem.DemConfig(eta=eta, drum_radius_grains=radius_grains, seed=seed,
                        fill_method=method)
    pstep = [0]
    real = dem.DemSystem.advance

    def counting(self, n, record=False):
        pstep[0] += n * self.n
        return real(self, n, record)

    dem.DemSystem.advance = counting
    try:
        t = time.process_time()
        s = dem.fill_drum(cfg, n_chunks=1)
        cpu = time.process_time() - t
    finally:
        dem.DemSystem.advance = real
    R = cfg.R_m
    area = cross_shape(eta, 1.0).area_m2 * s.radius**2
    box = (np.abs(s.x) < 0.5 * R) & (s.y > -0.85 * R) & (s.y < -0.25 * R)
    phi = float(area[box].sum() / (1.0 * R * 0.6 * R))
    edges = np.arange(-0.6 * R, 0.6 * R + 1e-12, 2 * cfg.r_mean_m)
    idx = np.digitize(s.x, edges) - 1
    tops = [s.y[idx == k].max() for k in range(edges.size - 1) if np.any(idx == k)]
    return {"eta": eta, "method": method, "seed": seed, "n_grains": int(s.n),
            "n_steps": int(s.n_steps), "particle_steps": int(pstep[0]), "cpu_s": cpu,
            "phi_core": phi, "bed_top_over_R": float(np.mean(tops) / R)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius-grains", type=float, default=16.0)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--eta", default="0,0.9")
    args = ap.parse_args()
    import os

    print(f"load average {os.getloadavg()}")
    rows = []
    for eta in [float(v) for v in args.eta.split(",")]:
        for seed in range(args.seeds):
            for method in dem.FILL_METHODS:
                r = measure(eta, method, seed, args.radius_grains)
                rows.append(r)
                print(json.dumps(r), flush=True)
    for eta in sorted({r["eta"] for r in rows}):
        for m in dem.FILL_METHODS:
            sel = [r for r in rows if r["eta"] == eta and r["method"] == m]
            f = {k: np.array([r[k] for r in sel], float) for k in
                 ("n_steps", "particle_steps", "cpu_s", "phi_core", "bed_top_over_R",
                  "n_grains")}
            print(f"eta {eta:g} {m:6s}: grains {f['n_grains'].mean():.0f}, steps "
                  f"{f['n_steps'].mean():.0f}, particle-steps {f['particle_steps'].mean():.3g},"
                  f" CPU {f['cpu_s'].mean():.2f} s, phi {f['phi_core'].mean():.3f} ± "
                  f"{f['phi_core'].std(ddof=1) if len(sel) > 1 else math.nan:.3f}, bed top "
                  f"{f['bed_top_over_R'].mean():+.3f} ± "
                  f"{f['bed_top_over_R'].std(ddof=1) if len(sel) > 1 else math.nan:.3f} R")


if __name__ == "__main__":
    main()
