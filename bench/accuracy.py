"""The project's accuracy record: the slow known-truth cases through `drumpiv analyze`.

Runs every case of tests/_accuracy.py (SYNTH_SLOW, DEM_SLOW; the same cases as
tests/test_regression_slow.py), scores each against its truth.json and writes
``bench/accuracy.md`` (the table) and ``bench/accuracy.json`` (every number).

Per case: theta error, v_x(z) RMS error as % of max|v| over 0.05 H <= z <= 0.92 H, z0/H and
lambda/H errors; recorded but held to no bar, the top bins (centre in 0.92-1.0 H): the
signed error of the worst of them against the model, the grain-centre truth and the texture
truth of truth.json (``top_bin_errors``; "—" where the case has no such truth). For DEM
cases the reference z0/H and lambda/H are those of the model fitted
to the DEM's own profile (k fitted, xi = 2); `analyze` is then run with that k, so the errors
are what the video and PIV add.

Each case runs in pair mode (``analyze --mode pairs``, the default); the cases of
``ENSEMBLE_CASES`` (the synthetic ones) run in ensemble mode too (``--mode ensemble``, issue
#15), scored the same way, one row per mode (``mode`` column). Where both modes ran, the
ensemble row also compares its fluctuation RMS with the pair mode's std in the bins the
pairs resolve (``fluctuation_comparison``).

Usage::

    .venv/bin/python bench/accuracy.py [--only NAME ...] [--jobs N] [--workdir DIR [--reuse]]
                                       [--modes pairs ensemble]
    .venv/bin/python bench/accuracy.py --make-only --workdir DIR   # videos only
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import tempfile
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))

from _accuracy import (  # noqa: E402
    DEM_PROFILE_RMS_TOL,
    DEM_SLOW,
    ENSEMBLE_CASES,
    SYNTH_SLOW,
    dem_model_truth,
    failures,
    fluctuation_comparison,
    make_video,
    run_analyze,
    score,
)


def run_case(case, workdir: Path, jobs: int, reuse: bool = False, mode: str = "pairs") -> dict:
    t0 = time.perf_counter()
    video, truth = make_video(case, workdir, reuse=reuse)
    t_make = time.perf_counter() - t0
    model_truth = None
    k = None
    if case.kind == "dem":
        model_truth = dem_model_truth(truth)
        k = model_truth["k"]
    t1 = time.perf_counter()
    out = workdir / ("out" if mode == "pairs" else f"out-{mode}")
    fit, prof = run_analyze(video, truth, out, k=k, jobs=jobs,
                            include_non_rolling=case.kind == "dem", mode=mode)
    t_an = time.perf_counter() - t1
    s = score(fit, prof, truth, model_truth)
    done = workdir / "dem" / "run_complete.json"
    if done.exists():  # the DEM run's own cost (make_s is ~0 when it was reused)
        s.update({f"dem_{k}": v for k, v in json.loads(done.read_text()).items()})
    tol = DEM_PROFILE_RMS_TOL if case.kind == "dem" else 0.05
    s["fails"] = failures(s, profile_tol=tol, model=case.kind == "synth")
    if mode != "pairs" and (workdir / "out" / "profile.csv").exists():
        import pandas as pd

        pairs = pd.read_csv(workdir / "out" / "profile.csv")
        s.update(fluctuation_comparison(pairs, prof, truth["H_m"]))
    s.update(name=case.name, kind=case.kind, mode=mode, k=k if k is not None else truth.get("k"),
             n_frames=truth["n_frames"], fps=truth["fps"],
             size=f"{truth.get('image_shape', [truth.get('height_px'), truth.get('width_px')])}",
             d_px=truth["d_m"] * truth["px_per_m"], make_s=t_make, analyze_s=t_an,
             eta=truth.get("eta"), omega_rpm=truth["omega_rpm"], rotation=truth["rotation"],
             H_over_R=truth["H_m"] / truth["R_m"])
    return s


def _fmt(v, spec):
    try:
        return format(v, spec)
    except (TypeError, ValueError):
        return "—"


def _pct(frac) -> str:
    """A fraction as a signed percentage; "—" where there is none (no such truth)."""
    try:
        v = 100.0 * float(frac)
    except (TypeError, ValueError):
        return "—"
    return f"{v:+.1f}" if math.isfinite(v) else "—"


def table(rows: list[dict]) -> str:
    head = ("| case | mode | kind | η | Ω rpm | sense | H/R | frames | d px | regime (θ std °) | "
            "θ err (°) | v_x RMS (% max\\|v\\|) | z0/H err | λ/H err (%) | k | "
            "top bins vs model / centres / texture (% max\\|v\\|) | "
            "fluct. RMS ens/pairs (median, worst) | pass |")
    lines = [head, "|" + "---|" * 18]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['name']} | {r.get('mode', '')} | {r.get('kind', '')} "
                         "| | | | | | | | | | | | | | | "
                         f"**failed to run**: {r['error']} |")
            continue
        ok = "yes" if not r["fails"] else "no: " + "; ".join(r["fails"])
        lam = 100 * r["lambda_over_H_relerr"] if "lambda_over_H_relerr" in r else None
        top = " / ".join(_pct(r.get(f"top_bin_worst_err_{t}")) for t in ("model", "centres",
                                                                           "texture"))
        fl = (f"{_fmt(r['fluct_ratio_median'], '.2f')}, {_fmt(r['fluct_ratio_worst'], '.2f')}"
              if "fluct_ratio_median" in r else "—")
        lines.append(
            f"| {r['name']} | {r.get('mode', 'pairs')} | {r['kind']} | "
            f"{_fmt(r['eta'], '.2g')} | {r['omega_rpm']:.3g} | "
            f"{r['rotation']} | {r['H_over_R']:.2f} | {r['n_frames']} | {r['d_px']:.1f} | "
            f"{r.get('regime')} ({_fmt(r.get('truth_theta_std_deg'), '.2f')}) | "
            f"{r['theta_err_deg']:+.3f} | {100 * r['profile_rms_frac']:.2f} | "
            f"{_fmt(r.get('z0_over_H_err'), '+.4f')} | "
            f"{_fmt(lam, '+.1f')} | {_fmt(r['k'], '.3g')} | {top} | {fl} | {ok} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", help="case names to run (default all)")
    ap.add_argument("--jobs", type=int, default=0, help="analyze worker processes (0: all cores)")
    ap.add_argument("--workdir", type=Path, default=None, help="keep videos and outputs here")
    ap.add_argument("--out", type=Path, default=HERE / "accuracy.md")
    ap.add_argument("--reuse", action="store_true",
                    help="keep videos and DEM runs already complete in --workdir")
    ap.add_argument("--modes", nargs="+", default=["pairs", "ensemble"],
                    choices=["pairs", "ensemble"],
                    help="analyze modes to run (ensemble only on the cases of ENSEMBLE_CASES)")
    ap.add_argument("--make-only", action="store_true",
                    help="only make the videos (and DEM runs); no analysis, no table")
    args = ap.parse_args(argv)
    cases = [c for c in SYNTH_SLOW + DEM_SLOW if not args.only or c.name in args.only]
    base = args.workdir or Path(tempfile.mkdtemp(prefix="drumpiv-accuracy-"))
    rows = []
    t0 = time.perf_counter()
    for case in cases:
        print(f"{case.name} ...", flush=True)
        if args.make_only:
            make_video(case, base / case.name, reuse=args.reuse)
            continue
        modes = [m for m in args.modes if m == "pairs" or case.name in ENSEMBLE_CASES]
        for mode in modes:
            try:
                r = run_case(case, base / case.name, args.jobs, reuse=args.reuse, mode=mode)
            except Exception as exc:  # one failed case must not lose the others' numbers
                traceback.print_exc()
                r = {"name": case.name, "kind": case.kind, "mode": mode,
                     "error": f"{type(exc).__name__}: {exc}"}
            rows.append(r)
            print(json.dumps({k: v for k, v in r.items() if not isinstance(v, list)},
                             default=str), flush=True)
    if args.make_only:
        print(f"videos in {base}")
        return 0
    from drumpiv import __version__

    md = [
        "# Accuracy on known truth",
        "",
        "Written by `bench/accuracy.py` (the cases of `tests/_accuracy.py`, also run by "
        "`pytest -m slow tests/test_regression_slow.py`). Bars: θ within 0.3°, v_x RMS ≤ 5 % "
        "of max|v| over 0.05 H ≤ z ≤ 0.92 H (8 % for DEM videos against the DEM's own "
        "profile), z0/H within 0.03, λ/H within 20 % (synthetic videos, true k). For DEM "
        "rows z0/H and λ/H are compared with the model fitted to the DEM's own profile (k "
        "fitted there, then given to `analyze`); they are recorded, not held to the bars. "
        "Top bins (recorded, no bar): of the bins with centre in 0.92–1.0 H, the signed "
        "error of the worst against the model (synthetic videos), the grain-centre truth "
        "(`truth_centres_*`; for DEM videos the DEM's own grain-centre profile) and the "
        "texture truth (`truth_texture_*`, synthetic videos), each averaged over the "
        "measured bin's span, in % of max|v| over the whole bed (`top_bin_errors` in "
        "`tests/_accuracy.py`; per-bin values in `bench/accuracy.json`); a truth not "
        "defined there is \"—\". `mode`: `analyze --mode` (pairs: PIV pair by pair; "
        "ensemble: the correlation maps summed over the pairs, `docs/ensemble.md`), the "
        "same video and scores. Fluct. RMS: ensemble rows, the ensemble's v_x fluctuation RMS "
        "over the pair mode's v_x std of the vectors in the 0.5 d bins the pairs resolve "
        "(std ≥ 3× the median std below 0.6 H), median and the ratio farthest from 1 "
        "(`fluctuation_comparison`).",
        "",
        table(rows),
        "",
        f"drumpiv {__version__}, Python {platform.python_version()}, {platform.machine()}, "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, total "
        f"{time.perf_counter() - t0:.0f} s (`--jobs {args.jobs}`"
        + (", complete videos and DEM runs in `--workdir` reused" if args.reuse else "") + ").",
        "",
        "Per-case timings (video or DEM run, analysis) and every score are in "
        "`bench/accuracy.json`.",
        "",
    ]
    args.out.write_text("\n".join(md))
    args.out.with_suffix(".json").write_text(json.dumps(rows, indent=2, default=str) + "\n")
    print(f"wrote {args.out}")
    return 0 if all("error" not in r and not r["fails"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
