"""bench/paper_queue.py: the six 150 r runs in order, skipped when done, resumed when cut."""

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from drumpiv.dem.solver import run_drum

_PATH = Path(__file__).resolve().parents[1] / "bench" / "paper_queue.py"


@pytest.fixture(scope="module")
def queue():
    spec = importlib.util.spec_from_file_location("paper_queue", _PATH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["paper_queue"] = mod  # its dataclasses look their module up there
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop("paper_queue", None)


def test_the_six_runs_in_the_issues_order(queue):
    names = [s.name for s in queue.PAPER_RUNS]
    assert names == ["eta0_R150_rpm10", "eta0.5_R150_rpm10", "eta0.9_R150_rpm10",
                     "eta0_R150_rpm2", "eta0.5_R150_rpm2", "eta0.9_R150_rpm2"]
    assert all(s.drum_radius_grains == 150 and s.revolutions >= 3 for s in queue.PAPER_RUNS)
    c = queue.cost(queue.PAPER_RUNS[2], 1.5e7, 4e6)
    assert 19000 < c["n_grains"] < 22000  # the paper's 20 707 crosses


def test_dry_run_then_resume_a_cut_run_then_skip_the_done_ones(queue, tmp_path, monkeypatch):
    runs, out = tmp_path / "runs", tmp_path / "out"
    tiny = [queue.RunSpec("a", 0.0, 10.0, drum_radius_grains=8, revolutions=0.06,
                          save_fps=60.0, fill_method="rain"),
            queue.RunSpec("b", 0.5, 10.0, drum_radius_grains=8, revolutions=0.03,
                          save_fps=60.0, fill_method="layers")]
    lines = []
    rows = queue.run_queue(tiny, runs, out, threads=1, dry_run=True, log=lines.append)
    assert [r["state"] for r in rows] == ["new", "new"] and not runs.exists()
    assert sum("would run" in ln for ln in lines) == 2
    assert all("--no-states" in ln for ln in lines if "would run" in ln)

    # run "a" cut half way through its rotation, in the committed folder, as a stopped
    # machine leaves it; then "another machine": the commit only (no RUNS folder at all)
    calls = {"n": 0}

    def stop(phase, info):
        if phase == "rotating":
            calls["n"] += 1
            if calls["n"] == 2:
                raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_drum(queue.config_of(tiny[0]), out / "a", progress=stop, checkpoint_every_s=0.0,
                 threads=1, save_states=False, online_analysis=True)
    assert queue.status(tiny[0], runs, out)["state"] == "turning"
    assert sorted(p.name for p in (out / "a").iterdir()) == ["checkpoint.npz", "states.csv"]

    rows = queue.run_queue(tiny, runs, out, threads=1, checkpoint_every_s=0.0,
                           log=lines.append)
    assert [r.get("exit") for r in rows] == [0, 0]
    sa = json.loads((out / "a" / "summary.json").read_text())
    sb = json.loads((out / "b" / "summary.json").read_text())
    assert sa["resumed"] is True and sb["resumed"] is False
    assert sa["states_saved"] is False
    cfg = json.loads((out / "a" / "config.json").read_text())
    assert cfg["config"]["revolutions"] == 0.06 and "--resume" in cfg["command"]
    assert "--no-states" in cfg["command"] and cfg["run_dir"] == str(out / "a")
    for name in ("a", "b"):  # everything in the committed folder, no states
        have = {p.name for p in (out / name).iterdir()}
        assert {"checkpoint.npz", "states.csv", "summary.json", "profiles.csv",
                "config.json", "progress.json"} <= have and "dem.nc" not in have
    assert json.loads((out / "a" / "progress.json").read_text()) == {"state": "done"}
    assert (runs / "a.log").exists() and not (runs / "a").exists()

    def no_run(*a, **k):
        raise AssertionError("a finished run was started again")

    monkeypatch.setattr(queue.subprocess, "Popen", no_run)
    rows = queue.run_queue(tiny, runs, out, threads=1, log=lines.append)
    assert [r["state"] for r in rows] == ["done", "done"]


def test_a_run_started_by_older_code_goes_on_beside_its_states_then_moves(queue, tmp_path):
    """A run checkpointed in RUNS/ by code without the run's own analysis (dem.nc beside a
    checkpoint without the sums): it goes on there, its sums taken from dem.nc, and its
    checkpoint (now with the sums) is copied to OUT/, where the next session takes it up."""
    runs, out = tmp_path / "runs", tmp_path / "out"
    spec = queue.RunSpec("c", 0.0, 10.0, drum_radius_grains=8, revolutions=0.06,
                         save_fps=60.0, fill_method="rain")
    calls = {"n": 0}

    def stop(phase, info):
        if phase == "rotating":
            calls["n"] += 1
            if calls["n"] == 3:
                raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):  # as the older code ran it: states, no sums
        run_drum(queue.config_of(spec), runs / "c", progress=stop, checkpoint_every_s=0.0,
                 threads=1)
    assert queue.run_dir(spec, runs, out) == runs / "c"
    assert queue.status(spec, runs, out)["state"] == "turning"
    rows = queue.run_queue([spec], runs, out, threads=1, checkpoint_every_s=0.0,
                           log=lambda *_: None)
    assert rows[0]["exit"] == 0
    s = json.loads((out / "c" / "summary.json").read_text())
    assert s["resumed"] is True and s["analysis_from"].startswith("the run")
    assert (out / "c" / "checkpoint.npz").exists() and (out / "c" / "states.csv").exists()
    assert queue.run_dir(spec, runs, out) == out / "c"


def test_progress_is_noted_while_a_run_runs(queue, tmp_path):
    polls = []
    rc = queue._run([sys.executable, "-c", "import time; time.sleep(1.0)"], tmp_path / "x.log",
                    lambda: polls.append(1), poll_s=0.2)
    assert rc == 0 and len(polls) >= 2

    def broken():
        raise OSError("disk full")

    assert queue._run([sys.executable, "-c", "import time; time.sleep(0.5)"],
                      tmp_path / "y.log", broken, poll_s=0.2) == 0
