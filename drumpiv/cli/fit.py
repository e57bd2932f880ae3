"""`drumpiv fit`: a velocity profile CSV -> the model's parameters."""

from __future__ import annotations

from drumpiv.cli._app import app, not_built


@app.command(context_settings={"ignore_unknown_options": True, "allow_extra_args": True})
def fit() -> None:
    """Fit the fluidity model (z_s, lambda; optionally k) to a velocity profile."""
    not_built("fit", "issue 2")
