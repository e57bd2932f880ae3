"""Known-truth cases for the regression suite and bench/accuracy.py (one definition of each).

A case makes a video whose truth is known -- a prescribed-field synthetic video
(:func:`drumpiv.synth.write_synth_video`) or a DEM run filmed by :mod:`drumpiv.dem.render` --
runs ``drumpiv analyze`` on it (the command line, so the output files of the contract are
what is checked), and scores the result against ``truth.json`` with the design's measures:

* ``theta_err_deg``: measured minus true free-surface angle;
* ``profile_rms_frac``: RMS of (measured - true) v_x over the bins with
  0.05 H <= z <= 0.92 H, divided by the largest |true v_x| in that band;
* ``z0_over_H_err``: measured minus true z0/H; ``lambda_over_H_relerr``: relative error of
  lambda/H (for DEM cases the "true" values are those of the model fitted, with the same k, to
  the DEM's own profile).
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


@dataclass(frozen=True)
class SynthCase:
    """A prescribed-field synthetic video (parameters of :class:`drumpiv.synth.SynthParams`)."""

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
        from drumpiv.synth import SynthParams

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
        from drumpiv.synth import write_synth_video

        write_synth_video(video, case.params())
    else:
        from drumpiv.dem.render import RenderSettings, open_run, render_video
        from drumpiv.dem.solver import run_drum

        run_dir = workdir / "dem"
        done = run_dir / "run_complete.json"
        if not (reuse and done.exists()):
            info = run_drum(case.config(), run_dir)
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
    from drumpiv.fit import fit_profile_free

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
                jobs: int = 1, include_non_rolling: bool = False) -> tuple[dict, pd.DataFrame]:
    """``drumpiv analyze`` on the video with the truth's drum, grains, speed and k.

    ``include_non_rolling`` passes ``--include-non-rolling``: for DEM films, whose small drums
    flow less steadily than a lab drum, the comparison with the truth of the same frames holds
    whatever analyze's regime verdict (fit.json records the verdict).
    """
    import contextlib
    import io
    import sys

    from drumpiv.cli import main

    k = truth.get("k", 1.0) if k is None else k
    args = ["analyze", str(video), "--out", str(out),
            "--drum-diameter", repr(2 * truth["R_m"]), "--grain-diameter", repr(truth["d_m"]),
            "--omega-rpm", repr(truth["omega_rpm"]), "--k", repr(float(k)),
            "--jobs", str(jobs), "--no-figures"]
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
    in_band_t = ok_t & (z_t >= BAND[0] * H) & (z_t <= BAND[1] * H)
    vmax = float(np.max(np.abs(v_t[in_band_t])))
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
