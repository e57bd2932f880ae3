"""The run's own analysis (drumpiv.dem.online, issue 21 part 4): the numbers of the analysis
of dem.nc, made as the run goes and kept in the checkpoint, so that a run goes on from its
checkpoint alone (dem.nc absent: another machine) and ends with the same results."""

import json
import math
import shutil
import warnings

import numpy as np
import pandas as pd
import pytest

from drumpiv.campaign.simulate import simulate_to_folder
from drumpiv.dem.analysis import analyze_states
from drumpiv.dem.online import STATE_TABLE_FILE, OnlineAnalysis
from drumpiv.dem.solver import DemConfig, DemSystem, run_drum, signed_omega
from drumpiv.dem.states import read_checkpoint, read_states
from drumpiv.errors import InputError

# a drum of 12 r (58 disks) turned 1.2 revolutions, a state every 0.1 s: 72 states, 13 of
# them from one revolution on (the paper's window)
DISKS = DemConfig(eta=0.0, drum_radius_grains=12, revolutions=1.2, seed=2, save_every_s=0.1)
# crosses turned 1.05 revolutions: too short for "from one revolution on", the window falls
# back to the second half of the rotation
CROSSES_SHORT = DemConfig(eta=0.5, drum_radius_grains=12, revolutions=1.05, seed=1,
                          save_every_s=0.1)


def _same_summary(a: dict, b: dict, skip=()) -> None:
    assert set(a) == set(b)
    for k in a:
        if k in skip:
            continue
        x, y = a[k], b[k]
        if isinstance(x, float) and math.isnan(x):
            assert isinstance(y, float) and math.isnan(y), k
        else:
            assert x == y, (k, x, y)


def _same_analysis(a, b) -> None:
    """Identical, not close: the same sums in the same order give the same bits."""
    pd.testing.assert_frame_equal(a.profiles, b.profiles, check_exact=True)
    pd.testing.assert_frame_equal(a.theta_series, b.theta_series, check_exact=True)
    _same_summary(a.summary, b.summary)


def _stop_after(n):
    calls = {"n": 0}

    def progress(phase, info):
        if phase == "rotating":
            calls["n"] += 1
            if calls["n"] == n:
                raise KeyboardInterrupt

    return progress


@pytest.mark.parametrize("cfg, rule", [(DISKS, "from one revolution on"),
                                       (CROSSES_SHORT, "second half of the rotation")])
def test_the_runs_own_analysis_is_the_analysis_of_dem_nc(cfg, rule, tmp_path):
    info = run_drum(cfg, tmp_path / "run", online_analysis=True, threads=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the short run's fallback warns, both ways
        online = info.analysis.result()
        with read_states(info.states_path) as ds:
            ref = analyze_states(ds)
    assert ref.summary["averaging"].startswith(rule)
    _same_analysis(online, ref)
    # only the window's states entered the sums: one per-state row each
    assert len(info.analysis.per_state) == ref.summary["n_states_averaged"] \
        < ref.summary["n_states"]
    table = pd.read_csv(tmp_path / "run" / STATE_TABLE_FILE)
    assert len(table) == info.n_states
    assert table["averaged"].sum() == ref.summary["n_states_averaged"]
    np.testing.assert_allclose(table["theta_deg"], ref.theta_series["theta_deg"], rtol=1e-9)


def test_the_fallback_warns_at_the_end_as_the_analysis_of_dem_nc(tmp_path):
    info = run_drum(CROSSES_SHORT, tmp_path / "run", online_analysis=True, threads=1)
    with pytest.warns(UserWarning, match="too short to average from one revolution on"):
        info.analysis.result()


def test_a_run_without_states_gives_the_same_files(tmp_path):
    with_states, _ = simulate_to_folder(DISKS, tmp_path / "a", threads=1)
    without, _ = simulate_to_folder(DISKS, tmp_path / "b", threads=1, save_states=False)
    assert (tmp_path / "a" / "dem.nc").exists() and not (tmp_path / "b" / "dem.nc").exists()
    assert not (tmp_path / "b" / "dem.nc.checkpoint").exists()
    for name in ("profiles.csv", STATE_TABLE_FILE):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    assert with_states["states_saved"] and not without["states_saved"]
    wall = {"wall_s", "fill_wall_s", "rotation_wall_s", "particle_steps_per_s",
            "analysis_wall_s", "states_saved"}
    _same_summary(with_states, without, skip=wall)
    assert without["n_states"] == with_states["n_states"] == 72
    assert "analysis_error" not in without and without["analysis_from"].startswith("the run")
    # and the summary is the analysis of dem.nc's
    with read_states(tmp_path / "a" / "dem.nc") as ds:
        ref = analyze_states(ds)
    for k, v in ref.summary.items():
        if k not in ("n_grains", "n_states") and isinstance(v, float | int | str):
            assert without[k] == v or (v != v and without[k] != without[k]), k
    assert pd.read_csv(tmp_path / "b" / "profiles.csv").shape[0] == len(ref.profiles)
    with pytest.raises(InputError, match="keep nothing"):
        simulate_to_folder(DISKS, tmp_path / "c", save_states=False, analyze=False)


@pytest.mark.parametrize("stop_at", [30, 66])  # before the averaging window, in it (1 rev: 60)
def test_a_run_goes_on_from_its_checkpoint_alone_bit_for_bit(stop_at, tmp_path):
    """Stopped at a checkpoint, the run's folder is taken to "another machine" with its
    checkpoint only (no dem.nc, no states.csv): it ends with the uninterrupted run's
    results, bit for bit."""
    full, _ = simulate_to_folder(DISKS, tmp_path / "full", threads=1, save_states=False)
    cut = tmp_path / "cut"
    with pytest.raises(KeyboardInterrupt):
        run_drum(DISKS, cut, progress=_stop_after(stop_at), checkpoint_every_s=0.0,
                 threads=1, save_states=False, online_analysis=True)
    arrays, meta = read_checkpoint(cut / "checkpoint.npz")
    assert meta["block"] == stop_at - 1 and not meta["states_written"]
    assert meta["online_n_done"] == stop_at - 1
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    shutil.copy(cut / "checkpoint.npz", elsewhere / "checkpoint.npz")
    resumed, _ = simulate_to_folder(DISKS, elsewhere, threads=1, resume=True,
                                    save_states=False)
    assert resumed["resumed"] is True
    wall = {"wall_s", "fill_wall_s", "rotation_wall_s", "particle_steps_per_s",
            "analysis_wall_s", "resumed"}
    _same_summary(full, resumed, skip=wall)
    for name in ("profiles.csv", STATE_TABLE_FILE):
        assert (tmp_path / "full" / name).read_bytes() == (elsewhere / name).read_bytes()


def test_a_run_with_states_resumed_without_its_dem_nc(tmp_path):
    """A run saving its states, resumed where its dem.nc is not: it goes on from the
    checkpoint (its analysis unchanged), in a new dem.nc that says which states it lacks."""
    full = run_drum(DISKS, tmp_path / "full", online_analysis=True, threads=1)
    cut = tmp_path / "cut"
    with pytest.raises(KeyboardInterrupt):
        run_drum(DISKS, cut, progress=_stop_after(40), checkpoint_every_s=0.0, threads=1,
                 online_analysis=True)
    (cut / "dem.nc").unlink()
    (cut / "dem.nc.checkpoint").unlink()
    with pytest.warns(UserWarning, match="lost"):
        resumed = run_drum(DISKS, cut, resume=True, online_analysis=True)
    assert resumed.n_states == 72 - 39  # the new file's: from the checkpoint on
    with read_states(resumed.states_path) as ds:
        assert ds.attrs["states_lost_before_s"] == pytest.approx(3.9)
    _same_analysis(full.analysis.result(), resumed.analysis.result())


def test_a_checkpoint_without_sums_takes_them_from_dem_nc(tmp_path):
    """A run checkpointed by code without the online analysis (the sums not in its
    checkpoint) and resumed with it: the sums of the states before come from dem.nc."""
    full = run_drum(DISKS, tmp_path / "full", online_analysis=True, threads=1)
    cut = tmp_path / "cut"
    with pytest.raises(KeyboardInterrupt):
        run_drum(DISKS, cut, progress=_stop_after(65), checkpoint_every_s=0.0, threads=1)
    _, meta = read_checkpoint(cut / "checkpoint.npz")
    assert "online_settings" not in meta
    resumed = run_drum(DISKS, cut, resume=True, online_analysis=True)
    _same_analysis(full.analysis.result(), resumed.analysis.result())


def test_a_run_stopped_before_its_window_has_no_online_result(tmp_path):
    """The sums hold the planned window's states: where the rule, applied to the states
    made, gives another window (a run cut before one revolution), the analysis says so
    rather than giving profiles of the wrong states."""
    cut = tmp_path / "cut"
    with pytest.raises(KeyboardInterrupt):
        run_drum(DISKS, cut, progress=_stop_after(30), checkpoint_every_s=0.0, threads=1,
                 save_states=False, online_analysis=True)
    arrays, meta = read_checkpoint(cut / "checkpoint.npz")
    sysm = DemSystem.from_state_arrays(arrays)
    t = [(b + 1) * DISKS.save_every_s for b in range(72)]
    angle = [signed_omega(DISKS.omega_rad_s, DISKS.rotation) * x for x in t]
    online = OnlineAnalysis.from_checkpoint(arrays, meta, DISKS, sysm, t, angle)
    assert online.n_done == 29 and not online.per_state  # no state of the window yet
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(InputError, match="not the window planned"):
            online.result()
    assert json.loads(meta["online_settings"])["layer_r"] == 1.5



def test_the_sums_of_a_checkpoint_are_carried_on_even_when_not_asked_for(tmp_path):
    """Resumed without ``online_analysis`` (``--no-analysis``), a run whose checkpoint holds
    the sums keeps them: without its states they could not be made again."""
    full = run_drum(DISKS, tmp_path / "full", online_analysis=True, threads=1,
                    save_states=False)
    cut = tmp_path / "cut"
    with pytest.raises(KeyboardInterrupt):
        run_drum(DISKS, cut, progress=_stop_after(62), checkpoint_every_s=0.0, threads=1,
                 save_states=False, online_analysis=True)
    resumed = run_drum(DISKS, cut, resume=True, save_states=False)
    assert resumed.analysis is not None
    _, meta = read_checkpoint(cut / "checkpoint.npz")
    assert meta["online_n_done"] == 72
    _same_analysis(full.analysis.result(), resumed.analysis.result())
