"""Speed (and accuracy) of the free-surface detection on 720p frames.

Run: ``.venv/bin/python bench/bench_surface.py [--frames 24] [--seconds 5] [--workers 2]``
(``--compare-only`` for the first part alone, ``--no-compare`` to skip it)

First, old against new (issue #11: the analyze pass needs the surface at <= 1 ms CPU per frame
at 720p): the videos of ``drumpiv.synthetic.synth.write_synth_video`` (``SynthParams(duration_s=2,
seed=4)``: 1280x720, 120 frames, d = 27 px; and the same at 1920x1080), decoded as ``drumpiv
analyze`` decodes them, with the drum of the calibration written beside them. The detector of
``tests/_surface_ref.py`` (a frozen copy from before the speed work) and today's run on the
same frames in alternating rounds, one OpenCV thread; CPU ms per frame (``time.process_time``)
of the fastest round and the mean over rounds, and the number of frames whose
:class:`~drumpiv.surface.detect.SurfaceLine` differs (it must be 0:
``tests/test_surface_identity.py``).

Frames: synthetic 1280x720 drums from :func:`drumpiv.synthetic.synth.drum_frame` (R = 317 px,
grains of
24 px, d/R = 0.076 as in the paper's experiment; theta from 20 to 43 deg, both senses, fill
below and above half), made once, then detected over and over for ``--seconds``:

* one process, one OpenCV thread: frames/s per core;
* ``--workers`` processes (default 2, the machine's cores), each with one OpenCV thread, each
  on its own copy of the frames: aggregate frames/s.

Also prints the angle error against the truth (per frame: RMS and max), the errors of the
local surface at Sigma (``H_sigma`` against the true H, ``theta_sigma`` against the true angle:
the surfaces are straight) and the machine load, as the CPU is shared. The bar: >= 300
frames/s per core.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from drumpiv.camera.drum_frame import DrumFrame  # noqa: E402
from drumpiv.surface.detect import detect_surface  # noqa: E402
from drumpiv.synthetic.synth import drum_frame  # noqa: E402

SHAPE = (720, 1280)
D_PX = 24.0
R_M = 0.14


def make_frames(n: int):
    frames, truths = [], []
    for k in range(n):
        theta = 20.0 + 23.0 * k / max(n - 1, 1)
        f, t = drum_frame(
            SHAPE,
            theta_deg=theta,
            rotation="ccw" if k % 2 else "cw",
            h_over_r=0.8 if k % 3 else 1.2,
            grain_diameter_px=D_PX,
            seed=k,
        )
        frames.append(f)
        truths.append(t)
    return frames, truths


def _drum(truth) -> DrumFrame:
    return DrumFrame(truth.center_px, truth.radius_px, R_M / truth.radius_px)


def _loop(frames, drum, seconds: float) -> tuple[int, float, float]:
    """Frames done, wall seconds, CPU seconds of this process."""
    cv2.setNumThreads(1)
    kw = {"grain_diameter_m": D_PX * drum.m_per_px}
    detect_surface(frames[0], drum, **kw)  # warm the per-drum plan cache
    n = 0
    t0, c0 = time.perf_counter(), time.process_time()
    while time.perf_counter() - t0 < seconds:
        for f in frames:
            detect_surface(f, drum, **kw)
        n += len(frames)
    return n, time.perf_counter() - t0, time.process_time() - c0


def _worker(args):
    n_frames, seconds = args
    frames, truths = make_frames(n_frames)
    return _loop(frames, _drum(truths[0]), seconds)


def _video_frames(folder: Path, **params):
    """The decoded frames of a synthetic video, its calibrated drum and grain diameter."""
    from drumpiv.camera.calibration import read_calibration
    from drumpiv.camera.video import open_frames
    from drumpiv.synthetic.synth import SynthParams, write_synth_video

    p = SynthParams(**params)
    truth = write_synth_video(folder / "video.mp4", p)
    drum = read_calibration(truth["calibration"]).drum
    return [f for _, f in open_frames(truth["video"])], drum, p.d_m


def _moving_detector(frames, drum, kw):
    """The detector against the still background as the pass runs it: the background of 25
    frames spread over the video, and only the refinements those frames kept."""
    from drumpiv.surface.background import (
        detect_moving_surface,
        median_alone_theta_rad,
        moving_surface_and_refinement,
        refinements_kept,
        still_background,
    )

    sampled = frames[:: max(1, len(frames) // 25)]
    bg = still_background(sampled, drum, **kw)
    refine = refinements_kept([moving_surface_and_refinement(f, drum, bg, **kw)[1]
                               for f in sampled])
    # the pass checks each refinement against the sampled frames' median too (choice.py)
    reference = median_alone_theta_rad(sampled, drum, bg, **kw)

    def moving(f, drum, bg=bg, **kw):
        return detect_moving_surface(f, drum, bg, refinements=refine,
                                     reference_theta_rad=reference, **kw)

    moving.refinements = refine
    return moving


def bad_light_motion(rounds: int = 5) -> None:
    """CPU ms per frame of the detection against the still background on a 720p front-lit drum
    on a bad day (issue #19: a grey back, grains barely brighter, glare, flicker), where
    ``analyze`` chooses it (the plain brightness finds no surface there)."""
    from drumpiv.camera.drum_frame import DrumFrame
    from drumpiv.synthetic.labcam import LabCamera, LabScene, lab_truth

    cv2.setNumThreads(1)
    scene = LabScene(width_px=1280, height_px=720, duration_s=2.0, back_rgb=(0.35, 0.35, 0.35),
                     grain_levels=(0.42, 0.62), flicker=0.08, seed=5,
                     glare_items=(("spot", -0.25, -0.35, 0.08, 1.0),
                                  ("stripe", 0.3, -0.5, 20.0, 0.01, 0.4, 1.0)))
    cam = LabCamera(scene)
    truth = lab_truth(scene, cam)
    drum = DrumFrame(tuple(truth["center_px"]), truth["radius_px"], truth["m_per_px"])
    frames = []
    for k in range(120):
        f = cam.frame(k / scene.fps, k)
        frames.append(f if f.ndim == 2 else cv2.cvtColor(f, cv2.COLOR_RGB2GRAY))
    kw = {"grain_diameter_m": truth["d_m"]}
    moving = _moving_detector(frames, drum, kw)
    n_plain = sum(detect_surface(f, drum, **kw).ok for f in frames)
    lines = [moving(f, drum, **kw) for f in frames]  # also warms the caches
    cpu = []
    for _ in range(rounds):
        c0 = time.process_time()
        for f in frames:
            moving(f, drum, **kw)
        cpu.append(1e3 * (time.process_time() - c0) / len(frames))
    ok = [ln for ln in lines if ln.ok]
    err = np.array([ln.theta_deg - truth["theta_deg"] for ln in ok])
    print(f"bad light 720p (1280x720, {len(frames)} frames x {rounds} rounds): plain brightness "
          f"ok in {n_plain}; against the still background ok in {len(ok)}, refinements tried "
          f"{list(moving.refinements)}: CPU ms/frame {min(cpu):.3f} (mean {np.mean(cpu):.3f}); "
          f"theta error median {np.median(err):+.3f} deg, RMS {np.sqrt(np.mean(err**2)):.3f}",
          flush=True)


def compare_old_new(rounds: int = 5) -> None:
    """CPU ms per frame of the frozen detector and today's, on the same frames (see above)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    import _surface_ref as ref  # noqa: PLC0415
    from test_surface_identity import assert_same  # noqa: PLC0415

    cv2.setNumThreads(1)
    cases = {
        "720p": dict(duration_s=2, seed=4),
        "1080p": dict(width_px=1920, height_px=1080, duration_s=2, seed=4),
    }
    with tempfile.TemporaryDirectory() as tmp:
        for label, params in cases.items():
            frames, drum, d_m = _video_frames(Path(tmp) / label, **params)
            kw = {"grain_diameter_m": d_m}
            n_diff = 0
            for f in frames:  # also warms both plan caches
                new, old = detect_surface(f, drum, **kw), ref.detect_surface(f, drum, **kw)
                try:
                    assert_same(new, old, "")
                except AssertionError:
                    n_diff += 1
            # the detector against the still background (issue #19), as the pass runs it when
            # the sampled frames chose it: the background of 25 frames spread over the video
            moving = _moving_detector(frames, drum, kw)

            cpu = {"old": [], "new": [], "motion": []}
            for _ in range(rounds):
                for name, fn in (("old", ref.detect_surface), ("new", detect_surface),
                                 ("motion", moving)):
                    c0 = time.process_time()
                    for f in frames:
                        fn(f, drum, **kw)
                    cpu[name].append(1e3 * (time.process_time() - c0) / len(frames))
            best = {k: min(v) for k, v in cpu.items()}
            mean = {k: float(np.mean(v)) for k, v in cpu.items()}
            h, w = frames[0].shape
            print(
                f"{label} ({w}x{h}, R = {drum.radius_px:.0f} px, d = {d_m / drum.m_per_px:.1f} px, "
                f"{len(frames)} frames x {rounds} rounds): CPU ms/frame old {best['old']:.3f} "
                f"(mean {mean['old']:.3f}), new {best['new']:.3f} (mean {mean['new']:.3f}), "
                f"new/old {best['new'] / best['old']:.2f}; frames that differ: {n_diff}; "
                f"against the still background {best['motion']:.3f} (mean {mean['motion']:.3f})",
                flush=True,
            )
    bad_light_motion(rounds)
    print(f"load average: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=5, help="old/new rounds of the comparison")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--no-compare", action="store_true", help="skip the old/new comparison")
    g.add_argument("--compare-only", action="store_true", help="only the old/new comparison")
    a = ap.parse_args()

    if not a.no_compare:
        compare_old_new(a.rounds)
        if a.compare_only:
            return

    print(f"making {a.frames} synthetic {SHAPE[1]}x{SHAPE[0]} frames ...", flush=True)
    frames, truths = make_frames(a.frames)
    drum = _drum(truths[0])  # all frames share the drum (same shape, default centre/radius)
    errs, h_errs, hs_errs, ths_errs = [], [], [], []
    for f, t in zip(frames, truths, strict=True):
        s = detect_surface(f, drum, grain_diameter_m=D_PX * drum.m_per_px)
        errs.append(s.theta_deg - t.theta_deg if s.ok else np.nan)
        h_errs.append((s.H_m / drum.m_per_px - t.H_px) / D_PX if s.ok else np.nan)
        hs_errs.append((s.H_sigma_m / drum.m_per_px - t.H_px) / D_PX if s.ok else np.nan)
        ths_errs.append(s.theta_sigma_deg - t.theta_deg if s.ok else np.nan)
    errs, h_errs = np.asarray(errs), np.asarray(h_errs)
    hs_errs, ths_errs = np.asarray(hs_errs), np.asarray(ths_errs)
    print(
        f"accuracy: {np.isfinite(errs).sum()}/{len(errs)} ok, theta error per frame RMS "
        f"{np.sqrt(np.nanmean(errs**2)):.3f} deg, max {np.nanmax(np.abs(errs)):.3f} deg, "
        f"mean {np.nanmean(errs):+.3f} deg; H error mean {np.nanmean(h_errs):+.3f} d, "
        f"std {np.nanstd(h_errs):.3f} d"
    )
    print(
        f"at Sigma: H_sigma error mean {np.nanmean(hs_errs):+.3f} d, std {np.nanstd(hs_errs):.3f}"
        f" d; theta_sigma error RMS {np.sqrt(np.nanmean(ths_errs**2)):.3f} deg, mean "
        f"{np.nanmean(ths_errs):+.3f} deg"
    )
    load = os.getloadavg()[0]
    n, dt, cpu = _loop(frames, drum, a.seconds)
    print(
        f"1 process, 1 thread : {n / dt:7.1f} frames/s wall ({1e3 * dt / n:.2f} ms/frame), "
        f"{n / cpu:7.1f} frames per CPU-second ({1e3 * cpu / n:.2f} ms CPU/frame)"
    )
    if a.workers > 1:
        ctx = mp.get_context("spawn")
        with ctx.Pool(a.workers) as pool:
            res = pool.map(_worker, [(a.frames, a.seconds)] * a.workers)
        wall = sum(n / dt for n, dt, _ in res)
        per_cpu = sum(n for n, _, _ in res) / sum(c for _, _, c in res)
        print(
            f"{a.workers} processes         : {wall:7.1f} frames/s wall (sum of the workers); "
            f"{a.workers} x {per_cpu:.1f} = {a.workers * per_cpu:.1f} frames/s on "
            f"{a.workers} free cores (from CPU time)"
        )
    print(
        f"load average at start: {load:.2f} on {os.cpu_count()} cores (the CPU is shared: "
        "wall rates drop when other work runs; CPU-time rates do not)"
    )


if __name__ == "__main__":
    main()
