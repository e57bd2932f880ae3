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
                          save_fps=60.0, fill_method="rain", extra=("--no-analysis",)),
            queue.RunSpec("b", 0.5, 10.0, drum_radius_grains=8, revolutions=0.03,
                          save_fps=60.0, fill_method="layers", extra=("--no-analysis",))]
    lines = []
    rows = queue.run_queue(tiny, runs, out, threads=1, dry_run=True, log=lines.append)
    assert [r["state"] for r in rows] == ["new", "new"] and not runs.exists()
    assert sum("would run" in ln for ln in lines) == 2

    # run "a" cut half way through its rotation, as a stopped machine leaves it
    calls = {"n": 0}

    def stop(phase, info):
        if phase == "rotating":
            calls["n"] += 1
            if calls["n"] == 2:
                raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_drum(queue.config_of(tiny[0]), runs / "a", progress=stop, checkpoint_every_s=0.0,
                 threads=1)
    assert queue.status(tiny[0], runs, out)["state"] == "turning"

    rows = queue.run_queue(tiny, runs, out, threads=1, checkpoint_every_s=0.0,
                           log=lines.append)
    assert [r.get("exit") for r in rows] == [0, 0]
    sa = json.loads((out / "a" / "summary.json").read_text())
    sb = json.loads((out / "b" / "summary.json").read_text())
    assert sa["resumed"] is True and sb["resumed"] is False
    cfg = json.loads((out / "a" / "config.json").read_text())
    assert cfg["config"]["revolutions"] == 0.06 and "--resume" in cfg["command"]
    assert not (out / "a" / "checkpoint.npz").exists()  # the large files stay in runs/

    def no_run(*a, **k):
        raise AssertionError("a finished run was started again")

    monkeypatch.setattr(queue.subprocess, "call", no_run)
    rows = queue.run_queue(tiny, runs, out, threads=1, log=lines.append)
    assert [r["state"] for r in rows] == ["done", "done"]
