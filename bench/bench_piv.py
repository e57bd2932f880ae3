"""Speed of drumpiv.piv.strip.measure_slice against OpenPIV's full-frame windef, same 720p pairs.

Run: ``.venv/bin/python bench/bench_piv.py [--pairs 8] [--source synth|shear] [--size 3840x2160]``

``--strip`` (issue #11: the PIV half of the pipeline, ``measure_strip`` alone)::

    PYTHONPATH=. .venv/bin/python bench/bench_piv.py --strip [--workdir DIR] [--profile]

writes (once, kept in ``--workdir``) a 2 s 1280x720 60 fps synth video
(``SynthParams(duration_s=2, seed=4)``), decodes it, detects every frame's surface
(``drumpiv.surface.detect.detect_surface``), forms the pairs as ``pipeline._run_chunk`` does (mean
line of the two frames, mean ``H_sigma``), extracts the strips (``piv.extract_strip``) and
times ``piv.measure_strip`` over all of them with ``time.process_time`` (CPU, one thread: the
machine is shared), best of ``--repeat`` sweeps; it prints ms/pair, the strips' size, and the
profile error against the truth (0.5 d bins over 0.05-0.92 H, % of max|v|, top bins); then the
same with a ``SlicePredictor`` (the profile of the first 10 pairs) instead of the first pass.

Pairs: ``synth`` (default): consecutive frames of a 1280x720 60 fps video of
``drumpiv.synthetic.synth`` (moving lit grains, default parameters: half full, 27 px grains, 4 rpm);
``shear``: a 720p drum (R = 340 px, 20 px grains, fill 0.9 R, θ = 30°) whose bed is sheared by
a known profile (``drumpiv.piv._shear_pair``). Prints CPU time and wall time per pair for both,
pairs/s and the ratio, the machine load (the CPU is shared), and the error of measure_slice's
vectors against the truth. One process, one thread (the budget is per core).
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("RAYON_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from openpiv.settings import PIVSettings as OpenPIVSettings  # noqa: E402

from drumpiv.camera.drum_frame import DrumFrame  # noqa: E402
from drumpiv.piv import strip as piv  # noqa: E402
from drumpiv.piv._shear_pair import shear_profile_px, sheared_drum_pair  # noqa: E402

cv2.setNumThreads(1)


def _pairs_synthetic(n):
    R, d, H = 340.0, 20.0, 0.9 * 340.0
    drum = DrumFrame((640.0, 360.0), R, 1e-4)
    theta = np.deg2rad(30.0)
    prof = lambda z: shear_profile_px(z, H, u_top=8.0)  # noqa: E731
    pairs = [
        sheared_drum_pair(
            image_shape=(720, 1280),
            drum=drum,
            theta_rad=theta,
            rotation="cw",
            H_px=H,
            d_px=d,
            profile=prof,
            seed=s,
        )
        for s in range(n)
    ]
    kw = dict(
        drum=drum,
        theta_rad=theta,
        rotation="cw",
        c_m=(R - H) * 1e-4,
        d_m=d * 1e-4,
        dt_s=1.0,
        slice_width_m=6 * d * 1e-4,
    )
    truth_px = lambda z_m: prof(z_m / 1e-4)  # noqa: E731
    info = "shear texture 1280x720, d = 20 px, R = 340 px, H = 306 px, max |v| = 8 px/pair"
    return pairs, kw, truth_px, 1e-4, info


def _pairs_synth(n, size=(1280, 720)):
    from drumpiv.synthetic.synth import SynthParams, iter_synth_frames, synth_truth

    p = SynthParams(width_px=size[0], height_px=size[1], n_frames=n + 1, seed=2)
    frames = list(iter_synth_frames(p))
    truth = synth_truth(p)
    drum = DrumFrame(tuple(truth["center_px"]), truth["radius_px"], truth["m_per_px"])
    kw = dict(
        drum=drum,
        theta_rad=p.theta_rad,
        rotation=p.rotation,
        c_m=p.c_m,
        d_m=p.d_m,
        dt_s=1.0 / p.fps,
        slice_width_m=6 * p.d_m,
    )
    zt, vt = np.asarray(truth["profile_z_m"]), np.asarray(truth["profile_vx_m_s"])
    to_px = truth["px_per_m"] / p.fps
    truth_px = lambda z_m: np.interp(z_m, zt, vt) * to_px  # noqa: E731
    info = (
        f"synth {size[0]}x{size[1]} {p.fps:g} fps, d = {truth['d_px']:.0f} px, "
        f"R = {truth['radius_px']:.0f} px, H/R = {p.h_over_r}, "
        f"max |v| = {truth['max_speed_px_per_frame']:.1f} px/frame"
    )
    return list(zip(frames[:-1], frames[1:], strict=True)), kw, truth_px, to_px, info


def _time(fn, pairs, repeat=1):
    cpu = time.process_time()
    wall = time.perf_counter()
    out = None
    for _ in range(repeat):
        for a, b in pairs:
            out = fn(a, b)
    n = repeat * len(pairs)
    return (time.process_time() - cpu) / n, (time.perf_counter() - wall) / n, out


def _windef_pair(a, b, s):
    """OpenPIV's windef on a whole frame pair (drumpiv.piv.strip.windef_reference)."""
    return piv.windef_reference(a, b, s)


def _strips_720p(workdir, settings):
    """Strips of every pair of the 2 s 720p synth video, as the pipeline makes them."""
    from pathlib import Path

    from drumpiv.camera.video import open_frames
    from drumpiv.pipeline._pairs import _pair_H_sigma, _pair_surface
    from drumpiv.surface.detect import detect_surface
    from drumpiv.synthetic.synth import SynthParams, synth_truth, write_synth_video

    p = SynthParams(duration_s=2, seed=4)
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    video = workdir / "synth720_seed4.mp4"
    if not video.exists():
        write_synth_video(video, p)
    truth = synth_truth(p)
    drum = DrumFrame(tuple(truth["center_px"]), truth["radius_px"], truth["m_per_px"])
    frames = [f for _, f in open_frames(video).iter_range(0, 10**9)]
    surf = [detect_surface(f, drum, grain_diameter_m=p.d_m) for f in frames]
    strips = []
    for i in range(len(frames) - 1):
        sa, sb = surf[i], surf[i + 1]
        if not (sa.ok and sb.ok):
            continue
        theta, c = _pair_surface(sa, sb)
        strips.append(
            piv.extract_strip(
                frames[i],
                frames[i + 1],
                drum=drum,
                theta_rad=theta,
                rotation=p.rotation,
                c_m=c,
                d_m=p.d_m,
                dt_s=1.0 / p.fps,
                slice_width_m=6.0 * p.d_m,
                settings=settings,
                H_sigma_m=_pair_H_sigma(sa, sb),
            )
        )
    return strips, truth, p


def _profile_error(fields, truth, p):
    """Pooled profile of the fields against the truth: (RMS % of max|v|, top-5 bins %, valid)."""
    from drumpiv.piv.profile import ProfileAccumulator, bin_edges

    acc = ProfileAccumulator(bin_edges(p.H_m, p.d_m), 3.0 * p.d_m)
    for f in fields:
        acc.add(f)
    prof = acc.result()
    zt, vt = np.asarray(truth["profile_z_m"]), np.asarray(truth["profile_vx_m_s"])
    vmax = np.max(np.abs(vt))
    err = (prof.vx_m_s - np.interp(prof.z_m, zt, vt)) / vmax
    sel = (prof.z_m >= 0.05 * p.H_m) & (prof.z_m <= 0.92 * p.H_m)
    rms = 100 * np.sqrt(np.nanmean(err[sel] ** 2))
    top = 100 * err[np.isfinite(err)][-5:]
    n_tot = sum(f.n_total for f in fields)
    valid = 1.0 - sum(f.n_rejected for f in fields) / max(n_tot, 1)
    return rms, top, valid


def strip_main(args):
    import pickle

    settings = piv.PIVSettings()
    t0 = time.perf_counter()
    strips, truth, p = _strips_720p(args.workdir, settings)
    t_prep = time.perf_counter() - t0
    strips = strips[: args.pairs] if args.pairs else strips
    size = np.mean([len(pickle.dumps(s)) for s in strips])
    piv.measure_strip(strips[0])  # warm-up
    load0 = os.getloadavg()
    best = np.inf
    for _ in range(args.repeat):
        cpu = time.process_time()
        fields = [piv.measure_strip(s) for s in strips]
        best = min(best, (time.process_time() - cpu) / len(strips))
    rms, top, valid = _profile_error(fields, truth, p)
    fields_p = None
    if hasattr(piv, "SlicePredictor"):  # (a tree before it can be timed too)
        # with a predictor (no first pass): the profile of the first 10 pairs, as a pilot
        from drumpiv.piv.profile import ProfileAccumulator, bin_edges

        pilot = ProfileAccumulator(bin_edges(p.H_m, p.d_m), 3.0 * p.d_m)
        for f in fields[:10]:
            pilot.add(f)
        pilot = pilot.result()
        guess = piv.SlicePredictor(pilot.z_m, pilot.vx_m_s, -truth["omega_rad_s"])
        best_p = np.inf
        for _ in range(args.repeat):
            cpu = time.process_time()
            fields_p = [piv.measure_strip(s, guess) for s in strips]
            best_p = min(best_p, (time.process_time() - cpu) / len(strips))
        rms_p, top_p, valid_p = _profile_error(fields_p, truth, p)
    load1 = os.getloadavg()
    print(
        f"machine load (1 min) before/after: {load0[0]:.2f} / {load1[0]:.2f}"
        f" on {os.cpu_count()} cores; preparing the strips took {t_prep:.1f} s wall"
    )
    print(
        f"{len(strips)} pairs, synth 1280x720 60 fps seed 4, d = {truth['d_px']:.1f} px; "
        f"strip {strips[0].a.shape} {strips[0].a.dtype}, {size / 1e3:.0f} KB pickled"
    )
    print(
        f"measure_strip: {best * 1e3:.2f} ms CPU/pair (best of {args.repeat} sweeps), "
        f"{1 / best:.0f} pairs/s/core"
    )
    print(
        f"profile: RMS {rms:.2f} % of max|v| (0.05-0.92 H), top bins (surface last) "
        + " ".join(f"{t:+.1f}" for t in top)
        + f" %, valid {100 * valid:.1f} %"
    )
    if fields_p is not None:
        print(
            f"measure_strip with a predictor (profile of the first 10 pairs, v_z = -Omega x_s): "
            f"{best_p * 1e3:.2f} ms CPU/pair, profile RMS {rms_p:.2f} %, top bins "
            + " ".join(f"{t:+.1f}" for t in top_p)
            + f" %, valid {100 * valid_p:.1f} %"
        )
    if args.profile:
        import cProfile
        import pstats

        pr = cProfile.Profile()
        pr.enable()
        for s in strips:
            piv.measure_strip(s)
        pr.disable()
        pstats.Stats(pr).sort_stats("tottime").print_stats(25)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--source", choices=("synth", "shear"), default="synth")
    ap.add_argument("--size", default="1280x720", help="synth frame size, e.g. 3840x2160")
    ap.add_argument("--strip", action="store_true", help="time measure_strip (issue #11)")
    ap.add_argument("--workdir", default="/tmp/drumpiv-bench-piv", help="--strip: video here")
    ap.add_argument("--profile", action="store_true", help="--strip: cProfile one sweep")
    args = ap.parse_args()
    if args.strip:
        if args.pairs == 8:  # the default: every pair of the 2 s video
            args.pairs = 0
        return strip_main(args)
    if args.source == "synth":
        size = tuple(int(v) for v in args.size.split("x"))
        pairs, kw, truth_px, to_px, info = _pairs_synth(args.pairs, size)
    else:
        pairs, kw, truth_px, to_px, info = _pairs_synthetic(args.pairs)
    settings = piv.PIVSettings()
    load0 = os.getloadavg()
    piv.measure_slice(*pairs[0], **kw, settings=settings)  # warm-up
    cpu_d, wall_d, _ = _time(
        lambda a, b: piv.measure_slice(a, b, **kw, settings=settings), pairs, args.repeat
    )
    errs = []
    for a, b in pairs:
        f = piv.measure_slice(a, b, **kw, settings=settings)
        v_px = f.vx_m_s * (to_px if args.source == "synth" else 1.0 / to_px)
        errs.append((v_px - truth_px(f.z_m))[f.valid])
    ref = OpenPIVSettings()
    ref.windowsizes, ref.overlap, ref.num_iterations = (64, 32, 16), (32, 16, 8), 3
    # on a whole lab frame the empty drum and the background give NaN peaks; windef's default
    # 4 replacement sweeps leave NaN holes that its spline spreads everywhere
    ref.max_filter_iteration = 100
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):  # windef prints per call
        cpu_o, wall_o, _ = _time(
            lambda a, b: _windef_pair(a, b, ref),
            pairs[: max(2, args.pairs // 4)],
        )
    load1 = os.getloadavg()
    print(
        f"machine load (1 min) before/after: {load0[0]:.2f} / {load1[0]:.2f}"
        f" on {os.cpu_count()} cores"
    )
    print(f"pairs: {len(pairs)}: {info}; Sigma = 6 d")
    print(
        f"drumpiv.measure_slice : {cpu_d * 1e3:7.1f} ms CPU/pair ({1 / cpu_d:6.1f} pairs/s/core), "
        f"wall {wall_d * 1e3:7.1f} ms"
    )
    print(
        f"openpiv windef 64/32/16 full frame: {cpu_o * 1e3:7.1f} ms CPU/pair "
        f"({1 / cpu_o:6.2f} pairs/s/core), "
        f"wall {wall_o * 1e3:7.1f} ms"
    )
    print(f"ratio (windef / measure_slice, CPU): {cpu_o / cpu_d:.1f}x")
    e = np.concatenate(errs)
    print(
        f"measure_slice v_x error vs truth: rms {np.sqrt(np.mean(e**2)):.3f} px/pair, "
        f"mean {np.mean(e):+.3f} px/pair"
    )
    print("settings:", settings.to_dict(grain_px=kw["d_m"] / kw["drum"].m_per_px))


if __name__ == "__main__":
    main()
