"""`drumpiv analyze`: videos of one condition -> profile, surface, fit, figures."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from drumpiv.cli._app import JSON_HELP, app, console, hold, json_mode, print_json
from drumpiv.errors import InputError, NotRollingError, UsageError


@app.command()
def analyze(
    # the options a set-up file (drumpiv.toml) can give default to None: "not typed"
    videos: list[Path] = typer.Argument(
        None, help="Video file(s) or image folder(s): repeats of one condition."
    ),
    out: Path = typer.Option(
        None, "--out", help="Output folder (default: VIDEO_STEM.drumpiv/ beside the video)."
    ),
    setup: Path = typer.Option(
        None, "--setup", help="Set-up file (default: drumpiv.toml in the video's folder or a "
        "parent, then the current folder; docs/setup.md)."
    ),
    grain_diameter: float = typer.Option(
        None, "--grain-diameter", help="Grain diameter d, m (default: the set-up file's, else "
        "estimated from the images)."
    ),
    omega_rpm: float = typer.Option(
        None, "--omega-rpm", help="Drum speed, rpm (magnitude; default: the set-up file's, "
        "else the one measured on the video; always checked against it)."
    ),
    drum_diameter: float = typer.Option(
        None, "--drum-diameter", help="Inner drum diameter, m (not needed with --calibration)."
    ),
    calibration: Path = typer.Option(
        None, "--calibration", help="Calibration TOML from `drumpiv calibrate`."
    ),
    k: float = typer.Option(
        None, "--k", help="Model constant k (default 1, the paper's for its experiments)."
    ),
    xi: float = typer.Option(None, "--xi", help="Model constant xi (default 2, the paper's)."),
    rotation: str = typer.Option(
        None, "--rotation", help="auto | cw | ccw (as the camera sees it; default auto)."
    ),
    slice_width_d: float = typer.Option(
        None, "--slice-width-d", help="Width of the slice Sigma, in grain diameters (default 6)."
    ),
    bin_d: float = typer.Option(
        None, "--bin-d", help="Height of the z bins, in grain diameters (default 0.5)."
    ),
    pair_gap: int = typer.Option(
        1, "--pair-gap", help="Frames between the two images of a PIV pair."
    ),
    pair_stride: int = typer.Option(1, "--pair-stride", help="A pair starts every N frames."),
    start_s: float = typer.Option(0.0, "--start-s", help="Start of the analysed range, s."),
    duration_s: float = typer.Option(None, "--duration-s", help="Length of the analysed range, s."),
    fps: float = typer.Option(
        None, "--fps", help="Frame rate override (required for image folders without one)."
    ),
    allow_truncated: bool = typer.Option(
        False, "--allow-truncated", help="Analyse a truncated video up to its last good frame."
    ),
    jobs: int = typer.Option(0, "--jobs", "-j", help="Worker processes (0 = all cores)."),
    include_non_rolling: bool = typer.Option(
        False, "--include-non-rolling", help="Analyse even if the flow is not rolling."
    ),
    no_figures: bool = typer.Option(False, "--no-figures", help="Skip the figures."),
    center_px: str = typer.Option(
        None,
        "--center-px",
        help="Drum centre X,Y in px when the rim cannot be seen (no detection).",
    ),
    radius_px: float = typer.Option(
        None, "--radius-px", help="Inner drum radius in px (with --center-px, --drum-diameter)."
    ),
    roll_deg: float = typer.Option(
        None, "--roll-deg", help="Camera roll, deg (> 0: horizon turned CCW); overrides the file."
    ),
    piv_config: Path = typer.Option(
        None,
        "--piv-config",
        help="TOML with a [piv] table of PIV settings (OpenPIV's names: windowsizes, overlap, "
        "num_iterations, sig2noise_threshold, median_threshold, ...).",
    ),
    print_piv_config: bool = typer.Option(
        False,
        "--print-piv-config",
        help="Print the PIV settings resolved for --grain-diameter (with --calibration, or "
        "--drum-diameter and a video) as TOML, and exit.",
    ),
    mask: Path = typer.Option(
        None, "--mask", help="PNG of the frames' size; non-zero pixels are excluded."
    ),
    full_field: bool = typer.Option(
        False, "--full-field", help="Also measure the whole bed (full_field.nc, figure)."
    ),
    mode: str = typer.Option(
        None, "--mode", help="pairs (PIV pair by pair: per-pair statistics, time series) | "
        "ensemble (correlation summed over all pairs: the time-averaged profile in 0.1 d bands "
        "and its fluctuation RMS; steady flows; measured 1.09-1.38x the speed of pairs at "
        "720p, 0.94-1.19x at 1080p: README, docs/ensemble.md)."
    ),
    full_field_every: int = typer.Option(
        None, "--full-field-every", help="Whole-bed field on every Nth PIV pair (default 10; "
        "implies --full-field)."
    ),
    as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
) -> None:
    """Analyse one or several videos (repeats of one condition): v_x(z) in Sigma and the fit.

    Writes profile.csv, surface.csv, fit.json, analysis.nc, run.json and figures/ in OUT
    (default VIDEO_STEM.drumpiv/ beside the first video). The drum, the grains, k and the
    calibration come from the command line, then the set-up file drumpiv.toml, then the
    defaults; Omega is measured on every video.
    """
    from drumpiv.api._analyze import analyze_settings, keep_surface_series, run_analysis

    json_mode(as_json)
    from drumpiv.io import output_lock
    from drumpiv.pipeline.outputs import default_out_dir
    from drumpiv.pipeline.pool import refuse_inside_worker, worker_pool
    from drumpiv.pipeline.timing import process_age_s
    from drumpiv.piv.config import (
        calibration_piv_table,
        grain_px_for,
        normalize_piv_table,
        piv_settings_from_table,
        read_piv_config,
        resolved_piv_toml,
    )

    try:
        piv = read_piv_config(piv_config) if piv_config else {}
    except InputError as exc:  # a bad config file is bad usage
        raise UsageError(str(exc)) from None
    if print_piv_config:
        try:
            px = grain_px_for(
                grain_diameter,
                calibration=calibration,
                drum_diameter_m=drum_diameter,
                video=videos[0] if videos else None,
            )
            settings = piv_settings_from_table(
                {**calibration_piv_table(calibration), **normalize_piv_table(piv)}
            )
        except InputError as exc:
            raise UsageError(str(exc)) from None
        note = f"grains of {px:.1f} px" if px else "window sizes follow the grain size"
        header = f"drumpiv PIV settings ({note})"
        typer.echo(resolved_piv_toml(settings, px, header=header), nl=False)
        raise typer.Exit(0)
    if not videos:
        raise UsageError("missing VIDEOS")
    options = dict(
        grain_diameter=grain_diameter, omega_rpm=omega_rpm, drum_diameter=drum_diameter,
        calibration=calibration, k=k, xi=xi, rotation=rotation, slice_width_d=slice_width_d,
        bin_d=bin_d, mask=mask, mode=mode, piv_config=piv_config, roll_deg=roll_deg,
        pair_gap=pair_gap, pair_stride=pair_stride, start_s=start_s, duration_s=duration_s,
        fps=fps, allow_truncated=allow_truncated, jobs=jobs,
        include_non_rolling=include_non_rolling, radius_px=radius_px, full_field=full_field,
        full_field_every=full_field_every,
        center_px=center_px,  # "X,Y": parsed (and refused by name) with the other options
    )
    try:
        settings, setup_used = analyze_settings(videos, setup=setup, **options)
    except InputError as exc:  # options that contradict each other or make no sense: usage
        raise UsageError(str(exc)) from None
    if setup_used is not None:
        console.print(f"set-up: {setup_used}")
    if out is None:
        out = default_out_dir(videos)
    refuse_inside_worker()  # a script without a __main__ guard, imported by a worker
    hold(output_lock(out))  # a second run into the same --out refuses now, not after the work
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("pairs"),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TextColumn("left"),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    ) as bar:
        tasks = {}

        def progress(video, done, total):
            if video not in tasks:
                tasks[video] = bar.add_task(Path(video).name, total=total, rate="")
            t = tasks[video]
            task = bar.tasks[t]
            rate = f"{done / task.elapsed:.0f} pairs/s" if task.elapsed else ""
            bar.update(t, completed=done, total=total, rate=rate)

        with worker_pool(settings.jobs) as pool:  # started now: it warms up while we work
            try:
                analysis = run_analysis(videos, settings, progress=progress, executor=pool,
                                        startup_s=process_age_s())
            except NotRollingError as exc:  # the gate is for the model, not for the surface
                raise NotRollingError(f"{exc}; the surface of every frame is in "
                                      f"{keep_surface_series(exc, out)}") from None
            written = analysis.write(out, figures=not no_figures, executor=pool)
    if as_json:
        print_json({**analysis.run, "fit": analysis.fit, "out": str(out)})
        return
    _print_summary(analysis.result, out, written)


def _print_summary(result, out, written) -> None:
    f = result.fit.to_dict()
    c = result.condition
    t = Table(title=f"drumpiv analyze — {len(c.runs)} video(s)", show_header=True)
    t.add_column("quantity")
    t.add_column("value", justify="right")
    t.add_row("theta", f"{c.theta_deg:.2f} ± {c.theta_std_deg:.2f} °")
    t.add_row("H", f"{c.H_m:.4g} ± {c.H_std_m:.2g} m")
    # the local surface at Sigma (z/H and the fit use H_sigma) and how often one was found
    t.add_row("theta_Σ, H_Σ (local)", f"{c.theta_sigma_deg:.2f} °, {c.H_sigma_m:.4g} m")
    t.add_row("surface found", f"{c.surface_fraction:.0%} of frames")
    t.add_row("rotation / regime", f"{c.rotation} / {c.regime}")
    t.add_row("Omega (measured)", _omega_row(result))
    est = result.measured.get("grain_diameter_estimate")
    if est:
        t.add_row("d (estimated)", f"{est['d_m'] * 1e3:.3g} ± {est['d_err_m'] * 1e3:.2g} mm")
    t.add_row("z_s", _pm(f, "z_s_m", "m"))
    t.add_row("lambda", _pm(f, "lambda_m", "m"))
    t.add_row("z0/H, lambda/H", f"{f['z0_over_H']:.3f}, {f['lambda_over_H']:.3f}")
    t.add_row("k, xi (fixed)", f"{f['k']:g}, {f['xi']:g}")
    t.add_row("RMSE", f"{f['rmse_m_s']:.3g} m/s")
    tm = result.timings
    t.add_row(
        "pairs, speed",
        f"{tm['pairs']} in {tm['measure_s']:.1f} s "
        f"({tm['pass_pairs_per_s']:.0f} pairs/s in the pass)",
    )
    console.print(t)
    from drumpiv.pipeline.outputs import run_warnings

    for w in run_warnings(result):
        console.print(f"[yellow]warning ({w['code']}):[/yellow] {w['message']}")
    if f.get("at_bound"):
        console.print(f"[yellow]warning:[/yellow] the fit hit a bound: {f['at_bound']}")
    console.print(f"wrote {len(written)} files in {out}")


def _omega_row(result) -> str:
    """The measured Omega, and what was used when it was given."""
    from drumpiv.units import rad_s_to_rpm

    m = result.measured
    if m.get("omega_rpm_measured") is None:
        return "not measured"
    text = f"{m['omega_rpm_measured']:.4g} ± {m['omega_rpm_measured_err']:.2g} rpm"
    if m.get("omega_source") == "given":
        text += f" (given {rad_s_to_rpm(result.settings.omega_rad_s):.4g} rpm, used)"
    else:
        text += " (used)"
    return text


def _pm(f, key, unit):
    err = f.get(key.replace("_m", "_err_m")) or f.get(f"{key}_err")
    return f"{f[key]:.4g} ± {err:.2g} {unit}" if err else f"{f[key]:.4g} {unit}"
