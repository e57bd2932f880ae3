"""The lab-camera robustness record: every case of tests/_robustness.py through the CLI.

For each case: make (or reuse) the video of :mod:`drumpiv.synthetic.labcam`, run ``drumpiv
calibrate``
and ``drumpiv analyze`` as a new user would, score against ``truth.json`` and write the table
stressor x metric to ``bench/robustness.md`` and every number to ``bench/robustness.json``.

Usage::

    .venv/bin/python bench/robustness.py [--fast] [--only NAME ...] [--jobs N]
                                         [--workdir DIR] [--reuse] [--merge]

``--workdir`` (default ``bench/out/robustness``, git-ignored) holds one folder per case: the
video and its truth under ``video/``, the calibration ``cal.toml`` and the outputs ``out/``.
``--reuse`` keeps the videos already made there for the same scene (they are remade if the
scene or the generator changed). Which drumpiv is judged is decided by ``PYTHONPATH``.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))

from _robustness import (  # noqa: E402
    ACCEPT,
    CACHE_DIR,
    CASES,
    REFUSAL_OK,
    RIM_TOL,
    fmt,
    run_case,
    score,
)

#: The explanation above the table (the cases, the commands, the bars, the verdicts).
HEADER = (HERE / "robustness_header.md").read_text()


def _pct(r, key, spec):
    return fmt(100 * r[key] if r.get(key) is not None else None, spec)


def table(rows: list[dict]) -> str:
    head = ("| case | stressor | size | calib / analyze exit | θ err (°) | v_x RMS (%) | "
            "z0/H err | λ/H err (%) | rim centre (% R) | rim radius (%) | H_Σ err (% H) | "
            "warnings | verdict | what failed |")
    out = [head, "|" + "---|" * 14]
    for r in rows:
        if "error" in r:
            out.append(f"| {r['case']} | | | | | | | | | | | | **ERROR** | {r['error']} |")
            continue
        why = "; ".join(r["fails"])
        if r.get("message") and r["verdict"] != "pass":
            why = (why + " — " if why else "") + r["message"][:160].replace("|", "/")
        out.append(
            f"| {r['case']} | {r['stressor']} {r['strength']} | {r['size']} | "
            f"{r['calibrate_exit']} / {fmt(r['analyze_exit'], 'd')} | "
            f"{fmt(r.get('theta_err_deg'), '+.2f')} | {_pct(r, 'profile_rms_frac', '.1f')} | "
            f"{fmt(r.get('z0_over_H_err'), '+.3f')} | {_pct(r, 'lambda_over_H_relerr', '+.0f')}"
            f" | {_pct(r, 'rim_center_err_frac', '.2f')} | {_pct(r, 'rim_radius_relerr', '+.2f')}"
            f" | {_pct(r, 'H_sigma_err_over_H', '+.1f')} | "
            f"{', '.join(map(str, r['warnings'])) or '—'} | **{r['verdict']}** | {why} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fast", action="store_true", help="only the fast cases (make test's)")
    ap.add_argument("--only", nargs="*", help="case names to run (default all)")
    ap.add_argument("--jobs", type=int, default=1, help="analyze --jobs (default 1)")
    ap.add_argument("--workdir", type=Path, default=CACHE_DIR)
    ap.add_argument("--reuse", action="store_true", help="keep videos already made")
    ap.add_argument("--out", type=Path, default=HERE / "robustness.md")
    ap.add_argument("--merge", action="store_true",
                    help="keep the other cases' rows of the existing robustness.json (re-run "
                         "a few cases without losing the rest of the table)")
    args = ap.parse_args(argv)
    cases = [c for c in CASES if (not args.fast or c.fast) and (not args.only
                                                                 or c.name in args.only)]
    rows = []
    t0 = time.perf_counter()
    for case in cases:
        print(f"{case.name} ...", flush=True)
        t1 = time.perf_counter()
        try:
            res = run_case(case, args.workdir / case.name, jobs=args.jobs, reuse=args.reuse)
            r = score(case, res)
            r.update(make_s=res["make_s"], calibrate_s=res["calibrate"]["wall_s"],
                     analyze_s=res["analyze"]["wall_s"] if res["analyze"] else None,
                     truth_roll_deg=res["truth"]["roll_deg"], fast=case.fast,
                     calibrate_stderr=res["calibrate"]["stderr"][-800:],
                     analyze_stderr=(res["analyze"] or {}).get("stderr", "")[-800:])
        except Exception as exc:  # one broken case must not lose the others' numbers
            traceback.print_exc()
            r = {"case": case.name, "error": f"{type(exc).__name__}: {exc}"}
        r["wall_s"] = time.perf_counter() - t1
        rows.append(r)
        print(f"  {r.get('verdict', 'ERROR')}: {'; '.join(r.get('fails', [])) or ''} "
              f"({r['wall_s']:.0f} s)", flush=True)
    if args.merge and args.out.with_suffix(".json").exists():
        old = {r["case"]: r for r in json.loads(args.out.with_suffix(".json").read_text())}
        old.update({r["case"]: r for r in rows})
        order = [c.name for c in CASES]
        rows = sorted(old.values(), key=lambda r: order.index(r["case"])
                      if r["case"] in order else len(order))
    from drumpiv import __version__

    n_pass = sum(1 for r in rows if r.get("passed"))
    md = [HEADER, f"## Results: {n_pass} of {len(rows)} cases pass", "", table(rows), "",
          f"drumpiv {__version__} (from `{Path(sys.modules['drumpiv'].__file__).parent}`), "
          f"Python {platform.python_version()}, {platform.machine()}, "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, total "
          f"{time.perf_counter() - t0:.0f} s (`--jobs {args.jobs}`"
          + (", videos reused" if args.reuse else "") + "). Acceptable warning codes per "
          "stressor: " + "; ".join(f"{k}: {', '.join(v) or '—'}" for k, v in ACCEPT.items()
                                   if k != "bad_day")
          + f"; refusal accepted for: {', '.join(sorted(REFUSAL_OK))}. Rim bar {RIM_TOL:.1%}.",
          ""]
    args.out.write_text("\n".join(md))
    args.out.with_suffix(".json").write_text(json.dumps(rows, indent=1, default=str) + "\n")
    print(f"wrote {args.out} ({n_pass}/{len(rows)} pass)")
    return 0 if n_pass == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
