"""The lab-camera robustness record: every case of tests/_robustness.py through the CLI.

For each case: make (or reuse) the video of :mod:`drumpiv.synthetic.labcam`, run ``drumpiv
calibrate``
and ``drumpiv analyze`` as a new user would, score against ``truth.json`` and write the table
stressor x metric to ``bench/robustness.md`` and every number to ``bench/robustness.json``.

Usage::

    .venv/bin/python bench/robustness.py [--fast] [--only NAME ...] [--jobs N]
                                         [--workdir DIR] [--reuse] [--merge]
    .venv/bin/python bench/robustness.py --random fast|slow [--jobs N] [--reuse]

``--random`` runs the random stressor suite instead (issue #19: every stressor drawn at once,
30 fixed seeds for ``fast``, 200 for ``slow``), writes ``bench/robustness_random.json`` and the
section "Random scenes" of ``bench/robustness.md`` (the one-at-a-time table is kept from
``bench/robustness.json``); ``slow`` writes ``bench/robustness_random_slow.json`` and ``.md``.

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
    RANDOM_FAST,
    RANDOM_PASS_FRACTION,
    RANDOM_SLOW,
    REFUSAL_OK,
    RIM_TOL,
    describe,
    fmt,
    random_summary,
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


def random_section(rows: list[dict], note: str) -> str:
    """The "Random scenes" section: the acceptance, the verdicts, the stressors of the scenes
    that did not pass, and one line per scene not within the bars."""
    sm = random_summary(rows)
    out = ["## Random scenes (issue #19)", "",
           f"Every stressor drawn at once from a fixed seed "
           f"(`drumpiv.synthetic.labcam.random_scene`; `tests/_robustness.py` "
           f"`RANDOM_FAST`/`RANDOM_SLOW`). Acceptance: at least {RANDOM_PASS_FRACTION:.0%} "
           "of the scenes within every bar, every other one refused or warned with a code "
           "that names its cause, none silently wrong (FAIL) or crashed (ERROR).", "",
           f"**{sm['within_bars']} of {sm['n']} scenes within the bars "
           f"({100 * sm['within_bars_fraction']:.0f} %)**; verdicts: "
           + ", ".join(f"{k} {v}" for k, v in sorted(sm["verdicts"].items()))
           + f"; silently wrong or crashed: {sm['silently_wrong']}.", "",
           "| stressor | strong (≥ 0.5) in scenes | of which not within the bars | rate |",
           "|---|---|---|---|"]
    for name, b in sorted(sm["by_stressor"].items(),
                          key=lambda kv: -(kv[1]["not_passed_rate_when_strong"] or 0)):
        rate = b["not_passed_rate_when_strong"]
        out.append(f"| {name} | {b['strong_in_scenes']} | {b['strong_in_not_passed']} | "
                   f"{fmt(None if rate is None else 100 * rate, '.0f')} % |")
    out += ["", "| scene | size | verdict | strong stressors | what failed |",
            "|---|---|---|---|---|"]
    for r in rows:
        if r.get("verdict") == "pass":
            continue
        strong = ", ".join(k for k, v in sorted(r.get("strengths", {}).items()) if v >= 0.5)
        why = "; ".join(r.get("fails", []))
        if r.get("message"):
            why = (why + " — " if why else "") + r["message"][:160]
        why = why.replace("|", "/") or r.get("error", "")
        out.append(f"| {r['case']} | {r.get('size', '')} | **{r.get('verdict', 'ERROR')}** | "
                   f"{strong or '—'} | {why} |")
    return "\n".join(out + ["", note, ""])


def _run_rows(cases, args) -> list[dict]:
    rows = []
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
    return rows


def _stamp(t0: float, args) -> str:
    from drumpiv import __version__

    return (f"drumpiv {__version__} (from `{Path(sys.modules['drumpiv'].__file__).parent}`), "
            f"Python {platform.python_version()}, {platform.machine()}, "
            f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, total "
            f"{time.perf_counter() - t0:.0f} s (`--jobs {args.jobs}`"
            + (", videos reused" if args.reuse else "") + ")")


def _merged(old_rows: list[dict], new_rows: list[dict], cases) -> list[dict]:
    """``old_rows`` with the cases of ``new_rows`` replaced, in the order of ``cases`` (rows of
    cases no longer listed last)."""
    by_case = {r["case"]: r for r in old_rows}
    by_case.update({r["case"]: r for r in new_rows})
    order = [c.name for c in cases]
    return sorted(by_case.values(), key=lambda r: order.index(r["case"])
                  if r["case"] in order else len(order))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fast", action="store_true", help="only the fast cases (make test's)")
    ap.add_argument("--only", nargs="*",
                    help="case names to run (default all); with --random and without --merge "
                         "the scenes are printed and the record files are left as they are")
    ap.add_argument("--jobs", type=int, default=1, help="analyze --jobs (default 1)")
    ap.add_argument("--workdir", type=Path, default=CACHE_DIR)
    ap.add_argument("--reuse", action="store_true", help="keep videos already made")
    ap.add_argument("--out", type=Path, default=HERE / "robustness.md")
    ap.add_argument("--merge", action="store_true",
                    help="keep the other cases' rows of the existing robustness.json (re-run "
                         "a few cases without losing the rest of the table)")
    ap.add_argument("--random", choices=["fast", "slow"],
                    help="run the random stressor suite (30 or 200 fixed seeds) instead")
    args = ap.parse_args(argv)
    # the slow suite (200 scenes) has its own record files, beside the fast one's section
    random_json = args.out.with_name("robustness_random.json" if args.random != "slow"
                                     else "robustness_random_slow.json")
    if args.random == "slow" and args.out == HERE / "robustness.md":
        args.out = HERE / "robustness_random_slow.md"
    if args.random:
        t0 = time.perf_counter()
        scenes = RANDOM_FAST if args.random == "fast" else RANDOM_SLOW
        if args.only:
            scenes = [c for c in scenes if c.name in args.only]
            if not scenes:
                ap.error(f"--only: none of {args.only} is a scene of --random {args.random}")
        rows = _run_rows(scenes, args)
        if args.only and not args.merge:
            # a few scenes are a check, not the record: print them and leave the files alone
            for r in rows:
                print(r["case"], describe(r))
            return 0
        if args.merge and random_json.exists():
            rows = _merged(json.loads(random_json.read_text())["rows"], rows,
                           RANDOM_FAST if args.random == "fast" else RANDOM_SLOW)
        note = _stamp(t0, args) + f", `--random {args.random}`."
        random_json.write_text(json.dumps({"note": note, "rows": rows}, indent=1,
                                          default=str) + "\n")
        if args.random == "slow":
            text = ("# The random stressor suite, slow (`make test-slow`'s 200 scenes)\n\n"
                    "The cases, the bars and the verdicts: [robustness.md](robustness.md).\n\n")
        else:
            text = args.out.read_text() if args.out.exists() else HEADER
            text = text.split("## Random scenes (issue #19)")[0].rstrip("\n") + "\n\n"
        args.out.write_text(text + random_section(rows, note))
        sm = random_summary(rows)
        print(f"wrote {args.out}: {sm['within_bars']}/{sm['n']} random scenes within the bars")
        return 0 if sm["within_bars_fraction"] >= RANDOM_PASS_FRACTION else 1
    cases = [c for c in CASES if (not args.fast or c.fast) and (not args.only
                                                                 or c.name in args.only)]
    t0 = time.perf_counter()
    rows = _run_rows(cases, args)
    if args.merge and args.out.with_suffix(".json").exists():
        rows = _merged(json.loads(args.out.with_suffix(".json").read_text()), rows, CASES)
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
    if random_json.exists():  # keep the random suite's section
        rec = json.loads(random_json.read_text())
        md.append(random_section(rec["rows"], rec["note"]))
    args.out.write_text("\n".join(md))
    args.out.with_suffix(".json").write_text(json.dumps(rows, indent=1, default=str) + "\n")
    print(f"wrote {args.out} ({n_pass}/{len(rows)} pass)")
    return 0 if n_pass == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
