"""The Python API (issue #25): ``drumpiv.analyze`` and ``drumpiv.fit`` give what the commands
give, raise InputError on bad input, warn with codes, and write nothing unless asked."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import warnings

import numpy as np
import pandas as pd
import pytest
import xarray as xr
from _videos import small_synth_params

import drumpiv
from drumpiv.cli import main
from drumpiv.synthetic.synth import write_synth_video

RPM = 2 * math.pi / 60
D_M = 0.012
OPTS = dict(drum_diameter=0.28, grain_diameter=D_M, omega_rpm=4, jobs=1)


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    folder = tmp_path_factory.mktemp("apisynth")
    path = folder / "run.mp4"
    truth = write_synth_video(path, small_synth_params(d_m=D_M, omega_rad_s=4 * RPM))
    return path, truth


@pytest.fixture(scope="module")
def both(video, tmp_path_factory):
    """The command and the function on the same video."""
    path, _ = video
    cli_out = tmp_path_factory.mktemp("cli") / "out"
    code = main(["analyze", str(path), "--out", str(cli_out), "--drum-diameter", "0.28",
                 "--grain-diameter", str(D_M), "--omega-rpm", "4", "--jobs", "1"])
    assert code == 0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        a = drumpiv.analyze(path, **OPTS)
    return a, cli_out, caught


def test_the_top_level_names_cost_nothing():
    code = ("import sys, drumpiv\nf = drumpiv.analyze, drumpiv.fit, drumpiv.InputError\n"
            "print(sorted(m for m in ('numba', 'scipy', 'xarray', 'matplotlib', 'openpiv') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True)
    assert out.stdout.strip() == "[]"


def test_analyze_gives_the_commands_numbers(both):
    a, cli_out, _ = both
    # the CSVs hold 9 significant digits (drumpiv.io.write_csv's %.9g): equal to that rounding
    prof = pd.read_csv(cli_out / "profile.csv")
    pd.testing.assert_frame_equal(a.profile.reset_index(drop=True), prof, check_dtype=False,
                                  rtol=1e-8)
    surf = pd.read_csv(cli_out / "surface.csv")
    pd.testing.assert_frame_equal(a.surface.reset_index(drop=True), surf, check_dtype=False,
                                  rtol=1e-8)
    fit = json.loads((cli_out / "fit.json").read_text())
    assert set(a.fit) == set(fit)
    for key, val in fit.items():
        if isinstance(val, float):
            assert a.fit[key] == pytest.approx(val, rel=1e-12, nan_ok=True), key
        else:
            assert a.fit[key] == val, key
    ds = a.to_xarray()
    ref = xr.open_dataset(cli_out / "analysis.nc")
    for name in ref.data_vars:
        np.testing.assert_allclose(np.asarray(ds[name].values, float),
                                   np.asarray(ref[name].values, float), rtol=1e-12,
                                   err_msg=name)
    run = json.loads((cli_out / "run.json").read_text())
    assert a.run["settings"] == run["settings"]
    assert a.run["warnings"] == run["warnings"]


def test_analyze_warns_with_the_codes_of_run_json(both):
    a, _, caught = both
    codes = [w.message.code for w in caught if isinstance(w.message, drumpiv.DrumpivWarning)]
    assert codes == [w["code"] for w in a.warnings]
    assert "level_unknown" in codes  # no roll given: theta is against the image rows


def test_analyze_writes_nothing_unless_asked(both, video, tmp_path):
    path, _ = video
    before = sorted(p.name for p in path.parent.iterdir())
    a = drumpiv.analyze(path, **OPTS)
    assert sorted(p.name for p in path.parent.iterdir()) == before
    written = a.write(tmp_path / "later", figures=False)
    assert {"profile.csv", "fit.json", "run.json", "analysis.nc"} <= set(written)
    _, cli_out, _ = both
    for name in ("profile.csv", "surface.csv"):  # the same files as the command's, to the byte
        assert (tmp_path / "later" / name).read_bytes() == (cli_out / name).read_bytes(), name
    assert a.run["outputs"] == json.loads((tmp_path / "later" / "run.json").read_text())["outputs"]


def test_the_notebook_views(both):
    from matplotlib.figure import Figure

    a, _, _ = both
    ax = Figure().subplots()
    assert a.plot(ax) is ax
    assert len(ax.lines) >= 2  # the drum's line and the model
    assert "<table>" in a._repr_html_() and "z0/H" in a._repr_html_()
    assert "drumpiv.Analysis" in repr(a)


@pytest.mark.parametrize("kw, words", [
    (dict(grain_diameter=D_M, omega_rpm=4), "drum's inner diameter"),
    (dict(OPTS, omega_rmp=4), "unknown option"),
    (dict(OPTS, rotation="sideways"), "rotation"),
])
def test_bad_options_raise_input_error(video, kw, words):
    path, _ = video
    with pytest.raises(drumpiv.InputError, match=words):
        drumpiv.analyze(path, **kw)


def test_a_missing_video_raises_input_error(tmp_path):
    with pytest.raises(drumpiv.InputError):
        drumpiv.analyze(tmp_path / "nope.mp4", **OPTS)
    with pytest.raises(drumpiv.InputError):
        drumpiv.analyze(**OPTS)


def test_fit_of_a_table_equals_the_fit_command(both, tmp_path):
    a, cli_out, _ = both
    f = a.fit
    geo = dict(theta_deg=f["theta_deg"], height_m=f["H_fit_m"], drum_radius_m=f["R_m"],
               grain_diameter=f["d_m"], omega_rpm=f["omega_rad_s"] / RPM)
    out = tmp_path / "fit"
    code = main(["fit", str(cli_out / "profile.csv"), "--theta-deg", repr(geo["theta_deg"]),
                 "--height-m", repr(geo["height_m"]), "--drum-radius-m", repr(geo["drum_radius_m"]),
                 "--grain-diameter", repr(geo["grain_diameter"]), "--omega-rpm",
                 repr(geo["omega_rpm"]), "--out", str(out)])
    assert code == 0
    ref = json.loads((out / "fit.json").read_text())
    from_table = drumpiv.fit(a.profile, **geo)
    from_csv = drumpiv.fit(cli_out / "profile.csv", **geo)
    # the same CSV: the same numbers; the table in memory: to the CSV's 9 digits' effect
    for run, rel in ((from_csv, 1e-12), (from_table, 1e-6)):
        for key in ("z_s_m", "lambda_m", "z0_over_H", "lambda_over_H", "k", "xi", "rmse_m_s"):
            assert run.fit[key] == pytest.approx(ref[key], rel=rel), key
    # analyze's own fit is this fit on the bins up to 0.95 H (AnalyzeSettings.fit_z_max_h)
    same_bins = drumpiv.fit(a.profile, z_max_m=0.95 * f["H_fit_m"], **geo)
    for key in ("z_s_m", "lambda_m", "z0_over_H", "lambda_over_H", "rmse_m_s"):
        assert same_bins.fit[key] == pytest.approx(f[key], rel=1e-9), key
    assert "<table>" in from_table._repr_html_()
    written = from_table.write(tmp_path / "w")
    assert set(written) == {"fit.json", "profile_fit.png"}


def test_fit_bad_input_raises_input_error(tmp_path):
    geo = dict(theta_deg=30, height_m=0.1, drum_radius_m=0.14, grain_diameter=0.01, omega_rpm=4)
    with pytest.raises(drumpiv.InputError, match="missing column"):
        drumpiv.fit(pd.DataFrame({"z": [1.0]}), **geo)
    with pytest.raises(drumpiv.InputError, match="no such file"):
        drumpiv.fit(tmp_path / "nope.csv", **geo)
    with pytest.raises(drumpiv.InputError, match="not both"):
        drumpiv.fit(pd.DataFrame({"z_m": [0.0], "vx_m_s": [0.0]}), k=1.0, fit_k=True, **geo)


def test_calibrate_gives_the_commands_calibration(video, tmp_path):
    import tomllib

    path, truth = video
    toml = tmp_path / "cli.toml"
    assert main(["calibrate", str(path), "--drum-diameter", "0.28", "--out", str(toml)]) == 0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        c = drumpiv.calibrate(path, drum_diameter=0.28)
    ref = tomllib.loads(toml.read_text())
    got = tomllib.loads(c.toml)
    for key in ("center_px", "radius_px", "m_per_px", "fps", "rotation", "axis_ratio"):
        assert got[key] == ref[key], key
    assert [w.message.code for w in caught] == ["level_unknown"]
    assert [p.name for p in tmp_path.glob("*.png")] == ["cli.png"]  # calibrate() wrote nothing
    written = c.write(tmp_path / "api.toml")
    assert written["calibration"].is_file() and written["overlay"].is_file()
    with pytest.raises(drumpiv.InputError, match="one of"):
        drumpiv.calibrate(path, drum_diameter=0.28, roll_deg=1.0, level_line=(0, 0, 10, 0))


def test_simulate_and_render_give_the_commands_results_in_a_temporary_folder(tmp_path):
    tiny = dict(drum_radius_grains=10, revolutions=0.25, seed=3)
    ref = tmp_path / "cli"
    assert main(["simulate", "--eta", "0", "--omega-rpm", "10", "--out", str(ref),
                 "--drum-radius-grains", "10", "--revolutions", "0.25", "--seed", "3",
                 "--threads", "1"]) == 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", drumpiv.DrumpivWarning)  # a 10 r drum fits poorly
        s = drumpiv.simulate(eta=0, omega_rpm=10, threads=1, **tiny)
    assert s.temporary and (s.folder / "dem.nc").is_file()
    cli_summary = json.loads((ref / "summary.json").read_text())
    for key in ("n_grains", "n_steps", "dt_s", "theta_deg", "phi_s", "H_m"):
        if cli_summary[key] is None:  # NaN in summary.json (a 10 r drum: no three-zone phi)
            assert s.summary[key] is None or math.isnan(s.summary[key]), key
            continue
        assert s.summary[key] == pytest.approx(cli_summary[key], rel=1e-12), key
    pd.testing.assert_frame_equal(s.profiles, pd.read_csv(ref / "profiles.csv"))
    with s.states() as ds:
        assert ds.sizes["grain"] == cli_summary["n_grains"]
    r = drumpiv.render(s.folder, width=160, height=120, duration_s=0.1)
    assert r.video.is_file() and r.truth["n_frames"] >= 2
    folder = s.folder
    kept = s.write(tmp_path / "kept")
    assert (kept / "summary.json").is_file()
    del s
    import gc

    gc.collect()
    assert not folder.exists(), "the temporary folder outlived its result"


def test_batch_of_a_two_condition_campaign(tmp_path):
    from drumpiv.synthetic.synth import SynthParams, write_synth_video

    rows = []
    for i, (w, theta) in enumerate(((2.0, 26.0), (4.0, 28.0))):
        name = f"w{w:g}.mp4"
        write_synth_video(tmp_path / name, SynthParams(
            width_px=320, height_px=320, fps=60.0, duration_s=0.75, drum_diameter_m=0.28,
            drum_diameter_px=304.0, d_m=0.012, h_over_r=1.0, omega_rad_s=w * RPM, k=1.0,
            seed=40 + i, theta_deg=theta, zs_over_h=0.55, lambda_over_h=0.3))
        rows.append({"video": name, "eta": 0.0, "omega_rpm": w, "repeat": 1})
    man = tmp_path / "manifest.csv"
    pd.DataFrame(rows).to_csv(man, index=False)
    cfg = {"grain_diameter_m": 0.012, "drum_diameter_m": 0.28}
    b = drumpiv.batch(man, config=cfg, k=1.0, no_figures=True)
    assert b.temporary and b.exit_code == 0
    assert len(b.results) == 2 and set(b.results["omega_rpm"]) == {2.0, 4.0}
    assert b.results["z0_over_H"].between(0.7, 1.0).all()
    assert "<table>" in b._repr_html_()
    with pytest.raises(drumpiv.InputError, match="no such file"):
        drumpiv.batch(tmp_path / "nope.csv")


def test_analyze_json_is_run_json_and_fit_json_in_one_object(both, video, tmp_path, capsys):
    """issue #22: `analyze --json` prints one JSON object on stdout and nothing else."""
    path, _ = video
    out = tmp_path / "j"
    code = main(["analyze", str(path), "--out", str(out), "--drum-diameter", "0.28",
                 "--grain-diameter", str(D_M), "--omega-rpm", "4", "--jobs", "1",
                 "--no-figures", "--json"])
    assert code == 0
    stdout = capsys.readouterr().out
    assert stdout.count("\n") == 1, stdout
    got = json.loads(stdout)
    assert got["fit"] == json.loads((out / "fit.json").read_text())
    run = json.loads((out / "run.json").read_text())
    assert {k: got[k] for k in ("settings", "warnings", "outputs")} == {
        k: run[k] for k in ("settings", "warnings", "outputs")}
    assert got["out"] == str(out)
