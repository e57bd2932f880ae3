"""DEM speed: particle-steps per second, beside the LAMMPS granular chute benchmark.

LAMMPS ``bench/in.chute`` (granular chute flow, 32 000 atoms, 100 steps) runs in 0.29 s on
one core: ~1.1e7 atom-steps/s. This script measures drumpiv's solver (one core, numba) on a
steady rotating drum of ~1 000 grains at 10 rpm, for disks and for eta = 0.9 crosses, and
optionally a whole revolution (the speed goal: under two minutes for ~1 000 disks).

Run: ``.venv/bin/python bench/bench_dem.py [--full-revolution] [--seconds 0.5]``.
The CPU may be shared: the load average is printed with the numbers, and the rate is given
per wall-clock second and per CPU second of this process (less sensitive to the load).
"""

from __future__ import annotations

import argparse
import math
import os
import time

from drumpiv.dem.solver import DemConfig, fill_drum, resolved_parameters, signed_omega

LAMMPS_CHUTE_ATOM_STEPS_PER_S = 32_000 * 100 / 0.29


def measure(eta: float, drum_radius_grains: float, seconds: float, rpm: float = 10.0) -> dict:
    """Fill a drum, turn it for ``seconds`` of warm-up, then time ``seconds`` more."""
    cfg = DemConfig(eta=eta, drum_radius_grains=drum_radius_grains,
                    omega_rad_s=rpm * 2 * math.pi / 60, seed=0)
    t0 = time.perf_counter()
    sysm = fill_drum(cfg)
    t_fill = time.perf_counter() - t0
    sysm.omega_wall = signed_omega(cfg.omega_rad_s, cfg.rotation)
    _, dt, _ = resolved_parameters(cfg)
    n = int(seconds / dt)
    sysm.advance(n)  # the flow starts
    t1 = time.perf_counter()
    c1 = time.process_time()
    sysm.advance(n)
    wall = time.perf_counter() - t1
    cpu = time.process_time() - c1
    return {"eta": eta, "n_grains": sysm.n, "dt_s": dt, "steps": n, "wall_s": wall,
            "cpu_s": cpu, "fill_wall_s": t_fill, "particle_steps_per_s": sysm.n * n / wall,
            "particle_steps_per_cpu_s": sysm.n * n / cpu,
            "s_per_revolution": wall / (n * dt) * 60.0 / rpm}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=0.3, help="simulated seconds timed")
    ap.add_argument("--full-revolution", action="store_true",
                    help="also time one whole revolution of ~1000 disks at 10 rpm")
    args = ap.parse_args()
    print(f"load average before: {os.getloadavg()}  (2 cores shared)")
    print(f"LAMMPS chute reference: {LAMMPS_CHUTE_ATOM_STEPS_PER_S:.3g} atom-steps/s on one core")
    measure(0.0, 10, 0.02)  # compile (or load the cached kernels)
    for eta, rg in ((0.0, 50.0), (0.9, 34.0)):
        r = measure(eta, rg, args.seconds)
        print(f"eta={eta:.1f}: {r['n_grains']} grains, dt={r['dt_s']:.3g} s, "
              f"{r['particle_steps_per_s']:.3g} particle-steps/s "
              f"({r['particle_steps_per_s'] / LAMMPS_CHUTE_ATOM_STEPS_PER_S:.2f} x LAMMPS); "
              f"per CPU second {r['particle_steps_per_cpu_s']:.3g} "
              f"({r['particle_steps_per_cpu_s'] / LAMMPS_CHUTE_ATOM_STEPS_PER_S:.2f} x); "
              f"one revolution at 10 rpm would take {r['s_per_revolution']:.0f} s "
              f"(+ filling {r['fill_wall_s']:.0f} s)")
    if args.full_revolution:
        from tempfile import TemporaryDirectory

        from drumpiv.dem.solver import run_drum

        with TemporaryDirectory() as tmp:
            t = time.perf_counter()
            info = run_drum(DemConfig(eta=0.0, drum_radius_grains=50, revolutions=1.0), tmp)
            print(f"full run, {info.n_grains} disks, 1 revolution at 10 rpm (with filling and "
                  f"states at 60 fps): {time.perf_counter() - t:.1f} s wall "
                  f"(rotation {info.rotation_wall_s:.1f} s)")
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
