"""A lab script for one campaign: manifest from the file names, run, open the results in pandas.

The videos of a campaign are named after their condition, e.g.::

    videos/eta0.45_omega2.91rpm_rep2.mp4

(any name with ``eta<number>``, ``omega<number>`` and ``rep<number>`` in it works). This script

1. builds ``manifest.csv`` from the names (the videos' paths relative to the manifest),
2. runs ``drumpiv batch`` on it through the library (``--jobs`` local processes, or a dask
   cluster with ``--scheduler``), with the shared settings of ``batch.toml``,
3. opens ``results.csv`` and the per-condition profiles of ``results.nc`` in pandas/xarray.

Run it as::

    python examples/lab_batch.py VIDEO_FOLDER --out results/ --grain-diameter 0.006 \\
        --drum-diameter 0.28 [--jobs 2] [--dry-run]

or try it on a small synthetic campaign made on the spot (a minute or two on 2 cores)::

    python examples/lab_batch.py --demo --out demo_batch/
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from pathlib import Path

import pandas as pd

from drumpiv.campaign import batch as batch
from drumpiv.campaign.executors import make_executor
from drumpiv.errors import DrumpivError

NAME = re.compile(
    r"eta(?P<eta>\d+(?:\.\d+)?).*?omega(?P<omega>\d+(?:\.\d+)?)(?:rpm)?.*?rep(?P<rep>\d+)",
    re.IGNORECASE,
)
VIDEO_SUFFIXES = {".mp4", ".avi", ".mov", ".mkv"}


def manifest_from_names(folder: Path, manifest: Path) -> pd.DataFrame:
    """One manifest row per video whose name says its condition; others are reported, skipped."""
    rows, skipped = [], []
    for f in sorted(folder.iterdir()):
        if f.suffix.lower() not in VIDEO_SUFFIXES and not f.is_dir():
            continue
        m = NAME.search(f.name)
        if not m:
            skipped.append(f.name)
            continue
        # relative to the manifest's folder, so the campaign folder can be moved as a whole
        rel = os.path.relpath(f.resolve(), manifest.parent.resolve())
        rows.append({"video": rel, "eta": float(m["eta"]), "omega_rpm": float(m["omega"]),
                     "repeat": int(m["rep"]), "notes": ""})
    if skipped:
        print(f"skipped {len(skipped)} file(s) whose name gives no eta/omega/rep: {skipped}")
    table = pd.DataFrame(rows, columns=["video", "eta", "omega_rpm", "repeat", "notes"])
    manifest.parent.mkdir(parents=True, exist_ok=True)
    table.to_csv(manifest, index=False)
    return table


def make_demo_videos(folder: Path) -> None:
    """A tiny campaign: 2 shapes x 2 speeds x 3 repeats of 0.75 s synthetic videos (k = 1)."""
    from drumpiv.synthetic.synth import SynthParams, write_synth_video

    shapes = {0.0: (26.0, 0.55, 0.32), 0.7: (33.0, 0.62, 0.25)}
    seed = 0
    for eta, (theta, zs, lam) in shapes.items():
        for w in (2.0, 4.0):
            for rep in (1, 2, 3):
                seed += 1
                name = f"eta{eta:g}_omega{w:g}rpm_rep{rep}.mp4"
                if (folder / name).exists():
                    continue
                p = SynthParams(width_px=320, height_px=320, fps=60.0, duration_s=0.75,
                                drum_diameter_m=0.28, drum_diameter_px=304.0, d_m=0.012,
                                theta_deg=theta, zs_over_h=zs, lambda_over_h=lam, k=1.0,
                                omega_rad_s=w * 2 * math.pi / 60, seed=seed)
                write_synth_video(folder / name, p, truth_path=folder / f"{name}.truth.json")
                print("wrote", folder / name)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("videos", nargs="?", type=Path, help="folder of the campaign's videos")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--grain-diameter", type=float, default=0.012)
    ap.add_argument("--drum-diameter", type=float, default=0.28)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--scheduler", default=None, help="dask scheduler address")
    ap.add_argument("--dry-run", action="store_true")
    ap.add_argument("--demo", action="store_true", help="make a small synthetic campaign first")
    args = ap.parse_args()

    folder = args.videos
    if args.demo:
        folder = args.out / "videos"
        folder.mkdir(parents=True, exist_ok=True)
        make_demo_videos(folder)
    if folder is None:
        ap.error("give the folder of videos (or --demo)")

    # 1. the manifest, from the file names; the shared settings in a TOML beside it
    manifest = args.out / "manifest.csv"
    table = manifest_from_names(folder, manifest)
    print(f"manifest: {len(table)} video(s) -> {manifest}")
    config = args.out / "batch.toml"
    config.write_text(f"grain_diameter_m = {args.grain_diameter}\n"
                      f"drum_diameter_m = {args.drum_diameter}\n"
                      "slice_width_d = 6.0\n")

    try:
        if args.dry_run:
            plan, s = batch.plan_campaign(manifest, args.out, config=config,
                                          n_workers=args.jobs)
            print(plan[["video", "status", "n_pairs", "estimated_s"]].to_string(index=False))
            print(f"about {s['estimated_s']:.0f} s on {s['n_workers']} worker(s) "
                  f"({s['speed_source']})")
            return 0
        # 2. run: every video once (cached in OUT/cache), k fitted once over all conditions
        with make_executor(jobs=args.jobs, scheduler=args.scheduler) as ex:
            res, written = batch.run_batch(manifest, args.out, config=config, executor=ex)
    except DrumpivError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1

    # 3. the results in pandas (results.csv) and xarray (results.nc, with the profiles)
    results = pd.read_csv(args.out / "results.csv")
    print(f"\nglobal k = {res.k:.3g} ({res.k_source})")
    print(results[["eta", "omega_rpm", "n_repeats", "theta_deg", "z0_over_H",
                   "lambda_over_H", "rmse_m_s"]].to_string(index=False))
    print("\nz0/H per shape (rows) and speed (columns):")
    print(results.pivot(index="eta", columns="omega_rpm", values="z0_over_H").round(3))
    failed = pd.read_csv(args.out / "failed.csv")
    if len(failed):
        print(f"\n{len(failed)} run(s) failed:\n{failed.to_string(index=False)}")

    import xarray as xr

    with xr.open_dataset(args.out / "results.nc", engine="h5netcdf") as ds:
        one = ds.isel(condition=0)
        prof = one[["vx", "vx_model"]].to_dataframe().dropna()
        print(f"\nprofile of eta={float(one.eta):g}, omega={float(one.omega_rpm):g} rpm "
              f"(first rows):\n{prof.head()}")
    print(f"\nreport: {args.out / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
