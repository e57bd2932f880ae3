"""`drumpiv render`: a DEM run -> a lab-like video with its truth."""

from __future__ import annotations

from drumpiv.cli._app import app, not_built


@app.command(context_settings={"ignore_unknown_options": True, "allow_extra_args": True})
def render() -> None:
    """Render a DEM run directory as a video plus truth.json."""
    not_built("render", "issue 6")
