"""``report.md`` of a campaign: the results table, the global k and the figures, in one page.

Markdown, so that it reads as plain text in a terminal, renders on GitHub/GitLab and in Jupyter,
and converts to HTML or PDF with pandoc. Image links are relative to the report's folder.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pandas as pd

from drumpiv import __version__

__all__ = ["markdown_table", "batch_report", "write_report"]


def _fmt(v) -> str:
    if isinstance(v, float | np.floating):
        if not math.isfinite(v):
            return "–"
        a = abs(v)
        return f"{v:.4g}" if (a == 0 or 1e-3 <= a < 1e5) else f"{v:.3e}"
    return str(v)


def markdown_table(table: pd.DataFrame, columns=None) -> str:
    """A table as GitHub-flavoured Markdown (numbers to 4 significant digits)."""
    cols = [c for c in (columns or table.columns) if c in table.columns]
    if table.empty:
        return "_(none)_\n"
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in table[cols].itertuples(index=False):
        cells = [_fmt(v).replace("|", "\\|").replace("\n", " ") for v in row]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def batch_report(res, figures: dict | None = None) -> str:
    """The text of ``report.md`` for a :class:`drumpiv.campaign.batch.BatchResult`."""
    figures = figures or {}
    runs = res.runs
    n_runs = len(runs)
    count = runs["status"].value_counts().to_dict() if n_runs else {}
    out = [
        "# drumpiv batch report",
        "",
        f"drumpiv {__version__}. {n_runs} run(s): "
        + ", ".join(f"{v} {k}" for k, v in sorted(count.items()))
        + f"; {len(res.results)} condition(s) fitted.",
        "",
        "## Universal parameters",
        "",
    ]
    g = res.global_fit
    if g is not None:
        lo, hi = g.k_ci
        open_ = getattr(g, "ci_open", [False, False])
        ci = (f"[{_fmt(lo)}{' (open)' if open_[0] else ''}, "
              f"{_fmt(hi)}{' (open)' if open_[1] else ''}]")
        out += [
            f"- k = **{_fmt(g.k)}**, fitted once over all {len(g.labels)} condition(s) (minimum of "
            f"the summed residuals, the paper's procedure); {int(100 * g.confidence)} % interval "
            f"{ci} ({g.method}).",
            f"- xi = {_fmt(res.xi)} (fixed).",
            "- residuals " + ("weighted by each bin's standard error (--weighted)."
                              if getattr(res, "weighted", False) else
                              "unweighted (the paper's sum of residuals)."),
        ]
        if not getattr(g, "well_constrained", True):
            out.append("- **k is poorly constrained by these data** (the residual curve is flat): "
                       "treat it with care or impose one with `--k`.")
        for note in getattr(g, "notes", []) or []:
            out.append(f"- note: {note}")
    else:
        out += [f"- k = **{_fmt(res.k)}** ({res.k_source}).", f"- xi = {_fmt(res.xi)} (fixed)."]
    out += ["", "## Results (one row per condition)", "",
            markdown_table(res.results, [
                "eta", "omega_rpm", "n_repeats", "theta_deg", "theta_std_deg", "H_m", "z_s_m",
                "lambda_m", "lambda_over_H", "z0_over_H", "rmse_m_s", "regime", "fit_quality"]),
            "Full table: `results.csv` (and `results.nc` with the profiles and the model curves).",
            ""]
    captions = {
        "figures/exp_angle.png": "Mean free-surface angle vs concavity for each drum speed; "
                                 "histogram of the per-frame angle at the fastest speed "
                                 "(Fig. exp_angle).",
        "figures/exp_2.png": "Velocity profiles in the slice for each eta (points) with the fitted "
                             "model (lines) and the drum's solid-body line (dashed), one panel per "
                             "speed (Fig. exp_2).",
        "figures/exp_3.png": "lambda/H (a) and z0/H (b) vs concavity for each speed (Fig. exp_3).",
        "figures/global_k.png": "Summed residual of all fits vs k: the global k is its minimum.",
    }
    if any(k in figures for k in captions):
        out += ["## Figures", ""]
        for name, cap in captions.items():
            if name in figures:
                out += [f"![{cap}]({name})", "", f"*{cap}*", ""]
    out += ["## Runs excluded (not rolling)", "",
            markdown_table(res.excluded, ["video", "eta", "omega_rpm", "repeat", "reason"]),
            "## Runs failed", "",
            markdown_table(res.failed, ["video", "stage", "message"]),
            "Details per run: `runs.csv`; every run's measurement is cached in `cache/runs/`."]
    return "\n".join(out) + "\n"


def write_report(res, out_dir: str | os.PathLike, *, figures: dict | None = None) -> Path:
    """Write ``report.md`` in ``out_dir`` atomically. Returns its path."""
    from drumpiv.io import atomic_path

    path = Path(out_dir) / "report.md"
    with atomic_path(path) as tmp:
        tmp.write_text(batch_report(res, figures))
    return path
