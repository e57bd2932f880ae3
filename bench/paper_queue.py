"""The six 150 r runs of Section III, one after the other, each resumed from its checkpoint.

Issue 21, part 4: η ∈ {0, 0.5, 0.9} × Ω ∈ {2, 10} rpm, R = 150 r̄, half full, the paper's
frictions (0.2 grain–grain, 0.9 grain–wall) and size spread (r ∈ [0.8, 1.2] r̄), 3
revolutions (averaged from the first on: two more). Order: the three 10 rpm drums, then the
2 rpm disks, then the 2 rpm crosses.

Each run is ``drumpiv simulate --resume --no-states`` in its own process, run in
``OUT/<name>/``, the committed folder: without ``dem.nc`` (100+ MB per revolution) the run
analyses each state as it makes it and keeps the sums in its checkpoint
(:mod:`drumpiv.dem.online`), so everything a run needs to go on and everything it produced is
small and in ``OUT/<name>/``:

* ``config.json`` (the exact ``DemConfig`` and the command), ``progress.json`` (how far it
  got; rewritten every ``--poll-s`` while it runs);
* ``checkpoint.npz`` (the solver state, pair list and tangential history, and the analysis's
  per-layer sums; compressed, rewritten atomically every ``--checkpoint-every-s``: about
  2–2.5 MB for the 9 300 disks, 4.5–6 MB for the 20 700 crosses, counted from the array
  shapes in ``docs/dem.md``) and ``states.csv`` (θ, H, the wall force... per state, ~110 kB
  for the 900 states of a 2 rpm run);
* when done, ``summary.json``, ``profiles.csv``, ``figures/``.

Started again after a stop (a kill, the end of a session, another machine with a fresh
clone), the queue finds the checkpoint in ``OUT/<name>/`` and the run goes on from it bit for
bit, whether it stopped while filling or turning: commit ``OUT/`` before the session ends.
A run whose ``summary.json`` exists is skipped. ``RUNS/`` keeps the logs only (not
committed). A run started by older code in ``RUNS/<name>/`` (its ``dem.nc`` beside a
checkpoint without the sums) goes on there: its sums are taken from ``dem.nc`` when it
resumes, and its checkpoint, then holding them, is copied to ``OUT/<name>/`` when the
process ends, from where the next session takes it up.

The size series (:data:`SIZE_RUNS`: disks at 10 rpm, 100 r) runs after the six, or alone with
``--only disks_R100_rpm10``.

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
                "--fill-method", self.fill_method, "--no-states", *self.extra]


#: the issue's order: 10 rpm first (disks, then crosses), then 2 rpm disks, then 2 rpm crosses
PAPER_RUNS = (
    RunSpec("eta0_R150_rpm10", 0.0, 10.0),
    RunSpec("eta0.5_R150_rpm10", 0.5, 10.0),
    RunSpec("eta0.9_R150_rpm10", 0.9, 10.0),
    RunSpec("eta0_R150_rpm2", 0.0, 2.0, save_fps=10.0),
    RunSpec("eta0.5_R150_rpm2", 0.5, 2.0, save_fps=10.0),
    RunSpec("eta0.9_R150_rpm2", 0.9, 2.0, save_fps=10.0),
)
#: the size series of the k-against-drum-size figure (disks, 10 rpm; 30 and 60 r were run by
#: issue #12's lanes, 150 r is the first of PAPER_RUNS): ~4 000 disks, minutes
SIZE_RUNS = (
    RunSpec("disks_R100_rpm10", 0.0, 10.0, drum_radius_grains=100.0),
)
#: committed beside the config when a run is done
RESULT_FILES = ("summary.json", "profiles.csv")
#: what a run needs to go on (with config.json): copied from a run of the older layout
RESUME_FILES = ("checkpoint.npz", "states.csv")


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


def run_dir(spec: RunSpec, runs: Path, out: Path) -> Path:
    """Where the run writes: ``OUT/<name>/``, or ``RUNS/<name>/`` for a run started there by
    older code (a checkpoint there, none in ``OUT/<name>/``) that goes on beside its states."""
    if (runs / spec.name / "checkpoint.npz").exists() \
            and not (out / spec.name / "checkpoint.npz").exists():
        return runs / spec.name
    return out / spec.name


def status(spec: RunSpec, runs: Path, out: Path) -> dict:
    """``done``, ``filling`` / ``turning`` (a checkpoint to resume from), or ``new``."""
    if (out / spec.name / "summary.json").exists() or (runs / spec.name / "summary.json").exists():
        return {"state": "done"}
    ck = run_dir(spec, runs, out) / "checkpoint.npz"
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


def _has_sums(checkpoint: Path) -> bool:
    from drumpiv.dem.online import OnlineAnalysis
    from drumpiv.dem.states import read_checkpoint

    return OnlineAnalysis.in_checkpoint(*read_checkpoint(checkpoint))


def _publish(spec: RunSpec, runs: Path, out: Path, command: list[str]) -> None:
    """The small files of a run into ``OUT/<name>/`` (what git keeps)."""
    dst = out / spec.name
    src = run_dir(spec, runs, out)
    dst.mkdir(parents=True, exist_ok=True)
    cfg = config_of(spec)
    (dst / "config.json").write_text(json.dumps(
        {"config": cfg.to_dict(), "command": command, "run_dir": str(src)},
        indent=1) + "\n")
    (dst / "progress.json").write_text(json.dumps(status(spec, runs, out), indent=1,
                                                  default=float) + "\n")
    if src == dst:
        return
    for f in RESULT_FILES:
        if (src / f).exists():
            shutil.copy(src / f, dst / f)
    if (src / "figures").is_dir():
        shutil.copytree(src / "figures", dst / "figures", dirs_exist_ok=True)
    # a run of the older layout: once its checkpoint holds the sums it can go on without its
    # dem.nc, from OUT (the next session picks it up there)
    if (src / "checkpoint.npz").exists() and _has_sums(src / "checkpoint.npz"):
        for f in RESUME_FILES:
            if (src / f).exists():
                shutil.copy(src / f, dst / f)


def command_of(spec: RunSpec, runs: Path, *, python: str, threads: int,
               checkpoint_every_s: float, out: Path | None = None) -> list[str]:
    folder = run_dir(spec, runs, out) if out is not None else runs / spec.name
    return [python, "-m", "drumpiv", "simulate", "--out", str(folder), "--resume",
            "--threads", str(threads), "--checkpoint-every-s", f"{checkpoint_every_s:g}",
            *spec.args()]


def _run(cmd, log_path: Path, on_poll, poll_s: float) -> int:
    """Run ``cmd`` to ``log_path``; ``on_poll()`` every ``poll_s`` while it runs."""
    with open(log_path, "a") as fh:
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT)
        while True:
            try:
                return proc.wait(timeout=poll_s)
            except subprocess.TimeoutExpired:
                try:
                    on_poll()
                except Exception as exc:  # noqa: BLE001  a progress note must not stop a run
                    print(f"progress.json not updated: {exc}", file=sys.stderr)


def run_queue(specs, runs: Path, out: Path, *, python: str = sys.executable, threads: int = 2,
              checkpoint_every_s: float = 300.0, nice: int | None = None,
              dry_run: bool = False, rate_disks: float = 1.5e7, rate_crosses: float = 4e6,
              poll_s: float = 60.0, log=print) -> list[dict]:
    """Run ``specs`` in order, skipping the done ones; returns one row per run."""
    rows = []
    for spec in specs:
        st = status(spec, runs, out)
        c = cost(spec, rate_disks, rate_crosses)
        cmd = command_of(spec, runs, python=python, threads=threads,
                         checkpoint_every_s=checkpoint_every_s, out=out)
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
        runs.mkdir(parents=True, exist_ok=True)
        _publish(spec, runs, out, cmd)  # config first: the run can be taken up elsewhere
        rc = _run(cmd, runs / f"{spec.name}.log",
                  lambda spec=spec: (out / spec.name / "progress.json").write_text(
                      json.dumps(status(spec, runs, out), indent=1, default=float) + "\n"),
                  poll_s)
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
                    help="the logs (not committed), and runs started there by older code")
    ap.add_argument("--out", default="docs/paper_runs",
                    help="the committed runs: checkpoints, per-state tables, results")
    ap.add_argument("--poll-s", type=float, default=60.0,
                    help="wall seconds between two progress.json while a run runs")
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
    specs = [s for s in PAPER_RUNS + SIZE_RUNS
             if args.only is None or s.name in args.only.split(",")]
    rows = run_queue(specs, Path(args.runs), Path(args.out), threads=args.threads,
                     checkpoint_every_s=args.checkpoint_every_s, nice=args.nice,
                     dry_run=args.dry_run, rate_disks=args.rate_disks,
                     rate_crosses=args.rate_crosses, poll_s=args.poll_s)
    left = [r for r in rows if r["state"] != "done"]
    print(f"{len(rows) - len(left)} of {len(rows)} done; still to run: "
          f"~{sum(r['est_hours'] for r in left):.1f} h at the assumed rates")
    return 0 if all(r.get("exit", 0) == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
