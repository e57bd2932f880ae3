"""`drumpiv simulate`: the built-in 2D DEM drum."""

from __future__ import annotations

from drumpiv.cli._app import app, not_built


@app.command(context_settings={"ignore_unknown_options": True, "allow_extra_args": True})
def simulate() -> None:
    """Run the 2D DEM rotating drum (disks to concave crosses)."""
    not_built("simulate", "issue 5")
