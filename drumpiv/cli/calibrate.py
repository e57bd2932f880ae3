"""`drumpiv calibrate`: drum rim, scale and fps of a camera set-up -> TOML (+ overlay PNG)."""

from __future__ import annotations

from pathlib import Path

import typer

from drumpiv.cli._app import JSON_HELP, app, console, json_mode, print_json
from drumpiv.errors import UsageError


@app.command()
def calibrate(
    video: Path = typer.Argument(..., help="Video file or folder of images of the set-up."),
    drum_diameter: float = typer.Option(
        None, "--drum-diameter", help="Inner drum diameter in m (0.28 for the paper's drum; "
        "default: the set-up file's)."
    ),
    out: Path = typer.Option(
        ..., "--out", help="Calibration file to write, e.g. calibration/NAME.toml."
    ),
    fps: float = typer.Option(
        None, "--fps", help="Frame rate (overrides the video's; required for images)."
    ),
    rotation: str = typer.Option(
        "auto", "--rotation", help="auto (from the surface tilt), cw or ccw."
    ),
    grain_diameter: float = typer.Option(
        None, "--grain-diameter", help="Grain diameter in m (draws Sigma's width on the overlay)."
    ),
    slice_width_d: float = typer.Option(
        6.0, "--slice-width-d", help="Width of Sigma in grain diameters."
    ),
    start_s: float = typer.Option(0.0, "--start-s", help="Start of the frames used, s."),
    duration_s: float = typer.Option(None, "--duration-s", help="Duration of the frames used, s."),
    n_frames: int = typer.Option(100, "--n-frames", help="Frames averaged to find the rim."),
    allow_truncated: bool = typer.Option(
        False, "--allow-truncated", help="Use a truncated video up to its last good frame."
    ),
    center_px: str = typer.Option(
        None, "--center-px", help="Drum centre X,Y in px, when the rim cannot be seen."
    ),
    radius_px: float = typer.Option(
        None, "--radius-px", help="Inner drum radius in px (with --center-px)."
    ),
    roll_deg: float = typer.Option(
        None, "--roll-deg", help="Camera roll, deg (> 0: the horizon appears turned CCW)."
    ),
    level_line: str = typer.Option(
        None, "--level-line", help="X1,Y1,X2,Y2: two image points of a level edge (gives roll)."
    ),
    plumb_line: str = typer.Option(
        None, "--plumb-line", help="X1,Y1,X2,Y2: two image points of a plumb line (gives roll)."
    ),
    lens_k: float = typer.Option(
        None, "--lens-k", help="The lens's radial coefficient k (> 0: barrel): the pixel at rho "
        "from the image centre, over the half diagonal, shows the ideal image at "
        "rho (1 + k rho^2); the level or plumb line is read through it (OpenCV's k1 and focal "
        "f in px: k = -k1 (r_n / f)^2, r_n the half diagonal)."
    ),
    max_ellipse: float = typer.Option(
        0.03, "--max-ellipse", help="Largest 1 - minor/major of the rim accepted (0.03 = 3 %)."
    ),
    mask: Path = typer.Option(
        None, "--mask", help="PNG of the frames' size; non-zero pixels are excluded."
    ),
    setup: Path = typer.Option(
        None, "--setup", help="Set-up file (default: drumpiv.toml in the video's folder or a "
        "parent, then the current folder): the drum and grain diameters and the mask."
    ),
    as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
) -> None:
    """Find the drum rim and scale on a video and write a calibration TOML and an overlay PNG."""
    from drumpiv.api._calibrate import find_calibration
    from drumpiv.camera.calibration import LEVEL_UNKNOWN, WARN_ELLIPSE

    json_mode(as_json)
    if out.suffix.lower() != ".toml":
        raise UsageError(f"--out must name a .toml file, got {out}")
    result = find_calibration(
        video, drum_diameter=drum_diameter, setup=setup, fps=fps, rotation=rotation,
        grain_diameter=grain_diameter, slice_width_d=slice_width_d, start_s=start_s,
        duration_s=duration_s, n_frames=n_frames, allow_truncated=allow_truncated,
        center_px=center_px, radius_px=radius_px, roll_deg=roll_deg, level_line=level_line,
        plumb_line=plumb_line, max_ellipse=max_ellipse, mask=mask, lens_k=lens_k)
    result.write(out)
    run, cal = result.run, result.calibration
    png = out.with_suffix(".png")
    n_ok = int(run.surface["ok"].sum())
    if as_json:
        import tomllib

        print_json({"calibration": tomllib.loads(out.read_text()), "outputs": [str(out), str(png)],
                    "surface_frames": [n_ok, len(run.surface)],
                    "warnings": result.warnings})
        return
    console.print(f"[bold]{out}[/bold] written (overlay: {png})", soft_wrap=True)
    console.print(
        f"  centre ({cal.center_px[0]:.2f}, {cal.center_px[1]:.2f}) px, radius "
        f"{cal.radius_px:.2f} px, {cal.m_per_px:.6g} m/px, {cal.fps:g} fps, "
        f"{cal.image_size[0]}x{cal.image_size[1]} px",
        soft_wrap=True,
    )
    if cal.geometry_source == "given":
        console.print("  geometry given by hand (no rim detection)")
    elif cal.axis_ratio < 1.0:
        note = (
            f"  rim ellipse: axis ratio {cal.axis_ratio:.4f}, major axis at "
            f"{cal.ellipse_angle_deg:.1f} deg (corrected in the analysis)"
        )
        warn = 1 - cal.axis_ratio > WARN_ELLIPSE
        console.print(f"[yellow]{note}[/yellow]" if warn else note, soft_wrap=True)
    for w in result.warnings:
        if w["code"] == "rim_uncertain":
            console.print(f"  [yellow]{w['message']}[/yellow]", soft_wrap=True)
    if cal.roll_deg is not None:
        lens = "" if cal.lens_k is None else f", through the lens k = {cal.lens_k:g}"
        console.print(f"  camera roll {cal.roll_deg:+.3f} deg ({cal.roll_source}{lens})")
        for w in result.warnings:
            if w["code"] == "level_line_lens":
                console.print(f"  [yellow]{w['message']}[/yellow]", soft_wrap=True)
    else:
        console.print(f"  [yellow]no camera roll given: {LEVEL_UNKNOWN}[/yellow]", soft_wrap=True)
    if cal.theta_deg is not None:
        console.print(
            f"  surface found in {n_ok}/{len(run.surface)} frames: theta {cal.theta_deg:.2f} deg, "
            f"rotation {cal.rotation}" + (" (forced)" if rotation != "auto" else " (from the tilt)")
        )
    else:
        console.print(
            "  [yellow]no free surface found in the sampled frames: rotation left "
            f"'{cal.rotation}'[/yellow]"
        )
