"""Stand-ins for the batch tests: "videos" that are JSON files of model parameters.

A fake video holds the truth of one run (theta, H, R, d, Omega, k, xi, z_s, lambda, noise, seed,
regime, or ``fail``); :func:`fake_measure` turns it into a
:class:`drumpiv.pipeline.measure.VideoResult`
whose profile is drumpiv.model.equations.velocity_profile plus Gaussian noise, so the batch logic
(cache,
failures, executors, global k, aggregation) is tested without decoding any video.

The profile is the real :class:`drumpiv.piv.profile.Profile`: a test must fail, not pass, when
drumpiv's own modules do not import. ``DRUMPIV_FAKE_SLEEP_S`` makes each measurement take that
long (the kill-and-resume test needs a run to be caught in the middle).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.errors import InputError
from drumpiv.model.equations import velocity_profile
from drumpiv.pipeline.locate import DrumLocation
from drumpiv.pipeline.measure import VideoResult
from drumpiv.piv.profile import Profile

CALLS_DIR_ENV = "DRUMPIV_FAKE_CALLS"
SLEEP_ENV = "DRUMPIV_FAKE_SLEEP_S"


@dataclass
class FakeRegime:
    regime: str = "rolling"
    reason: str = ""


def write_fake_video(path: Path, **truth) -> Path:
    path.write_text(json.dumps(truth))
    return path


def _make_profile(t, sem_scale=1.0):
    d = t["d_m"]
    H = t["H_m"]
    z = np.arange(0.25 * d, H, 0.5 * d)
    v = velocity_profile(z, theta_rad=math.radians(t["theta_deg"]), H_m=H, R_m=t["R_m"], d_m=d,
                         omega_rad_s=t["omega_rad_s"], k=t["k"], xi=t.get("xi", 2.0),
                         z_s_m=t["z_s_over_H"] * H, lambda_m=t["lambda_over_H"] * H)
    rng = np.random.default_rng(t.get("seed", 0))
    noise = t.get("noise", 0.01) * np.max(np.abs(v))
    vx = v + rng.normal(0.0, noise, z.size)
    n = np.full(z.size, 200)
    std = np.full(z.size, noise * math.sqrt(200))
    sem = np.full(z.size, noise)
    edges = np.concatenate([z - 0.25 * d, [z[-1] + 0.25 * d]])
    zeros = np.zeros(z.size)
    prof = Profile(z_m=z, vx_m_s=vx, vx_std_m_s=std, vx_sem_m_s=sem, n=n, vz_m_s=zeros,
                   vz_std_m_s=zeros + noise, vz_sem_m_s=zeros + noise / 10,
                   n_blocks=np.full(z.size, 10.0), z_edges_m=edges,
                   n_vectors_offered=int(n.sum()), n_vectors_valid=int(n.sum()), n_pairs=29)
    return prof, v


def fake_measure(path, settings, options=None):
    """measure(path, settings) stand-in: reads the JSON truth, returns a VideoResult."""
    import os

    calls = os.environ.get(CALLS_DIR_ENV)
    if calls:  # one file per call, so counting works across processes
        Path(calls).mkdir(parents=True, exist_ok=True)
        name = f"{Path(path).name}.jobs{settings.jobs}.{os.getpid()}.{time.monotonic_ns()}"
        (Path(calls) / name).touch()
    try:
        t = json.loads(Path(path).read_text())
    except (ValueError, UnicodeDecodeError):
        raise InputError(f"{path}: truncated video (fake: not readable JSON)") from None
    if t.get("fail"):
        raise InputError(f"{path}: {t['fail']}")
    if t.get("interrupt"):
        raise KeyboardInterrupt
    time.sleep(float(os.environ.get(SLEEP_ENV, "0") or 0))
    prof, _ = _make_profile(t)
    n = 30
    th = t["theta_deg"] + np.random.default_rng(t.get("seed", 0) + 1).normal(0, 0.2, n)
    surface = pd.DataFrame({"frame": np.arange(n), "time_s": np.arange(n) / 60.0,
                            "theta_deg": th, "H_m": np.full(n, t["H_m"]),
                            "c_m": np.full(n, t["R_m"] - t["H_m"]), "ok": True,
                            "rises_to_the_right": True})
    m_per_px = 2 * t["R_m"] / 200.0
    loc = {"drum": DrumFrame((120.0, 120.0), t["R_m"] / m_per_px, m_per_px), "source": "fake"}
    if "nominal_radius_m" in DrumLocation.__dataclass_fields__:
        loc["nominal_radius_m"] = t["R_m"]
    drum = DrumLocation(**loc)
    return VideoResult(
        path=str(path), fps=60.0, shape=(240, 240), drum=drum, rotation="ccw",
        rotation_source="fake", profile=prof, surface=surface,
        regime=FakeRegime(t.get("regime", "rolling"), t.get("reason", "")), n_pairs=n - 1,
        n_pairs_skipped=0, rejected_fraction_mean=0.0, rejected_fraction_max=0.0,
        sample_field=None, sample_frame=None, sample_surface=None, seconds=0.01,
        # what analyze reads from the video when the settings do not give it (issue #20)
        omega_rad_s=t["omega_rad_s"] if settings.omega_rad_s is None else settings.omega_rad_s,
        grain_diameter_m=t["d_m"] if settings.grain_diameter_m is None
        else settings.grain_diameter_m,
    )


# A campaign of 2 speeds x 2 shapes x 3 repeats with one common k (the paper's experiments).
K_TRUE = 1.0
SHAPES = {0.0: dict(theta_deg=26.0, z_s_over_H=0.55, lambda_over_H=0.32),
          0.6: dict(theta_deg=31.0, z_s_over_H=0.62, lambda_over_H=0.26)}
SPEEDS_RPM = (2.0, 5.0)
R_M, D_M, H_M = 0.1, 0.004, 0.09


def truth_of(eta, omega_rpm):
    sh = SHAPES[eta]
    # faster drum: slightly steeper, thinner solid layer (as in the paper); same k.
    fast = omega_rpm > 3
    return dict(theta_deg=sh["theta_deg"] + (2.0 if fast else 0.0), H_m=H_M, R_m=R_M, d_m=D_M,
                omega_rad_s=omega_rpm * 2 * math.pi / 60, k=K_TRUE, xi=2.0,
                z_s_over_H=sh["z_s_over_H"] - (0.03 if fast else 0.0),
                lambda_over_H=sh["lambda_over_H"], noise=0.01)


def write_campaign(folder: Path, *, extra_rows=(), manifest_name="manifest.csv"):
    """Fake videos + manifest (relative paths) for the 2 x 2 x 3 campaign. Returns the manifest."""
    vids = folder / "videos"
    vids.mkdir(parents=True, exist_ok=True)
    rows = []
    seed = 0
    for eta in SHAPES:
        for w in SPEEDS_RPM:
            for rep in (1, 2, 3):
                seed += 1
                name = f"eta{eta:g}_w{w:g}_r{rep}.json"
                write_fake_video(vids / name, seed=seed, **truth_of(eta, w))
                rows.append({"video": f"videos/{name}", "eta": eta, "omega_rpm": w,
                             "repeat": rep})
    rows.extend(extra_rows)
    man = folder / manifest_name
    pd.DataFrame(rows).to_csv(man, index=False)
    return man


def fake_analyze_result(folder: Path, *, k: float = 1.0, n_repeats: int = 1, eta=0.0, rpm=2.0):
    """An :class:`drumpiv.pipeline.run.AnalyzeResult` of fake repeats, as ``analyze`` returns it,
    without decoding a video (for the output-writing tests)."""
    from drumpiv.pipeline.combine import combine_runs, fit_condition
    from drumpiv.pipeline.run import AnalyzeResult
    from drumpiv.pipeline.settings import AnalyzeSettings

    t = truth_of(eta, rpm)
    settings = AnalyzeSettings(grain_diameter_m=D_M, drum_diameter_m=2 * R_M,
                               omega_rad_s=t["omega_rad_s"], k=k)
    folder.mkdir(parents=True, exist_ok=True)
    runs = [fake_measure(str(write_fake_video(folder / f"fake{i}.json", seed=i, **t)), settings)
            for i in range(n_repeats)]
    cond = combine_runs(runs, settings)
    timings = {"measure_s": 0.01, "fit_s": 0.01, "pairs": 29, "pairs_per_s": 2900.0,
               "pass_s": 0.01, "pass_pairs_per_s": 2900.0, "jobs": 1}
    return AnalyzeResult(settings, cond, fit_condition(cond, settings), timings,
                         [{"path": r.path, "sha256": ""} for r in runs])
