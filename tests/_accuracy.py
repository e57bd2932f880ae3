"""Known-truth cases for the regression suite and bench/accuracy.py (one definition of each).

A case makes a video whose truth is known -- a prescribed-field synthetic video
(:func:`drumpiv.synthetic.synth.write_synth_video`) or a DEM run filmed by
:mod:`drumpiv.dem.render` --
runs ``drumpiv analyze`` on it (the command line, so the output files of the contract are
what is checked), and scores the result against ``truth.json`` with the design's measures:

* ``theta_err_deg``: measured minus true free-surface angle;
* ``profile_rms_frac``: RMS of (measured - true) v_x over the bins with
  0.05 H <= z <= 0.92 H, divided by the largest |true v_x| in that band;
* ``z0_over_H_err``: measured minus true z0/H; ``lambda_over_H_relerr``: relative error of
  lambda/H (for DEM cases the "true" values are those of the model fitted, with the same k, to
  the DEM's own profile);
* recorded, held to no bar: ``top_bins_*`` (:func:`top_bin_errors`), the error of the bins
  with centre in 0.92-1.0 H against the model, the grain-centre truth and the texture truth.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

# The design's bars on synthetic videos with known truth.
THETA_TOL_DEG = 0.3
PROFILE_RMS_TOL = 0.05
Z0_OVER_H_TOL = 0.03
LAMBDA_OVER_H_RELTOL = 0.20
# The bar for the profile of a DEM-rendered video against the DEM's own profile.
DEM_PROFILE_RMS_TOL = 0.08
BAND = (0.05, 0.92)
# The top bins of issue #15, scored but held to no bar.
TOP_BAND = (0.92, 1.0)
# A measured bin's centre truth is defined where the truth's grain centres in it number at
# least this fraction of the typical count over its width (drumpiv.synthetic.synth's rule).
TOP_MIN_COUNT_FRACTION = 0.1


@dataclass(frozen=True)
class SynthCase:
    """A prescribed-field synthetic video (the parameters of ``SynthParams``)."""

    name: str
    rotation: str = "ccw"
    h_over_r: float = 1.0
    fps: float = 60.0
    duration_s: float = 1.5
    width_px: int = 480
    height_px: int = 360
    extra: dict = field(default_factory=dict)

    kind = "synth"

    def params(self):
        from drumpiv.synthetic.synth import SynthParams

        return SynthParams(width_px=self.width_px, height_px=self.height_px, fps=self.fps,
                           duration_s=self.duration_s, rotation=self.rotation,
                           h_over_r=self.h_over_r, seed=7, **self.extra)


@dataclass(frozen=True)
class DemCase:
    """A DEM run (:class:`drumpiv.dem.solver.DemConfig`) filmed by the renderer."""

    name: str
    eta: float = 0.0
    omega_rpm: float = 10.0
    rotation: str = "cw"
    drum_radius_grains: float = 30.0
    simulate_s: float = 2.0
    film_start_s: float = 1.0
    width_px: int = 480
    height_px: int = 400
    fps: float | None = None
    seed: int = 0
    # The force sums' chunks, fixed: a new run's chunks are otherwise numba's thread count, so
    # the (chaotic) run, and the error measured on its film, would depend on the machine's
    # cores and on what an earlier test left numba set to (issue #22). A run is bit-for-bit
    # the same for a given number of chunks on any number of threads.
    chunks: int = 2

    kind = "dem"

    def config(self):
        from drumpiv.dem.solver import DemConfig

        return DemConfig(eta=self.eta, omega_rad_s=self.omega_rpm * 2 * math.pi / 60,
                         rotation=self.rotation, drum_radius_grains=self.drum_radius_grains,
                         duration_s=self.simulate_s, seed=self.seed)


def make_video(case, workdir: Path, *, reuse: bool = False) -> tuple[Path, dict]:
    """Make the case's video and truth.json in ``workdir``; returns ``(video, truth)``.

    With ``reuse``, a video (or a DEM run) already complete in ``workdir`` is kept.
    """
    workdir = Path(workdir)
    video = workdir / "video" / f"{case.name}.mp4"
    if reuse and video.exists() and (video.parent / "truth.json").exists():
        return video, json.loads((video.parent / "truth.json").read_text())
    if case.kind == "synth":
        from drumpiv.synthetic.synth import write_synth_video

        write_synth_video(video, case.params())
    else:
        from drumpiv.dem.render import RenderSettings, open_run, render_video
        from drumpiv.dem.solver import run_drum

        run_dir = workdir / "dem"
        done = run_dir / "run_complete.json"
        if not (reuse and done.exists()):
            info = run_drum(case.config(), run_dir, threads=case.chunks)
            done.write_text(json.dumps({"n_grains": info.n_grains, "wall_s": info.wall_s,
                                        "particle_steps_per_s": info.particle_steps_per_s}))
        ds = open_run(run_dir)
        try:
            render_video(ds, video, RenderSettings(width=case.width_px, height=case.height_px,
                                                   fps=case.fps, start_s=case.film_start_s,
                                                   seed=case.seed),
                         source=str(run_dir))
        finally:
            ds.close()
    truth = json.loads((video.parent / "truth.json").read_text())
    return video, truth


def dem_model_truth(truth: dict) -> dict:
    """The model fitted to the DEM's own profile (k free, xi = 2): k, z0/H, lambda/H.

    Gives the DEM cases "true" model parameters, so the fit of the measured profile (with
    this k) can be scored like a synthetic case.
    """
    from drumpiv.model.fit import fit_profile_free

    z = np.asarray(truth["profile_z_m"], dtype=float)
    v = np.asarray(truth["profile_vx_m_s"], dtype=float)
    H = truth["H_m"]
    keep = np.isfinite(v) & (z <= 0.95 * H)
    f = fit_profile_free(z[keep], v[keep], theta_rad=math.radians(truth["theta_deg"]), H_m=H,
                         R_m=truth["R_m"], d_m=truth["d_m"], omega_rad_s=truth["omega_rad_s"])
    d = f.to_dict()
    return {"k": float(d["k"]), "z0_over_H": float(d["z0_over_H"]),
            "lambda_over_H": float(d["lambda_over_H"])}


def run_analyze(video: Path, truth: dict, out: Path, *, k: float | None = None,
                jobs: int | None = None, include_non_rolling: bool = False,
                mode: str = "pairs") -> tuple[dict, pd.DataFrame]:
    """``drumpiv analyze`` on the video with the truth's drum, grains, speed and k.

    ``mode`` is ``analyze --mode`` (``pairs`` or ``ensemble``); both are scored alike.
    ``jobs`` is ``--jobs``; by default ``DRUMPIV_TEST_JOBS`` (tests/_portability.py, 1).

    ``include_non_rolling`` passes ``--include-non-rolling``: for DEM films, whose small drums
    flow less steadily than a lab drum, the comparison with the truth of the same frames holds
    whatever analyze's regime verdict (fit.json records the verdict).
    """
    import contextlib
    import io
    import sys

    from drumpiv.cli import main

    k = truth.get("k", 1.0) if k is None else k
    if jobs is None:  # make test-portability runs these at 1 and 2 workers
        import _portability

        jobs = _portability.JOBS
    args = ["analyze", str(video), "--out", str(out),
            "--drum-diameter", repr(2 * truth["R_m"]), "--grain-diameter", repr(truth["d_m"]),
            "--omega-rpm", repr(truth["omega_rpm"]), "--k", repr(float(k)),
            "--jobs", str(jobs), "--no-figures", "--mode", mode]
    if include_non_rolling:
        args.append("--include-non-rolling")
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main(args)
    sys.stderr.write(err.getvalue())
    if code != 0:
        msg = " ".join(err.getvalue().split())
        raise AssertionError(f"drumpiv analyze exited with {code} ({msg}): {' '.join(args)}")
    fit = json.loads((out / "fit.json").read_text())
    prof = pd.read_csv(out / "profile.csv")
    return fit, prof


def truth_vmax(truth: dict) -> float:
    """max|v_x| of the truth's profile over the band 0.05-0.92 H: the scale of every % error."""
    H = truth["H_m"]
    z_t = np.asarray(truth["profile_z_m"], dtype=float)
    v_t = np.asarray(truth["profile_vx_m_s"], dtype=float)
    in_band_t = np.isfinite(v_t) & (z_t >= BAND[0] * H) & (z_t <= BAND[1] * H)
    return float(np.max(np.abs(v_t[in_band_t])))


def _overlap_mean(lo, hi, centres, width, values, weights, min_weight=0.0):
    """Mean of a binned truth over [lo, hi]: its bins (``centres`` +- ``width``/2) weighted by
    their overlap with the interval times ``weights``; NaN below ``min_weight``."""
    centres = np.asarray(centres, dtype=float)
    values = np.asarray(values, dtype=float)
    weights = np.asarray(weights, dtype=float)
    overlap = np.clip(np.minimum(hi, centres + 0.5 * width)
                      - np.maximum(lo, centres - 0.5 * width), 0.0, None) / width
    w = overlap * np.where(np.isfinite(values), weights, 0.0)
    if not w.sum() > min_weight or not w.sum() > 0:
        return float("nan")
    return float(np.sum(w * np.where(w > 0, values, 0.0)) / w.sum())


def _truth_bins(truth: dict, kind: str):
    """``(centres, width, values, weights, min weight per unit width)`` of a binned truth, or
    None: the synth fine grids (grain centres weighted by count, texture by visible area), or
    the DEM's own grain-centre profile (its ``bin_m`` bins, weighted by count)."""
    if kind == "centres" and "truth_centres_fine_vx_m_s" in truth:
        z = np.asarray(truth["truth_centres_fine_z_m"], dtype=float)
        n = np.asarray(truth["truth_centres_fine_n"], dtype=float)
        v = np.asarray(truth["truth_centres_fine_vx_m_s"], dtype=float)
    elif kind == "centres" and truth.get("profile_method", "").startswith("mean v_x of the grain"):
        z = np.asarray(truth["profile_z_m"], dtype=float)
        n = np.asarray(truth["profile_n"], dtype=float)
        v = np.asarray(truth["profile_vx_m_s"], dtype=float)
        width = float(truth["bin_m"])
        return z, width, v, n, TOP_MIN_COUNT_FRACTION * np.median(n[n > 0]) / width
    elif kind == "texture" and "truth_texture_fine_vx_m_s" in truth:
        z = np.asarray(truth["truth_texture_fine_z_m"], dtype=float)
        n = np.asarray(truth["truth_texture_fine_coverage"], dtype=float)
        v = np.asarray(truth["truth_texture_fine_vx_m_s"], dtype=float)
        return z, float(np.median(np.diff(z))), v, n, 0.0
    elif kind == "texture_rolling" and "truth_texture_fine_rolling_vx_m_s" in truth:
        z = np.asarray(truth["truth_texture_fine_z_m"], dtype=float)
        n = np.asarray(truth["truth_texture_fine_coverage"], dtype=float)
        v = np.asarray(truth["truth_texture_fine_rolling_vx_m_s"], dtype=float)
        return z, float(np.median(np.diff(z))), v, n, 0.0
    else:
        return None
    width = float(np.median(np.diff(z)))
    return z, width, v, n, TOP_MIN_COUNT_FRACTION * np.median(n[n > 0]) / width


def _model_vx(truth: dict, z_m):
    """The synthetic video's prescribed v_x(z) (the model with the truth's parameters)."""
    from drumpiv.model.equations import velocity_profile

    return velocity_profile(np.asarray(z_m, dtype=float), theta_rad=math.radians(
        truth["theta_deg"]), H_m=truth["H_m"], R_m=truth["R_m"], d_m=truth["d_m"],
        omega_rad_s=truth["omega_rad_s"], k=truth["k"], xi=truth["xi"],
        z_s_m=truth["z_s_m"], lambda_m=truth["lambda_m"])  # fmt: skip


def top_bin_errors(z_m, vx_m_s, truth: dict, *, vmax_m_s: float | None = None,
                   band=TOP_BAND) -> dict:
    """Errors of a profile's top bins against the model, grain-centre and texture truths.

    Parameters
    ----------
    z_m, vx_m_s : arrays
        A measured profile: bin centres (equal bins, as ``profile.csv``) and mean v_x. Any
        mode's profile (pairs, ensemble) is scored the same way.
    truth : dict
        The case's truth.json.
    vmax_m_s : float, optional
        Scale of the errors; default the largest |v_x| of the truth's profile over the whole
        bed (the issue's "max|v|": the surface or the wall speed), larger than the band's
        :func:`truth_vmax` that scales ``profile_rms_frac``.
    band : (float, float)
        The bins scored: centre within ``band`` times the true H.

    Returns
    -------
    dict
        ``top_bins_z_m`` (the bins' centres), ``top_bins_vmax_m_s``, and for each truth
        ``T`` in ``model``, ``centres``, ``texture``, ``texture_rolling``:
        ``top_bins_err_T`` (measured minus
        true per bin, fraction of ``vmax_m_s``; NaN where that truth is not defined) and
        ``top_bin_worst_err_T`` (the signed error of largest magnitude; NaN when none).
        Each truth is averaged over the measured bin's own span ``z +- b/2`` (b the bin
        spacing), clipped to [0, H]: the model (synthetic videos: the prescribed field) as
        its continuous mean, the centre truth weighting its fine bins by their grain count
        (the DEM's own grain-centre profile for DEM videos), the texture truth by the grains'
        visible area.
        The centre truth is not defined where the grain centres in the span number less
        than ``TOP_MIN_COUNT_FRACTION`` of the typical count for its width; there is no
        model (DEM) or texture truth (DEM) where truth.json has none.
    """
    H = float(truth["H_m"])
    z = np.asarray(z_m, dtype=float)
    v = np.asarray(vx_m_s, dtype=float)
    v_t = np.asarray(truth["profile_vx_m_s"], dtype=float)
    ok_t = np.isfinite(v_t)
    vmax = float(np.max(np.abs(v_t[ok_t]))) if vmax_m_s is None else float(vmax_m_s)
    b = float(np.median(np.diff(z))) if z.size > 1 else float(truth["d_m"]) / 2
    top = np.isfinite(v) & (z >= band[0] * H) & (z <= band[1] * H)
    out: dict = {"top_bins_z_m": z[top].tolist(), "top_bins_vmax_m_s": vmax}
    # a prescribed-field video carries its model's parameters (a DEM truth has none)
    synth = all(k in truth for k in ("z_s_m", "lambda_m", "k", "xi", "theta_deg"))
    for kind in ("model", "centres", "texture", "texture_rolling"):
        errs = []
        bins = None if kind == "model" else _truth_bins(truth, kind)
        for zc, vm in zip(z[top], v[top], strict=True):
            lo, hi = max(zc - 0.5 * b, 0.0), min(zc + 0.5 * b, H)
            if kind == "model":
                ref = (float(np.mean(_model_vx(truth, np.linspace(lo, hi, 201))))
                       if synth and hi > lo else float("nan"))
            elif bins is None or not hi > lo:
                ref = float("nan")
            else:
                zb, width, vb, wb, w_per_m = bins
                ref = _overlap_mean(lo, hi, zb, width, vb, wb, min_weight=w_per_m * (hi - lo))
            errs.append((vm - ref) / vmax)
        errs = np.asarray(errs, dtype=float)
        out[f"top_bins_err_{kind}"] = errs.tolist()
        fin = errs[np.isfinite(errs)]
        out[f"top_bin_worst_err_{kind}"] = (float(fin[np.argmax(np.abs(fin))]) if fin.size
                                            else float("nan"))
    return out


def score(fit: dict, prof: pd.DataFrame, truth: dict, model_truth: dict | None = None) -> dict:
    """The design's error measures of one analysed video against its truth."""
    H = truth["H_m"]
    z_t = np.asarray(truth["profile_z_m"], dtype=float)
    v_t = np.asarray(truth["profile_vx_m_s"], dtype=float)
    ok_t = np.isfinite(v_t)
    z = prof["z_m"].to_numpy(float)
    v = prof["vx_m_s"].to_numpy(float)
    band = (z >= BAND[0] * H) & (z <= BAND[1] * H) & np.isfinite(v)
    band &= (z >= z_t[ok_t].min()) & (z <= z_t[ok_t].max())
    v_true = np.interp(z[band], z_t[ok_t], v_t[ok_t])
    vmax = truth_vmax(truth)
    # the bins analyze should fill in the band (centres (i + 1/2) b, b = 0.5 d by default)
    b = float(truth.get("bin_m", 0.5 * truth["d_m"]))
    centres = (np.arange(int(2 * truth["R_m"] / b) + 1) + 0.5) * b
    n_band_t = int(np.sum((centres >= BAND[0] * H) & (centres <= BAND[1] * H)))
    out = {
        "theta_true_deg": truth["theta_deg"],
        "theta_deg": fit["theta_deg"],
        "theta_err_deg": fit["theta_deg"] - truth["theta_deg"],
        "H_err_over_H": (fit["H_m"] - H) / H,
        "profile_rms_frac": float(np.sqrt(np.mean((v[band] - v_true) ** 2)) / vmax)
        if band.any() else float("nan"),
        "regime": fit.get("regime"),
        "truth_theta_std_deg": truth.get("theta_std_deg"),
        "profile_bins": int(band.sum()),
        "profile_bins_truth": n_band_t,
        "vmax_m_s": vmax,
    }
    ref = model_truth if model_truth is not None else truth
    if "z0_over_H" in ref and "lambda_over_H" in ref:
        out["z0_over_H_true"] = ref["z0_over_H"]
        out["z0_over_H_err"] = fit["z0_over_H"] - ref["z0_over_H"]
        out["lambda_over_H_true"] = ref["lambda_over_H"]
        out["lambda_over_H_relerr"] = (fit["lambda_over_H"] - ref["lambda_over_H"]) / ref[
            "lambda_over_H"]
    out.update(top_bin_errors(z, v, truth))
    return out


def fluctuation_comparison(pairs: pd.DataFrame, ensemble: pd.DataFrame, H_m: float, *,
                           floor_band: float = 0.6, resolved_factor: float = 3.0) -> dict:
    """The ensemble's fluctuation RMS against the pair mode's std of the vectors, per bin.

    Both ``profile.csv`` tables of one video (``vx_std_m_s``: the std of the pair vectors in
    pair mode, the fluctuation RMS of the summed correlation in ensemble mode; the same bins).
    A bin is *resolved* by the pairs where their std is at least ``resolved_factor`` times
    the pair mode's noise floor, the median std of the bins below ``floor_band`` H (on the
    synthetic videos the flow there has no spread at all). Returns ``fluct_floor_m_s``,
    ``fluct_z_m`` and ``fluct_ratio`` (ensemble / pairs, resolved bins), ``fluct_ratio_median``
    and ``fluct_ratio_worst`` (the ratio farthest from 1), NaN when no bin is resolved.
    """
    m = pairs.merge(ensemble, on="z_m", suffixes=("_p", "_e"))
    z = m["z_m"].to_numpy(float)
    sp = m["vx_std_m_s_p"].to_numpy(float)
    se = m["vx_std_m_s_e"].to_numpy(float)
    low = (z < floor_band * H_m) & np.isfinite(sp)
    floor = float(np.median(sp[low])) if low.any() else float("nan")
    res = np.isfinite(sp) & np.isfinite(se) & (sp >= resolved_factor * floor) & (z <= H_m)
    ratio = se[res] / sp[res]
    out = {"fluct_floor_m_s": floor, "fluct_z_m": z[res].tolist(), "fluct_ratio": ratio.tolist()}
    if ratio.size:
        out["fluct_ratio_median"] = float(np.median(ratio))
        out["fluct_ratio_worst"] = float(ratio[np.argmax(np.abs(ratio - 1))])
    else:
        out["fluct_ratio_median"] = out["fluct_ratio_worst"] = float("nan")
    return out


def failures(s: dict, *, profile_tol: float = PROFILE_RMS_TOL, model: bool = True) -> list[str]:
    """The bars a scored case misses (empty when it passes)."""
    bad = []
    if not abs(s["theta_err_deg"]) <= THETA_TOL_DEG:
        bad.append(f"theta off by {s['theta_err_deg']:+.3f} deg (bar {THETA_TOL_DEG})")
    if not s["profile_rms_frac"] <= profile_tol:
        bad.append(f"profile RMS {100 * s['profile_rms_frac']:.2f} % of max|v| "
                   f"(bar {100 * profile_tol:.0f} %)")
    if s["profile_bins"] < 0.8 * s["profile_bins_truth"]:
        bad.append(f"only {s['profile_bins']} of {s['profile_bins_truth']} bins of the band "
                   "measured")
    if model and "z0_over_H_err" in s:
        if not abs(s["z0_over_H_err"]) <= Z0_OVER_H_TOL:
            bad.append(f"z0/H off by {s['z0_over_H_err']:+.4f} (bar {Z0_OVER_H_TOL})")
        if not abs(s["lambda_over_H_relerr"]) <= LAMBDA_OVER_H_RELTOL:
            bad.append(f"lambda/H off by {100 * s['lambda_over_H_relerr']:+.1f} % "
                       f"(bar {100 * LAMBDA_OVER_H_RELTOL:.0f} %)")
    return bad


# --------------------------------------------------------------------------------------------
# The slow cases (tests/test_regression_slow.py and bench/accuracy.py)

RPM = 2 * math.pi / 60

SYNTH_SLOW = [
    SynthCase("synth-ccw-half-4rpm-720p", rotation="ccw", h_over_r=1.0, fps=60.0,
              duration_s=3.0, width_px=960, height_px=720),
    SynthCase("synth-cw-0.8-8rpm", rotation="cw", h_over_r=0.8, fps=60.0, duration_s=3.0,
              width_px=960, height_px=720,
              extra={"omega_rad_s": 8 * RPM, "zs_over_h": 0.5, "lambda_over_h": 0.2}),
    SynthCase("synth-ccw-half-2rpm-30fps", rotation="ccw", h_over_r=1.0, fps=30.0,
              duration_s=4.0, width_px=960, height_px=720,
              extra={"omega_rad_s": 2 * RPM, "zs_over_h": 0.7, "lambda_over_h": 0.35}),
]

# The cases bench/accuracy.py also runs with ``analyze --mode ensemble`` (issue #15).
ENSEMBLE_CASES = tuple(c.name for c in SYNTH_SLOW)

# DEM runs from the filled drum, filmed over their second half at 60 fps (the save rate). Small
# drums (a few hundred grains) avalanche: at 10 rpm a 30 r drum's theta swings by 3-5 deg
# (std) from one frame to the next, which analyze rightly calls unsteady; R = 40 r at 15 rpm
# flows continuously (std 1-2 deg). The eta = 0.9 crosses cost ~30 times the disks per
# particle-step (4 arms, a 3x smaller time step), so their drum is smaller and their run shorter.
DEM_SLOW = [
    DemCase("dem-eta0-15rpm", eta=0.0, omega_rpm=15.0, drum_radius_grains=40, simulate_s=4.0,
            film_start_s=2.0, width_px=720, height_px=720),
    DemCase("dem-eta0.5-15rpm", eta=0.5, omega_rpm=15.0, drum_radius_grains=40,
            simulate_s=4.0, film_start_s=2.0, width_px=720, height_px=720),
    DemCase("dem-eta0.9-15rpm", eta=0.9, omega_rpm=15.0, drum_radius_grains=40,
            simulate_s=4.0, film_start_s=2.0, width_px=720, height_px=720),
    DemCase("dem-eta0-8rpm-ccw", eta=0.0, omega_rpm=8.0, rotation="ccw", drum_radius_grains=40,
            simulate_s=5.0, film_start_s=3.0, width_px=720, height_px=720),
]
