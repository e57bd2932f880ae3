"""`drumpiv calibrate`: drum rim, scale and fps of a camera set-up -> TOML."""

from __future__ import annotations

from drumpiv.cli._app import app, not_built


@app.command(context_settings={"ignore_unknown_options": True, "allow_extra_args": True})
def calibrate() -> None:
    """Find the drum rim and scale on a video and write a calibration TOML."""
    not_built("calibrate", "issue 3")
