"""The six 150 r runs of Section III, one after the other, each resumed from its checkpoint.

Issue 21, part 4: η ∈ {0, 0.5, 0.9} × Ω ∈ {2, 10} rpm, R = 150 r̄, half full, the paper's
frictions (0.2 grain–grain, 0.9 grain–wall) and size spread (r ∈ [0.8, 1.2] r̄), 3
revolutions (averaged from the first on: two more). Order: the three 10 rpm drums, then the
2 rpm disks, then the 2 rpm crosses.

Each run is ``drumpiv simulate --resume`` in its own process, into ``RUNS/<name>/``: started
again after a stop (the machine, a kill, the end of a day), it goes on from its
``checkpoint.npz`` bit for bit, whether it stopped while filling or turning. A run whose
``summary.json`` exists is skipped. What a run produced and what it needs to go on are split:

* ``RUNS/<name>/`` (not committed): ``dem.nc`` (states: ~100 MB per revolution of a 150 r
  drum at 20 states/s), ``checkpoint.npz`` (every array of the solver, float64, and the pair
  list with its tangential history: ~2 MB for 9 300 disks, ~10–15 MB for 20 700 crosses,
  rewritten every checkpoint: too large and too changing for git), the run's log.
* ``OUT/<name>/`` (committed, a few kB): ``config.json`` (the exact ``DemConfig`` and the
  command: all a machine needs to start or resume the run with its checkpoint),
  ``progress.json`` (how far it got), and when done ``summary.json``, ``profiles.csv``,
  ``figures/``.

Run (an idle machine, both cores): ``PYTHONPATH=. .venv/bin/python bench/paper_queue.py
--runs /work/dem_runs/paper150 --out docs/paper_runs``; ``--dry-run`` prints the plan, the
state of each run and what it would take.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class RunSpec:
    """One run of the queue: its folder name and ``drumpiv simulate`` options."""

    name: str
    eta: float
    omega_rpm: float
    drum_radius_grains: float = 150.0
    revolutions: float = 3.0
    save_fps: float = 20.0
    fill_method: str = "layers"
    extra: tuple = field(default_factory=tuple)

    def args(self) -> list[str]:
        return ["--eta", f"{self.eta:g}", "--omega-rpm", f"{self.omega_rpm:g}",
                "--drum-radius-grains", f"{self.drum_radius_grains:g}",
                "--revolutions", f"{self.revolutions:g}", "--save-fps", f"{self.save_fps:g}",
                "--fill-method", self.fill_method, *self.extra]


#: the issue's order: 10 rpm first (disks, then crosses), then 2 rpm disks, then 2 rpm crosses
PAPER_RUNS = (
    RunSpec("eta0_R150_rpm10", 0.0, 10.0),
    RunSpec("eta0.5_R150_rpm10", 0.5, 10.0),
    RunSpec("eta0.9_R150_rpm10", 0.9, 10.0),
    RunSpec("eta0_R150_rpm2", 0.0, 2.0, save_fps=10.0),
    RunSpec("eta0.5_R150_rpm2", 0.5, 2.0, save_fps=10.0),
    RunSpec("eta0.9_R150_rpm2", 0.9, 2.0, save_fps=10.0),
)
#: committed beside the config when a run is done
RESULT_FILES = ("summary.json", "profiles.csv")


def config_of(spec: RunSpec):
    """The ``DemConfig`` the command builds for ``spec`` (the same defaults)."""
    from drumpiv.dem.solver import DemConfig
    from drumpiv.units import rpm_to_rad_s

    return DemConfig(eta=spec.eta, omega_rad_s=rpm_to_rad_s(spec.omega_rpm),
                     drum_radius_grains=spec.drum_radius_grains, revolutions=spec.revolutions,
                     save_every_s=1.0 / spec.save_fps, fill_method=spec.fill_method)


def cost(spec: RunSpec, rate_disks: float, rate_crosses: float) -> dict:
    """What the run takes: grains, steps, particle-steps, hours at the given rates.

    The filling is counted as ~1 s of simulated time on all the grains (the "layers" fill's
    fall and settling; measured on small drums, not at 150 r).
    """
    from drumpiv.dem.solver import number_density_estimate, resolved_parameters

    cfg = config_of(spec)
    _, dt, _ = resolved_parameters(cfg)
    n = cfg.fill * math.pi * cfg.R_m**2 * number_density_estimate(cfg.eta, cfg.r_mean_m)
    steps = cfg.rotation_time_s() / dt
    fill_steps = 1.0 / dt
    ps = n * (steps + fill_steps)
    rate = rate_disks if cfg.eta == 0 else rate_crosses
    return {"n_grains": round(n), "dt_s": dt, "rotation_steps": round(steps),
            "particle_steps": ps, "hours": ps / rate / 3600.0, "rate_assumed": rate}


def status(spec: RunSpec, runs: Path, out: Path) -> dict:
    """``done``, ``filling`` / ``turning`` (a checkpoint to resume from), or ``new``."""
    if (out / spec.name / "summary.json").exists() or (runs / spec.name / "summary.json").exists():
        return {"state": "done"}
    ck = runs / spec.name / "checkpoint.npz"
    if not ck.exists():
        return {"state": "new"}
    from drumpiv.dem.states import read_checkpoint

    arrays, meta = read_checkpoint(ck)
    cfg = json.loads(meta["config"])
    if meta.get("phase") == "fill":
        return {"state": "filling", "stage": meta["fill_stage"],
                "fill_time_s": float(arrays["s_time_s"]), "wall_s": meta["fill_wall_s"]}
    period = 2 * math.pi / cfg["omega_rad_s"]
    return {"state": "turning", "revolutions_done": meta["block"] * cfg["save_every_s"] / period,
            "revolutions_asked": cfg["revolutions"], "wall_s": meta["wall_s"]}


def _publish(spec: RunSpec, runs: Path, out: Path, command: list[str]) -> None:
    """The small files of a run into ``OUT/<name>/`` (what git keeps)."""
    dst = out / spec.name
    dst.mkdir(parents=True, exist_ok=True)
    cfg = config_of(spec)
    (dst / "config.json").write_text(json.dumps(
        {"config": cfg.to_dict(), "command": command, "states_in": str(runs / spec.name)},
        indent=1) + "\n")
    (dst / "progress.json").write_text(json.dumps(status(spec, runs, out), indent=1,
                                                  default=float) + "\n")
    src = runs / spec.name
    for f in RESULT_FILES:
        if (src / f).exists():
            shutil.copy(src / f, dst / f)
    if (src / "figures").is_dir():
        shutil.copytree(src / "figures", dst / "figures", dirs_exist_ok=True)


def command_of(spec: RunSpec, runs: Path, *, python: str, threads: int,
               checkpoint_every_s: float) -> list[str]:
    return [python, "-m", "drumpiv", "simulate", "--out", str(runs / spec.name), "--resume",
            "--threads", str(threads), "--checkpoint-every-s", f"{checkpoint_every_s:g}",
            *spec.args()]


def run_queue(specs, runs: Path, out: Path, *, python: str = sys.executable, threads: int = 2,
              checkpoint_every_s: float = 300.0, nice: int | None = None,
              dry_run: bool = False, rate_disks: float = 1.5e7, rate_crosses: float = 4e6,
              log=print) -> list[dict]:
    """Run ``specs`` in order, skipping the done ones; returns one row per run."""
    rows = []
    for spec in specs:
        st = status(spec, runs, out)
        c = cost(spec, rate_disks, rate_crosses)
        cmd = command_of(spec, runs, python=python, threads=threads,
                         checkpoint_every_s=checkpoint_every_s)
        if nice is not None:
            cmd = ["nice", "-n", str(nice), *cmd]
        row = {"run": spec.name, **st, **{f"est_{k}": v for k, v in c.items()}}
        log(f"{spec.name}: {st['state']}"
            + (f" ({', '.join(f'{k} {v:.3g}' if isinstance(v, float) else f'{k} {v}' for k, v in st.items() if k != 'state')})"  # noqa: E501
               if len(st) > 1 else "")
            + f"; {c['n_grains']} grains, dt {c['dt_s']:.3g} s, {c['particle_steps']:.2g} "
              f"particle-steps, ~{c['hours']:.1f} h at {c['rate_assumed']:.2g}/s")
        if st["state"] == "done":
            if (runs / spec.name / "summary.json").exists():
                _publish(spec, runs, out, cmd)
            rows.append({**row, "ran": False})
            continue
        if dry_run:
            log("  would run: " + " ".join(cmd))
            rows.append({**row, "ran": False})
            continue
        (runs / spec.name).mkdir(parents=True, exist_ok=True)
        _publish(spec, runs, out, cmd)  # config first: the run can be taken up elsewhere
        with open(runs / f"{spec.name}.log", "a") as fh:
            rc = subprocess.call(cmd, stdout=fh, stderr=subprocess.STDOUT)
        _publish(spec, runs, out, cmd)
        log(f"{spec.name}: exit {rc}")
        rows.append({**row, "ran": True, "exit": rc})
        if rc != 0:
            log(f"{spec.name} failed (exit {rc}); see {runs / spec.name}.log. Stopping the "
                "queue: the next run waits for this one.")
            break
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default="/work/dem_runs/paper150",
                    help="states, checkpoints and logs (not committed)")
    ap.add_argument("--out", default="docs/paper_runs", help="the committed small files")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--checkpoint-every-s", type=float, default=300.0)
    ap.add_argument("--nice", type=int, default=None, help="run each simulate under nice -n N")
    ap.add_argument("--only", default=None, help="comma list of run names")
    ap.add_argument("--dry-run", action="store_true", help="print the plan, run nothing")
    ap.add_argument("--rate-disks", type=float, default=1.5e7,
                    help="particle-steps/s assumed for the estimate (disks)")
    ap.add_argument("--rate-crosses", type=float, default=4e6,
                    help="particle-steps/s assumed for the estimate (crosses)")
    args = ap.parse_args(argv)
    specs = [s for s in PAPER_RUNS if args.only is None or s.name in args.only.split(",")]
    rows = run_queue(specs, Path(args.runs), Path(args.out), threads=args.threads,
                     checkpoint_every_s=args.checkpoint_every_s, nice=args.nice,
                     dry_run=args.dry_run, rate_disks=args.rate_disks,
                     rate_crosses=args.rate_crosses)
    left = [r for r in rows if r["state"] != "done"]
    print(f"{len(rows) - len(left)} of {len(rows)} done; still to run: "
          f"~{sum(r['est_hours'] for r in left):.1f} h at the assumed rates")
    return 0 if all(r.get("exit", 0) == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
