"""`drumpiv analyze`: videos of one condition -> profile, surface, fit, figures."""

from __future__ import annotations

from drumpiv.cli._app import app, not_built


@app.command(context_settings={"ignore_unknown_options": True, "allow_extra_args": True})
def analyze() -> None:
    """Analyse one or several videos (repeats of one condition): v_x(z) in Sigma and the fit."""
    not_built("analyze", "issue 4")
