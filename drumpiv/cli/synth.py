"""`drumpiv synth`: a synthetic drum video from a prescribed flow field, with its truth."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

from drumpiv.cli._app import app, console

_DEFAULT_OUT_HELP = (
    "Output video (.mp4 'mp4v', .avi 'MJPG', .mov, .mkv) or, without a suffix, a folder of "
    "images; truth.json and the exact calibration VIDEO_STEM.toml are written beside it."
)


@app.command()
def synth(
    out: Path = typer.Option(..., "--out", help=_DEFAULT_OUT_HELP),
    width: int = typer.Option(1280, "--width", help="Image width (px)."),
    height: int = typer.Option(720, "--height", help="Image height (px)."),
    fps: float = typer.Option(60.0, "--fps", help="Frame rate."),
    duration_s: float = typer.Option(2.0, "--duration-s", help="Video length (s)."),
    n_frames: int | None = typer.Option(
        None, "--n-frames", help="Number of frames (overrides --duration-s)."
    ),
    drum_diameter: float = typer.Option(
        0.28, "--drum-diameter", help="Inner drum diameter (m); the paper's drum is 0.28 m."
    ),
    drum_diameter_px: float | None = typer.Option(
        None,
        "--drum-diameter-px",
        help="Drum diameter in the image (px); default 0.88 of the "
        "smaller image side. Sets the scale.",
    ),
    grain_diameter: float = typer.Option(
        0.012, "--grain-diameter", help="Grain diameter d (m); the paper's grains are 12 mm."
    ),
    theta_deg: float = typer.Option(30.0, "--theta-deg", help="Free-surface angle (deg)."),
    rotation: str = typer.Option(
        "ccw",
        "--rotation",
        help="Rotation sense as the camera sees it: ccw (surface rises on the right) or cw.",
    ),
    fill: float = typer.Option(
        1.0, "--fill", help="Fill as H/R in (0, 2): 1 is half full, < 1 below half."
    ),
    omega_rpm: float = typer.Option(4.0, "--omega-rpm", help="Drum speed (rpm)."),
    k: float = typer.Option(1.0, "--k", help="Model constant k (eq:shear_rate)."),
    xi: float = typer.Option(2.0, "--xi", help="Model constant xi."),
    zs_over_h: float = typer.Option(0.6, "--zs-over-h", help="z_s/H of the model."),
    lambda_over_h: float = typer.Option(0.3, "--lambda-over-h", help="lambda/H of the model."),
    noise: float = typer.Option(
        0.02, "--noise", help="Sensor noise (sigma, fraction of full scale)."
    ),
    blur: float = typer.Option(0.7, "--blur", help="Optical blur (Gaussian sigma, px)."),
    bit_depth: int = typer.Option(
        8, "--bit-depth", help="8 or 16 (16 only for image folders; videos are 8 bit)."
    ),
    jpeg_quality: int | None = typer.Option(
        None, "--jpeg-quality", help="Pass each frame through JPEG at this quality (1-100)."
    ),
    codec: str | None = typer.Option(None, "--codec", help="Video FourCC (e.g. mp4v, MJPG)."),
    quality: int | None = typer.Option(
        None, "--quality", help="Encoder quality 0-100 where the codec honours it (MJPG)."
    ),
    image_format: str = typer.Option("png", "--image-format", help="png or tif (folders)."),
    theta_jitter_deg: float = typer.Option(
        0.0, "--theta-jitter-deg", help="Std of a slow random walk of theta (deg)."
    ),
    theta_jitter_time_s: float = typer.Option(
        0.5, "--theta-jitter-time-s", help="Correlation time of the theta walk (s)."
    ),
    rim: str = typer.Option("lit", "--rim", help="lit (bright ring) or dark (black ring)."),
    seed: int = typer.Option(0, "--seed", help="Random seed."),
) -> None:
    """Make a synthetic drum video whose v_x(z) on the slice follows the model exactly.

    Lit, shaded grains are advected by solid-body rotation plus a shear parallel to the free
    surface whose profile on the central slice is the model of eq:shear_rate; truth.json
    beside the video holds the geometry, the model's parameters and the true v_x(z), and
    VIDEO_STEM.toml the exact calibration for `analyze --calibration`. Prints the `drumpiv
    analyze` command that reproduces the truth (also in truth.json as `analyze_command`).
    """
    from drumpiv.synthetic.synth import RPM, SynthParams, write_synth_video

    params = SynthParams(
        width_px=width,
        height_px=height,
        fps=fps,
        duration_s=duration_s,
        n_frames=n_frames,
        drum_diameter_m=drum_diameter,
        drum_diameter_px=drum_diameter_px,
        d_m=grain_diameter,
        theta_deg=theta_deg,
        rotation=rotation,
        h_over_r=fill,
        omega_rad_s=omega_rpm * RPM,
        k=k,
        xi=xi,
        zs_over_h=zs_over_h,
        lambda_over_h=lambda_over_h,
        noise=noise,
        blur_px=blur,
        bit_depth=bit_depth,
        jpeg_quality=jpeg_quality,
        codec=codec,
        quality=quality,
        image_format=image_format,
        theta_jitter_deg=theta_jitter_deg,
        theta_jitter_time_s=theta_jitter_time_s,
        rim=rim,
        seed=seed,
    )
    with Progress(
        TextColumn("[bold]synth[/bold]"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} frames"),
        TimeRemainingColumn(),
        console=console,
        transient=True,
    ) as bar:
        task = bar.add_task("frames", total=params.frames)
        truth = write_synth_video(out, params, progress=lambda i, n: bar.update(task, completed=i))
    console.print(
        f"wrote {truth['video']} ({truth['n_frames']} frames, {width}x{height} px, "
        f"{fps:g} fps) and {truth['truth_path']}",
        highlight=False,
        soft_wrap=True,
    )
    console.print(
        f"  drum R = {truth['R_m']:.4g} m = {truth['radius_px']:.1f} px "
        f"({truth['px_per_m']:.1f} px/m), centre ({truth['center_px'][0]:.1f}, "
        f"{truth['center_px'][1]:.1f}) px; grains d = {truth['d_m'] * 1e3:.3g} mm = "
        f"{truth['d_px']:.1f} px",
        highlight=False,
        soft_wrap=True,
    )
    console.print(
        f"  theta = {truth['theta_deg']:g} deg, {truth['rotation']}, H = {truth['H_m']:.4g} m "
        f"(H/R = {truth['h_over_r']:g}), Omega = {omega_rpm:g} rpm; model k = {k:g}, "
        f"xi = {xi:g}, z0/H = {truth['z0_over_H']:.3g}, lambda/H = {truth['lambda_over_H']:.3g}; "
        f"fastest grains {truth['max_speed_px_per_frame']:.2f} px/frame",
        highlight=False,
        soft_wrap=True,
    )
    console.print(f"  calibration {truth['calibration']}; measure it with:", highlight=False,
                  soft_wrap=True)
    console.print(f"  {truth['analyze_command']}", highlight=False, soft_wrap=True, markup=False)
