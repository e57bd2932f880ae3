"""`drumpiv fit`: a velocity profile CSV -> the model's parameters."""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.table import Table

from drumpiv.api._warn import DrumpivWarning
from drumpiv.cli._app import JSON_HELP, app, console, err_console, json_mode, print_json
from drumpiv.errors import UsageError

if TYPE_CHECKING:
    import pandas as pd

def _pm(value, err, scale=1.0):
    """'value ± error' with the error to two significant figures and the value to match."""
    import numpy as np

    if value is None or not np.isfinite(value):
        return "-"
    v = value * scale
    if err is None or not np.isfinite(err) or err <= 0:
        return f"{v:.4g}"
    e = err * scale
    decimals = max(0, 1 - int(math.floor(math.log10(e))))
    return f"{v:.{decimals}f} ± {e:.{decimals}f}"


def _fit_table(d: dict, title: str, k_note: str | None = None) -> Table:
    import numpy as np

    t = Table(title=title, show_header=True, header_style="bold")
    t.add_column("parameter")
    t.add_column("value", justify="right")
    t.add_column("unit")
    rows = [
        ("z_s", _pm(d["z_s_m"], d["z_s_err_m"], 1e3), "mm"),
        ("lambda", _pm(d["lambda_m"], d["lambda_err_m"], 1e3), "mm"),
        ("z0 = z_s + lambda", _pm(d["z0_m"], d["z0_err_m"], 1e3), "mm"),
        ("l = lambda/(xi sqrt 8)", _pm(d["l_m"], None, 1e3), "mm"),
        ("lambda/H", _pm(d["lambda_over_H"], d["lambda_over_H_err"]), ""),
        ("z0/H", _pm(d["z0_over_H"], d["z0_over_H_err"]), ""),
        ("k", _pm(d["k"], d.get("k_err")),
         k_note or ("fixed" if d.get("k_err") is None else "fitted")),
        ("xi", _pm(d["xi"], d.get("xi_err")), "fixed" if d.get("xi_err") is None else "fitted"),
        ("RMSE", _pm(d["rmse_m_s"], None, 1e3), "mm/s"),
        ("R²", f"{d['r2']:.5f}", ""),
        ("reduced chi²", f"{d['reduced_chi2']:.3g}", "weighted" if d["weighted"] else "unweighted"),
        ("points", str(d["n_points"]), ""),
        ("at a bound", ", ".join(d["at_bound_params"]) or "no", ""),
        ("quality", d["quality"], ""),
    ]
    if d.get("z_s_ci_m"):
        rows.insert(2, ("z_s 95 % (bootstrap)", "{:.4g} – {:.4g}".format(
            *(1e3 * np.asarray(d["z_s_ci_m"]))), "mm"))
    for r in rows:
        t.add_row(*r)
    return t


def _comparison_table(df: pd.DataFrame) -> Table:
    t = Table(title="model comparison (lower AIC/BIC is better)", header_style="bold")
    for c in ("model", "params", "RMSE mm/s", "AIC", "ΔAIC", "BIC", "ΔBIC"):
        t.add_column(c, justify="left" if c == "model" else "right")
    for _, r in df.iterrows():
        t.add_row(r["model"], str(r["n_params"]), f"{1e3 * r['rmse_m_s']:.4g}", f"{r['aic']:.1f}",
                  f"{r['delta_aic']:.1f}", f"{r['bic']:.1f}", f"{r['delta_bic']:.1f}")
    return t


@app.command()
def fit(
    profile: Path = typer.Argument(..., help="CSV with columns z_m, vx_m_s [, vx_sem_m_s, n]."),
    theta_deg: float = typer.Option(..., "--theta-deg", help="Mean free-surface angle, degrees."),
    height_m: float = typer.Option(..., "--height-m", help="Bed height H in the slice, m."),
    drum_radius_m: float = typer.Option(..., "--drum-radius-m", help="Drum radius R, m."),
    grain_diameter: float = typer.Option(..., "--grain-diameter", help="Grain diameter d, m."),
    omega_rpm: float = typer.Option(..., "--omega-rpm", help="Drum speed, rpm (magnitude)."),
    out: Path = typer.Option(..., "--out", help="Output folder: fit.json and profile_fit.png "
                             "(a path ending in .json: the JSON file, deprecated)."),
    k: float = typer.Option(None, "--k", help="Model constant k (default 1, the paper's "
                            "experiments); fit it once over a batch."),
    fit_k: bool = typer.Option(False, "--fit-k", help="Fit k on this one profile (poorly "
                               "pinned by a single profile; prefer a batch)."),
    xi: float = typer.Option(2.0, "--xi", help="Model constant xi (the paper: 2)."),
    compare: bool = typer.Option(False, "--compare", help="Also fit the classic alternative "
                                 "profiles and rank them by AIC/BIC."),
    z_min_m: float = typer.Option(None, "--z-min-m", help="Fit only z >= this, m."),
    z_max_m: float = typer.Option(None, "--z-max-m", help="Fit only z <= this, m."),
    unweighted: bool = typer.Option(False, "--unweighted", help="Ignore vx_sem_m_s."),
    as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
) -> None:
    """Fit the fluidity model (z_s, lambda; optionally k) to a velocity profile."""
    from drumpiv.api._fit import fit as fit_profile

    json_mode(as_json)
    json_path, fig_path = _output_paths(out)
    if k is not None and fit_k:
        raise UsageError("give either --k K or --fit-k, not both")
    if not math.isfinite(omega_rpm):
        raise UsageError("--omega-rpm must be a number")
    with warnings.catch_warnings():  # printed below, with the notes
        warnings.simplefilter("ignore", DrumpivWarning)
        run = fit_profile(profile, theta_deg=theta_deg, height_m=height_m,
                          drum_radius_m=drum_radius_m, grain_diameter=grain_diameter,
                          omega_rpm=omega_rpm, k=k, fit_k=fit_k, xi=xi, compare=compare,
                          z_min_m=z_min_m, z_max_m=z_max_m, unweighted=unweighted)
    run.write_files(json_path, fig_path)
    if as_json:
        print_json({**run.fit, "warnings": run.warnings, "outputs": [str(json_path),
                                                                     str(fig_path)]})
        return
    result, k_info = run.result, run.k_fit
    for n in run.notes:
        err_console.print(f"[yellow]note:[/yellow] {n}", highlight=False)
    k_note = None
    if k_info is not None:
        lo, hi = k_info["k_ci"]
        k_note = (f"fitted, {k_info['confidence']:.0%} [{lo:.3g}, {hi:.3g}]"
                  + (" open" if any(k_info["ci_open"]) else ""))
    console.print(_fit_table(result.to_dict(), f"fluidity model fit of {profile.name}", k_note))
    if k_info is not None:
        err_console.print(
            f"[yellow]warning:[/yellow] one profile pins k poorly: k = {result.k:.3g} with a "
            f"{k_info['confidence']:.0%} interval [{lo:.3g}, {hi:.3g}] from the noise alone, and "
            "k trades off against lambda, so any model error moves it further. k is a batch "
            "constant: fit it once over many runs (`drumpiv batch`) and pass it with --k.",
            highlight=False)
    if run.comparison is not None:
        console.print(_comparison_table(run.comparison))
    for n in result.notes:
        err_console.print(f"[yellow]note:[/yellow] {n}", highlight=False)
    if result.quality != "ok":
        err_console.print(f"[yellow]warning:[/yellow] fit quality {result.quality}: "
                          + "; ".join(result.quality_reasons), highlight=False)
    console.print(f"wrote {json_path} and {fig_path}")


def _output_paths(out: Path) -> tuple[Path, Path]:
    """``(fit.json, profile_fit.png)`` for ``--out``: a folder, as ``analyze --out``.

    A path ending in ``.json`` (the old meaning of ``--out``) still works for one release: the
    JSON goes there and the figure beside it, with a deprecation warning.
    """
    if out.suffix.lower() == ".json":
        err_console.print(
            f"[yellow]deprecated:[/yellow] --out {out} is a file; give a folder (as analyze "
            f"--out): it will hold fit.json and profile_fit.png. Writing {out} and "
            f"{out.parent / 'profile_fit.png'} this time.", highlight=False)
        return out, out.parent / "profile_fit.png"
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a folder")
    return out / "fit.json", out / "profile_fit.png"
