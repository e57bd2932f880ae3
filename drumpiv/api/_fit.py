"""``drumpiv.fit``: a velocity profile (a table or a CSV) -> the model's parameters."""

from __future__ import annotations

import math
import os
from pathlib import Path

from drumpiv.api._repr import html_summary
from drumpiv.api._warn import emit
from drumpiv.errors import InputError

__all__ = ["fit", "FitRun", "read_profile", "REQUIRED_COLUMNS"]

REQUIRED_COLUMNS = ("z_m", "vx_m_s")


def read_profile(profile) -> tuple[object, list[str]]:
    """A profile table (``z_m, vx_m_s`` [, ``vx_sem_m_s``, ``n``]) and the notes on it.

    Parameters
    ----------
    profile : pandas.DataFrame or path-like
        A table, or ``profile.csv`` of ``drumpiv analyze`` (or any CSV with those columns).

    Returns
    -------
    (pandas.DataFrame, list of str)
        Rows with ``n == 0`` (empty bins of ``drumpiv analyze``) are dropped; missing standard
        errors make the fit unweighted (a note says so). Any other missing value is an error.
    """
    import numpy as np
    import pandas as pd

    if isinstance(profile, pd.DataFrame):
        df, where = profile.copy(), "the profile"
    else:
        path = Path(profile)
        where = str(path)
        if not path.exists():
            raise InputError(f"{path}: no such file")
        if path.is_dir():
            raise InputError(f"{path}: is a folder, expected a CSV file")
        try:
            df = pd.read_csv(path)
        except Exception as exc:  # pandas raises many kinds; the user needs the reason only
            raise InputError(f"{path}: not a readable CSV ({type(exc).__name__}: {exc})") from None
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        found = ", ".join(map(str, df.columns))
        raise InputError(f"{where}: missing column(s) {', '.join(missing)}; found {found}")
    notes = []
    for c in [c for c in ("z_m", "vx_m_s", "vx_sem_m_s", "n") if c in df.columns]:
        df[c] = pd.to_numeric(df[c], errors="coerce")
    if "n" in df.columns:
        empty = df["n"].fillna(0) <= 0
        if empty.any():
            notes.append(f"dropped {int(empty.sum())} empty bin(s) (n = 0)")
            df = df.loc[~empty]
    if "vx_sem_m_s" in df.columns:
        sem = df["vx_sem_m_s"].to_numpy(float)
        if not np.all(np.isfinite(sem) & (sem > 0)):
            notes.append("some standard errors are missing or zero: the fit is unweighted")
            df = df.drop(columns="vx_sem_m_s")
    return df.reset_index(drop=True), notes


def fit(profile, *, theta_deg, height_m, drum_radius_m, grain_diameter, omega_rpm, k=None,
        fit_k: bool = False, xi: float = 2.0, compare: bool = False, z_min_m=None,
        z_max_m=None, unweighted: bool = False, out=None) -> FitRun:
    """Fit the fluidity model (z_s, lambda; optionally k) to a velocity profile.

    The function behind ``drumpiv fit``, with the same options and defaults.

    Parameters
    ----------
    profile : pandas.DataFrame or path-like
        ``z_m, vx_m_s`` [, ``vx_sem_m_s``, ``n``]: e.g. :attr:`Analysis.profile
        <drumpiv.api.Analysis.profile>` or a ``profile.csv``.
    theta_deg, height_m, drum_radius_m, grain_diameter : float
        Mean surface angle (degrees), bed height H in the slice (m), drum radius R (m), grain
        diameter d (m).
    omega_rpm : float
        Drum speed, rpm (magnitude).
    k : float, optional
        Model constant k (default 1, the paper's experiments; fit it once over a batch).
    fit_k : bool
        Fit k on this one profile (poorly pinned by one profile; prefer a batch).
    xi : float
        Model constant xi (the paper: 2).
    compare : bool
        Also fit the classic alternative profiles and rank them by AIC/BIC.
    z_min_m, z_max_m : float, optional
        Fit only z in this range, m.
    unweighted : bool
        Ignore ``vx_sem_m_s``.
    out : path-like, optional
        Write ``fit.json`` and ``profile_fit.png`` in this folder.

    Returns
    -------
    FitRun
        ``.fit`` (``fit.json``'s keys), ``.profile``, ``.notes``, ``.plot(ax)``, ``.write(out)``.
    """
    from drumpiv import __version__
    from drumpiv.io import file_sha256
    from drumpiv.model import fit as F
    from drumpiv.units import rpm_to_rad_s

    if k is not None and fit_k:
        raise InputError("give either k or fit_k, not both")
    if not math.isfinite(float(omega_rpm)):
        raise InputError("omega_rpm must be a number")
    df, notes = read_profile(profile)
    z = df["z_m"].to_numpy(float)
    vx = df["vx_m_s"].to_numpy(float)
    sem = None if unweighted or "vx_sem_m_s" not in df.columns else df["vx_sem_m_s"].to_numpy(float)
    geo = dict(theta_rad=math.radians(theta_deg), H_m=height_m, R_m=drum_radius_m,
               d_m=grain_diameter, omega_rad_s=rpm_to_rad_s(omega_rpm))
    label = "the profile" if not isinstance(profile, str | os.PathLike) else str(profile)
    k_info = None
    if fit_k:
        c = F.validate_profile(z, vx, **geo, sem_m_s=sem, z_min_m=z_min_m, z_max_m=z_max_m)
        g = F.fit_global_k([F.ProfileData(c.z, c.v, c.sem, label=label, **geo)], xi=xi)
        k_info = {key: val for key, val in g.to_dict().items() if key != "profiles"}
        # the joint fit of (z_s, lambda, k) at the same minimum, so that the errors of z_s and
        # lambda include their correlation with k
        result = F.fit_profile_free(c.z, c.v, **geo, sem_m_s=c.sem, k0=g.k, xi0=xi)
        result.notes = [n for n in result.notes if "degenerate" not in n]
        result.notes.append("k fitted on a single profile")
    else:
        result = F.fit_profile(z, vx, **geo, k=1.0 if k is None else k, xi=xi, sem_m_s=sem,
                               z_min_m=z_min_m, z_max_m=z_max_m)
    comparison = None
    if compare:
        comparison = F.compare_models(z, vx, **geo, k=result.k, xi=xi, sem_m_s=sem,
                                      z_min_m=z_min_m, z_max_m=z_max_m)
    record = {
        **result.to_dict(),
        "rotation": None,  # not known from a profile; `drumpiv analyze` fills it
        "regime": None,
        "omega_rpm": omega_rpm,
        "input": ({"path": str(profile), "sha256": file_sha256(profile), "notes": notes}
                  if isinstance(profile, str | os.PathLike)
                  else {"path": None, "sha256": None, "notes": notes}),
        "drumpiv_version": __version__,
    }
    if k_info is not None:
        record["k_fit"] = k_info
    if comparison is not None:
        record["model_comparison"] = comparison.to_dict(orient="records")
    run = FitRun(result, record, df, notes, k_info=k_info, comparison=comparison, label=label)
    if out is not None:
        run.write(out)
    warn = [{"code": "fit_quality", "message": f"fit quality {result.quality}: "
             + "; ".join(result.quality_reasons)}] if result.quality != "ok" else []
    if k_info is not None:
        lo, hi = k_info["k_ci"]
        warn.append({"code": "k_single_profile", "message":
                     f"one profile pins k poorly: k = {result.k:.3g} with a "
                     f"{k_info['confidence']:.0%} interval [{lo:.3g}, {hi:.3g}]; fit k once "
                     "over a batch and pass it"})
    run.warnings = warn
    emit(warn)
    return run


class FitRun:
    """What ``drumpiv.fit`` gives.

    Attributes
    ----------
    fit : dict
        ``fit.json``'s content.
    profile : pandas.DataFrame
        The profile fitted (after the notes' clean-up).
    notes : list of str
        What was done to the profile (empty bins dropped, weights dropped).
    result : drumpiv.model.fit.ProfileFit
        The fit itself (``predict(z_m)``, the parameters and their errors).
    k_fit : dict or None
        With ``fit_k``: k's interval and the residual curve.
    comparison : pandas.DataFrame or None
        With ``compare``: the alternative profiles ranked by AIC/BIC.
    warnings : list of dict
        ``{"code", "message"}`` (``fit_quality``, ``k_single_profile``).
    """

    def __init__(self, result, record, profile, notes, *, k_info=None, comparison=None,
                 label=""):
        self.result = result
        self.fit = record
        self.profile = profile
        self.notes = notes
        self.k_fit = k_info
        self.comparison = comparison
        self.label = label
        self.warnings: list[dict] = []
        self.written: dict = {}

    def write(self, out) -> dict:
        """``fit.json`` and ``profile_fit.png`` in the folder ``out``; returns ``{name: path}``."""
        out = Path(out)
        if out.exists() and not out.is_dir():
            raise InputError(f"{out} exists and is not a folder")
        return self.write_files(out / "fit.json", out / "profile_fit.png")

    def write_files(self, json_path, figure_path) -> dict:
        """The two files at the given paths (the figure first, the JSON last: its presence
        means the fit completed); returns ``{name: path}``."""
        from drumpiv.figures.analysis import plot_profile_fit
        from drumpiv.io import write_json

        name = Path(self.label).name if self.label else "profile"
        fig = plot_profile_fit(self.result, figure_path,
                               title=f"{name}: quality {self.result.quality}")
        js = write_json(json_path, self.fit)
        self.written = {"profile_fit.png": fig, "fit.json": js}
        return self.written

    def plot(self, ax=None):
        """The fitted profile with the model and the drum's line on ``ax``; returns the axes."""
        from drumpiv.figures.analysis import draw_profile, profile_fit_figure

        if ax is None:
            import matplotlib.pyplot as plt

            ax = plt.gca()
        return draw_profile(ax, **profile_fit_figure(self.result))

    def __repr__(self) -> str:
        f = self.fit
        return (f"<drumpiv.FitRun z0/H={f['z0_over_H']:.3f} lambda/H={f['lambda_over_H']:.3f} "
                f"k={f['k']:.3g} xi={f['xi']:.3g} quality={f.get('quality')}>")

    def _repr_html_(self) -> str:
        f = self.fit
        rows = [("z_s", f"{f['z_s_m']:.4g} m"), ("λ", f"{f['lambda_m']:.4g} m"),
                ("z0/H, λ/H", f"{f['z0_over_H']:.3f}, {f['lambda_over_H']:.3f}"),
                ("k, ξ", f"{f['k']:.3g}, {f['xi']:.3g}"), ("RMSE", f"{f['rmse_m_s']:.3g} m/s"),
                ("quality", str(f.get("quality")))]
        return html_summary("drumpiv fit", rows)
