"""Throughput and memory of `drumpiv analyze` on 720p 60 fps video, beside OpenPIV's windef.

Run: ``.venv/bin/python bench/bench_analyze.py [--seconds 2 6] [--jobs 2] [--windef-pairs 4]``

For each length it writes a 1280x720, 60 fps synthetic drum video (``drumpiv.synth``, the default
drum: half full, 12 mm grains of ~27 px, 4 rpm), then runs ``drumpiv analyze`` on it in a child
process with ``--jobs`` workers and reports:

* frame pairs per second of the whole analysis (decoding, surface per frame, PIV in Sigma,
  accumulation; from ``run.json``) and the wall time of the command (start-up and figures too);
* the peak resident memory of the largest process (the CLI or one of its workers), which must
  not grow with the number of frames;

and, on pairs of the same video, OpenPIV's own full-frame ``windef`` (64/32/16 px, 50 % overlap),
in this process, one core, as the baseline. The machine load is printed: the CPU may be shared.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _make_video(folder: Path, seconds: float) -> tuple[Path, dict]:
    from drumpiv.synth import SynthParams, write_synth_video

    path = folder / f"synth_720p_{seconds:g}s.mp4"
    truth = write_synth_video(path, SynthParams(duration_s=seconds, seed=4))
    return path, truth


def _run_analyze(video: Path, out: Path, jobs: int) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "drumpiv.cli",
        "analyze",
        str(video),
        "--out",
        str(out),
        "--drum-diameter",
        "0.28",
        "--grain-diameter",
        "0.012",
        "--omega-rpm",
        "4",
        "--jobs",
        str(jobs),
        "--no-figures",
    ]
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"analyze failed ({res.returncode}):\n{res.stderr[-2000:]}")
    peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    run = json.loads((out / "run.json").read_text())
    return {
        "wall_s": wall,
        "pairs": run["timings"]["pairs"],
        "pairs_per_s": run["timings"]["pairs_per_s"],
        "measure_s": run["timings"]["measure_s"],
        "pass_pairs_per_s": run["timings"]["pass_pairs_per_s"],
        # ru_maxrss of children is the max over every waited-for descendant; it only grows, so
        # a later, longer run reports its own peak only if it is higher (that is the question).
        "peak_rss_mb": max(peak_kb, before) / 1024,
    }


def _windef(video: Path, n_pairs: int) -> float:
    """CPU seconds per pair of OpenPIV's windef on full frames of the video (one core)."""
    from openpiv.settings import PIVSettings as OpenPIVSettings

    from drumpiv.piv import windef_reference
    from drumpiv.video import open_frames

    src = open_frames(video)
    frames = [f for _, f in src.iter_range(0, n_pairs + 1)]
    ref = OpenPIVSettings()
    ref.windowsizes, ref.overlap, ref.num_iterations = (64, 32, 16), (32, 16, 8), 3
    ref.max_filter_iteration = 100
    cpu = time.process_time()
    with contextlib.redirect_stdout(io.StringIO()):
        for a, b in zip(frames[:-1], frames[1:], strict=True):
            windef_reference(a, b, ref)
    return (time.process_time() - cpu) / n_pairs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, nargs="+", default=[2.0, 6.0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--windef-pairs", type=int, default=4)
    ap.add_argument("--workdir", type=Path, default=None)
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    tmp = args.workdir or Path(tempfile.mkdtemp(prefix="drumpiv_bench_"))
    tmp.mkdir(parents=True, exist_ok=True)
    print(f"machine: {os.cpu_count()} cores, load (1 min) {os.getloadavg()[0]:.2f}")
    rows = []
    video = None
    for sec in sorted(args.seconds):
        video, truth = _make_video(tmp, sec)
        r = _run_analyze(video, tmp / f"out_{sec:g}s", args.jobs)
        rows.append((sec, truth["n_frames"], r))
        print(
            f"analyze {sec:g} s ({truth['n_frames']} frames 1280x720 @60 fps, jobs={args.jobs}): "
            f"{r['pairs']} pairs in {r['measure_s']:.1f} s = {r['pairs_per_s']:.1f} pairs/s "
            f"(real time = 60), streaming pass alone {r['pass_pairs_per_s']:.1f} pairs/s; "
            f"command wall {r['wall_s']:.1f} s; "
            f"peak RSS {r['peak_rss_mb']:.0f} MB"
        )
    cpu_windef = _windef(video, args.windef_pairs)
    print(
        f"openpiv windef 64/32/16 50 % overlap, full frame, 1 core: {cpu_windef * 1e3:.0f} ms/pair"
        f" = {1 / cpu_windef:.2f} pairs/s/core, {args.jobs / cpu_windef:.2f} pairs/s on "
        f"{args.jobs} cores (ideal scaling)"
    )
    best = rows[-1][2]["pass_pairs_per_s"]
    print(f"ratio analyze pass / windef (same cores): {best / (args.jobs / cpu_windef):.0f}x")
    if len(rows) > 1:
        a, b = rows[0][2]["peak_rss_mb"], rows[-1][2]["peak_rss_mb"]
        print(f"peak memory {rows[0][1]} -> {rows[-1][1]} frames: {a:.0f} -> {b:.0f} MB")
    print(f"load (1 min) at the end {os.getloadavg()[0]:.2f}; files in {tmp}")


if __name__ == "__main__":
    main()
