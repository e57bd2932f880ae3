"""drumpiv batch with stand-in measurements: manifest, config, cache, failures, executors, global k.

The "videos" are JSON files of model parameters (tests/_batch_fake.py), measured by a fake
function injected into the batch runner, so these tests are about the batch logic itself; the
end-to-end run on synthetic videos is in test_batch_synth.py.
"""

from __future__ import annotations

import json
import math
import os
import re

import _batch_fake as F
import numpy as np
import pandas as pd
import pytest

from drumpiv.campaign import batch as B
from drumpiv.campaign.executors import DaskExecutor, LocalExecutor, SerialExecutor, make_executor
from drumpiv.cli import main
from drumpiv.errors import InputError

CONFIG = {"grain_diameter_m": F.D_M, "drum_diameter_m": 2 * F.R_M}
# The global fit of k costs a few seconds per k value on 2 shared cores: the tests that are not
# about k impose it, the shared campaign uses a coarse grid (the minimum is refined between points).
K_GRID = np.geomspace(0.25, 4.0, 9)
FIXED_K = {**CONFIG, "k": 1.0}


def _config_file(folder, **extra):
    lines = [f"{k} = {json.dumps(v)}" for k, v in {**CONFIG, **extra}.items()]
    p = folder / "batch.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


@pytest.fixture(scope="session")
def campaign_run(tmp_path_factory):
    """One fake campaign run once, shared by the tests that only read its outputs."""
    folder = tmp_path_factory.mktemp("campaign")
    man = F.write_campaign(folder)
    cfg = _config_file(folder)
    out = folder / "out"
    res, written = B.run_batch(man, out, config=cfg, measure=F.fake_measure, k_grid=K_GRID)
    return folder, man, cfg, out, res, written


# -- manifest and config ------------------------------------------------------------------------


def test_manifest_problems_are_all_listed_at_once(tmp_path):
    (tmp_path / "a.json").write_text("{}")
    pd.DataFrame({
        "video": ["a.json", "missing.mp4", "a.json"],
        "eta": [0.0, 0.0, "x"],
        "omega_rpm": [2.0, 2.0, 2.0],
        "repeat": [1, 1, 2],
    }).to_csv(tmp_path / "m.csv", index=False)
    with pytest.raises(InputError) as e:
        B.read_manifest(tmp_path / "m.csv")
    msg = str(e.value)
    assert "duplicate condition" in msg and "lines 2, 3" in msg
    assert "missing.mp4 does not exist" in msg
    assert "eta = 'x' is not a number" in msg
    assert "3 problem(s)" in msg


def test_manifest_missing_column_and_cli_exit_1(tmp_path, capsys):
    # omega_rpm is optional (measured on each video, issue #20); repeat is not
    pd.DataFrame({"video": ["a.mp4"], "eta": [0.1]}).to_csv(tmp_path / "m.csv", index=False)
    with pytest.raises(InputError, match="missing column.*repeat .a manifest needs video, eta, "
                       "repeat"):
        B.read_manifest(tmp_path / "m.csv")
    assert main(["batch", str(tmp_path / "m.csv"), "--out", str(tmp_path / "o")]) == 1
    assert "repeat" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # refused up front: nothing written


def test_relative_paths_resolve_against_the_manifest_folder(tmp_path, monkeypatch):
    man = F.write_campaign(tmp_path / "lab")
    monkeypatch.chdir(tmp_path)  # somewhere else
    table = B.read_manifest(man)
    assert all(os.path.isabs(v) and os.path.exists(v) for v in table["video"])
    assert table["video"].iloc[0].startswith(str((tmp_path / "lab").resolve()))


def test_config_unknown_key_and_row_override(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("grain_diameter_m = 0.004\nwindow = 3\nomega_rad_s = 1\n")
    with pytest.raises(InputError, match="unknown setting.*omega_rad_s, window"):
        B.read_batch_config(bad)
    man = F.write_campaign(tmp_path)
    t = pd.read_csv(man)
    t["grain_diameter_m"] = [0.005] + [None] * (len(t) - 1)
    t.to_csv(man, index=False)
    camp = B.load_campaign(man, _config_file(tmp_path, slice_width_d=4.0))
    assert camp.settings[0].grain_diameter_m == 0.005
    assert camp.settings[1].grain_diameter_m == F.D_M
    assert all(s.slice_width_d == 4.0 and s.jobs == 1 for s in camp.settings)
    assert math.isclose(camp.settings[0].omega_rad_s, 2.0 * 2 * math.pi / 60)


def test_settings_problems_of_every_row_are_listed(tmp_path):
    # (no grain diameter is no longer a problem: each video's is estimated, issue #20)
    man = F.write_campaign(tmp_path)
    with pytest.raises(InputError, match=r"(?s)12 problem\(s\).*drum diameter must be > 0"):
        B.load_campaign(man, {"drum_diameter_m": -0.2})


# -- the campaign: k, z0/H, lambda/H, outputs ------------------------------------------------------


def test_global_k_and_per_condition_parameters_recovered(campaign_run):
    *_, res, _ = campaign_run
    assert res.k_source == "global fit"
    assert abs(res.k - F.K_TRUE) / F.K_TRUE < 0.15
    assert len(res.results) == 4 and (res.results["n_repeats"] == 3).all()
    for row in res.results.itertuples():
        t = F.truth_of(row.eta, row.omega_rpm)
        z0 = t["z_s_over_H"] + t["lambda_over_H"]
        assert abs(row.z0_over_H - z0) < 0.03, row
        assert abs(row.lambda_over_H / t["lambda_over_H"] - 1) < 0.20, row
        assert row.k == res.k and row.xi == 2.0


def test_outputs_follow_the_contract(campaign_run):
    import xarray as xr

    *_, out, res, written = campaign_run
    tab = pd.read_csv(out / "results.csv")
    assert list(tab.columns[: len(B.RESULT_COLUMNS)]) == list(B.RESULT_COLUMNS)
    assert len(tab) == 4
    g = json.loads((out / "global_fit.json").read_text())
    assert math.isclose(g["k"], res.k) and len(g["k_ci"]) == 2 and g["k_ci"][0] <= g["k"]
    assert len(g["curve"]["k"]) == len(g["curve"]["chi2"]) > 5
    # the curve's minimum is where k is
    kmin = g["curve"]["k"][int(np.argmin(g["curve"]["chi2"]))]
    assert 0.5 < kmin / g["k"] < 2.0
    assert pd.read_csv(out / "failed.csv").empty
    ds = xr.open_dataset(out / "results.nc", engine="h5netcdf")
    assert ds["vx"].dims == ("condition", "z") and ds["z"].attrs["units"] == "m"
    assert ds.sizes["condition"] == 4 and float(ds["k_global"]) == pytest.approx(res.k)
    ds.close()
    for name in ("exp_angle", "exp_2", "exp_3", "global_k"):
        assert (out / "figures" / f"{name}.png").stat().st_size > 5000
    rep = (out / "report.md").read_text()
    assert "figures/exp_2.png" in rep and "| eta |" in rep and f"{res.k:.4g}" in rep


# -- cache ---------------------------------------------------------------------------------------


def _calls(tmp_path):
    d = tmp_path / "calls"
    return len(list(d.iterdir())) if d.exists() else 0


def test_rerun_recomputes_nothing_and_a_changed_setting_redoes_it(tmp_path, monkeypatch):
    monkeypatch.setenv(F.CALLS_DIR_ENV, str(tmp_path / "calls"))
    man = F.write_campaign(tmp_path)
    cfg = _config_file(tmp_path, k=1.0)
    out = tmp_path / "out"
    res1, _ = B.run_batch(man, out, config=cfg, measure=F.fake_measure, figures=False)
    assert _calls(tmp_path) == 12 and res1.timings["n_measured"] == 12
    res2, _ = B.run_batch(man, out, config=cfg, measure=F.fake_measure, figures=False)
    assert _calls(tmp_path) == 12 and res2.timings["n_cached"] == 12
    pd.testing.assert_frame_equal(res1.results, res2.results)
    # k does not change the measurement: still nothing to measure
    B.run_batch(man, out, config=cfg, measure=F.fake_measure, figures=False, k=1.3)
    assert _calls(tmp_path) == 12
    # a measurement setting does
    cfg2 = _config_file(tmp_path, bin_d=0.25, k=1.0)
    B.run_batch(man, out, config=cfg2, measure=F.fake_measure, figures=False)
    assert _calls(tmp_path) == 24
    # and a changed video too (only that one)
    v = tmp_path / "videos" / "eta0_w2_r1.json"
    t = json.loads(v.read_text())
    t["seed"] = 99
    v.write_text(json.dumps(t))
    B.run_batch(man, out, config=cfg2, measure=F.fake_measure, figures=False)
    assert _calls(tmp_path) == 25


def test_interrupt_leaves_the_cache_consistent(tmp_path, monkeypatch):
    monkeypatch.setenv(F.CALLS_DIR_ENV, str(tmp_path / "calls"))
    man = F.write_campaign(tmp_path)
    cfg = _config_file(tmp_path, k=1.0)
    v = tmp_path / "videos" / "eta0_w5_r1.json"  # the 4th row
    good = v.read_text()
    v.write_text(json.dumps({**json.loads(good), "interrupt": True}))
    with pytest.raises(KeyboardInterrupt):
        B.run_batch(man, tmp_path / "out", config=cfg, measure=F.fake_measure, figures=False)
    runs = tmp_path / "out" / "cache" / "runs"
    # a half-written entry left by a kill: must be ignored and cleaned
    (runs / ".deadbeef.1.2.part").mkdir()
    (runs / ".deadbeef.1.2.part" / "entry.json").write_text("{")
    done = [p for p in runs.iterdir() if not p.name.startswith(".")]
    assert len(done) == 3 and all((p / "result.pkl").is_file() for p in done)
    v.write_text(good)
    res, _ = B.run_batch(man, tmp_path / "out", config=cfg, measure=F.fake_measure,
                         figures=False)
    assert res.timings["n_cached"] == 3 and res.timings["n_measured"] == 9
    assert not list(runs.glob(".*.part"))


# -- failures and regimes -------------------------------------------------------------------------


def test_a_failed_video_is_listed_and_the_rest_complete(tmp_path):
    vids = tmp_path / "videos"
    vids.mkdir()
    (vids / "cut.json").write_text('{"theta_deg": 2')  # truncated
    F.write_fake_video(vids / "nodrum.json", fail="no drum found")
    extra = [{"video": "videos/cut.json", "eta": 0.0, "omega_rpm": 2.0, "repeat": 4},
             {"video": "videos/nodrum.json", "eta": 0.3, "omega_rpm": 2.0, "repeat": 1}]
    man = F.write_campaign(tmp_path, extra_rows=extra)
    res, _ = B.run_batch(man, tmp_path / "out", config=FIXED_K, measure=F.fake_measure,
                         figures=False)
    failed = pd.read_csv(tmp_path / "out" / "failed.csv")
    assert set(failed.columns) == {"video", "stage", "message"}
    assert len(failed) == 2
    assert failed["message"].str.contains("truncated").any()
    assert failed["message"].str.contains("no drum found").any()
    assert len(res.results) == 4  # every condition still fitted


def test_non_rolling_runs_are_excluded_with_the_reason(tmp_path):
    vids = tmp_path / "videos"
    vids.mkdir()
    F.write_fake_video(vids / "slump.json", regime="slumping", reason="saw-tooth theta(t)",
                       seed=77, **F.truth_of(0.6, 2.0))
    extra = [{"video": "videos/slump.json", "eta": 0.6, "omega_rpm": 2.0, "repeat": 4}]
    man = F.write_campaign(tmp_path, extra_rows=extra)
    res, _ = B.run_batch(man, tmp_path / "out", config=FIXED_K, measure=F.fake_measure,
                         figures=False)
    ex = pd.read_csv(tmp_path / "out" / "excluded.csv")
    assert len(ex) == 1 and "slumping" in ex["reason"][0] and "saw-tooth" in ex["reason"][0]
    row = res.results.query("eta == 0.6 and omega_rpm == 2.0").iloc[0]
    assert row["n_repeats"] == 3
    res2, _ = B.run_batch(man, tmp_path / "out", config=FIXED_K, measure=F.fake_measure,
                          figures=False, include_non_rolling=True)
    row = res2.results.query("eta == 0.6 and omega_rpm == 2.0").iloc[0]
    assert row["n_repeats"] == 4 and res2.excluded.empty and row["regime"] == "mixed"


def test_imposed_k(tmp_path):
    man = F.write_campaign(tmp_path)
    res, _ = B.run_batch(man, tmp_path / "out", config=CONFIG, measure=F.fake_measure,
                         figures=False, k=2.0)
    assert res.k_source == "imposed" and res.global_fit is None
    assert (res.results["k"] == 2.0).all()
    g = json.loads((tmp_path / "out" / "global_fit.json").read_text())
    assert g["k"] == 2.0 and g["k_source"] == "imposed"


# -- executors -----------------------------------------------------------------------------------


def _square(x):
    if x == 3:
        raise ValueError("three")
    return x * x


@pytest.mark.parametrize("make", [SerialExecutor, lambda: LocalExecutor(2)])
def test_executor_map_unordered_hands_back_failures(make):
    with make() as ex:
        outs = sorted(ex.map_unordered(_square, range(6)), key=lambda o: o.index)
    assert [o.result for o in outs if o.ok] == [0, 1, 4, 16, 25]
    assert isinstance(outs[3].error, ValueError)


def test_local_processes_and_dask_give_the_same_results(campaign_run, tmp_path):
    distributed = pytest.importorskip("distributed")
    _, man, _, _, _, _ = campaign_run
    cfg = FIXED_K  # the executors differ in the measuring, not in the (same) aggregation
    ref, _ = B.run_batch(man, tmp_path / "serial", config=cfg, measure=F.fake_measure,
                         figures=False)
    with make_executor(jobs=2) as ex:
        assert isinstance(ex, LocalExecutor)
        loc, _ = B.run_batch(man, tmp_path / "local", config=cfg, measure=F.fake_measure,
                             executor=ex, figures=False)
    assert loc.timings["n_measured"] == 12
    pd.testing.assert_frame_equal(loc.results, ref.results)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client, DaskExecutor(client) as ex:
            assert ex.n_workers == 2
            dk, _ = B.run_batch(man, tmp_path / "dask", config=cfg, measure=F.fake_measure,
                                executor=ex, figures=False)
    pd.testing.assert_frame_equal(dk.results, ref.results)
    assert dk.timings["executor"] == "dask"


# -- dry run -------------------------------------------------------------------------------------


def _tiny_video(path, n=12, size=48):
    import cv2

    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (size, size), False)
    rng = np.random.default_rng(0)
    for _ in range(n):
        w.write(rng.integers(0, 255, (size, size), dtype=np.uint8))
    w.release()
    return path


def test_dry_run_plans_and_estimates_from_the_speed_record(tmp_path, capsys):
    for i in (1, 2):
        _tiny_video(tmp_path / f"v{i}.avi")
    pd.DataFrame({"video": ["v1.avi", "v2.avi"], "eta": [0.0, 0.0], "omega_rpm": [2.0, 2.0],
                  "repeat": [1, 2]}).to_csv(tmp_path / "m.csv", index=False)
    plan, s = B.plan_campaign(tmp_path / "m.csv", tmp_path / "out", config=CONFIG)
    assert list(plan["status"]) == ["to run", "to run"] and list(plan["n_pairs"]) == [11, 11]
    assert s["speed_source"].startswith("default")
    one = B.VIDEO_OVERHEAD_S + 11 * 48 * 48 / B.DEFAULT_PX_PAIRS_PER_S
    assert s["estimated_s"] == pytest.approx(2 * one)  # two videos, one worker
    cache = B.RunCache(tmp_path / "out" / "cache")
    cache.record_speed(100, (48, 48), 2.0 + B.VIDEO_OVERHEAD_S)  # 1 pair of 48x48 per 20 ms
    plan, s = B.plan_campaign(tmp_path / "m.csv", tmp_path / "out", config=CONFIG, n_workers=2)
    assert s["estimated_s"] == pytest.approx(B.VIDEO_OVERHEAD_S + 11 * 0.02)  # one each
    assert main(["batch", str(tmp_path / "m.csv"), "--out", str(tmp_path / "out"),
                 "--dry-run", "--config", str(_config_file(tmp_path))]) == 0
    out = capsys.readouterr().out
    assert "2 to run" in out and "Nothing was run" in out
    assert not (tmp_path / "out" / "results.csv").exists()


def test_an_unreachable_scheduler_is_a_clear_input_error(tmp_path, capsys):
    pytest.importorskip("distributed")
    man = F.write_campaign(tmp_path)
    code = main(["batch", str(man), "--out", str(tmp_path / "o"), "--config",
                 str(_config_file(tmp_path)), "--scheduler", "tcp://127.0.0.1:9"])
    assert code == 1
    assert "cannot reach the dask scheduler at tcp://127.0.0.1:9" in capsys.readouterr().err
    assert not (tmp_path / "o" / "results.csv").exists()


def test_spare_local_workers_go_to_the_chunks_of_each_video(tmp_path, monkeypatch):
    calls = tmp_path / "calls"
    monkeypatch.setenv(F.CALLS_DIR_ENV, str(calls))
    man = F.write_campaign(tmp_path)
    one = pd.read_csv(man).iloc[:1]
    one.to_csv(tmp_path / "one.csv", index=False)
    with LocalExecutor(2) as ex:
        B.run_batch(tmp_path / "one.csv", tmp_path / "o1", config=FIXED_K,
                    measure=F.fake_measure, executor=ex, figures=False)
        assert [re.search(r"\.(jobs\d+)\.", p.name)[1] for p in calls.iterdir()] == ["jobs2"]
        B.run_batch(man, tmp_path / "o2", config=FIXED_K, measure=F.fake_measure,
                    executor=ex, figures=False)
    jobs = [re.search(r"\.(jobs\d+)\.", p.name)[1] for p in calls.iterdir()]
    assert len(jobs) == 13 and jobs.count("jobs1") == 12


def test_a_condition_without_flowing_layer_does_not_sink_the_global_k(tmp_path):
    vids = tmp_path / "videos"
    vids.mkdir()
    solid = {**F.truth_of(0.0, 2.0), "z_s_over_H": 1.0, "lambda_over_H": 0.01}
    extra = []
    for rep in (1, 2):
        F.write_fake_video(vids / f"solid{rep}.json", seed=50 + rep, **solid)
        extra.append({"video": f"videos/solid{rep}.json", "eta": 0.3, "omega_rpm": 2.0,
                      "repeat": rep})
    man = F.write_campaign(tmp_path, extra_rows=extra)
    res, _ = B.run_batch(man, tmp_path / "out", config=CONFIG, measure=F.fake_measure,
                         figures=False, k_grid=K_GRID)
    assert res.k_source == "global fit" and abs(res.k - F.K_TRUE) < 0.15
    assert len(res.results) == 4 and 0.3 not in set(res.results["eta"])
    bad = res.failed[res.failed["video"].str.contains("solid")]
    assert len(bad) == 2 and (bad["stage"] == "fit").all()
