"""Gather the Section III runs of docs/paper_reproduction.md: table, one k for all, figures.

Reads every ``RUNS/<name>/summary.json`` (+ ``profiles.csv``) written by ``drumpiv
simulate``, writes ``OUT/runs.csv`` (one row per finished run), ``OUT/k_fits.json`` (the one
k of all e = 0.3 disk runs with its interval, and k of every run alone), copies the small
results (``summary.json``, ``profiles.csv``) to ``OUT/<name>/`` and draws
``FIG/paper_*.png``. Unfinished runs (a checkpoint, no summary) are listed with how far they
got.

The paper's Section III procedure, one k over all runs then xi and lambda per run with z_s
fixed from phi(z) (eq:shear_rate on v_x and eq:Fphi against eq:orig_f on z_s..z_c), is
``drumpiv.dem.analysis.fit_sweep_k`` (``drumpiv.model.fit.fit_global_k_dem``): its table,
k with its interval at xi = 2, xi fitted per run as a check, lambda/H and z0/H per run, goes to
``OUT/k_fits_dem.csv`` (``set`` = the runs fitted together) and ``k_fits.json["dem"]``. The
velocity-only ``fit_global_k`` (z_s free) stays in ``k_fits.json["per_run"]`` and
``["all_e0.3"]``. Only ``summary.json`` and ``profiles.csv`` are read (no ``dem.nc``), so the
committed runs serve: ``--runs docs/paper_runs --out docs/paper_runs`` (then the committed
``unfinished.csv`` is kept).

Run: ``PYTHONPATH=. .venv/bin/python bench/paper_reproduction.py --runs /work/dem_runs/paper
--out docs/paper_runs --figures docs/figures``.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pandas as pd


def _row(name: str, s: dict) -> dict:
    cfg = s.get("config", {})
    H = s.get("H_m", float("nan"))
    return {
        "run": name, "eta": s.get("eta"), "omega_rpm": s.get("omega_rpm"),
        "R_over_r": cfg.get("drum_radius_grains"), "restitution": cfg.get("restitution"),
        "n_grains": s.get("n_grains"), "revolutions": cfg.get("revolutions"),
        "revolutions_averaged": s.get("revolutions_averaged"),
        "theta_deg": s.get("theta_deg"), "theta_std_deg": s.get("theta_std_deg"),
        "phi_s": s.get("phi_s"), "phi_bar": s.get("phi_bar"),
        "z_s_over_H": s.get("z_s_m", float("nan")) / H if H else float("nan"),
        "H_m": H, "sigma_zz_rms_rel": s.get("sigma_zz_rms_rel"),
        "sigma_xz_rms_rel": s.get("sigma_xz_rms_rel"),
        "k_run": s.get("vx_fit_k"), "xi_run": s.get("vx_fit_xi"),
        "lambda_over_H": s.get("vx_fit_lambda_over_H"), "z0_over_H": s.get("vx_fit_z0_over_H"),
        "wall_s": s.get("wall_s"), "particle_steps_per_s": s.get("particle_steps_per_s"),
    }


def _profile_data(name, s, prof):
    from drumpiv.model.fit import ProfileData

    H = s["H_m"]
    p = prof[(prof["z_m"] > 0) & (prof["z_m"] <= H) & np.isfinite(prof["vx_m_s"])]
    sem = p["vx_sem_m_s"].to_numpy() if "vx_sem_m_s" in p else None
    if sem is not None and not np.all(np.isfinite(sem) & (sem > 0)):
        sem = None
    return ProfileData(z_m=p["z_m"].to_numpy(), vx_m_s=p["vx_m_s"].to_numpy(), sem_m_s=sem,
                       theta_rad=math.radians(s["theta_deg"]), H_m=H, R_m=s["R_m"],
                       d_m=s["d_m"], omega_rad_s=s["omega_rad_s"], label=name)


def _k_dict(fit) -> dict:
    return {"k": fit.k, "k_ci": list(fit.k_ci), "ci_open": list(fit.ci_open),
            "confidence": fit.confidence, "well_constrained": bool(fit.well_constrained),
            "flatness": float(fit.flatness)}


def _dem_k(table, profiles, base, out: Path) -> dict:
    """One k (xi = 2, and xi free as a check) over the e = 0.3 runs and over all runs, by
    fit_sweep_k (fit_global_k_dem); writes OUT/k_fits_dem.csv, returns the k's for k_fits.json."""
    from drumpiv.dem.analysis import fit_sweep_k

    sets = {"all_e0.3": base, "all": list(profiles)}
    tables, res = [], {}
    for set_name, names in sets.items():
        if not names or (set_name == "all" and names == base):
            continue
        try:
            tab, fits = fit_sweep_k([(n, *profiles[n]) for n in names])
        except Exception as exc:  # noqa: BLE001  a failed fit must not lose the table
            res[set_name] = {"error": str(exc)}
            continue
        tables.append(tab.assign(set=set_name))
        res[set_name] = {"runs": names, **{
            key: {"k": f.k, "k_ci": f.k_ci, "ci_open": f.ci_open,
                  "well_constrained": f.well_constrained, "xi_fixed": f.xi_fixed,
                  "notes": f.notes} for key, f in fits.items()}}
    # each run alone, by the same procedure: k against the drum's size (the figure)
    res["alone"] = {}
    for name in profiles:
        try:
            tab, fits = fit_sweep_k([(name, *profiles[name])])
        except Exception as exc:  # noqa: BLE001
            res["alone"][name] = {"error": str(exc)}
            continue
        tables.append(tab.assign(set=f"alone:{name}"))
        res["alone"][name] = {key: {"k": f.k, "k_ci": f.k_ci, "ci_open": f.ci_open,
                                    "well_constrained": f.well_constrained,
                                    "xi_fixed": f.xi_fixed} for key, f in fits.items()}
    if tables:
        cols = ["set", "run"]
        pd.concat(tables).pipe(lambda t: t[cols + [c for c in t if c not in cols]]).to_csv(
            out / "k_fits_dem.csv", index=False, float_format="%.5g")
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default="/work/dem_runs/paper")
    ap.add_argument("--out", default="docs/paper_runs")
    ap.add_argument("--figures", default="docs/figures")
    args = ap.parse_args()
    runs, out, fig_dir = Path(args.runs), Path(args.out), Path(args.figures)
    out.mkdir(parents=True, exist_ok=True)
    rows, pds, unfinished = [], {}, []
    profiles = {}
    for d in sorted(p for p in runs.iterdir() if p.is_dir()):
        sj = d / "summary.json"
        if not sj.exists():
            ck = d / "checkpoint.npz"
            if ck.exists():
                from drumpiv.dem.states import read_checkpoint

                arrays, meta = read_checkpoint(ck)
                cfg = json.loads(meta["config"])
                period = 2 * math.pi / cfg["omega_rad_s"]
                unfinished.append({"run": d.name, "n_grains": int(arrays["x"].size),
                                   "revolutions_done": meta["block"] * cfg["save_every_s"]
                                   / period, "revolutions_asked": cfg["revolutions"],
                                   "wall_s": meta["wall_s"]})
            else:
                unfinished.append({"run": d.name, "revolutions_done": 0.0,
                                   "note": "filling (no checkpoint yet)"})
            continue
        s = json.loads(sj.read_text())
        rows.append(_row(d.name, s))
        (out / d.name).mkdir(exist_ok=True)
        for f in ("summary.json", "profiles.csv"):
            src, dst = d / f, out / d.name / f
            # --runs docs/paper_runs --out docs/paper_runs: the files are already there
            if src.exists() and not (dst.exists() and dst.samefile(src)):
                shutil.copy(src, dst)
        if (d / "profiles.csv").exists() and math.isfinite(s.get("H_m", float("nan"))):
            prof = pd.read_csv(d / "profiles.csv")
            profiles[d.name] = (s, prof)
            try:
                pds[d.name] = _profile_data(d.name, s, prof)
            except Exception as exc:  # noqa: BLE001  a run without a usable profile
                print(f"{d.name}: no velocity profile for k ({exc})")
    table = pd.DataFrame(rows)
    table.to_csv(out / "runs.csv", index=False)
    if runs.resolve() != out.resolve():  # else the committed list of unfinished runs stays
        pd.DataFrame(unfinished).to_csv(out / "unfinished.csv", index=False)
    from drumpiv.model.fit import fit_global_k

    kfits: dict = {"per_run": {}}
    for name, pd_ in pds.items():
        try:
            kfits["per_run"][name] = _k_dict(fit_global_k([pd_]))
        except Exception as exc:  # noqa: BLE001
            kfits["per_run"][name] = {"error": str(exc)}
    base = [n for n in pds if (table.set_index("run").loc[n, "restitution"] == 0.3)]
    if base:
        kfits["all_e0.3"] = {"runs": base, **_k_dict(fit_global_k([pds[n] for n in base]))}
    kfits["dem"] = _dem_k(table, profiles, base, out)
    (out / "k_fits.json").write_text(json.dumps(kfits, indent=1, default=float))
    print(table.to_string(index=False))
    print(json.dumps(kfits, indent=1, default=float))
    print("unfinished:", unfinished)
    _figures(table, profiles, kfits, fig_dir)


def _figures(table, profiles, kfits, fig_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig_dir.mkdir(parents=True, exist_ok=True)
    if profiles:
        fig, ax = plt.subplots(1, 4, figsize=(15, 4.2), sharey=True)
        for name, (s, p) in profiles.items():
            zh = p["z_m"] / s["H_m"]
            ax[0].plot(p["phi"], zh, ".-", label=name)
            ax[1].plot(p["vx_m_s"] / (s["omega_rad_s"] * s["R_m"]), zh, ".-")
            # the stresses of a 2D run are forces per length: older runs named them _Pa
            unit = "_N_m" if "sigma_zz_N_m" in p else "_Pa"
            ax[2].plot(p["sigma_zz" + unit], zh, ".-")
            ax[3].plot(p["sigma_xz" + unit], zh, ".-")
        for a, lab in zip(ax, ("φ", "v_x / (Ω R)", "σ_zz (N/m)", "σ_xz (N/m)"), strict=True):
            a.set_xlabel(lab)
            a.grid(alpha=0.3)
        ax[0].set_ylabel("z / H")
        ax[0].set_ylim(0, 1.1)
        ax[0].legend(fontsize=7)
        fig.suptitle("DEM profiles in Σ (drumpiv), Section III quantities")
        fig.tight_layout()
        fig.savefig(fig_dir / "paper_profiles.png", dpi=110)
        plt.close(fig)
    disks = table[(table["eta"] == 0) & (table["omega_rpm"] == 10)] if len(table) else table
    alone = kfits.get("dem", {}).get("alone", {})
    if len(disks):
        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        for e, grp in disks.groupby("restitution"):
            # the paper's procedure on each run alone (xi = 2, z_s from phi), else the
            # velocity-only fit (z_s free, which trades with k)
            ks = [alone.get(r, {}).get("xi_fixed") or kfits["per_run"].get(r, {})
                  for r in grp["run"]]
            k = np.array([d.get("k", np.nan) for d in ks], float)
            lo = np.array([d.get("k_ci", [np.nan, np.nan])[0] for d in ks], float)
            hi = np.array([d.get("k_ci", [np.nan, np.nan])[1] for d in ks], float)
            x = grp["R_over_r"].to_numpy(float)
            ax[0].errorbar(x, k, yerr=[k - lo, hi - k], fmt="o", capsize=3, label=f"e = {e:g}")
            ax[1].errorbar(x, grp["theta_deg"], yerr=grp["theta_std_deg"], fmt="o", capsize=3,
                           label=f"e = {e:g}")
        ax[0].axhline(10, color="k", ls="--", lw=1, label="paper: k = 10")
        ax[0].set_xlabel("drum radius R / r̄")
        ax[0].set_ylabel("k (ξ = 2, z_s from φ; one run, 95 % interval)")
        ax[0].set_yscale("log")
        ax[0].legend(fontsize=8)
        ax[1].set_xlabel("drum radius R / r̄")
        ax[1].set_ylabel("⟨θ⟩ (deg)")
        ax[1].legend(fontsize=8)
        for a in ax:
            a.grid(alpha=0.3)
        fig.suptitle("disks at 10 rpm: k and ⟨θ⟩ against drum size and restitution")
        fig.tight_layout()
        fig.savefig(fig_dir / "paper_k_vs_drum_size.png", dpi=110)
        plt.close(fig)


if __name__ == "__main__":
    main()
