"""Speed and memory of the whole `drumpiv analyze` command, beside OpenPIV's windef, same run.

Run (2 cores, an otherwise idle machine)::

    .venv/bin/python bench/bench_analyze.py --workdir bench/out/analyze
    .venv/bin/python bench/bench_analyze.py --workdir bench/out/analyze --quick   # 720p only

The videos are drawn by :mod:`drumpiv.synthetic.labcam` (its own grains, light and rim, not
drumpiv's
renderers) and written as H.264 (libx264, CRF 18, a key frame every second), the codec cameras
write: 1280x720 and 1920x1080 at 60 fps, a 0.28 m drum 30 % full (h/R = 0.75) of 14 mm grains
(30 px at 720p, 45 px at 1080p), 4 rpm. They are kept in ``--workdir`` and reused.

For each video ``drumpiv analyze`` runs as a user runs it (``--drum-diameter``, the rim found
from the video; ``--jobs 2``, figures included) in a child process, and the bench reports:

* the whole command's wall time, process start to exit, and frame pairs per second from it
  (the issue's bar: >= 120 at 720p, >= 60 at 1080p; real time is 60);
* the stages of ``run.json["timings"]`` (start-up, drum, decode, surface, PIV, figures...);
* the peak resident memory of the largest process (the CLI or a worker; shared frame slots
  count in every process that reads them) and the peak proportional total (PSS summed over
  the processes: what the machine really gives), sampled from ``/proc`` every 50 ms;
* the same for ``--mode ensemble`` (the issue #15 bar: >= 10x the pair mode's throughput);
* OpenPIV's ``windef`` (64/32/16 px, 50 % overlap, 3 passes, full frame, one core) on pairs of
  the same videos in this process, one per resolution, and two ratios: **one process**
  (windef's CPU time per pair over the command's wall time per pair: issue #24's definition,
  bars >= 130x at 720p and >= 185x at 1080p) and **windef on the jobs' cores** (windef's rate
  times the cores, ideal scaling: the README's older definition, half the first on 2 cores);
* with ``--old-tree DIR`` the same command from another source tree (a worktree of the old
  main) on the same video right after, so old and new are measured in one run;
* the 1-min load average before and after every run, and the CPU busy fraction over the 2 s
  before it: the bench waits (up to 3 min) for the machine to fall idle (load under
  ``--wait-idle``, 0.5, or nothing running: the 1-min average keeps the bench's own previous
  run for minutes) and marks a run that starts on a busy machine LOADED.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

#: (name, width, height, seconds): the videos of the full run.
VIDEOS = [
    ("720p_2s", 1280, 720, 2.0),
    ("720p_10s", 1280, 720, 10.0),
    ("720p_20s", 1280, 720, 20.0),
    ("720p_60s", 1280, 720, 60.0),
    ("1080p_2s", 1920, 1080, 2.0),
    ("1080p_10s", 1920, 1080, 10.0),
    ("1080p_20s", 1920, 1080, 20.0),
    ("1080p_60s", 1920, 1080, 60.0),
]
QUICK = {"720p_2s", "720p_10s", "720p_20s"}
#: The record of issue #24: 2, 20 and 60 s at 720p and 1080p.
RECORD = ("720p_2s", "720p_20s", "720p_60s", "1080p_2s", "1080p_20s", "1080p_60s")


def make_video(folder: Path, name: str, width: int, height: int, seconds: float) -> Path:
    """The labcam drum video ``name`` in ``folder`` (drawn once, then reused)."""
    from drumpiv.synthetic.labcam import LabScene, write_lab_video

    path = folder / f"{name}.mp4"
    if path.is_file() and (folder / f"{name}.truth.json").is_file():
        return path
    scene = LabScene(width_px=width, height_px=height, fps=60.0, duration_s=seconds,
                     grain_diameter_m=0.014, h_over_r=0.75, crf=18, gop=60)
    t0 = time.perf_counter()
    write_lab_video(path, scene, truth_path=folder / f"{name}.truth.json")
    print(f"  drew {path.name} in {time.perf_counter() - t0:.0f} s", flush=True)
    return path


def _descendants(pid: int) -> list[int]:
    kids = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            kids.setdefault(ppid, []).append(int(d.name))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(kids.get(p, []))
    return out


def _kb(text: str, key: str) -> int:
    for line in text.splitlines():
        if line.startswith(key):
            return int(line.split()[1])
    return 0


class MemorySampler:
    """Peak RSS of the largest process and peak summed PSS of a process tree (``/proc``)."""

    def __init__(self, pid: int, every_s: float = 0.05):
        self.pid, self.every_s = pid, every_s
        self.peak_rss_kb = self.peak_pss_kb = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            pss = 0
            for p in _descendants(self.pid):
                try:
                    status = Path(f"/proc/{p}/status").read_text()
                    rollup = Path(f"/proc/{p}/smaps_rollup").read_text()
                except OSError:
                    continue
                self.peak_rss_kb = max(self.peak_rss_kb, _kb(status, "VmHWM:"))
                pss += _kb(rollup, "Pss:")
            self.peak_pss_kb = max(self.peak_pss_kb, pss)
            time.sleep(self.every_s)

    def stop(self):
        self._stop.set()
        self._thread.join()


def run_analyze(video: Path, out: Path, *, jobs: int, mode: str, tree: Path | None = None) -> dict:
    """``drumpiv analyze`` on ``video`` in a child process: wall time, memory, run.json, and
    the load average just before and just after. ``tree``: run the code of that source tree
    (its folder holding ``drumpiv/``, put first on ``PYTHONPATH``) instead of this one."""
    cmd = [sys.executable, "-m", "drumpiv.cli", "analyze", str(video), "--out", str(out),
           "--drum-diameter", "0.28", "--grain-diameter", "0.014", "--omega-rpm", "4",
           "--jobs", str(jobs), "--mode", mode, "-q"]
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = str(Path(tree).resolve())
    busy_before = cpu_busy(2.0)
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)
    mem = MemorySampler(proc.pid)
    stdout, stderr = proc.communicate()
    wall = time.perf_counter() - t0
    mem.stop()
    load_after = os.getloadavg()[0]
    if proc.returncode != 0:
        raise SystemExit(f"analyze failed ({proc.returncode}):\n{stderr[-3000:]}")
    run = json.loads((out / "run.json").read_text())
    pairs = run["timings"]["pairs"]
    return {"command": " ".join(cmd[1:]), "wall_s": wall, "pairs": pairs,
            "pairs_per_s": pairs / wall, "peak_rss_mb": mem.peak_rss_kb / 1024,
            "peak_pss_mb": mem.peak_pss_kb / 1024, "timings": run["timings"],
            "load_before": load_before, "load_after": load_after,
            "cpu_busy_before": busy_before,
            "code": "this tree" if tree is None else str(tree)}


def windef_cpu_s_per_pair(video: Path, n_pairs: int) -> float:
    """CPU seconds per pair of OpenPIV's windef on full frames of ``video`` (one core)."""
    from openpiv.settings import PIVSettings as OpenPIVSettings

    from drumpiv.camera.video import open_frames
    from drumpiv.piv.strip import windef_reference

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


def _stages(t: dict) -> str:
    st = t.get("stages", {})
    keys = ("drum_s", "sampling_s", "pass_s", "decode_s", "surface_s", "strip_s",
            "correlation_s", "validation_s", "transfer_s")
    parts = [f"startup {t.get('startup_s', float('nan')):.2f}"]
    parts += [f"{k[:-2]} {st[k]:.2f}" for k in keys if k in st]
    parts += [f"outputs {t.get('outputs_s', 0):.2f}", f"figures {t.get('figures_s', 0):.2f}"]
    return ", ".join(parts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", type=Path, default=Path("bench/out/analyze"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--windef-pairs", type=int, default=4)
    ap.add_argument("--quick", action="store_true", help="720p 2/10/20 s only")
    ap.add_argument("--only", nargs="+", default=None, help="names of VIDEOS to run")
    ap.add_argument("--no-ensemble", action="store_true")
    ap.add_argument("--json", type=Path, default=None, help="write every number here")
    ap.add_argument("--draw-only", action="store_true", help="draw the videos, then stop")
    ap.add_argument("--old-tree", type=Path, default=None,
                    help="also run the code of this source tree (e.g. a worktree of the old "
                         "main) on each video, right after this tree's run")
    ap.add_argument("--wait-idle", type=float, default=0.5,
                    help="before each run wait (up to 2 min) for the 1-min load to fall "
                         "below this; a run that starts above it is marked LOADED")
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    wd = args.workdir
    wd.mkdir(parents=True, exist_ok=True)
    videos = [v for v in VIDEOS if (not args.quick or v[0] in QUICK)
              and (args.only is None or v[0] in args.only)]
    print("drawing the videos (labcam, H.264) where missing ...", flush=True)
    paths = {name: make_video(wd, name, w, h, s) for name, w, h, s in videos}
    if args.draw_only:
        return
    print(f"machine: {os.cpu_count()} cores, load (1 min) {os.getloadavg()[0]:.2f}", flush=True)
    rows = []
    trees = [None] + ([args.old_tree] if args.old_tree else [])
    # one run of each tree first, not recorded: numba's caches compiled, the files in the
    # page cache, for old and new alike
    shortest = min(videos, key=lambda v: v[3] * v[1])[0]
    for tree in trees:
        run_analyze(paths[shortest], wd / "out_warmup", jobs=args.jobs, mode="pairs", tree=tree)
    for name, _, _, sec in videos:
        for mode in ("pairs",) + (() if args.no_ensemble else ("ensemble",)):
            for tree in trees:
                _wait_idle(args.wait_idle)
                tag = "new" if tree is None else "old"
                r = run_analyze(paths[name], wd / f"out_{name}_{mode}_{tag}", jobs=args.jobs,
                                mode=mode, tree=tree)
                # loaded: something else ran just before (the 1-min load alone still holds
                # the bench's previous run for minutes)
                r.update(name=name, mode=mode, seconds=sec, tag=tag,
                         loaded=r["load_before"] > args.wait_idle
                         and r["cpu_busy_before"] > 0.03)
                rows.append(r)
                print(f"{name} {mode:8s} {tag}: {r['pairs']} pairs, command {r['wall_s']:.2f} s"
                      f" = {r['pairs_per_s']:.1f} pairs/s; peak RSS {r['peak_rss_mb']:.0f} MB "
                      f"(largest process), PSS total {r['peak_pss_mb']:.0f} MB; load "
                      f"{r['load_before']:.2f} -> {r['load_after']:.2f} (CPU busy before "
                      f"{100 * r['cpu_busy_before']:.0f} %)"
                      + (" LOADED: not a figure" if r["loaded"] else ""), flush=True)
                print(f"    {_stages(r['timings'])}", flush=True)
    # windef on the same frames of each resolution, one process (the definition)
    windef = {}
    for res in sorted({n.split("_")[0] for n in paths}):
        base = next(p for n, p in paths.items() if n.startswith(res + "_"))
        _wait_idle(args.wait_idle)
        load = os.getloadavg()[0]
        windef[res] = windef_cpu_s_per_pair(base, args.windef_pairs)
        print(f"openpiv windef 64/32/16, 50 % overlap, full frame of {base.name}: "
              f"{windef[res] * 1e3:.0f} ms CPU/pair, one process (load {load:.2f})")
    for r in rows:
        w = windef[r["name"].split("_")[0]]
        # one process: windef's time per pair over the command's wall time per pair
        r["ratio_one_process"] = w * r["pairs_per_s"]
        # two cores: windef given all the jobs' cores, scaling ideally (the README's older one)
        r["ratio_to_windef"] = r["pairs_per_s"] / (args.jobs / w)
        ens = next((e for e in rows if e["name"] == r["name"] and e["mode"] == "ensemble"
                    and e["tag"] == r["tag"]), None)
        if r["mode"] == "pairs" and ens:
            r["ensemble_speedup"] = ens["pairs_per_s"] / r["pairs_per_s"]
        print(f"  {r['name']} {r['mode']:8s} {r['tag']}: {r['ratio_one_process']:.0f}x windef "
              f"(one process), {r['ratio_to_windef']:.0f}x (windef on {args.jobs} cores)"
              + (f"; ensemble {r['ensemble_speedup']:.2f}x pairs" if "ensemble_speedup" in r
                 else ""))
    print(f"load (1 min) at the end {os.getloadavg()[0]:.2f}")
    if args.json:
        args.json.write_text(json.dumps({"windef_cpu_s_per_pair": windef, "rows": rows},
                                        indent=1, default=str))


def cpu_busy(window_s: float = 3.0) -> float:
    """Fraction of the machine's CPU time spent busy over the next ``window_s`` (/proc/stat)."""
    def read():
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
        idle = v[3] + v[4]  # idle + iowait
        return sum(v), idle

    t0, i0 = read()
    time.sleep(window_s)
    t1, i1 = read()
    return 1.0 - (i1 - i0) / max(t1 - t0, 1)


def _wait_idle(limit: float, max_wait_s: float = 180.0) -> None:
    """Wait until the machine is idle: the 1-min load average below ``limit``, or (the bench's
    own previous run still in that average, which decays over minutes) nothing running, i.e.
    the CPU busy under 3 % over 3 s after at least 30 s of waiting; at most ``max_wait_s``."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < max_wait_s:
        if os.getloadavg()[0] < limit:
            return
        if time.perf_counter() - t0 >= 30.0 and cpu_busy() < 0.03:
            return
        time.sleep(2.0)


if __name__ == "__main__":
    main()
