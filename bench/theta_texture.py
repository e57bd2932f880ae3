"""Does the grains' texture move the chord's angle? A recorded scene redrawn without it.

For a recorded random scene (``<dir>/video/truth.json``, ``<dir>/cal.toml``) this redraws a
dozen of its frames with labcam (no codec) three ways: as recorded (``spots``), without the
grains' two texture spots (``nospots``: ``g_spot_w = 0``) and without their spots and their
limb shading (``nolimb``), and prints the detector's mean theta error against the truth's
chord, with the per-grain edge (``edge_fraction`` 0.5) and with the threshold's points alone
(None). An error that goes with the spots is the edge level's (each column's peak, raised by a
bright spot, lowers the edge found on that grain). Usage:
``python bench/theta_texture.py /work/exp/robslow/random-1049 [...]``.

random-1049 (flat, 22.7 px grains): spots -0.355 deg with the edge, +0.005 without; no spots
-0.096 / -0.170; no spots nor limb -0.096 / -0.207.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from theta_split import scene_of  # noqa: E402

from drumpiv.camera.calibration import read_calibration  # noqa: E402
from drumpiv.surface.detect import detect_surface  # noqa: E402
from drumpiv.synthetic import labcam as L  # noqa: E402


def main(folder: str, n_frames: int = 12) -> None:
    truth, sc = scene_of(folder)
    drum = read_calibration(f"{folder}/cal.toml").drum
    ref = json.load(open(f"{folder}/video/truth.json"))["chord"]["theta_deg"]
    _, times = L._timeline(sc)
    pick = list(range(0, len(times), max(1, len(times) // n_frames)))[:n_frames]
    for label in ("spots", "nospots", "nolimb"):
        cam = L.LabCamera(sc)
        if label != "spots":
            cam.g_spot_w[:] = 0
        if label == "nolimb":
            disks = cam._disks
            cam._disks = lambda *a, _d=disks, **k: _d(*a, **{**k, "limb": 0.0})
        frames = [np.asarray(cam.frame(times[i], i)) for i in pick]
        err = {}
        for ef in (0.5, None):
            lines = [detect_surface(f, drum, grain_diameter_m=sc.grain_diameter_m,
                                    edge_fraction=ef) for f in frames]
            err[ef] = np.nanmean([ln.theta_deg if ln.ok else np.nan for ln in lines]) - ref
        print(f"{folder}: {label:8s} edge {err[0.5]:+.3f} deg, threshold alone {err[None]:+.3f}",
              flush=True)


if __name__ == "__main__":
    for f in sys.argv[1:]:
        main(f.rstrip("/"))
