"""`drumpiv render`: a DEM run -> a lab-like video with its truth."""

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

from drumpiv.cli._app import app, console


@app.command()
def render(
    run_dir: Path = typer.Argument(..., help="DEM run directory (with dem.nc) or a dem.nc file."),
    out: Path = typer.Option(..., "--out", help="Video to write (.mp4, .avi; no suffix: PNGs)."),
    width: int = typer.Option(640, "--width", help="Image width, px."),
    height: int = typer.Option(480, "--height", help="Image height, px."),
    fps: float = typer.Option(None, "--fps", help="Frame rate; default the save rate of the states "
                              "(other rates interpolate linearly between saved states)."),
    px_per_m: float = typer.Option(None, "--px-per-m", help="Scale, px per metre; default the drum "
                                   "fills 88 % of the smaller side."),
    noise: float = typer.Option(0.02, "--noise", help="Sensor noise sigma, fraction of full "
                                "scale."),
    blur: float = typer.Option(0.7, "--blur", help="Optical blur, Gaussian sigma in px."),
    seed: int = typer.Option(0, "--seed", help="Seed of the grains' looks and the noise."),
    rim: str = typer.Option("lit", "--rim", help="lit | dark rim ring."),
    start_s: float = typer.Option(None, "--start-s", help="First state time filmed, s; default "
                                  "the steady part the DEM analysis averages (t_start_s of "
                                  "summary.json), after the spin-up; 0 films everything."),
    duration_s: float = typer.Option(None, "--duration-s", help="Length filmed, s (default all)."),
    slice_width_d: float = typer.Option(6.0, "--slice-width-d", help="Width of Sigma for the truth "
                                        "profile, grain diameters (as analyze)."),
    bin_d: float = typer.Option(0.5, "--bin-d", help="Truth profile bin height, grain diameters."),
) -> None:
    """Render a DEM run as a camera would see it: a video, its calibration and truth.json.

    By default the film starts where the DEM analysis starts its averages (after the spin-up)
    and runs to the last saved state. Beside the video: VIDEO_STEM.toml, the exact calibration
    (centre, radius, m/px, fps, rotation) for `analyze --calibration`, and truth.json (theta, H,
    R, Omega, rotation, scale, centre, fps, d and the true v_x(z) in Sigma of the filmed frames,
    and `analyze_command`). Prints the `drumpiv analyze` command that reproduces the truth.
    """
    from drumpiv.api._folders import render as render_film
    from drumpiv.dem.render import film_message

    with Progress(TextColumn("[bold]render"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=console) as bar:
        task = bar.add_task("render", total=None)
        truth = render_film(
            run_dir, out=out, width=width, height=height, fps=fps, px_per_m=px_per_m,
            noise=noise, blur=blur, seed=seed, rim=rim, start_s=start_s, duration_s=duration_s,
            slice_width_d=slice_width_d, bin_d=bin_d,
            progress=lambda done, total: bar.update(task, completed=done, total=total)).truth
    console.print(film_message(truth), highlight=False, soft_wrap=True)
    console.print(
        f"wrote {out} ({truth['n_frames']} frames, {truth['fps']:g} fps, "
        f"{truth['frame_source']}), {truth['calibration']} and {out.parent / 'truth.json'}: "
        f"theta = {truth['theta_deg']:.2f} ± {truth['theta_std_deg']:.2f} deg, "
        f"H = {truth['H_m'] * 1e3:.2f} mm, d = {truth['d_m'] * 1e3:.3g} mm, "
        f"{truth['px_per_m']:.4g} px/m, Omega = {truth['omega_rpm']:.3g} rpm ({truth['rotation']})",
        highlight=False,
        soft_wrap=True,
    )
    console.print("measure it with:", highlight=False)
    console.print(f"  {truth['analyze_command']}", highlight=False, soft_wrap=True, markup=False)
