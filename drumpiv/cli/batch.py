"""`drumpiv batch`: a campaign manifest -> results table, global k, figures, report."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from drumpiv.cli._app import JSON_HELP, app, console, err_console, json_mode, print_json


def _hms(seconds: float) -> str:
    s = int(round(seconds))
    h, r = divmod(s, 3600)
    m, s = divmod(r, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


@app.command()
def batch(
    manifest: Path = typer.Argument(
        ...,
        help="Manifest CSV: video, eta, repeat [, omega_rpm, calibration, drum_diameter_m, "
        "grain_diameter_m, notes] (omega_rpm blank or absent: measured on each video).",
    ),
    out: Path = typer.Option(..., "--out", help="Output folder (the cache lives in OUT/cache)."),
    config: Path = typer.Option(
        None,
        "--config",
        help="TOML of settings shared by every run "
        "(any analyze setting; \\[piv] and \\[piv_import] tables).",
    ),
    jobs: int = typer.Option(
        0,
        "--jobs",
        "-j",
        help="Local worker processes, one video each (0 = one per core; 1 = in this process).",
    ),
    scheduler: str = typer.Option(
        None,
        "--scheduler",
        help="dask.distributed scheduler address (tcp://host:8786) instead of local processes.",
    ),
    k: float = typer.Option(None, "--k", help="Impose k instead of fitting it over the campaign."),
    include_non_rolling: bool = typer.Option(
        False, "--include-non-rolling", help="Keep runs that are not in the rolling regime."
    ),
    weighted: bool = typer.Option(
        False,
        "--weighted",
        help="Weight the fits by each bin's "
        "standard error (default: unweighted, the paper's sum of "
        "residuals).",
    ),
    dry_run: bool = typer.Option(
        False, "--dry-run", help="Say what would run and how long it should take; run nothing."
    ),
    no_figures: bool = typer.Option(False, "--no-figures", help="Skip the figures."),
    setup: Path = typer.Option(
        None, "--setup", help="Set-up file (default: drumpiv.toml in the manifest's folder or a "
        "parent, then the current folder); the config and the manifest override it."
    ),
    as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
) -> None:
    """Analyse a whole campaign: every video once (cached), repeats combined, k fitted once over all
    conditions, then z_s and lambda per condition.

    Writes results.csv, results.nc, global_fit.json, failed.csv, excluded.csv,
    runs.csv, figures/ and report.md in OUT.

    Exit codes: 0 every run fitted, 3 some runs failed or were excluded (failed.csv and
    excluded.csv say which and why), 1 no condition could be fitted, 2 bad usage.
    """
    from drumpiv.campaign import batch as B
    from drumpiv.campaign.executors import make_executor

    json_mode(as_json)
    if dry_run:
        n_workers = 1
        if scheduler:
            with make_executor(scheduler=scheduler) as ex:
                n_workers = ex.n_workers
        else:
            import os

            n_workers = (os.cpu_count() or 1) if jobs == 0 else max(1, jobs)
        plan, summary = B.plan_campaign(manifest, out, config=config, n_workers=n_workers,
                                        setup=setup)
        t = Table(title=f"drumpiv batch --dry-run: {summary['n_videos']} video(s)")
        for col in ("video", "eta", "omega_rpm", "repeat", "status", "frames", "pairs", "est."):
            t.add_column(col, justify="left" if col in ("video", "status") else "right")
        for r in plan.itertuples():
            t.add_row(
                Path(r.video).name,
                f"{r.eta:g}",
                f"{r.omega_rpm:g}" if r.omega_rpm == r.omega_rpm else "measured",
                str(r.repeat),
                r.status + (f" ({r.message})" if r.message else ""),
                "" if r.n_frames != r.n_frames else f"{int(r.n_frames)}",
                "" if r.n_pairs != r.n_pairs else f"{int(r.n_pairs)}",
                _hms(r.estimated_s) if r.status == "to run" else "",
            )
        console.print(t)
        console.print(
            f"{summary['n_to_run']} to run, {summary['n_cached']} cached, "
            f"{summary['n_unreadable']} unreadable; {summary['n_pairs']} frame pairs on "
            f"{summary['n_workers']} worker(s): about {_hms(summary['estimated_s'])} "
            f"(speed {summary['px_pairs_per_s']:.3g} pixel-pairs/s per worker, "
            f"{summary['speed_source']}). Nothing was run."
        )
        return

    from drumpiv.api._folders import run_campaign

    with Progress(
        TextColumn("[bold]videos"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[last]}"),
        TimeElapsedColumn(),
        console=console,
    ) as bar:
        task = bar.add_task("videos", total=None, last="")

        def progress(rec, done, total):
            tag = {
                "measured": "[green]measured",
                "cached": "[cyan]cached",
                "failed": "[red]failed",
            }.get(rec.status, rec.status)
            bar.update(
                task, completed=done, total=total, last=f"{tag}[/] {Path(rec.video).name}"
            )

        run = run_campaign(manifest, out=out, jobs=jobs, scheduler=scheduler, k=k,
                           include_non_rolling=include_non_rolling, no_figures=no_figures,
                           weighted=weighted, config=config, setup=setup,
                           progress=progress)
    res, code = run.result, run.exit_code
    if as_json:
        print_json(run.summary())
    else:
        _print_summary(res, out, run.written)
    if code:
        err_console.print(
            f"[yellow]exit {code}:[/yellow] {len(res.failed)} run(s) failed and "
            f"{len(res.excluded)} excluded; see {Path(out) / 'failed.csv'} and "
            f"{Path(out) / 'excluded.csv'}",
            highlight=False,
        )
        raise typer.Exit(code)


def _print_summary(res, out, written) -> None:
    t = Table(
        title=f"drumpiv batch — {len(res.results)} condition(s), k = {res.k:.3g} ({res.k_source})"
    )
    for col in ("eta", "omega rpm", "n", "theta °", "z0/H", "lambda/H", "RMSE m/s", "regime"):
        t.add_column(col, justify="right")
    for r in res.results.itertuples():
        t.add_row(
            f"{r.eta:g}",
            f"{r.omega_rpm:g}",
            str(r.n_repeats),
            f"{r.theta_deg:.2f} ± {r.theta_std_deg:.2f}",
            f"{r.z0_over_H:.3f}",
            f"{r.lambda_over_H:.3f}",
            f"{r.rmse_m_s:.2g}",
            str(r.regime),
        )
    console.print(t)
    tm = res.timings
    console.print(
        f"{tm.get('n_measured', 0)} measured, {tm.get('n_cached', 0)} from the cache, "
        f"{len(res.failed)} failed, {len(res.excluded)} excluded (not rolling)"
    )
    for row in res.failed.itertuples():
        err_console.print(
            f"[red]failed[/red] {escape(str(row.video))} ({row.stage}): {escape(str(row.message))}",
            highlight=False,
        )
    for row in res.excluded.itertuples():
        err_console.print(f"[yellow]excluded[/yellow] {escape(str(row.video))}: "
                          f"{escape(str(row.reason))}", highlight=False)
    console.print(f"wrote {len(written)} files in {out} (see {Path(out) / 'report.md'})")
