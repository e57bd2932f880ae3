"""`drumpiv batch` exit codes (0 all fitted, 3 some failed or excluded, 1 none) and the cache key's
library versions. The "videos" are the JSON stand-ins of tests/_batch_fake.py."""

from __future__ import annotations

from pathlib import Path

import _batch_fake as F
import pandas as pd
import pytest

from drumpiv.campaign import batch as B
from drumpiv.cli import main

CONFIG = f"grain_diameter_m = {F.D_M}\ndrum_diameter_m = {2 * F.R_M}\nk = 1.0\n"


@pytest.fixture
def fake_cli(tmp_path, monkeypatch):
    """The CLI's batch measures with the stand-in (in this process: --jobs 1)."""
    monkeypatch.setattr(B, "measure_run", F.fake_measure)
    cfg = tmp_path / "batch.toml"
    cfg.write_text(CONFIG)

    def run(man, out):
        return main(["batch", str(man), "--out", str(out), "--config", str(cfg), "--jobs", "1",
                     "--no-figures"])

    return run


def test_exit_0_when_every_run_is_fitted(tmp_path, fake_cli):
    man = F.write_campaign(tmp_path)
    assert fake_cli(man, tmp_path / "out") == 0
    assert pd.read_csv(tmp_path / "out" / "failed.csv").empty


def test_exit_3_when_one_run_failed_and_failed_csv_says_which(tmp_path, fake_cli, capsys):
    (tmp_path / "videos").mkdir()
    (tmp_path / "videos" / "cut.json").write_text('{"theta_deg": 2')  # a truncated "video"
    man = F.write_campaign(tmp_path, extra_rows=[
        {"video": "videos/cut.json", "eta": 0.0, "omega_rpm": 2.0, "repeat": 4}])
    assert fake_cli(man, tmp_path / "out") == 3
    failed = pd.read_csv(tmp_path / "out" / "failed.csv")
    assert len(failed) == 1 and failed["video"][0].endswith("cut.json")
    assert "truncated" in failed["message"][0]
    err = capsys.readouterr().err
    assert "1 run(s) failed" in err and "failed.csv" in err
    # the other conditions are all in the results table
    assert len(pd.read_csv(tmp_path / "out" / "results.csv")) == 4


def test_exit_3_when_a_run_is_excluded(tmp_path, fake_cli):
    (tmp_path / "videos").mkdir()
    F.write_fake_video(tmp_path / "videos" / "slump.json", regime="slumping", reason="saw-tooth",
                       seed=77, **F.truth_of(0.6, 2.0))
    man = F.write_campaign(tmp_path, extra_rows=[
        {"video": "videos/slump.json", "eta": 0.6, "omega_rpm": 2.0, "repeat": 4}])
    assert fake_cli(man, tmp_path / "out") == 3
    assert len(pd.read_csv(tmp_path / "out" / "excluded.csv")) == 1


def test_exit_1_when_nothing_could_be_fitted(tmp_path, fake_cli, capsys):
    vids = tmp_path / "videos"
    vids.mkdir()
    rows = []
    for rep in (1, 2):
        F.write_fake_video(vids / f"bad{rep}.json", fail="no drum found")
        rows.append({"video": f"videos/bad{rep}.json", "eta": 0.0, "omega_rpm": 2.0,
                     "repeat": rep})
    man = tmp_path / "m.csv"
    pd.DataFrame(rows).to_csv(man, index=False)
    assert fake_cli(man, tmp_path / "out") == 1
    assert "no condition could be fitted" in capsys.readouterr().err
    assert len(pd.read_csv(tmp_path / "out" / "failed.csv")) == 2


def test_library_versions_name_every_measuring_library():
    v = B.library_versions()
    assert set(v) == {"drumpiv", "numpy", "scipy", "cv2", "openpiv", "skimage"}
    import cv2
    import numpy

    assert v["numpy"] == numpy.__version__ and v["cv2"].startswith(cv2.__version__)


def test_a_changed_library_version_invalidates_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv(F.CALLS_DIR_ENV, str(tmp_path / "calls"))
    man = F.write_campaign(tmp_path)
    out = tmp_path / "out"
    cfg = {"grain_diameter_m": F.D_M, "drum_diameter_m": 2 * F.R_M, "k": 1.0}
    r1, _ = B.run_batch(man, out, config=cfg, measure=F.fake_measure, figures=False)
    r2, _ = B.run_batch(man, out, config=cfg, measure=F.fake_measure, figures=False)
    assert r1.timings["n_measured"] == 12 and r2.timings["n_cached"] == 12
    for lib in ("numpy", "scipy", "cv2", "openpiv", "skimage", "drumpiv"):
        bumped = {**B.library_versions(), lib: "999.0"}
        monkeypatch.setattr(B, "library_versions", lambda bumped=bumped: bumped)
        r3, _ = B.run_batch(man, out, config=cfg, measure=F.fake_measure, figures=False)
        assert r3.timings["n_measured"] == 12 and r3.timings["n_cached"] == 0, lib
        monkeypatch.undo()
        monkeypatch.setenv(F.CALLS_DIR_ENV, str(tmp_path / "calls"))
    assert len(list((tmp_path / "calls").iterdir())) == 12 * 7


def test_json_prints_the_campaign_as_one_object_even_on_exit_3(tmp_path, monkeypatch, capsys):
    """issue #22: `batch --json`: one JSON object on stdout (k, results, failed with the
    reason), nothing else there, the exit code unchanged."""
    import json

    monkeypatch.setattr(B, "measure_run", F.fake_measure)
    cfg = tmp_path / "batch.toml"
    cfg.write_text(CONFIG)
    (tmp_path / "videos").mkdir()
    (tmp_path / "videos" / "cut.json").write_text('{"theta_deg": 2')
    man = F.write_campaign(tmp_path, extra_rows=[
        {"video": "videos/cut.json", "eta": 0.0, "omega_rpm": 2.0, "repeat": 4}])
    code = main(["batch", str(man), "--out", str(tmp_path / "out"), "--config", str(cfg),
                 "--jobs", "1", "--no-figures", "--json"])
    assert code == 3
    stdout = capsys.readouterr().out
    assert stdout.count("\n") == 1, stdout
    got = json.loads(stdout)
    assert got["exit_code"] == 3 and got["k"] == 1.0
    assert len(got["results"]) == len(pd.read_csv(tmp_path / "out" / "results.csv"))
    assert [Path(f["video"]).name for f in got["failed"]] == ["cut.json"]
