"""`drumpiv synth`: a synthetic drum video from a prescribed flow field, with its truth."""

from __future__ import annotations

from drumpiv.cli._app import app, not_built


@app.command(context_settings={"ignore_unknown_options": True, "allow_extra_args": True})
def synth() -> None:
    """Make a synthetic drum video whose v_x(z) follows the model exactly."""
    not_built("synth", "issue 4")
