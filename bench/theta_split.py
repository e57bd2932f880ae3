"""Is a scene's theta error in the pixels? The chord of labcam's own top grains, per frame.

For a recorded random scene (``<dir>/video/truth.json``, ``<dir>/out/surface.csv``) this
redraws where labcam put every grain at each frame's mid-exposure (``LabCamera._grain_sz``,
no image) and fits, over the central 80 % of the chord, ordinary least-squares lines to

* ``env``: the upper envelope of all visible disks (what a perfect edge finder would see,
  gaps between the top grains included),
* ``env_up``: its upper two thirds (the residuals' lowest third dropped, as the detector's
  upper refit drops the gaps),
* ``tops``: the top row's grain tops only (one point per grain),

and prints each one's mean error against the truth's chord with the detector's, and their
per-frame correlation. A mean error of the geometry near the detector's says the error is in
the scene (few large grains, an arrangement that barely moves); a small one says it is the
detector's. Usage: ``python bench/theta_split.py /work/exp/robslow/random-1049 [...]``.
"""

from __future__ import annotations

import csv
import json
import math
import sys
from dataclasses import fields

import numpy as np

from drumpiv.synthetic import labcam as L


def scene_of(folder: str):
    """(truth dict, LabScene) of a recorded scene folder."""
    truth = json.load(open(f"{folder}/video/truth.json"))
    names = {f.name for f in fields(L.LabScene)}
    return truth, L.LabScene(**{k: v for k, v in truth["scene"].items() if k in names})


def _theta(cam, slope: float) -> float:
    u = cam.ex + slope * cam.ez  # the line's direction in the drum frame
    return math.degrees(math.atan2(abs(u[1]), abs(u[0])))


def grain_chords(cam, t_s: float, fraction: float = 0.8) -> tuple[float, float, float]:
    """(env, env_up, tops) chord angles, deg, of the grains labcam shows at ``t_s``."""
    idx, s, zeta = cam._grain_sz(t_s)
    r = cam.g_r[idx]
    R = cam.R
    sg = np.linspace(-R, R, 4001)
    env = np.full_like(sg, -np.inf)
    for si, zi, ri in zip(s, zeta, r, strict=True):
        m = np.abs(sg - si) < ri
        env[m] = np.maximum(env[m], zi + np.sqrt(ri**2 - (sg[m] - si) ** 2))
    ok = np.isfinite(env)
    P = sg[ok, None] * cam.ex + (env[ok, None] - R) * cam.ez
    P = P[np.hypot(P[:, 0], P[:, 1]) < R]  # the part inside the wall
    H = cam.scene.H_sigma_m * cam.ppm
    half = fraction * math.sqrt(R**2 - (H - R) ** 2)
    sP, nP = P @ cam.ex, P @ cam.ez
    c = np.abs(sP) <= half
    A = np.column_stack([np.ones(c.sum()), sP[c]])
    coef = np.linalg.lstsq(A, nP[c], rcond=None)[0]
    up = nP[c] - A @ coef >= np.quantile(nP[c] - A @ coef, 1 / 3)
    coef_up = np.linalg.lstsq(A[up], nP[c][up], rcond=None)[0]
    top = np.isclose(cam.g_zeta[idx], cam.row_first)
    st, zt = s[top], zeta[top] + r[top]
    ct = np.abs(st) <= half
    tops = _theta(cam, np.polyfit(st[ct], zt[ct], 1)[0]) if ct.sum() >= 2 else float("nan")
    return _theta(cam, coef[1]), _theta(cam, coef_up[1]), tops


def main(folder: str) -> None:
    truth, sc = scene_of(folder)
    cam = L.LabCamera(sc)
    _, times = L._timeline(sc)
    rows = list(csv.DictReader(open(f"{folder}/out/surface.csv")))
    det = np.array([float(r["theta_deg"]) if r["ok"] == "True" else np.nan for r in rows])
    geo = np.array([grain_chords(cam, t + sc.exposure_s / 2) for t in times])
    ref = truth["chord"]["theta_deg"]
    top = cam.g_zeta == cam.row_first
    travel = float(np.abs(cam.g_v[top][0]) * sc.duration_s / cam.g_L[top][0]) if top.any() else 0
    print(f"{folder}: detector {np.nanmean(det) - ref:+.3f} deg (sd {np.nanstd(det):.3f}); "
          f"{int(top.sum())} top-row grains, the row moves {travel:.2f} of its period")
    same = len(det) == len(geo)
    for k, name in enumerate(("env", "env_up", "tops")):
        r = (np.corrcoef(det[np.isfinite(det)], geo[np.isfinite(det), k])[0, 1] if same
             else float("nan"))
        print(f"  {name:7s} {np.nanmean(geo[:, k]) - ref:+.3f} deg (sd {np.nanstd(geo[:, k]):.3f}),"
              f" r with the detector {r:+.2f}")


if __name__ == "__main__":
    for f in sys.argv[1:]:
        main(f.rstrip("/"))
