"""`drumpiv batch`: a campaign manifest -> results table, global k, figures."""

from __future__ import annotations

from drumpiv.cli._app import app, not_built


@app.command(context_settings={"ignore_unknown_options": True, "allow_extra_args": True})
def batch() -> None:
    """Analyse a whole campaign from a manifest CSV (video, eta, omega_rpm, repeat)."""
    not_built("batch", "issue 7")
