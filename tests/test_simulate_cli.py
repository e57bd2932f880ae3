"""`drumpiv simulate`: files, summary keys, bad input, sweep."""

import json

import pandas as pd
import pytest

from drumpiv.cli import main

TINY = ["--drum-radius-grains", "10", "--revolutions", "0.25", "--seed", "3"]


def test_simulate_writes_states_summary_and_profiles(tmp_path):
    out = tmp_path / "run"
    assert main(["simulate", "--eta", "0", "--omega-rpm", "10", "--out", str(out), *TINY]) == 0
    for name in ("dem.nc", "summary.json", "profiles.csv", "checkpoint.npz"):
        assert (out / name).exists(), name
    s = json.loads((out / "summary.json").read_text())
    for key in ("n_grains", "n_steps", "dt_s", "wall_s", "theta_deg", "phi_s", "z_s_m", "H_m",
                "R_m", "d_m", "omega_rad_s", "eta", "particle_steps_per_s"):
        assert key in s, key
    assert s["n_steps"] > s["n_fill_steps"] > 0
    assert s["R_m"] == 10 * 2e-3 and s["d_m"] == 4e-3
    assert s["omega_rad_s"] == 10 * 2 * 3.141592653589793 / 60
    prof = pd.read_csv(out / "profiles.csv")
    assert list(prof.columns[:5]) == ["z_m", "phi", "vx_m_s", "sigma_zz_N_m", "sigma_xz_N_m"]


def test_no_states_keeps_the_checkpoint_and_the_analysis_not_dem_nc(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "--eta", "0", "--omega-rpm", "10", "--out", str(out),
                 "--no-states", *TINY]) == 0
    assert not (out / "dem.nc").exists()
    for name in ("summary.json", "profiles.csv", "checkpoint.npz", "states.csv"):
        assert (out / name).exists(), name
    s = json.loads((out / "summary.json").read_text())
    assert s["states_saved"] is False and "analysis_error" not in s
    assert len(pd.read_csv(out / "states.csv")) == s["n_states"]
    assert main(["simulate", "--eta", "0", "--omega-rpm", "10", "--out", str(tmp_path / "x"),
                 "--no-states", "--no-analysis", *TINY]) == 2
    assert "keep nothing" in capsys.readouterr().err


def test_impossible_parameters_are_usage_errors_exit_2_and_write_nothing(tmp_path, capsys):
    for args in (["--eta", "1.0", "--omega-rpm", "5"], ["--eta", "0.2", "--omega-rpm", "-2"],
                 ["--eta", "0.2", "--omega-rpm", "5", "--fill", "0.97"],
                 ["--eta", "0.2", "--omega-rpm", "5", "--dt-s", "0.01"],
                 ["--eta", "x", "--omega-rpm", "5"],
                 ["--eta", "0.2", "--omega-rpm", "5", "--save-fps", "0"]):
        out = tmp_path / "bad"
        assert main(["simulate", *args, "--out", str(out)]) == 2, args
        assert not out.exists()
    err = capsys.readouterr().err
    assert "eta must be in [0, 1)" in err and "unstable" in err and "Traceback" not in err
    assert "--save-fps must be > 0" in err and "comma-separated" in err


def test_several_values_need_the_sweep_flag(tmp_path):
    assert main(["simulate", "--eta", "0,0.5", "--omega-rpm", "10", "--out",
                 str(tmp_path / "x")]) == 2


def test_shape_sweep_gathers_the_summaries(tmp_path):
    out = tmp_path / "sweep"
    args = ["simulate", "--eta", "0,0.5", "--omega-rpm", "10", "--shape-sweep", "--out",
            str(out), "--drum-radius-grains", "8", "--revolutions", "0.1", "--no-analysis"]
    assert main(args) == 0
    table = pd.read_csv(out / "sweep.csv")
    assert list(table["eta"]) == [0.0, 0.5]
    assert (out / "eta0.00_rpm10" / "dem.nc").exists()
    assert (out / "eta0.50_rpm10" / "summary.json").exists()


def test_shape_sweep_on_a_local_dask_cluster_resumes_a_lost_run(tmp_path):
    """--scheduler: each (eta, Omega) run is a task on the cluster's workers; a run whose
    worker was lost (here: stopped after 3 states, its checkpoint left) resumes from its
    checkpoint and ends bit-for-bit as the uninterrupted run."""
    import numpy as np

    distributed = pytest.importorskip("distributed")
    import xarray as xr

    from drumpiv.dem.solver import DemConfig, run_drum
    from drumpiv.units import rpm_to_rad_s

    out = tmp_path / "sweep"
    common = dict(drum_radius_grains=8, duration_s=0.1, seed=0)
    lost = DemConfig(eta=0.5, omega_rad_s=rpm_to_rad_s(60), **common)
    ref = run_drum(lost, tmp_path / "ref", threads=1)
    seen = {"n": 0}

    def worker_lost(phase, info):
        if phase == "rotating":
            seen["n"] += 1
            if seen["n"] == 3:
                raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_drum(lost, out / "eta0.50_rpm60", threads=1, progress=worker_lost,
                 checkpoint_every_s=0.0)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        code = main(["simulate", "--eta", "0,0.5", "--omega-rpm", "60", "--shape-sweep",
                     "--out", str(out), "--drum-radius-grains", "8", "--duration-s", "0.1",
                     "--seed", "0", "--threads", "1", "--no-analysis",
                     "--scheduler", cluster.scheduler_address])
    assert code == 0
    table = pd.read_csv(out / "sweep.csv")
    assert list(table["eta"]) == [0.0, 0.5]
    assert list(table["resumed"]) == [False, True]
    # (xarray directly: the dataset of read_states does not close its file on exit, and
    # the sweep below reopens this one to append)
    with xr.open_dataset(ref.states_path, engine="h5netcdf") as a, \
            xr.open_dataset(out / "eta0.50_rpm60" / "dem.nc", engine="h5netcdf") as b:
        for k in ("x_m", "vx_m_s", "M_xy", "time_s"):
            np.testing.assert_array_equal(a[k].values, b[k].values)
    # the sweep again with --resume: both runs resume at their end, nothing runs twice
    assert main(["simulate", "--eta", "0,0.5", "--omega-rpm", "60", "--shape-sweep",
                 "--out", str(out), "--drum-radius-grains", "8", "--duration-s", "0.1",
                 "--seed", "0", "--threads", "1", "--no-analysis", "--resume"]) == 0
    again = pd.read_csv(out / "sweep.csv")
    assert list(again["resumed"]) == [True, True]
    assert list(again["n_steps"]) == list(table["n_steps"])


def test_scheduler_needs_the_sweep_and_a_reachable_address(tmp_path):
    assert main(["simulate", "--eta", "0", "--omega-rpm", "10", "--out", str(tmp_path / "x"),
                 "--scheduler", "tcp://127.0.0.1:9"]) == 2
    assert main(["simulate", "--eta", "0", "--omega-rpm", "10", "--shape-sweep", "--out",
                 str(tmp_path / "y"), "--scheduler", "tcp://127.0.0.1:9"]) == 1


@pytest.mark.slow
def test_a_killed_dask_worker_has_its_run_resumed_from_the_checkpoint(tmp_path):
    """A real lost worker: its process is killed mid-run; the nanny starts a new one, dask
    runs the task again, and the run continues from its checkpoint to the same states."""
    import os
    import signal
    import threading
    import time

    import numpy as np
    import xarray as xr

    distributed = pytest.importorskip("distributed")
    from drumpiv.dem.solver import DemConfig, run_drum
    from drumpiv.dem.states import read_checkpoint
    from drumpiv.units import rpm_to_rad_s

    cfg = DemConfig(eta=0.0, omega_rad_s=rpm_to_rad_s(60), drum_radius_grains=8,
                    duration_s=1.5, seed=0)
    ref = run_drum(cfg, tmp_path / "ref", threads=1)
    out = tmp_path / "sweep"
    run_dir = out / "eta0.00_rpm60"
    result = {}
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        def sweep():
            result["code"] = main([
                "simulate", "--eta", "0", "--omega-rpm", "60", "--shape-sweep", "--out",
                str(out), "--drum-radius-grains", "8", "--duration-s", "1.5", "--seed", "0",
                "--threads", "1", "--no-analysis", "--checkpoint-every-s", "0",
                "--scheduler", cluster.scheduler_address])

        th = threading.Thread(target=sweep)
        th.start()
        t0 = time.time()
        while time.time() - t0 < 300:
            ck = run_dir / "checkpoint.npz"
            try:
                if ck.exists() and read_checkpoint(ck)[1]["block"] >= 10:
                    break
            except (OSError, ValueError, KeyError):
                pass  # being written
            time.sleep(0.05)
        else:
            pytest.fail("the run never checkpointed")
        for pid in client.run(os.getpid).values():
            os.kill(pid, signal.SIGKILL)
        th.join(600)
    assert result["code"] == 0
    table = pd.read_csv(out / "sweep.csv")
    assert list(table["resumed"]) == [True]
    with xr.open_dataset(ref.states_path, engine="h5netcdf") as a, \
            xr.open_dataset(run_dir / "dem.nc", engine="h5netcdf") as b:
        for k in ("x_m", "vx_m_s", "time_s"):
            np.testing.assert_array_equal(a[k].values, b[k].values)


def test_off_a_terminal_the_progress_is_plain_lines(tmp_path, capsys):
    """stdout captured (not a terminal): no bar, but lines a log can be read by, for the
    filling and for the rotation (issue 21: a log got nothing for 15 minutes)."""
    out = tmp_path / "run"
    assert main(["simulate", "--eta", "0", "--omega-rpm", "10", "--out", str(out),
                 "--drum-radius-grains", "8", "--revolutions", "0.1", "--seed", "3",
                 "--no-analysis", "--progress-every-s", "0"]) == 0
    lines = capsys.readouterr().out.splitlines()
    fill = [ln for ln in lines if ln.startswith("fill ")]
    rot = [ln for ln in lines if ln.startswith("rotation ")]
    assert fill and rot, lines
    import re

    assert re.match(r"fill \d+ % \(\d+ of \d+ grains placed, \w+", fill[0]), fill[0]
    assert re.match(r"rotation [\d.]+ of 0\.1 rev, [\d.e+]+ particle-steps/s, ETA \d+ s, ",
                    rot[-1]), rot[-1]
    assert not any("━" in ln for ln in lines)  # no bar drawn into the log


def test_log_progress_lines_are_spaced_in_time():
    from drumpiv.cli.simulate import LogProgress

    printed, now = [], [0.0]
    log = LogProgress(printed.append, every_s=10.0, clock=lambda: now[0])
    for t in range(0, 35):
        now[0] = float(t)
        log.update(0, phase="filling", info={"fraction": t / 100, "stage": "fall",
                                             "n_placed": 4120, "n_total": 11800,
                                             "wall_s": 72.0})
    assert len(printed) == 4  # t = 0, 10, 20, 30
    assert printed[0] == ("fill 0 % (4 120 of 11 800 grains placed, falling; t = 0.00 s "
                          "simulated), 1 min 12 s")
    log.update(0, phase="rotating", info={"revolutions": 1.25, "revolutions_total": 3.0,
                                          "particle_steps_per_s": 1.9e7, "eta_s": 370.0,
                                          "wall_s": 4000.0})
    assert printed[-1] == ("rotation 1.25 of 3 rev, 1.9e+07 particle-steps/s, ETA 6 min 10 s, "
                           "1 h 06 min")
