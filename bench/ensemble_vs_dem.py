"""The ensemble's fluctuation RMS against the DEM's own fluctuations (issue #21, part 5).

End to end from a fixed seed: a DEM drum of disks at the paper's Omega = 10 rpm
(``drumpiv.dem.solver.run_drum``, states saved at the video's frame rate), filmed
(``drumpiv.dem.render.render_video``), measured by ``drumpiv analyze --mode ensemble`` and
``--mode pairs`` with the truth's exact calibration, and compared per 0.5 d bin with what the
states say, computed apart from any image or PIV code (``drumpiv.dem.fluctuations``):

* ``std_texture``: the std of the texture's displacement velocity over a 0.1 d row of Sigma
  and all the pairs (the displacement PDF the ensemble's relation ``<C> = <A> ⊛ p`` is about);
* ``std_window``: the temporal std of the same row's window-mean velocity;
* ``window_std_centres``: the temporal std of the mean of the grain centres in the bin's
  window (Sigma wide, a bin tall);
* ``std_shear``: the part of ``std_texture`` the mean profile alone gives (a grain's texture
  spans its diameter);
* ``grain_std_disp`` / ``grain_std_inst``: per-grain std of the displacement velocity over one
  frame interval / of the instantaneous velocity, centres in the bin and Sigma;
* ``dem_layer_std``: ``vx_std_m_s`` of the DEM analysis (``analyze_states`` over the filmed
  interval: 40 r wide, 1.5 r layers, instantaneous velocities), interpolated to the bins.

It also estimates the ensemble's noise floor (bins deep in the solid-body part, where the
texture truth is below 0.25 px per frame), reads the RMS fit's bound of the run
(``drumpiv.piv.ensemble._conv_fit`` bounds the PDF's variance by ``n_taps - 1`` px^2; analyze
plans ``n_taps`` from the pilot pairs, ``run.json`` ``ensemble[0].plan``) and counts the bins
whose RMS was censored at it (NaN).

Usage (``nice``, one worker; a few minutes, most of it the DEM)::

    PYTHONPATH=. nice -n 10 .venv/bin/python bench/ensemble_vs_dem.py --workdir /tmp/ens-dem \
        [--reuse] [--figure docs/figures/ensemble_vs_dem.png] [--out bench/ensemble_vs_dem.json]

Writes the JSON result (every bin, the summary) and, with ``--figure``, the figure of
``docs/ensemble.md``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent

#: Bins whose texture truth is below this many px per frame are the noise-floor bins.
FLOOR_TRUTH_PX = 0.25
#: ... and above this fraction of H (the rows at the wall are cut by the rim mask).
FLOOR_Z_MIN_H = 0.05
#: Bins whose texture truth is above this many px per frame are the "flowing" zone (where the
#: RMS fit of the +-4 px search, bounded at 1 px per frame, read its bound: from 0.62 H on the
#: 60 r film).
FLOWING_TRUTH_PX = 0.9


def simulate(workdir: Path, args, reuse: bool) -> Path:
    """The DEM run (states every 1/fps) in ``workdir/dem``; kept when complete and ``reuse``."""
    from drumpiv.dem.solver import DemConfig, run_drum

    run_dir = workdir / "dem"
    done = run_dir / "run_complete.json"
    if reuse and done.exists():
        return run_dir
    cfg = DemConfig(eta=args.eta, omega_rad_s=args.omega_rpm * 2 * math.pi / 60,
                    rotation=args.rotation, drum_radius_grains=args.drum_radius_grains,
                    duration_s=args.simulate_s, seed=args.seed, save_every_s=1.0 / args.fps)
    # one thread: one force chunk, so the run is the same on any machine (tests/_accuracy.py)
    info = run_drum(cfg, run_dir, threads=1)
    done.write_text(json.dumps({"n_grains": info.n_grains}))
    return run_dir


def render(run_dir: Path, workdir: Path, args, reuse: bool) -> tuple[Path, dict]:
    """The film from ``--film-start-s`` to the end, at the save rate, and its truth.json."""
    from drumpiv.dem.render import RenderSettings, open_run, render_video

    video = workdir / "video" / "drum.mp4"
    truth_path = video.parent / "truth.json"
    if not (reuse and video.exists() and truth_path.exists()):
        ds = open_run(run_dir)
        try:
            render_video(ds, video, RenderSettings(width=args.size, height=args.size,
                                                   start_s=args.film_start_s, seed=args.seed),
                         source=str(run_dir))
        finally:
            ds.close()
    return video, json.loads(truth_path.read_text())


def analyze(video: Path, truth: dict, mode: str, jobs: int, reuse: bool) -> pd.DataFrame:
    """``drumpiv analyze --mode MODE`` with the renderer's exact calibration; its profile.csv."""
    from drumpiv.cli import main

    out = video.parent / f"analysis-{mode}"
    if not (reuse and (out / "profile.csv").exists()):
        args = ["analyze", str(video), "--calibration", str(video.with_suffix(".toml")),
                "--grain-diameter", repr(truth["d_m"]), "--omega-rpm", repr(truth["omega_rpm"]),
                "--out", str(out), "--mode", mode, "--jobs", str(jobs), "--no-figures"]
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            code = main(args)
        if code != 0:
            raise SystemExit(f"analyze --mode {mode} exited with {code}: "
                             + " ".join(err.getvalue().split())[-800:])
    return pd.read_csv(out / "profile.csv")


def ensemble_wide(video: Path, truth: dict, edges: np.ndarray, search_px: int,
                  n_taps: int) -> pd.DataFrame:
    """The ensemble run through the library with a wider last search and RMS kernel: a check
    of the method without the 1 px ceiling, not what ``analyze`` does.

    The passes of ``analyze --mode ensemble`` (``drumpiv/pipeline/_ensemble.py``: 60 pilot
    pairs searched by ``first_pass_search`` then +-4 px, then every pair) but the last pass
    searches +-``search_px`` about the predictor and the PDF's kernels have ``n_taps`` 3-tap
    factors (variance bound ``n_taps - 1`` px^2 instead of 1); the surfaces are the truth's
    per-frame lines (``frames_theta_deg``, ``frames_H_m``), not ``detect_surface``'s.
    """
    import cv2

    from drumpiv.camera.drum_frame import DrumFrame
    from drumpiv.piv import ensemble as E

    cap = cv2.VideoCapture(str(video))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY))
    cap.release()
    th = np.radians(truth["frames_theta_deg"])
    Hs = np.asarray(truth["frames_H_m"], dtype=float)
    n = min(len(frames), len(th))
    drum = DrumFrame(tuple(truth["center_px"]), truth["radius_px"], truth["m_per_px"])
    d = truth["d_m"]
    geom0 = E.ensemble_strip_geometry(drum, d, truth["slice_width_m"], Hs.max() + d)
    first = E.first_pass_search(geom0.d_px)
    geom = E.ensemble_strip_geometry(drum, d, truth["slice_width_m"], Hs.max() + d,
                                     max_shift_px=(search_px + 4 + 0.15 * geom0.d_px,
                                                   first[1] + search_px + 5))
    band = max(1, int(round(0.1 * geom.d_px)))
    dt = 1.0 / truth["fps"]
    pred = None
    for search, last in ((first, False), ((4, 4), False), ((search_px, search_px), True)):
        acc = E.EnsembleAccumulator(geom, pred, search, auto=last)
        for k in range(n - 1 if last else min(n - 1, 60)):
            acc.add(*E.extract_ensemble_strips(
                frames[k], frames[k + 1], geom, 0.5 * (th[k] + th[k + 1]),
                truth["rotation"], (Hs[k], Hs[k + 1]), predictor=acc.predictor))
        field = E.ensemble_result(acc, band, dt, fluctuations=last, rms_taps=n_taps)
        pred = field.predictor()
    prof = E.to_profile(field, edges)
    return pd.DataFrame({"z_m": prof.z_m, "vx_m_s": prof.vx_m_s, "vx_std_m_s": prof.vx_std_m_s})


def dem_truth(run_dir: Path, truth: dict, edges: np.ndarray) -> pd.DataFrame:
    """The states' statistics on the ensemble's bins (drumpiv.dem.fluctuations), and the DEM
    analysis' per-layer std over the filmed interval, interpolated to the bins."""
    from drumpiv.dem.analysis import analyze_states
    from drumpiv.dem.fluctuations import slice_fluctuations_from_states
    from drumpiv.dem.render import open_run

    d = truth["d_m"]
    ds = open_run(run_dir)
    try:
        acc = slice_fluctuations_from_states(
            ds, truth["frames_time_s"], np.radians(truth["frames_theta_deg"]),
            slice_width_m=truth["slice_width_m"], row_m=0.1 * d, bin_edges_m=edges)
        bins = acc.bins()
        res = analyze_states(ds.load(), t_start_s=truth["t_start_s"], fit_velocity=False)
    finally:
        ds.close()
    prof = res.profiles
    ok = np.isfinite(prof["vx_std_m_s"].to_numpy()) & (prof["n"].to_numpy() > 0)
    bins["dem_layer_std_m_s"] = np.interp(bins["z_m"], prof["z_m"][ok], prof["vx_std_m_s"][ok],
                                          left=np.nan, right=np.nan)
    return bins


def _floor(rms, tex, sel):
    """The RMS's noise floor from the bins ``sel``: the median excess over the truth in
    quadrature (a width the peak has without any true spread), and the RMS with it removed."""
    f2 = float(np.median(rms[sel] ** 2 - tex[sel] ** 2)) if sel.any() else float("nan")
    return math.sqrt(max(f2, 0.0)), np.sqrt(np.clip(rms**2 - f2, 0.0, None))


def compare(ens: pd.DataFrame, bands: pd.DataFrame, pairs: pd.DataFrame, tb: pd.DataFrame,
            truth: dict, wide: pd.DataFrame | None = None, wide_n_taps: int = 0,
            rms_bound_px: float = 1.0) -> dict:
    """Per bin table and summary by zone: ratios, noise floor, censored bins, the wide check.

    Zones: ``bed`` (the floor bins: texture truth below ``FLOOR_TRUTH_PX``, above
    ``FLOOR_Z_MIN_H``), ``flowing`` (texture truth above ``FLOWING_TRUTH_PX``) and
    ``between`` (the rest). ``censored``: a band of the bin (``profile_bands.csv``) had its
    RMS fit at the bound (the bin's RMS is NaN).
    """
    H = float(truth["H_m"])
    px_m_s = truth["m_per_px"] * truth["fps"]  # 1 px per frame in m/s
    z = ens["z_m"].to_numpy(float)
    edges = np.r_[ens["z_lo_m"].to_numpy(float), ens["z_hi_m"].to_numpy(float)[-1]]
    b = float(np.median(np.diff(z)))
    # the pair mode's bins end at its own H: match each ensemble bin to the nearest centre
    zp = pairs["z_m"].to_numpy(float)
    j = np.clip(np.searchsorted(zp, z), 1, len(zp) - 1)
    j = np.where(np.abs(zp[j - 1] - z) < np.abs(zp[j] - z), j - 1, j)
    pstd = np.where(np.abs(zp[j] - z) <= 0.5 * b, pairs["vx_std_m_s"].to_numpy(float)[j],
                    np.nan)
    e = ens["vx_std_m_s"].to_numpy(float)
    tex = tb["std_texture_m_s"].to_numpy(float)
    ceiling = rms_bound_px * px_m_s
    # a bin is censored when any of its bands sat at the fit's bound (its RMS is NaN)
    bz = bands["z_m"].to_numpy(float)
    at_cap = (bands["vx_rms_censored"].to_numpy(bool) if "vx_rms_censored" in bands
              else bands["vx_rms_m_s"].to_numpy(float) >= 0.99 * ceiling)
    bidx = np.searchsorted(edges, bz, side="right") - 1
    capped = np.zeros(len(z), dtype=bool)
    capped[np.unique(bidx[at_cap & (bidx >= 0) & (bidx < len(z))])] = True
    zH = z / H
    ok = (zH > FLOOR_Z_MIN_H) & np.isfinite(tex)
    bed = (tex < FLOOR_TRUTH_PX * px_m_s) & ok & np.isfinite(e)
    flowing = (tex >= FLOWING_TRUTH_PX * px_m_s) & ok
    between = ok & ~bed & ~flowing
    zone = np.where(bed, "bed", np.where(flowing, "flowing", np.where(between, "between", "")))
    floor, e_corr = _floor(e, tex, bed)
    table = pd.DataFrame({
        "z_m": z, "z_over_H": zH, "zone": zone, "censored": capped, "ens_rms_m_s": e,
        "ens_rms_floor_removed_m_s": e_corr, "pairs_std_m_s": pstd,
        "texture_std_m_s": tex, "window_std_m_s": tb["std_window_m_s"].to_numpy(float),
        "window_std_centres_m_s": tb["window_std_centres_m_s"].to_numpy(float),
        "shear_std_m_s": tb["std_shear_m_s"].to_numpy(float),
        "grain_std_disp_m_s": tb["grain_std_disp_m_s"].to_numpy(float),
        "grain_std_inst_m_s": tb["grain_std_inst_m_s"].to_numpy(float),
        "dem_layer_std_m_s": tb["dem_layer_std_m_s"].to_numpy(float),
        "vx_ens_m_s": ens["vx_m_s"].to_numpy(float), "vx_true_m_s": tb["vx_disp_m_s"],
    })
    wide_floor = wide_ceiling = float("nan")
    if wide is not None:
        w = wide["vx_std_m_s"].to_numpy(float)
        wide_ceiling = math.sqrt(max(wide_n_taps - 1, 0)) * px_m_s
        wide_floor, w_corr = _floor(w, tex, bed & np.isfinite(w))
        table["ens_wide_rms_m_s"] = w
        table["ens_wide_rms_floor_removed_m_s"] = w_corr
    with np.errstate(invalid="ignore", divide="ignore"):
        for name, col in (("texture", "texture_std_m_s"), ("window", "window_std_m_s"),
                          ("grain_inst", "grain_std_inst_m_s"),
                          ("dem_layer", "dem_layer_std_m_s"), ("pairs", "pairs_std_m_s")):
            table[f"ratio_{name}"] = e / table[col]
        table["ratio_texture_floor_removed"] = e_corr / tex
        if wide is not None:
            for name, col in (("texture", "texture_std_m_s"), ("window", "window_std_m_s")):
                table[f"ratio_wide_{name}"] = table["ens_wide_rms_m_s"] / table[col]
                table[f"ratio_wide_{name}_floor_removed"] = (
                    table["ens_wide_rms_floor_removed_m_s"] / table[col])

    def med(col, sel):
        v = table[col].to_numpy(float)[sel]
        v = v[np.isfinite(v)]
        return [float(np.median(v)), float(v.min()), float(v.max())] if v.size else None

    ratios = [c for c in table.columns if c.startswith("ratio_")]
    zones = {}
    for name, sel in (("bed", bed), ("between", between), ("flowing", flowing)):
        zones[name] = {"n_bins": int(sel.sum()), "n_censored": int((sel & capped).sum()),
                       "z_over_H": [float(zH[sel].min()), float(zH[sel].max())]
                       if sel.any() else None,
                       # [median, min, max] over the zone's bins
                       **{c: med(c, sel) for c in ratios}}
    summary = {
        "px_per_frame_m_s": px_m_s, "rms_ceiling_m_s": ceiling, "rms_bound_px": rms_bound_px,
        "n_censored_bins": int(capped.sum()), "noise_floor_m_s": floor,
        "noise_floor_px": floor / px_m_s, "wide_rms_ceiling_m_s": wide_ceiling,
        "wide_noise_floor_m_s": wide_floor, "zones": zones,
        "window_over_texture_std": float(np.nanmedian(table["window_std_m_s"]
                                                      / table["texture_std_m_s"])),
        "grain_inst_over_texture_std": float(np.nanmedian(table["grain_std_inst_m_s"]
                                                          / table["texture_std_m_s"])),
        "pairs_over_window_std": float(np.nanmedian(table["pairs_std_m_s"]
                                                    / table["window_std_m_s"])),
    }
    return {"summary": summary, "table": table}


def figure(table: pd.DataFrame, summary: dict, truth: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = table
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 5.2), sharey=True,
                                  gridspec_kw={"width_ratios": [3, 2]})
    zh = t["z_over_H"]
    ax.plot(t["ens_rms_m_s"], zh, "o-", color="k", ms=3.5, lw=1.2, label="ensemble RMS")
    if "ens_wide_rms_m_s" in t:
        ax.plot(t["ens_wide_rms_m_s"], zh, "^-", color="0.45", ms=3, lw=0.8,
                label=f"ensemble RMS, wide check (±{summary['wide_search_px']} px, "
                      f"{summary['wide_n_taps']} taps)")
    ax.plot(t["texture_std_m_s"], zh, "-", color="C0", lw=2,
            label="DEM: texture displacement std (what the ensemble estimates)")
    ax.plot(t["window_std_m_s"], zh, "--", color="C2", lw=1.5,
            label="DEM: std of the 0.1 d × Σ window mean")
    ax.plot(t["grain_std_inst_m_s"], zh, ":", color="C3", lw=1.8,
            label="DEM: per-grain std, instantaneous v_x")
    ax.plot(t["dem_layer_std_m_s"], zh, "-", color="C3", lw=0.8, alpha=0.6,
            label="DEM analysis vx_std (40 r, 1.5 r layers)")
    ax.plot(t["shear_std_m_s"], zh, "-", color="C1", lw=1,
            label="DEM: mean-shear part of the texture std")
    ax.plot(t["pairs_std_m_s"], zh, "s", color="C4", ms=2.5, mfc="none",
            label="pair mode vx_std (for reference)")
    ax.axvline(summary["rms_ceiling_m_s"], color="0.4", lw=0.8, ls="-.")
    if math.isfinite(summary["wide_rms_ceiling_m_s"]):
        ax.axvline(summary["wide_rms_ceiling_m_s"], color="0.6", lw=0.8, ls="-.")
        ax.text(summary["wide_rms_ceiling_m_s"], 0.75, " wide check's\n ceiling", fontsize=7,
                color="0.4")
    ax.text(summary["rms_ceiling_m_s"], 0.45,
            f" fit bound\n {summary['rms_bound_px']:.2g} px/frame", fontsize=7, color="0.3",
            va="bottom")
    ax.axvline(summary["noise_floor_m_s"], color="0.6", lw=0.8, ls=":")
    ax.text(summary["noise_floor_m_s"], 0.9, " noise\n floor", fontsize=7, color="0.4")
    ax.set_xlabel("v_x fluctuation (m/s)")
    ax.set_ylabel("z / H")
    ax.set_ylim(0, 1.03)
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title(f"DEM drum R = {truth['R_m'] / (truth['d_m'] / 2):.0f} r, "
                 f"{truth['omega_rpm']:g} rpm, {truth['n_frames']} frames at {truth['fps']:g} fps",
                 fontsize=9)
    # the ratios where the truth is above the floor: in the bed they only say "noise"
    t = t[t["zone"] != "bed"].where(t["z_over_H"] > FLOOR_Z_MIN_H)
    zh = t["z_over_H"]
    bed = summary["zones"]["bed"]["z_over_H"]
    if bed:
        ax2.axhspan(bed[0], bed[1], color="0.92")
        ax2.text(0.1, 0.5 * (bed[0] + bed[1]), "bed: the ensemble's noise floor\n"
                 f"({summary['noise_floor_px']:.2f} px) is 2-4x the truth", fontsize=7)
    with np.errstate(invalid="ignore"):
        ax2.plot(t["ratio_texture"], zh, "o-", color="C0", ms=3, label="ensemble / texture std")
        ax2.plot(t["ratio_texture_floor_removed"], zh, ".-", color="C0", alpha=0.5,
                 label="same, floor removed in quadrature")
        ax2.plot(t["ratio_window"], zh, "--", color="C2", label="ensemble / window std")
        if "ratio_wide_texture" in t:
            ax2.plot(t["ratio_wide_texture"], zh, "^-", color="0.45", ms=3, lw=0.8,
                     label="wide check / texture std")
        ax2.plot(t["ratio_grain_inst"], zh, ":", color="C3", label="ensemble / per-grain std")
    ax2.axvline(1, color="0.5", lw=0.8)
    flowing = summary["zones"]["flowing"]["z_over_H"]
    for y in ([flowing[0]] if flowing else []):
        if y is not None:
            ax2.axhline(y, color="0.4", lw=0.8, ls="-.")
            ax2.text(0.05, y + 0.01, "flowing (truth > 0.9 px) above", fontsize=7, color="0.3")
    ax2.set_xlim(0, 3)
    ax2.set_xlabel("ratio")
    ax2.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _round(x, sig=4):
    if isinstance(x, float):
        return float(f"{x:.{sig}g}") if math.isfinite(x) else None
    if isinstance(x, list):
        return [_round(v, sig) for v in x]
    if isinstance(x, dict):
        return {k: _round(v, sig) for k, v in x.items()}
    return x


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", type=Path, required=True, help="DEM run, video, analyses")
    ap.add_argument("--reuse", action="store_true", help="keep what is complete in --workdir")
    ap.add_argument("--out", type=Path, default=HERE / "ensemble_vs_dem.json")
    ap.add_argument("--figure", type=Path, default=None)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--eta", type=float, default=0.0)
    ap.add_argument("--omega-rpm", type=float, default=10.0)
    ap.add_argument("--rotation", default="cw")
    ap.add_argument("--drum-radius-grains", type=float, default=60.0)
    ap.add_argument("--simulate-s", type=float, default=8.0)
    ap.add_argument("--film-start-s", type=float, default=2.0)
    ap.add_argument("--fps", type=float, default=60.0, help="save rate = frame rate")
    ap.add_argument("--size", type=int, default=720, help="square image side, px")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--wide-search-px", type=int, default=10,
                    help="last-pass search of the check without the RMS ceiling (0: skip it)")
    ap.add_argument("--wide-n-taps", type=int, default=6)
    args = ap.parse_args(argv)

    workdir = args.workdir
    workdir.mkdir(parents=True, exist_ok=True)
    run_dir = simulate(workdir, args, args.reuse)
    video, truth = render(run_dir, workdir, args, args.reuse)
    ens = analyze(video, truth, "ensemble", args.jobs, args.reuse)
    pairs = analyze(video, truth, "pairs", args.jobs, args.reuse)
    z = ens["z_m"].to_numpy(float)
    edges = np.r_[ens["z_lo_m"].to_numpy(float), ens["z_hi_m"].to_numpy(float)[-1]]
    assert np.allclose(0.5 * (edges[:-1] + edges[1:]), z)
    tb = dem_truth(run_dir, truth, edges)
    wide = (ensemble_wide(video, truth, edges, args.wide_search_px, args.wide_n_taps)
            if args.wide_search_px > 0 else None)
    bands = pd.read_csv(video.parent / "analysis-ensemble" / "profile_bands.csv")
    run = json.loads((video.parent / "analysis-ensemble" / "run.json").read_text())
    plan = run["ensemble"][0].get("plan", {"rms_taps": [2, 2]})  # older runs: 2 factors
    bound = math.sqrt(plan["rms_taps"][1] - 1)  # v_x: the strip's columns
    res = compare(ens, bands, pairs, tb, truth, wide, args.wide_n_taps, bound)
    s, t = res["summary"], res["table"]
    s["wide_search_px"], s["wide_n_taps"] = args.wide_search_px, args.wide_n_taps
    s["plan"] = plan
    if args.figure is not None:
        figure(t, s, truth, args.figure)
    setup = {k: v for k, v in vars(args).items()
             if k not in ("workdir", "reuse", "out", "figure", "jobs")}
    record = {
        "what": __doc__.splitlines()[0],
        "setup": setup,
        "film": {k: truth[k] for k in ("n_grains", "n_frames", "fps", "t_start_s", "t_end_s",
                                       "theta_deg", "theta_std_deg", "H_m", "R_m", "d_m",
                                       "px_per_m")},
        "d_px": truth["d_m"] * truth["px_per_m"],
        "summary": s,
        "bins": {c: [v if isinstance(v, str) else float(v) for v in t[c]] for c in t.columns},
    }
    rec = _round(record)
    bins = rec.pop("bins")
    text = json.dumps(rec, indent=1, allow_nan=False)
    # one line per column of the per-bin table: the file stays small and readable
    cols = ",\n".join(f"  {json.dumps(c)}: {json.dumps(v, allow_nan=False)}"
                       for c, v in bins.items())
    args.out.write_text(text[:-2] + ',\n "bins": {\n' + cols + "\n }\n}\n")
    pd.set_option("display.width", 220)
    cols = ["z_over_H", "ens_rms_m_s", "texture_std_m_s", "window_std_m_s",
            "grain_std_inst_m_s", "dem_layer_std_m_s", "pairs_std_m_s", "ratio_texture",
            "ratio_window", "zone", "censored"] + (["ens_wide_rms_m_s"] if wide is not None else [])
    print(t[cols].round(4).to_string())
    print(json.dumps(_round(s), indent=1))
    print(f"wrote {args.out}" + (f" and {args.figure}" if args.figure else ""), file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
