"""A campaign never lies about failures and never loses work: kills, concurrent runs, folders
that are read-only or vanish, and fuzzed inputs (hypothesis). Each test checks that nothing
finished is lost and that the message says why.

The measurements are the JSON stand-ins of tests/_batch_fake.py (no video decoding), so every
test here runs in seconds.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import _batch_fake as F
import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drumpiv.campaign import batch as B
from drumpiv.cli import main
from drumpiv.io import OutputBusy, output_lock
from drumpiv.pipeline import outputs as pipeline
from drumpiv.pipeline import run as pipeline_run

REPO = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent
CONFIG = {"grain_diameter_m": F.D_M, "drum_diameter_m": 2 * F.R_M, "k": 1.0}


def _env(**extra):
    return {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{TESTS}", **extra}


def _one_error_line(err: str) -> str:
    """The message a user sees: starts with 'error:', no traceback, no internal error."""
    assert "Traceback" not in err and "internal error" not in err, err
    text = " ".join(err.split())  # the console wraps long paths: compare the words
    assert text.startswith("error:"), err
    return text


# -- a batch killed with SIGKILL ----------------------------------------------------------------

BATCH_SCRIPT = textwrap.dedent("""
    import sys
    import _batch_fake as F
    from drumpiv.campaign import batch as B
    B.measure_run = F.fake_measure
    from drumpiv.cli import main
    sys.exit(main(sys.argv[1:]))
""")


def _cache_entries(out: Path) -> list[Path]:
    runs = out / "cache" / "runs"
    return [p for p in runs.iterdir() if not p.name.startswith(".")] if runs.exists() else []


def test_batch_killed_with_sigkill_resumes_only_the_unfinished_runs(tmp_path):
    man = F.write_campaign(tmp_path)
    cfg = tmp_path / "batch.toml"
    cfg.write_text("".join(f"{k} = {json.dumps(v)}\n" for k, v in CONFIG.items()))
    out = tmp_path / "out"
    calls = tmp_path / "calls"
    proc = subprocess.Popen(
        [sys.executable, "-c", BATCH_SCRIPT, "batch", str(man), "--out", str(out), "--config",
         str(cfg), "--jobs", "1", "--no-figures", "-q"],
        env=_env(**{F.CALLS_DIR_ENV: str(calls), F.SLEEP_ENV: "0.25"}), cwd=tmp_path,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while len(_cache_entries(out)) < 4 and time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read().decode()
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)  # mid-run: no chance to clean up
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    finished = len(_cache_entries(out))
    assert 4 <= finished < 12
    assert not (out / "results.csv").exists()  # nothing looks like a finished campaign
    for entry in _cache_entries(out):  # every entry there is whole
        assert (entry / "result.pkl").is_file() and (entry / "entry.json").is_file()

    n_before = len(list(calls.iterdir()))
    os.environ[F.CALLS_DIR_ENV] = str(calls)
    try:
        resumed, _ = B.run_batch(man, out, config=CONFIG, measure=F.fake_measure, figures=False)
    finally:
        del os.environ[F.CALLS_DIR_ENV]
    assert resumed.timings["n_cached"] == finished
    assert resumed.timings["n_measured"] == 12 - finished
    assert len(list(calls.iterdir())) - n_before == 12 - finished  # only the unfinished ones
    assert not list((out / "cache" / "runs").glob(".*.part"))  # a half-written entry is gone
    clean, _ = B.run_batch(man, tmp_path / "clean", config=CONFIG, measure=F.fake_measure,
                           figures=False)
    pd.testing.assert_frame_equal(resumed.results, clean.results)
    assert resumed.failed.empty


# -- two analyze runs into one folder --------------------------------------------------------------

HOLD_SCRIPT = textwrap.dedent("""
    import sys, time
    from drumpiv.io import output_lock
    with output_lock(sys.argv[1]):
        print("locked", flush=True)
        time.sleep(float(sys.argv[2]))
""")


def _finished_folder_is_whole(out: Path) -> dict:
    run = json.loads((out / "run.json").read_text())
    for name in run["outputs"]:
        assert (out / name).is_file(), name
    return run


def test_a_second_analyze_into_a_busy_folder_refuses_and_the_first_stays_whole(
        tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    pipeline.write_outputs(F.fake_analyze_result(tmp_path / "a", k=1.0), out, figures=False)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    holder = subprocess.Popen([sys.executable, "-c", HOLD_SCRIPT, str(out), "30"], env=_env(),
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        called = []
        monkeypatch.setattr(pipeline_run, "analyze", lambda *a, **k: called.append(1))
        code = main(["analyze", str(tmp_path / "v.mp4"), "--out", str(out), "--drum-diameter",
                     "0.2", "--grain-diameter", "0.004", "--omega-rpm", "2"])
        assert code == 1 and not called  # refused before any work
        err = _one_error_line(capsys.readouterr().err)
        assert "being written by another drumpiv run" in err and f"pid {holder.pid}" in err
        assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # untouched
    finally:
        holder.kill()
        holder.wait()
    # the holder was killed: its lock went with it, the folder is free again
    with output_lock(out):
        pass


WRITE_SCRIPT = textwrap.dedent("""
    import sys
    from pathlib import Path
    import _batch_fake as F
    from drumpiv.pipeline import outputs as pipeline
    from drumpiv.io import OutputBusy
    res = F.fake_analyze_result(Path(sys.argv[2]), k=float(sys.argv[3]))
    print("ready", flush=True)
    sys.stdin.readline()  # both start writing at once
    try:
        pipeline.write_outputs(res, sys.argv[1], figures=True)
    except OutputBusy as exc:
        print(exc, file=sys.stderr)
        sys.exit(1)
""")


def test_two_concurrent_writers_never_mix_their_files(tmp_path):
    out = tmp_path / "out"
    procs = [subprocess.Popen([sys.executable, "-c", WRITE_SCRIPT, str(out), str(tmp_path / s),
                               str(k)], env=_env(), stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for s, k in (("a", 1.0), ("b", 2.0))]
    for p in procs:
        assert p.stdout.readline().strip() == "ready"
    for p in procs:
        p.stdin.write("go\n")
        p.stdin.flush()
    codes = [p.wait(timeout=120) for p in procs]
    errs = [p.stderr.read() for p in procs]
    assert 0 in codes and set(codes) <= {0, 1}, errs
    for code, err in zip(codes, errs, strict=True):
        if code == 1:
            assert "being written by another drumpiv run" in err
    run = _finished_folder_is_whole(out)
    k = run["settings"]["k"]  # every file is from the run that wrote run.json
    assert json.loads((out / "fit.json").read_text())["k"] == k
    import xarray as xr

    with xr.open_dataset(out / "analysis.nc", engine="h5netcdf") as ds:
        assert float(ds["k"]) == k and ds.attrs["setting_k"] == k
    assert not list(out.glob(".*.part")) and not list(out.rglob("*.part*"))


def test_a_later_run_removes_the_files_an_earlier_run_left(tmp_path):
    out = tmp_path / "out"
    pipeline.write_outputs(F.fake_analyze_result(tmp_path / "a"), out, figures=True)
    assert (out / "figures" / "profile.png").is_file()
    pipeline.write_outputs(F.fake_analyze_result(tmp_path / "b", k=2.0), out, figures=False)
    run = _finished_folder_is_whole(out)
    assert not (out / "figures" / "profile.png").exists()  # not a mix of two runs
    assert "figures/profile.png" not in run["outputs"]


# -- read-only and vanished output folders ---------------------------------------------------------

FIT_ARGS = ["--theta-deg", "31", "--height-m", "0.1", "--drum-radius-m", "0.14",
            "--grain-diameter", "0.003", "--omega-rpm", "4"]


def _profile_csv(path):
    from drumpiv.model.equations import velocity_profile

    z = np.linspace(0.002, 0.098, 40)
    v = velocity_profile(z, theta_rad=np.radians(31), H_m=0.1, R_m=0.14, d_m=0.003,
                         omega_rad_s=4 * 2 * np.pi / 60, k=1.0, xi=2.0, z_s_m=0.06,
                         lambda_m=0.018)
    pd.DataFrame({"z_m": z, "vx_m_s": v + 1e-3 * np.sin(50 * z)}).to_csv(path, index=False)
    return path


def test_a_read_only_output_folder_is_a_clear_error(tmp_path, monkeypatch, capsys):
    """As root the permission bits do not stop a write, so the refusal is the one the system
    gives a normal user on a read-only folder (EACCES from creating the temporary file)."""
    import tempfile

    csv = _profile_csv(tmp_path / "p.csv")
    out = tmp_path / "ro"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    real = tempfile.mkstemp

    def refuse(*args, dir=None, **kw):
        if dir is not None and Path(dir).resolve().is_relative_to(out.resolve()):
            raise PermissionError(errno.EACCES, "Permission denied", str(dir))
        return real(*args, dir=dir, **kw)

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    assert main(["fit", str(csv), *FIT_ARGS, "--out", str(out)]) == 1
    err = _one_error_line(capsys.readouterr().err)
    assert str(out) in err and "Permission denied" in err and "no permission" in err
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]  # nothing half-written


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0,
                    reason="root writes into read-only folders")
def test_a_really_read_only_folder(tmp_path, capsys):
    csv = _profile_csv(tmp_path / "p.csv")
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o555)
    try:
        assert main(["fit", str(csv), *FIT_ARGS, "--out", str(out)]) == 1
        assert "Permission denied" in _one_error_line(capsys.readouterr().err)
        assert list(out.iterdir()) == []
    finally:
        out.chmod(0o755)


def test_an_output_folder_removed_during_the_analysis_is_written_whole(tmp_path, monkeypatch):
    import shutil

    out = tmp_path / "out"
    pipeline.write_outputs(F.fake_analyze_result(tmp_path / "a"), out, figures=False)
    fake = F.fake_analyze_result(tmp_path / "b", k=2.0)

    def analyze_then_folder_removed(*args, **kw):
        shutil.rmtree(out)  # e.g. a clean-up script while the video was measured
        return fake

    monkeypatch.setattr(pipeline_run, "analyze", analyze_then_folder_removed)
    assert main(["analyze", "v.mp4", "--out", str(out), "--drum-diameter", "0.2",
                 "--grain-diameter", "0.004", "--omega-rpm", "2", "--no-figures", "-q"]) == 0
    assert _finished_folder_is_whole(out)["settings"]["k"] == 2.0


def test_an_output_folder_vanishing_while_written_is_not_marked_finished(
        tmp_path, monkeypatch, capsys):
    import shutil

    out = tmp_path / "out"
    fake = F.fake_analyze_result(tmp_path / "a")
    monkeypatch.setattr(pipeline_run, "analyze", lambda *a, **k: fake)
    real = pipeline.to_xarray

    def to_xarray_while_the_folder_goes(res):
        shutil.rmtree(out)  # after profile.csv and surface.csv were written
        return real(res)

    monkeypatch.setattr(pipeline, "to_xarray", to_xarray_while_the_folder_goes)
    assert main(["analyze", "v.mp4", "--out", str(out), "--drum-diameter", "0.2",
                 "--grain-diameter", "0.004", "--omega-rpm", "2", "--no-figures"]) == 1
    err = _one_error_line(capsys.readouterr().err)
    assert "profile.csv" in err and "disappeared" in err
    assert not (out / "run.json").exists() and not (out / "fit.json").exists()


# -- fuzzed inputs: exit 1 or 2, one message, never a traceback -----------------------------------

FUZZ = settings(max_examples=30, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
_cells = st.one_of(st.text(max_size=12), st.floats(allow_nan=True, allow_infinity=True),
                   st.integers(-10**20, 10**20), st.just(""), st.just("[/bold]"),
                   st.just("nan"), st.just("1e400"), st.just('"'))
_toml_values = st.one_of(
    st.integers(-10**30, 10**30).map(str), st.floats(allow_nan=True).map(
        lambda x: "nan" if x != x else ("inf" if x == float("inf") else
                                        "-inf" if x == float("-inf") else repr(x))),
    st.text(max_size=10).map(json.dumps), st.just("[]"), st.just("[1, 2, 3]"),
    st.just('["a", 2]'), st.just("{ a = 1 }"), st.just("true"), st.just("1979-05-27"),
    st.just("[1e308, -1e308]"), st.just("[0, 0]"))
CALIBRATION = {"format": '"drumpiv-calibration-1"', "center_px": "[100.0, 100.0]",
               "radius_px": "80.0", "m_per_px": "0.00125", "drum_diameter_m": "0.2",
               "image_size": "[200, 200]", "fps": "30.0", "roll_deg": "0.0",
               "rotation": '"ccw"'}


@pytest.fixture(scope="module")
def small_video(tmp_path_factory):
    from drumpiv.synthetic.synth import SynthParams, write_synth_video

    path = tmp_path_factory.mktemp("fuzzvid") / "v.avi"
    write_synth_video(path, SynthParams(width_px=200, height_px=200, fps=30, duration_s=0.2,
                                        d_m=0.004, seed=1))
    return path


@FUZZ
@given(data=st.data())
def test_fuzzed_calibration_toml(tmp_path, small_video, capsys, data):
    keys = dict(CALIBRATION)
    for key in data.draw(st.lists(st.sampled_from(sorted(keys)), max_size=3, unique=True)):
        if data.draw(st.booleans()):
            keys[key] = data.draw(_toml_values)
        else:
            del keys[key]
    text = "".join(f"{k} = {v}\n" for k, v in keys.items())
    if data.draw(st.booleans()):
        text = data.draw(st.text(max_size=60)) + "\n" + text
    cal = tmp_path / "cal.toml"
    cal.write_text(text)
    code = main(["analyze", str(small_video), "--out", str(tmp_path / "o"), "--calibration",
                 str(cal), "--grain-diameter", "0.004", "--omega-rpm", "4", "--jobs", "1",
                 "--no-figures", "-q"])
    err = capsys.readouterr().err
    if code == 0:  # a calibration that happens to be usable: then a whole result
        _finished_folder_is_whole(tmp_path / "o")
    else:
        assert code in (1, 2)
        _one_error_line(err)
        assert not (tmp_path / "o" / "run.json").exists()


@FUZZ
@given(rows=st.lists(st.fixed_dictionaries(
    {"video": _cells, "eta": _cells, "omega_rpm": _cells, "repeat": _cells}), max_size=5),
    drop=st.sets(st.sampled_from(["video", "eta", "omega_rpm", "repeat"]), max_size=2),
    raw=st.one_of(st.none(), st.binary(max_size=80)))
def test_fuzzed_manifest_csv(tmp_path, capsys, rows, drop, raw):
    man = tmp_path / "m.csv"
    if raw is not None:
        man.write_bytes(raw)
    else:
        pd.DataFrame(rows, columns=[c for c in ("video", "eta", "omega_rpm", "repeat")
                                    if c not in drop]).to_csv(man, index=False)
    code = main(["batch", str(man), "--out", str(tmp_path / "o"), "--jobs", "1",
                 "--no-figures", "-q"])
    assert code in (1, 2)  # no video of these exists: never a success
    _one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "o" / "results.csv").exists()


@FUZZ
@given(z=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), max_size=30),
       v=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), max_size=30),
       extra=st.sampled_from(["", "vx_sem_m_s", "n", "text"]))
def test_fuzzed_profile_csv(tmp_path, capsys, z, v, extra):
    n = min(len(z), len(v))
    df = pd.DataFrame({"z_m": z[:n], "vx_m_s": v[:n]})
    if extra == "vx_sem_m_s":
        df[extra] = np.abs(np.asarray(v[:n], dtype=float)) * 0.1
    elif extra == "n":
        df[extra] = np.arange(n) % 3
    elif extra == "text" and n:
        df["vx_m_s"] = df["vx_m_s"].astype(object)
        df.loc[0, "vx_m_s"] = "fast"
    csv = tmp_path / "p.csv"
    df.to_csv(csv, index=False)
    out = tmp_path / "o"
    code = main(["fit", str(csv), *FIT_ARGS, "--out", str(out), "-q"])
    err = capsys.readouterr().err
    if code == 0:
        assert (out / "fit.json").is_file() and (out / "profile_fit.png").is_file()
    else:
        assert code in (1, 2)
        _one_error_line(err)
        assert not (out / "fit.json").exists()


def test_output_lock_is_reentrant_in_one_process_and_exclusive_across(tmp_path):
    out = tmp_path / "o"
    with output_lock(out), output_lock(out):  # the CLI and write_outputs both take it
        r = subprocess.run([sys.executable, "-c", HOLD_SCRIPT, str(out), "0"], env=_env(),
                           capture_output=True, text=True, timeout=60)
        assert r.returncode != 0 and "being written by another drumpiv run" in r.stderr
    assert not out.exists()  # the lock lives beside the folder, not in it
    assert issubclass(OutputBusy, Exception)
