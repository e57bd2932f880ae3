"""From a DEM run to a measured profile with the defaults (issue 14).

``drumpiv simulate`` -> ``drumpiv render`` -> the ``drumpiv analyze`` command that render prints,
nothing copied by hand: the full default chain (a 656-disk drum, one revolution at 15 rpm), and
the same contract on a short, small run, faster and more detailed: the film starts
where the DEM analysis starts its averages, the calibration TOML beside the video is exact and
loadable, the printed command parses and names existing files, and ``truth.json`` describes the
filmed states only.
"""

from __future__ import annotations

import json
import math
import shlex
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import xarray as xr
from _accuracy import DEM_PROFILE_RMS_TOL, failures, score
from _demfake import write_run

from drumpiv.camera.calibration import read_calibration
from drumpiv.cli import main
from drumpiv.dem.render import film_start, open_run


def _printed_command(out: str) -> str:
    lines = [ln.strip() for ln in out.splitlines() if ln.strip().startswith("drumpiv analyze")]
    assert len(lines) == 1, f"expected one printed analyze command in:\n{out}"
    return lines[0]


def _parse_analyze(command: str) -> dict:
    """The options of the command as ``drumpiv analyze`` parses them (without running it): an
    option that analyze does not have, or a bad value, fails here as it would for the user."""
    import typer

    from drumpiv.cli._app import app

    argv = shlex.split(command)
    assert argv[:2] == ["drumpiv", "analyze"]
    group = typer.main.get_command(app)
    return group.commands["analyze"].make_context("analyze", argv[2:]).params


# --------------------------------------------------------------------------------------------
# the default start of the film


def test_film_starts_where_the_summary_says_the_analysis_averages(tmp_path):
    run, ds = write_run(tmp_path / "run", n_states=90)
    t = ds["time_s"].values
    (tmp_path / "run" / "summary.json").write_text(json.dumps(
        {"t_start_s": float(t[20]), "averaging": "from one revolution on"}))
    with open_run(run.parent) as states:
        f = film_start(states, run.parent)
        assert f.t_start_s == t[20] and f.analysis_t_start_s == t[20]
        assert "steady part the DEM analysis averages" in f.rule
        assert film_start(states, run.parent, start_s=t[5]).t_start_s == t[5]  # asked: as is
        assert film_start(states, run.parent, start_s=-1.0).t_start_s == t[0]  # everything


def test_film_without_summary_applies_the_analysis_rule_to_the_states(tmp_path):
    # omega = 0.5 rad/s: 90 states at 60 fps never make a revolution, so the analysis' rule
    # is the second half of the rotating states
    from drumpiv.dem.analysis import averaging_mask, state_revolutions

    run, ds = write_run(tmp_path / "run", n_states=90)
    with pytest.warns(UserWarning):
        mask, _ = averaging_mask(state_revolutions(ds), ds["time_s"].values)
    with open_run(run.parent) as states:
        f = film_start(states, run.parent)
    assert f.t_start_s == pytest.approx(ds["time_s"].values[mask].min(), abs=1e-12)


def test_a_run_of_one_revolution_is_averaged_and_filmed_over_its_second_half(tmp_path):
    # exactly one revolution (the default `drumpiv simulate`): "from one revolution on" would
    # average the last state alone; the analysis takes the second half of the rotation, and
    # the film, without a summary, follows the same rule
    from drumpiv.dem.analysis import averaging_mask, state_revolutions

    run, ds = write_run(tmp_path / "run", n_states=121)
    rev = state_revolutions(ds)
    t = ds["time_s"].values
    rev = rev * (1.0 / rev[-1])  # the last state at exactly one revolution
    with pytest.warns(UserWarning, match="too short"):
        mask, rule = averaging_mask(rev, t)
    turning = t[rev > 0]
    assert t[mask].min() == pytest.approx(turning[turning >= 0.5 * (turning[0] + t[-1])][0])
    assert mask.sum() > 50 and "second half" in rule


# --------------------------------------------------------------------------------------------
# the contract on a short simulation (fast)


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """A small drum (16 r, ~100 disks), 1.5 revolutions at 30 rpm: the analysis averages its
    last half revolution (61 states); ~10 s."""
    root = tmp_path_factory.mktemp("short")
    code = main(["simulate", "--eta", "0", "--omega-rpm", "30", "--drum-radius-grains", "16",
                 "--revolutions", "1.5", "--out", str(root / "run")])
    assert code == 0
    return root


def test_render_by_default_films_what_the_dem_analysis_averages(short_run, monkeypatch, capsys):
    monkeypatch.chdir(short_run)  # relative paths, as a user types them
    capsys.readouterr()
    assert main(["render", "run", "--out", "film/film.mp4", "--width", "320",
                 "--height", "320"]) == 0
    out = capsys.readouterr().out
    summary = json.loads(Path("run/summary.json").read_text())
    truth = json.loads(Path("film/truth.json").read_text())
    with xr.open_dataset("run/dem.nc", engine="h5netcdf") as ds:
        t = ds["time_s"].values
    filmed = t[t >= summary["t_start_s"]]
    assert summary["n_states_averaged"] == len(filmed) >= 60  # a steady window, filmed whole
    # said so
    assert f"filming t = {summary['t_start_s']:.4g} s to {t[-1]:.4g} s" in out
    assert "the steady part the DEM analysis averages" in out
    assert "--start-s 0 films the spin-up too" in out
    # the truth is that of the filmed states, which are the analysis' own: same theta
    assert truth["t_start_s"] == summary["t_start_s"] and truth["t_end_s"] == t[-1]
    assert truth["n_frames"] == len(filmed) and truth["frame_source"] == "saved states"
    assert np.allclose(truth["frames_time_s"], filmed, rtol=0, atol=1e-9)
    assert truth["theta_deg"] == pytest.approx(summary["theta_deg"], abs=1e-9)
    assert truth["theta_std_deg"] == pytest.approx(summary["theta_std_deg"], abs=1e-9)
    assert truth["dem_analysis_t_start_s"] == summary["t_start_s"]

    # the calibration beside the video: exact and loadable
    assert truth["calibration"] == "film/film.toml"
    cal = read_calibration(truth["calibration"])
    assert cal.center_px == tuple(truth["center_px"]) and cal.radius_px == truth["radius_px"]
    assert cal.m_per_px == truth["m_per_px"]
    assert cal.drum_diameter_m == pytest.approx(2 * summary["R_m"], rel=1e-12)
    assert cal.fps == truth["fps"] == 60.0 and cal.image_size == (320, 320)
    assert cal.rotation == summary["rotation"] == "cw"
    # and the rim found on the film where the renderer drew it (at 720x720 the glare-flank
    # rule with a 0.5 sharpness bar found none at all; at this size it did: a check, not the
    # regression test, which is bench/accuracy.py's DEM cases and the lab record's 4k)
    from drumpiv.camera.rim import find_rim
    from drumpiv.camera.video import mean_image, open_frames

    rim = find_rim(mean_image(open_frames("film/film.mp4"), n_frames=30))
    assert rim.radius_px == pytest.approx(truth["radius_px"], rel=0.003)
    assert np.hypot(*np.subtract(rim.center_px, truth["center_px"])) < 0.003 * truth["radius_px"]

    # the printed command: analyze parses it, its files exist, its numbers are the run's
    command = _printed_command(out)
    assert command == truth["analyze_command"]
    params = _parse_analyze(command)
    assert [str(v) for v in params["videos"]] == ["film/film.mp4"]
    assert Path(params["videos"][0]).is_file() and Path(params["calibration"]).is_file()
    assert str(params["calibration"]) == "film/film.toml"
    # d of analyze (Sigma = 6 d, bins d/2) is d = 2 r_mean, the d of the truth's Sigma and bins
    assert params["grain_diameter"] == summary["d_m"] == truth["d_m"] == 2 * summary["r_mean_m"]
    assert truth["slice_width_m"] == pytest.approx(6 * params["grain_diameter"])
    assert params["omega_rpm"] == pytest.approx(summary["omega_rpm"], rel=1e-10)
    assert params["drum_diameter"] is None and params["include_non_rolling"] is False
    assert not Path(params["out"]).exists()


def test_start_s_0_films_everything(short_run, monkeypatch, capsys):
    monkeypatch.chdir(short_run)
    capsys.readouterr()
    assert main(["render", "run", "--out", "all/all.mp4", "--width", "320", "--height", "320",
                 "--start-s", "0"]) == 0
    out = capsys.readouterr().out
    truth = json.loads(Path("all/truth.json").read_text())
    with xr.open_dataset("run/dem.nc", engine="h5netcdf") as ds:
        t = ds["time_s"].values
    assert truth["n_frames"] == len(t) and truth["t_start_s"] == t[0]
    assert np.allclose(truth["frames_time_s"], t, rtol=0, atol=1e-9)
    assert "spin-up included" in out and "films the spin-up too" not in out
    # the whole film starts with the bed at rest: theta climbs from the fill's flat bed
    assert truth["frames_theta_deg"][0] < truth["theta_deg"] - 5
    assert read_calibration("all/all.toml").source == "all.mp4"


# --------------------------------------------------------------------------------------------
# the full default chain (~45 s: under the ~60 s at which it would go to the slow suite)


def test_default_chain_simulate_render_and_the_printed_analyze(tmp_path, monkeypatch, capsys):
    """The issue's three commands with the defaults; the third is the one render prints.

    Measured on the shared 2-core machine (15 Dec 2026): the chain 40 s (simulate 29 s,
    render 3.5 s, analyze 8 s; 44 s for the test); profile RMS 2.18 % of max|v| (bar 8 %),
    theta off by +0.026 deg (bar 0.3 deg), regime rolling.
    """
    monkeypatch.chdir(tmp_path)
    t0 = time.perf_counter()
    assert main(["simulate", "--eta", "0", "--omega-rpm", "15", "--out", "run"]) == 0
    assert main(["render", "run", "--out", "run.mp4"]) == 0
    command = _printed_command(capsys.readouterr().out)
    argv = shlex.split(command)
    assert main(argv[1:]) == 0, f"{command} failed"  # rolling: no --include-non-rolling
    wall_s = time.perf_counter() - t0
    truth = json.loads(Path("truth.json").read_text())
    assert truth["analyze_command"] == command
    out = Path(_parse_analyze(command)["out"])
    fit = json.loads((out / "fit.json").read_text())
    prof = pd.read_csv(out / "profile.csv")
    s = score(fit, prof, truth)
    print(f"default chain: {wall_s:.0f} s; theta err {s['theta_err_deg']:+.3f} deg, profile "
          f"RMS {100 * s['profile_rms_frac']:.2f} % of max|v|, regime {s['regime']}")
    assert fit["rotation"] == truth["rotation"] == "cw" and s["regime"] == "rolling"
    assert math.isclose(fit["R_m"], truth["R_m"], rel_tol=1e-9)  # the calibration was used
    bad = failures(s, profile_tol=DEM_PROFILE_RMS_TOL, model=False)
    assert not bad, "; ".join(bad) + f"  (scores {s})"
