"""drumpiv batch end to end on a synthetic campaign with a known common k.

2 speeds x 2 shapes x 3 repeats of short 320 x 320 px synthetic videos (drumpiv.synthetic.synth:
grains
advected by the model's flow, so v_x(z) in Sigma is known exactly). The shapes differ as the
paper's shapes do, by their angle, z_s/H and lambda/H; all share k. One extra row is a truncated
video. The campaign is made and measured once (session fixture) on local processes; the tests
then check the recovered parameters, the failure listing, a re-run that recomputes nothing and
the dask.distributed path on a LocalCluster.

Size: at 240 px (grains of 9.6 px) the PIV's small bias near the surface moved the global k to
1.24 (z0/H and lambda/H still within their bars); at 320 px (12.8 px grains) k = 0.94.
"""

from __future__ import annotations

import math
import shutil

import numpy as np
import pandas as pd
import pytest

from drumpiv.campaign import batch as B
from drumpiv.campaign.executors import DaskExecutor, LocalExecutor
from drumpiv.cli import main

K_TRUE = 1.0
SHAPES = {  # eta -> (theta_deg, z_s/H, lambda/H)
    0.0: (26.0, 0.55, 0.32),
    0.7: (33.0, 0.62, 0.25),
}
SPEEDS_RPM = (2.0, 4.0)
REPEATS = (1, 2, 3)
VIDEO = dict(width_px=320, height_px=320, fps=60.0, duration_s=0.75, drum_diameter_m=0.28,
             drum_diameter_px=304.0, d_m=0.012, h_over_r=1.0)
K_GRID = np.geomspace(0.3, 3.0, 9)


def _truth(eta, omega_rpm):
    theta, zs, lam = SHAPES[eta]
    fast = omega_rpm > 3
    return dict(theta_deg=theta + (1.5 if fast else 0.0),
                zs_over_h=zs - (0.03 if fast else 0.0), lambda_over_h=lam)


@pytest.fixture(scope="session")
def synth_campaign(tmp_path_factory):
    from drumpiv.synthetic.synth import SynthParams, write_synth_video

    root = tmp_path_factory.mktemp("synth_campaign")
    vids = root / "videos"
    rows, truths = [], {}
    seed = 100
    for eta in SHAPES:
        for w in SPEEDS_RPM:
            t = _truth(eta, w)
            for rep in REPEATS:
                seed += 1
                name = f"eta{eta:g}_w{w:g}_r{rep}.mp4"
                p = SynthParams(omega_rad_s=w * 2 * math.pi / 60, k=K_TRUE, seed=seed,
                                theta_deg=t["theta_deg"], zs_over_h=t["zs_over_h"],
                                lambda_over_h=t["lambda_over_h"], **VIDEO)
                truths[(eta, w)] = write_synth_video(vids / name, p,
                                                     truth_path=vids / f"{name}.truth.json")
                rows.append({"video": f"videos/{name}", "eta": eta, "omega_rpm": w,
                             "repeat": rep})
    # a truncated recording: the first video cut in the middle of its data
    src = vids / rows[0]["video"].split("/")[1]
    cut = vids / "truncated.mp4"
    data = src.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    rows.append({"video": "videos/truncated.mp4", "eta": 0.0, "omega_rpm": SPEEDS_RPM[0],
                 "repeat": 9})
    man = root / "manifest.csv"
    pd.DataFrame(rows).to_csv(man, index=False)
    cfg = root / "batch.toml"
    cfg.write_text(f"grain_diameter_m = {VIDEO['d_m']}\ndrum_diameter_m = "
                   f"{VIDEO['drum_diameter_m']}\n")
    out = root / "out_local"
    with LocalExecutor(2) as ex:
        res, written = B.run_batch(man, out, config=cfg, executor=ex, k_grid=K_GRID)
    return dict(root=root, manifest=man, config=cfg, out=out, res=res, truths=truths,
                written=written)


def test_common_k_and_each_conditions_parameters_are_recovered(synth_campaign):
    res, truths = synth_campaign["res"], synth_campaign["truths"]
    assert res.k_source == "global fit"
    assert abs(res.k / K_TRUE - 1) < 0.15, res.global_fit.to_dict()["curve"]
    assert len(res.results) == len(SHAPES) * len(SPEEDS_RPM)
    for row in res.results.itertuples():
        t = truths[(row.eta, row.omega_rpm)]
        assert row.n_repeats == len(REPEATS)
        assert abs(row.theta_deg - t["theta_deg"]) < 0.3, row
        assert abs(row.z0_over_H - t["z0_over_H"]) < 0.03, row
        assert abs(row.lambda_over_H / t["lambda_over_H"] - 1) < 0.20, row


def test_a_truncated_video_is_listed_while_the_rest_complete(synth_campaign):
    failed = pd.read_csv(synth_campaign["out"] / "failed.csv")
    assert list(failed["video"].map(lambda p: p.rsplit("/", 1)[-1])) == ["truncated.mp4"]
    msg = failed["message"][0].replace(failed["video"][0], "")  # not the file's own name
    assert failed["stage"][0] == "read" and ("cut off" in msg or "truncat" in msg.lower())
    for name in ("results.csv", "results.nc", "global_fit.json", "report.md",
                 "figures/exp_2.png"):
        assert (synth_campaign["out"] / name).is_file()


def test_a_rerun_recomputes_nothing(synth_campaign, tmp_path):
    out = tmp_path / "again"
    shutil.copytree(synth_campaign["out"] / "cache", out / "cache")
    res, _ = B.run_batch(synth_campaign["manifest"], out, config=synth_campaign["config"],
                         k_grid=K_GRID, figures=False)
    n = len(SHAPES) * len(SPEEDS_RPM) * len(REPEATS)
    assert res.timings["n_cached"] == n and res.timings["n_measured"] == 0
    pd.testing.assert_frame_equal(res.results, synth_campaign["res"].results)


def test_dask_local_cluster_gives_the_local_processes_results(synth_campaign, tmp_path):
    """The three repeats of one condition measured on dask give what local processes gave.

    Through the command line's ``--scheduler ADDRESS`` (an in-process LocalCluster, to stay
    light), against the campaign's local-process measurements.
    """
    distributed = pytest.importorskip("distributed")
    rows = pd.read_csv(synth_campaign["manifest"])
    one = rows[(rows["eta"] == 0.0) & (rows["omega_rpm"] == SPEEDS_RPM[1])]
    man = synth_campaign["root"] / "one_condition.csv"
    one.to_csv(man, index=False)
    cfg = {"grain_diameter_m": VIDEO["d_m"], "drum_diameter_m": VIDEO["drum_diameter_m"],
           "k": K_TRUE}
    # local processes: their measurements, from the campaign's cache
    shutil.copytree(synth_campaign["out"] / "cache", tmp_path / "local" / "cache")
    loc, _ = B.run_batch(man, tmp_path / "local", config=cfg, figures=False)
    assert loc.timings["n_cached"] == 3
    toml = tmp_path / "k1.toml"
    toml.write_text("\n".join(f"{k} = {v}" for k, v in cfg.items()) + "\n")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        code = main(["batch", str(man), "--out", str(tmp_path / "dask"), "--config", str(toml),
                     "--scheduler", cluster.scheduler_address, "--no-figures"])
    assert code == 0
    runs = pd.read_csv(tmp_path / "dask" / "runs.csv")
    assert (runs["status"] == "measured").all() and len(runs) == 3
    dk = pd.read_csv(tmp_path / "dask" / "results.csv")
    ref = pd.read_csv(tmp_path / "local" / "results.csv")
    pd.testing.assert_frame_equal(dk, ref, check_exact=False, rtol=1e-9)
    # and the library's executor on a cluster object
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        with DaskExecutor(cluster) as ex:
            assert ex.n_workers == 1 and ex.submit(sum, [1, 2]).result() == 3


def test_the_command_line_on_the_measured_campaign(synth_campaign, tmp_path, capsys):
    out = tmp_path / "cli"
    shutil.copytree(synth_campaign["out"] / "cache", out / "cache")
    base = ["batch", str(synth_campaign["manifest"]), "--out", str(out),
            "--config", str(synth_campaign["config"])]
    assert main(base + ["--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "0 to run, 12 cached, 1 unreadable" in text and "Nothing was run" in text
    # one truncated video of the campaign: exit 3 (some runs failed), the rest fitted
    assert main(base + ["--k", "1.0", "--no-figures"]) == 3
    cap = capsys.readouterr()
    assert "12 from the cache, 1 failed" in cap.out and "truncated.mp4" in cap.err
    assert "exit 3" in cap.err and "failed.csv" in cap.err
    tab = pd.read_csv(out / "results.csv")
    assert len(tab) == 4 and (tab["k"] == 1.0).all()
