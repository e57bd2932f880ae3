"""The lab-camera robustness record: cases, the new user's commands, and the scoring.

One definition shared by ``tests/test_robustness.py`` and ``bench/robustness.py``.

A case is a video of :mod:`drumpiv.synthetic.labcam` (a drum drawn apart from drumpiv's renderers)
with
one stressor at one strength. :func:`run_case` does what a new user does::

    python -m drumpiv calibrate VIDEO --drum-diameter D --out cal.toml [--level-line X1,Y1,X2,Y2]
    python -m drumpiv analyze VIDEO --calibration cal.toml --grain-diameter d --omega-rpm W \\
        --k K --out DIR --no-figures --jobs J

(``sys.executable`` in a subprocess, so ``PYTHONPATH`` decides which tree is judged; ``--k`` is
the scene's, as a lab knows its k from a batch fit). :func:`score` holds the result to the
design's bars -- theta within 0.3 deg, v_x RMS <= 5 % of max|v| over 0.05..0.92 H (and 80 % of
the band's bins measured), z0/H within 0.03, lambda/H within 20 %, rim centre and radius within
0.3 % (from the calibration TOML's ``center_px`` and ``radius_px``).

Verdict: ``pass`` when every bar holds; ``refused`` (counts as a pass where the case allows a
refusal: the information is not in the video) when a command exits 1; ``warned`` (a pass) when
bars fail but for each failing bar the analyzer gave a warning that names its cause -- a code
in the case's ``accept`` list that is also a cause of that bar (:data:`BAR_CAUSES`);
otherwise ``FAIL`` (a silent wrong number, or a refusal where none is allowed) or ``ERROR``
(exit 2 / a crash).

Warnings contract assumed of the analyzer: ``run.json["warnings"]`` is a list of
``{"code": str, "message": str}`` (the calibration's own warnings carried over), and the
calibration TOML may hold ``warnings`` as a list of codes or of such tables.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
import sys
import time
import tomllib
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd
from _accuracy import (
    BAND,
    LAMBDA_OVER_H_RELTOL,
    PROFILE_RMS_TOL,
    THETA_TOL_DEG,
    Z0_OVER_H_TOL,
)

from drumpiv.synthetic.labcam import (
    RANDOM_STRESSORS,
    LabScene,
    drawing_version,
    random_scene,
    stressor_scene,
    write_lab_video,
)

RIM_TOL = 0.003  # rim centre (as a fraction of R) and radius, relative
BINS_FRACTION = 0.8  # of the band's bins the profile must fill

# Warning codes that name each stressor's cause (the analyzer's run.json contract).
_TIMING = ("timestamps_irregular",)
ACCEPT = {
    "clean": (),
    "rim_bright": (),  # a plain step edge must be found, whatever the ring looks like
    "rim_dark": (),
    "rim_none": ("rim_not_found",),
    "rim_ribs": (),
    "light_gradient": (),
    "vignetting": (),
    "glare": ("glare", "low_texture", "few_surfaces", "surface_disagrees", "surface_from_motion",
              "surface_outliers"),
    "flicker": ("flicker",),
    "backlit": (),
    "colour": ("low_texture", "colour_converted", "surface_from_motion", "surface_rough"),
    "motion_blur": ("motion_blur", "low_texture"),
    "h264": ("compression", "low_texture", "surface_rough"),
    "mjpeg": ("compression", "low_texture", "surface_rough"),
    "roll": (),  # the level line is given: theta must be right
    "roll_nolevel": ("level_unknown",),
    "ellipse": ("rim_ellipse",),
    "barrel": ("level_line_lens", "rim_ellipse", "rim_uncertain"),
    "dropped": ("dropped_frames", *_TIMING),
    "duplicated": ("duplicate_frames", *_TIMING),
    "vfr": _TIMING,
    "curved": ("surface_curved",),
    "resolution": (),
}
ACCEPT["bad_day"] = tuple(sorted({c for v in ACCEPT.values() for c in v}))
# A warning excuses a failing bar only if it names a cause of that bar: theta is moved by the
# camera's roll and tilt, by the surface's shape and by holes in its top row of grains
# (surface_rough: top grains lost against the back tilt the chord, random scene 017) and by
# a level line read through an unknown lens (level_line_lens); the rim by the rim's look;
# the profile and the fit by anything that moves z, the scale, the time step or the texture;
# the fit's z0/H and lambda/H also by the fit's own error where it exceeds their bars
# (fit_uncertain: the profile, its bins counted per PIV window, does not pin the model -- a
# measured cause, not a stressor's, so it is accepted of the random scenes only).
_GEOMETRY = ("level_unknown", "rim_ellipse", "surface_curved", "level_line_lens")
_RIM = ("rim_not_found", "rim_ellipse", "rim_uncertain")
BAR_CAUSES = {
    "theta": _GEOMETRY + ("few_surfaces", "glare", "surface_disagrees", "surface_from_motion",
                          "surface_outliers", "surface_rough"),
    "rim": _RIM,
    "profile": tuple(sorted({c for v in ACCEPT.values() for c in v} - {"level_unknown"})),
}
BAR_CAUSES["fit"] = BAR_CAUSES["profile"] + ("fit_uncertain",)
# Where the information is not in the video, a refusal (exit 1, a message) is a right answer.
REFUSAL_OK = {"rim_none"}


@dataclass(frozen=True)
class Case:
    """One video of the suite: a stressor at a strength, its size and length."""

    name: str
    stressor: str
    strength: int = 1
    width_px: int = 640
    height_px: int = 360
    duration_s: float = 1.5
    fps: float = 60.0
    rotation: str = "ccw"
    level_line: bool = False  # give calibrate --level-line from the truth
    fast: bool = False

    @property
    def generator(self) -> str:
        return "roll" if self.stressor == "roll_nolevel" else self.stressor

    @property
    def accept(self) -> tuple[str, ...]:
        return ACCEPT[self.stressor]

    @property
    def refusal_ok(self) -> bool:
        return self.stressor in REFUSAL_OK

    def scene(self) -> LabScene:
        base = LabScene(width_px=self.width_px, height_px=self.height_px, fps=self.fps,
                        duration_s=self.duration_s, rotation=self.rotation)
        sc = stressor_scene(base, self.generator, self.strength)
        return replace(sc, stressor=self.stressor)

    def key(self) -> str:
        """A hash of the scene: a cached video is reused only if it shows this scene."""
        sc = self.scene()
        # [GENERATOR_VERSION, scene] for a flat surface (its key as before the curved drawing
        # had its own version), [GENERATOR_VERSION, CURVED_DRAWING_VERSION, scene] for a curved
        blob = json.dumps([*drawing_version(sc), asdict(sc)], sort_keys=True, default=str)
        return hashlib.sha1(blob.encode()).hexdigest()[:16]

    @property
    def video_name(self) -> str:
        return "video.avi" if self.scene().codec == "mjpeg" else "video.mp4"


def _c(name, stressor, strength=1, **kw):
    return Case(name, stressor, strength, **kw)


HD = {"width_px": 1280, "height_px": 720}
# Fast cases (make test): 1 s at 640x360.
FAST = dict(duration_s=1.0, fast=True)
CASES = [
    _c("clean", "clean", 0, **FAST),
    _c("clean-720p", "clean", 0, **HD),  # the control of the 720p cases
    _c("rim_bright-1", "rim_bright", 1),
    _c("rim_bright-2", "rim_bright", 2, rotation="cw", **FAST),
    _c("rim_bright-issue", "rim_bright", 3, **HD),
    _c("rim_dark-1", "rim_dark", 1),
    _c("rim_dark-2", "rim_dark", 2, rotation="cw"),
    _c("rim_none-1", "rim_none", 1, **FAST),
    _c("rim_none-2", "rim_none", 2, rotation="cw"),
    _c("rim_ribs-1", "rim_ribs", 1, **HD),
    _c("rim_ribs-2", "rim_ribs", 2, rotation="cw", **FAST),
    _c("light_gradient-1", "light_gradient", 1),
    _c("light_gradient-2", "light_gradient", 2, rotation="cw"),
    _c("vignetting-1", "vignetting", 1),
    _c("vignetting-2", "vignetting", 2, rotation="cw"),
    _c("glare-1", "glare", 1),
    _c("glare-2", "glare", 2, rotation="cw"),
    _c("flicker-1", "flicker", 1),
    _c("flicker-2", "flicker", 2, rotation="cw"),
    _c("backlit-1", "backlit", 1),
    _c("backlit-2", "backlit", 2, rotation="cw"),
    _c("colour-1", "colour", 1),
    _c("colour-2", "colour", 2, rotation="cw"),
    _c("motion_blur-1", "motion_blur", 1),
    _c("motion_blur-2", "motion_blur", 2, rotation="cw"),
    _c("h264-10M", "h264", 1, **HD),
    _c("h264-5M", "h264", 2, rotation="cw", **HD),
    _c("h264-2M", "h264", 3, **HD),
    _c("mjpeg-1", "mjpeg", 1, **HD),
    _c("mjpeg-2", "mjpeg", 2, rotation="cw", **HD),
    _c("roll-1", "roll", 1, level_line=True),
    _c("roll-2", "roll", 2, rotation="cw", level_line=True, **FAST),
    _c("roll-2-nolevel", "roll_nolevel", 2, rotation="cw", **FAST),
    _c("ellipse-1", "ellipse", 1),
    _c("ellipse-2", "ellipse", 2, rotation="cw"),
    _c("barrel-1", "barrel", 1),
    _c("barrel-2", "barrel", 2, rotation="cw"),
    _c("dropped-1", "dropped", 1),
    _c("dropped-2", "dropped", 2, rotation="cw"),
    _c("duplicated-1", "duplicated", 1),
    _c("duplicated-2", "duplicated", 2, rotation="cw"),
    _c("vfr-1", "vfr", 1),
    _c("vfr-2", "vfr", 2, rotation="cw", **FAST),
    _c("curved-1", "curved", 1),
    _c("curved-2", "curved", 2, rotation="cw", **FAST),
    _c("1080p", "resolution", 1, width_px=1920, height_px=1080, duration_s=1.0),
    _c("4k", "resolution", 2, width_px=3840, height_px=2160, duration_s=0.5, rotation="cw"),
    _c("bad_day", "bad_day", 1, duration_s=2.0, level_line=True, **HD),
]
BY_NAME = {c.name: c for c in CASES}
#: Where the videos are cached (git-ignored); ``DRUMPIV_ROBUSTNESS_DIR`` moves it.
CACHE_DIR = Path(os.environ.get("DRUMPIV_ROBUSTNESS_DIR",
                                Path(__file__).resolve().parent.parent / "bench" / "out"
                                / "robustness"))
#: Cases the analyzer does not yet hold, with the cause as measured (issue #10 stays open on
#: them). Their tests are strict xfails: a fix makes them pass, and the mark must then go.
KNOWN_FAILURES: dict[str, str] = {
    # curved-1 (chord -0.80 deg on a weak S) left this list on 2026-12-25: its raised ends are
    # now seen in over a quarter of the frames and warned surface_curved, the true cause
}
FAST_CASES = [c for c in CASES if c.fast]


@dataclass(frozen=True)
class RandomCase:
    """One scene of the random suite: every stressor's strength drawn at once from ``seed``
    (:func:`drumpiv.synthetic.labcam.random_scene`); the same interface as :class:`Case`.

    Any refusal is honest here (exit 1 with a message), but only a run within every bar
    counts as a pass of the suite (:func:`random_summary`); a warning excuses a failing bar
    only if it names a cause of that bar, as for the single-stressor cases.
    """

    seed: int
    hd_fraction: float = 0.0
    duration_s: float = 1.0
    stressor: str = "random"
    strength: int = 0
    refusal_ok: bool = True
    fast: bool = True
    #: The level line is given (a lab measures its camera's roll once, with the set-up).
    level_line: bool = True

    @property
    def name(self) -> str:
        return f"random-{self.seed:03d}"

    @property
    def accept(self) -> tuple[str, ...]:
        return ACCEPT["bad_day"] + ("rim_not_found", "corrupt_frames", "fit_uncertain")

    def scene(self) -> LabScene:
        return random_scene(self.seed, hd_fraction=self.hd_fraction,
                            duration_s=self.duration_s)


    key = Case.key
    video_name = Case.video_name


#: The seeds of the random suite: 30 in ``make test`` (640x360, 1 s), 200 in ``make test-slow``
#: (a third of them at 1280x720). Fixed, so that a change of the verdicts is a change of the code.
RANDOM_FAST = [RandomCase(seed) for seed in range(30)]
RANDOM_SLOW = [RandomCase(seed, hd_fraction=1 / 3, duration_s=1.5) for seed in range(1000, 1200)]
#: The suite's acceptance (issue #19): this fraction within every bar, none silently wrong.
RANDOM_PASS_FRACTION = 0.95


def random_summary(rows: list[dict]) -> dict:
    """The random suite's verdicts: the fraction within the bars, the counts per verdict, and
    for the scenes not within the bars, how often each stressor was strong (strength >= 0.5)
    in them against how often it was strong in all scenes."""
    n = len(rows)
    verdicts = {}
    for r in rows:
        verdicts[r.get("verdict", "ERROR")] = verdicts.get(r.get("verdict", "ERROR"), 0) + 1
    bad = [r for r in rows if r.get("verdict") != "pass"]
    by = {}
    for name in RANDOM_STRESSORS:
        strong_all = sum(1 for r in rows if r.get("strengths", {}).get(name, 0) >= 0.5)
        strong_bad = sum(1 for r in bad if r.get("strengths", {}).get(name, 0) >= 0.5)
        by[name] = {"strong_in_scenes": strong_all, "strong_in_not_passed": strong_bad,
                    "not_passed_rate_when_strong": strong_bad / strong_all if strong_all else None}
    return {"n": n, "within_bars": verdicts.get("pass", 0),
            "within_bars_fraction": verdicts.get("pass", 0) / n if n else float("nan"),
            "verdicts": verdicts, "silently_wrong": verdicts.get("FAIL", 0)
            + verdicts.get("ERROR", 0), "by_stressor": by}
SLOW_CASES = [c for c in CASES if not c.fast]


def make_case(case: Case, workdir, *, reuse: bool = True) -> tuple[Path, dict]:
    """The case's video and truth.json in ``workdir/video/`` (kept if already made for the
    same scene); returns ``(video, truth)``."""
    vdir = Path(workdir) / "video"
    video = vdir / case.video_name
    tp = vdir / "truth.json"
    key = case.key()
    if reuse and video.exists() and tp.exists():
        truth = json.loads(tp.read_text())
        if truth.get("case_key") == key:
            return video, truth
    truth = write_lab_video(video, case.scene())
    truth["case_key"] = key
    truth["case"] = case.name
    tp.write_text(json.dumps(truth, indent=1) + "\n")
    return video, truth


def commands(case: Case, video: Path, truth: dict, workdir: Path, jobs: int = 1):
    """The two command lines a new user types (argument lists, without the interpreter)."""
    cal = Path(workdir) / "cal.toml"
    calib = ["calibrate", str(video), "--drum-diameter", repr(truth["drum_diameter_m"]),
             "--out", str(cal)]
    if case.level_line:
        # a lab that draws a level line for 0.3 deg has calibrated its lens (a checkerboard):
        # both are inputs it has; without the coefficient a corner bar is turned by the lens
        # (random-004: +0.26 deg of roll and theta at 0.71 % barrel), and warned level_line_lens
        calib += ["--level-line", ",".join(f"{v:.2f}" for v in truth["level_line_px"]),
                  "--lens-k", repr(float(truth.get("barrel", 0.0)))]
    analyze = ["analyze", str(video), "--calibration", str(cal), "--grain-diameter",
               repr(truth["d_m"]), "--omega-rpm", repr(truth["omega_rpm"]), "--k",
               repr(truth["k"]), "--out", str(Path(workdir) / "out"), "--no-figures",
               "--jobs", str(jobs)]
    return calib, analyze


def _run(args, timeout_s):
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-m", "drumpiv", *args], capture_output=True,
                           text=True, timeout=timeout_s, env={**os.environ, "COLUMNS": "120"})
        code, out, err = p.returncode, p.stdout, p.stderr
    except subprocess.TimeoutExpired as exc:
        code, out, err = -9, str(exc.stdout or ""), f"timeout after {timeout_s} s"
    return {"exit": code, "stdout": out[-3000:], "stderr": err[-3000:],
            "wall_s": time.perf_counter() - t0}


def run_case(case: Case, workdir, *, cache=None, jobs: int = 1, reuse: bool = True,
             timeout_s: float = 1800) -> dict:
    """Make the video, run calibrate then analyze as a new user would; returns the raw
    result (exit codes, messages, calibration, fit, profile, warnings).

    The video is made (or reused) in ``cache`` (default ``workdir``), the calibration and the
    outputs are written in ``workdir``.
    """
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    video, truth = make_case(case, cache if cache is not None else workdir, reuse=reuse)
    res = {"case": case.name, "make_s": time.perf_counter() - t0, "truth": truth}
    calib, analyze = commands(case, video, truth, workdir, jobs)
    res["commands"] = [" ".join(["python -m drumpiv", *calib]),
                       " ".join(["python -m drumpiv", *analyze])]
    out = workdir / "out"
    for f in ("fit.json", "run.json", "profile.csv"):
        (out / f).unlink(missing_ok=True)
    (workdir / "cal.toml").unlink(missing_ok=True)
    res["calibrate"] = _run(calib, timeout_s)
    res["calibration"] = None
    if res["calibrate"]["exit"] == 0 and (workdir / "cal.toml").exists():
        res["calibration"] = tomllib.loads((workdir / "cal.toml").read_text())
        res["analyze"] = _run(analyze, timeout_s)
    else:
        res["analyze"] = None
    res["fit"] = res["run"] = res["profile"] = None
    if res["analyze"] and res["analyze"]["exit"] == 0:
        res["fit"] = json.loads((out / "fit.json").read_text())
        res["run"] = json.loads((out / "run.json").read_text())
        res["profile"] = pd.read_csv(out / "profile.csv")
    return res


def clean_message(text: str, n: int = 300) -> str:
    """A command's message on one line, without rich's box drawing (the last ``n`` chars)."""
    text = "".join(" " if 0x2500 <= ord(ch) <= 0x257F else ch for ch in text or "")
    return " ".join(text.split())[-n:]


def warnings_of(res: dict) -> list[dict]:
    """Every warning the analyzer gave (run.json, then the calibration TOML)."""
    out = []
    for src in ((res.get("run") or {}).get("warnings"),
                (res.get("calibration") or {}).get("warnings")):
        for w in src or []:
            out.append(w if isinstance(w, dict) else {"code": str(w), "message": ""})
    return out


def score(case: Case, res: dict) -> dict:
    """The design's measures and the verdict of one run (see the module docstring)."""
    truth = res["truth"]
    s = {"case": case.name, "stressor": case.stressor, "strength": case.strength,
         "size": f"{truth['width_px']}x{truth['height_px']}", "n_frames": truth["n_frames"],
         "commands": res["commands"], "accept": list(case.accept),
         "refusal_ok": case.refusal_ok, "fails": [], "failed_bars": set(),
         "strengths": ((truth.get("scene") or {}).get("extra") or {}).get("strengths", {})}
    s["calibrate_exit"] = res["calibrate"]["exit"]
    s["analyze_exit"] = res["analyze"]["exit"] if res["analyze"] else None
    warn = warnings_of(res)
    s["warnings"] = [w.get("code") for w in warn]
    cal = res.get("calibration")
    if cal:
        c_t = np.asarray(truth["center_px"], float)
        r_t = float(truth["radius_px"])
        c_m = np.asarray(cal["center_px"], float)
        s["rim_center_err_frac"] = float(np.hypot(*(c_m - c_t)) / r_t)
        s["rim_radius_relerr"] = float(cal["radius_px"] / r_t - 1)
        # recorded, not held to a bar: what calibrate says of the camera
        s["cal_roll_deg"] = cal.get("roll_deg")
        if s["cal_roll_deg"] is not None:  # against the camera's roll (truth's roll_deg is
            # the level line's angle on screen, turned by the lens and the rim's squeeze)
            roll_t = truth.get("scene", {}).get("roll_deg", truth["roll_deg"])
            s["roll_err_deg"] = float(s["cal_roll_deg"]) - roll_t
        ratio = cal.get("rim_axis_ratio", cal.get("axis_ratio"))
        if ratio is not None:
            s["cal_axis_ratio"] = float(ratio)
            s["axis_ratio_err"] = float(ratio) - truth["rim_ellipse"]["axis_ratio"]
        if not s["rim_center_err_frac"] <= RIM_TOL:
            s["fails"].append(f"rim centre off by {100 * s['rim_center_err_frac']:.2f} % of R")
            s["failed_bars"].add("rim")
        if not abs(s["rim_radius_relerr"]) <= RIM_TOL:
            s["fails"].append(f"rim radius {100 * s['rim_radius_relerr']:+.2f} %")
            s["failed_bars"].add("rim")
    fit, prof = res.get("fit"), res.get("profile")
    if fit is not None:
        _score_fit(s, fit, prof, truth)
    # the verdict
    exits = [e for e in (s["calibrate_exit"], s["analyze_exit"]) if e is not None]
    bad_exit = next((e for e in exits if e != 0), None)
    matched = sorted(set(s["warnings"]) & set(case.accept))
    s["matched_warnings"] = matched
    if bad_exit is not None:
        which = "calibrate" if s["calibrate_exit"] != 0 else "analyze"
        msg = clean_message(res[which]["stderr"] or res[which]["stdout"])
        s["message"] = f"{which} exit {bad_exit}: {msg}"
        if bad_exit == 1:
            s["verdict"] = "refused" if case.refusal_ok else "FAIL"
            if not case.refusal_ok:
                s["fails"].append(f"{which} refused a video that holds the information")
        else:
            s["verdict"] = "ERROR"
            s["fails"].append(f"{which} exit {bad_exit}")
    elif not s["fails"]:
        s["verdict"] = "pass"
    elif all(set(matched) & set(BAR_CAUSES[b]) for b in s["failed_bars"]):
        s["verdict"] = "warned"  # every failing bar has a warning that names its cause
    else:
        s["verdict"] = "FAIL"
    s["failed_bars"] = sorted(s["failed_bars"])
    s["passed"] = s["verdict"] in ("pass", "refused", "warned")
    return s


def _score_fit(s: dict, fit: dict, prof: pd.DataFrame, truth: dict) -> None:
    H = float(truth["H_sigma_m"])  # z and z/H are measured from the local surface at Sigma
    s["theta_err_deg"] = fit["theta_deg"] - truth["theta_deg"]
    if fit.get("theta_sigma_deg") is not None and math.isfinite(fit["theta_sigma_deg"]):
        s["theta_sigma_err_deg"] = fit["theta_sigma_deg"] - truth["theta_sigma_deg"]
    H_meas = fit.get("H_sigma_m")
    if H_meas is None or not math.isfinite(H_meas):  # no local surface reported: the chord's
        H_meas = fit["H_m"]
    s["H_sigma_err_over_H"] = (H_meas - H) / H
    z_t = np.asarray(truth["profile_z_m"], float)
    v_t = np.asarray(truth["profile_vx_m_s"], float)
    z = prof["z_m"].to_numpy(float)
    v = prof["vx_m_s"].to_numpy(float)
    band = (z >= BAND[0] * H) & (z <= BAND[1] * H) & np.isfinite(v)
    in_t = (z_t >= BAND[0] * H) & (z_t <= BAND[1] * H)
    vmax = float(np.max(np.abs(v_t[in_t])))
    if band.any():
        err = v[band] - np.interp(z[band], z_t, v_t)
        s["profile_rms_frac"] = float(np.sqrt(np.mean(err**2)) / vmax)
    else:
        s["profile_rms_frac"] = float("nan")
    b = 0.5 * truth["d_m"]  # analyze's default bins: centres (i + 1/2) b
    centres = (np.arange(int(2 * truth["R_m"] / b) + 1) + 0.5) * b
    s["profile_bins"] = int(band.sum())
    s["profile_bins_truth"] = int(np.sum((centres >= BAND[0] * H) & (centres <= BAND[1] * H)))
    s["z0_over_H_err"] = fit["z0_over_H"] - truth["z0_over_H"]
    s["lambda_over_H_relerr"] = fit["lambda_over_H"] / truth["lambda_over_H"] - 1
    s["regime"] = fit.get("regime")
    f, bars = s["fails"], s["failed_bars"]
    if not abs(s["theta_err_deg"]) <= THETA_TOL_DEG:
        f.append(f"theta {s['theta_err_deg']:+.2f} deg")
        bars.add("theta")
    checks = [
        (s["profile_rms_frac"] <= PROFILE_RMS_TOL, f"v_x RMS {100 * s['profile_rms_frac']:.1f} %",
         "profile"),
        (s["profile_bins"] >= BINS_FRACTION * s["profile_bins_truth"],
         f"{s['profile_bins']}/{s['profile_bins_truth']} bins", "profile"),
        (abs(s["z0_over_H_err"]) <= Z0_OVER_H_TOL, f"z0/H {s['z0_over_H_err']:+.3f}", "fit"),
        (abs(s["lambda_over_H_relerr"]) <= LAMBDA_OVER_H_RELTOL,
         f"lambda/H {100 * s['lambda_over_H_relerr']:+.0f} %", "fit"),
    ]
    for ok, text, bar in checks:
        if not ok:
            f.append(text)
            bars.add(bar)


def describe(s: dict) -> str:
    """One line: the verdict and what failed (for assertion messages)."""
    parts = [s["verdict"]]
    if s["fails"]:
        parts.append("; ".join(s["fails"]))
    if s.get("warnings"):
        parts.append("warnings " + ",".join(map(str, s["warnings"])))
    if s.get("message"):
        parts.append(s["message"])
    return " | ".join(parts)


def fmt(v, spec) -> str:
    """``format`` that prints a dash for missing values."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    try:
        return format(v, spec)
    except (TypeError, ValueError):
        return str(v)
