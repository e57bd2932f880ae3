"""`drumpiv init`: write the set-up file drumpiv.toml a lab's runs share."""

from __future__ import annotations

from pathlib import Path

import typer

from drumpiv.cli._app import app, console
from drumpiv.errors import InputError, UsageError


@app.command()
def init(
    folder: Path = typer.Argument(
        None, help="Folder to write drumpiv.toml in (default: the current folder)."
    ),
    drum_diameter: float = typer.Option(
        ..., "--drum-diameter", help="Inner drum diameter, m."
    ),
    grain_diameter: float = typer.Option(..., "--grain-diameter", help="Grain diameter d, m."),
    calibration: Path = typer.Option(
        None, "--calibration", help="Calibration TOML (`drumpiv calibrate`), stored relative "
        "to the folder."
    ),
    k: float = typer.Option(None, "--k", help="Model constant k (default 1)."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing drumpiv.toml."),
) -> None:
    """Write FOLDER/drumpiv.toml: the drum and grain diameters, k and the calibration.

    `drumpiv analyze`, `calibrate` and `batch` find it in a video's folder or any parent
    folder, then in the current folder; the command line overrides any of its values.
    """
    from drumpiv.campaign.setup import write_setup

    try:
        path = write_setup(folder or Path.cwd(), drum_diameter_m=drum_diameter,
                           grain_diameter_m=grain_diameter, calibration=calibration, k=k,
                           force=force)
    except InputError as exc:  # a bad value, an existing file: the command line's fault
        raise UsageError(str(exc)) from None
    console.print(f"wrote {path}")
