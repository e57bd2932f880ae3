"""The set-up file drumpiv.toml, `drumpiv init`, outputs beside the video, and the contract of
issue #20: with a set-up file, `drumpiv analyze video.mp4` alone gives today's full command's
profile and fit (to the last digit when Omega is given; within the measured Omega's error when
it is not).
"""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path

import pandas as pd
import pytest
from _videos import small_synth_params

from drumpiv.campaign.setup import (
    SETUP_NAME,
    analyze_settings,
    find_setup,
    merge_options,
    read_setup,
    write_setup,
)
from drumpiv.cli import main
from drumpiv.errors import InputError
from drumpiv.pipeline.outputs import default_out_dir

RPM = 2 * math.pi / 60
REPO = Path(__file__).resolve().parents[1]


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


# -- finding and reading ---------------------------------------------------------------------


def test_found_in_the_video_folder_or_a_parent_then_the_current_folder(tmp_path):
    lab = tmp_path / "lab"
    video = _write(lab / "eta0" / "day1" / "run.mp4", "")
    assert find_setup([video], cwd=tmp_path / "elsewhere") is None
    top = _write(lab / SETUP_NAME, "")
    assert find_setup([video], cwd=tmp_path) == top
    near = _write(lab / "eta0" / SETUP_NAME, "")
    assert find_setup([video], cwd=tmp_path) == near  # the nearest wins
    other = tmp_path / "other"
    here = _write(other / SETUP_NAME, "")
    assert find_setup([tmp_path / "x" / "v.mp4"], cwd=other) == here


def test_read_gives_the_command_line_names_and_paths_relative_to_the_file(tmp_path):
    cal = _write(tmp_path / "cal" / "drum.toml", "")
    setup = _write(tmp_path / "lab" / SETUP_NAME, """
format = "drumpiv-setup-1"
[drum]
inner_diameter_m = 0.28
omega_rpm = 4
[grains]
diameter_m = 0.004
[model]
k = 1.5
xi = 2.0
[camera]
calibration = "../cal/drum.toml"
[piv]
median_threshold = 2.5
""")
    got = read_setup(setup)
    assert got["drum_diameter"] == 0.28 and got["grain_diameter"] == 0.004
    assert got["omega_rpm"] == 4.0 and got["k"] == 1.5 and got["xi"] == 2.0
    assert got["calibration"].resolve() == cal.resolve()
    assert got["piv"] == {"median_threshold": 2.5}


@pytest.mark.parametrize("text, names", [
    ("[grains]\ndiamter_m = 0.004\n", ["diamter_m", "[grains]"]),   # a typo in a key
    ("[grain]\ndiameter_m = 0.004\n", ["grain"]),                   # a typo in a table
    ("[drum]\ninner_diameter_m = -1\n", ["inner_diameter_m", "> 0"]),
    ("[model]\nk = \"one\"\n", ["k", "number"]),
    ("[camera]\ncalibration = \"nowhere.toml\"\n", ["calibration", "no such file"]),
    ("[piv]\nwindowsize = 32\n", ["windowsize"]),
    ("[drum\n", ["not a valid TOML"]),
])
def test_bad_set_up_files_name_the_file_and_the_key(tmp_path, text, names):
    setup = _write(tmp_path / SETUP_NAME, text)
    with pytest.raises(InputError) as exc:
        read_setup(setup)
    msg = str(exc.value)
    assert str(setup) in msg
    for name in names:
        assert name in msg


def test_precedence_command_line_then_file_then_defaults():
    values, sources = merge_options(
        {"k": 2.0, "grain_diameter": None, "xi": None,
         "piv": {"median_threshold": 3.0}},
        {"k": 1.0, "grain_diameter": 0.004,
         "piv": {"median_threshold": 2.0, "sig2noise_threshold": 1.2}},
        {"k": 1.0, "xi": 2.0, "piv": {}}, setup_path="lab/drumpiv.toml")
    assert values["k"] == 2.0 and sources["k"] == "command line"
    assert values["grain_diameter"] == 0.004 and sources["grain_diameter"] == "lab/drumpiv.toml"
    assert values["xi"] == 2.0 and sources["xi"] == "default"
    from drumpiv.piv.config import normalize_piv_table

    # the [piv] tables key by key, in drumpiv's names
    assert values["piv"] == normalize_piv_table({"median_threshold": 3.0,
                                                 "sig2noise_threshold": 1.2})


def test_analyze_settings_records_where_each_value_came_from(tmp_path):
    setup = _write(tmp_path / SETUP_NAME, "[drum]\ninner_diameter_m = 0.28\n"
                   "[grains]\ndiameter_m = 0.012\n")
    st, used = analyze_settings({"omega_rpm": 4.0, "k": None}, videos=[tmp_path / "v.mp4"],
                                jobs=1)
    assert used == setup
    assert st.drum_diameter_m == 0.28 and st.grain_diameter_m == 0.012
    assert st.omega_rad_s == pytest.approx(4 * RPM) and st.k == 1.0
    assert st.sources["grain_diameter_m"] == str(setup)
    assert st.sources["omega_rad_s"] == "command line"
    assert st.sources["jobs"] == "command line" and "k" not in st.sources
    st, used = analyze_settings({}, videos=[tmp_path / "v.mp4"], use_setup=False,
                                drum_diameter_m=0.3)
    assert used is None and st.grain_diameter_m is None and st.omega_rad_s is None


# -- drumpiv init ------------------------------------------------------------------------------


def test_init_writes_a_file_read_back_the_same_and_refuses_to_overwrite(tmp_path, monkeypatch):
    cal = _write(tmp_path / "calibration" / "drum.toml", "")
    lab = tmp_path / "lab"
    lab.mkdir()
    args = ["init", str(lab), "--drum-diameter", "0.28", "--grain-diameter", "0.004",
            "--calibration", str(cal), "--k", "1.2"]
    assert main(args) == 0
    got = read_setup(lab / SETUP_NAME)
    assert got["drum_diameter"] == 0.28 and got["grain_diameter"] == 0.004 and got["k"] == 1.2
    assert got["calibration"].resolve() == cal.resolve()
    assert '"../calibration/drum.toml"' in (lab / SETUP_NAME).read_text()  # moves with it
    before = (lab / SETUP_NAME).read_text()
    assert main(["init", str(lab), "--drum-diameter", "0.5", "--grain-diameter", "0.01"]) == 2
    assert (lab / SETUP_NAME).read_text() == before
    assert main(["init", str(lab), "--drum-diameter", "0.5", "--grain-diameter", "0.01",
                 "--force"]) == 0
    assert read_setup(lab / SETUP_NAME)["drum_diameter"] == 0.5
    monkeypatch.chdir(tmp_path)  # without DIR: the current folder
    assert main(["init", "--drum-diameter", "0.28", "--grain-diameter", "0.004"]) == 0
    assert (tmp_path / SETUP_NAME).is_file()


def test_init_refuses_bad_values(tmp_path):
    with pytest.raises(InputError, match="--grain-diameter"):
        write_setup(tmp_path, drum_diameter_m=0.28, grain_diameter_m=0.0)


def test_the_shipped_sample_set_up_and_example_are_valid():
    sample = read_setup(REPO / "sample_data" / SETUP_NAME)
    truth = json.loads((REPO / "sample_data" / "truth.json").read_text())
    assert sample["drum_diameter"] == pytest.approx(2 * truth["R_m"])
    assert sample["grain_diameter"] == pytest.approx(truth["d_m"])
    assert sample["calibration"].resolve() == (REPO / "calibration" / "sample_demo.toml")
    read_setup(REPO / "calibration" / "drumpiv.example.toml")


# -- outputs beside the video ------------------------------------------------------------------


def test_default_out_dir_is_beside_the_first_video(tmp_path):
    a = _write(tmp_path / "runs" / "eta0_4rpm_1.mp4", "")
    b = _write(tmp_path / "runs" / "eta0_4rpm_2.mp4", "")
    assert default_out_dir([a]) == tmp_path / "runs" / "eta0_4rpm_1.drumpiv"
    assert default_out_dir([a, b]) == tmp_path / "runs" / "eta0_4rpm.drumpiv"
    frames = tmp_path / "frames"
    frames.mkdir()
    assert default_out_dir([frames]) == tmp_path / "frames.drumpiv"


def test_default_out_dir_falls_back_to_the_current_folder(tmp_path, monkeypatch):
    card = tmp_path / "card"
    video = _write(card / "run.mp4", "")
    real_access = os.access
    # a read-only camera card (chmod does not stop root, who runs some CI)
    monkeypatch.setattr(os, "access", lambda p, mode: False if Path(p) == card.resolve()
                        else real_access(p, mode))
    assert default_out_dir([video], cwd=tmp_path / "here") == tmp_path / "here" / "run.drumpiv"


# -- the contract: `drumpiv analyze video.mp4` and nothing else --------------------------------


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A lab folder: a set-up file beside a synthetic video (its truth.json and calibration)."""
    from drumpiv.synthetic.synth import write_synth_video

    root = tmp_path_factory.mktemp("lab")
    video = root / "run.mp4"
    truth = write_synth_video(video, small_synth_params(d_m=0.012, omega_rad_s=4 * RPM))
    write_setup(root, drum_diameter_m=truth["drum_diameter_m"], grain_diameter_m=truth["d_m"],
                calibration=truth["calibration"])
    return video, truth


def _full_command(video, truth, out):
    """Today's full command line (every value typed)."""
    return ["analyze", str(video), "--out", str(out), "--calibration", truth["calibration"],
            "--grain-diameter", repr(truth["d_m"]), "--omega-rpm", repr(truth["omega_rpm"]),
            "--jobs", "1", "--no-figures"]


def test_the_video_alone_gives_the_full_commands_result(lab, tmp_path, monkeypatch):
    video, truth = lab
    full = tmp_path / "full"
    bare = tmp_path / "lab_copy"
    shutil.copytree(video.parent, bare)
    monkeypatch.chdir(tmp_path)  # the set-up comes from the video's folder, not from here
    assert main(_full_command(bare / "run.mp4", truth, full)) == 0
    # Omega given: the same profile and fit to the last digit
    assert main(["analyze", str(bare / "run.mp4"), "--omega-rpm", repr(truth["omega_rpm"]),
                 "--jobs", "1", "--no-figures"]) == 0
    out = bare / "run.drumpiv"  # beside the video
    assert (out / "profile.csv").read_bytes() == (full / "profile.csv").read_bytes()
    fit_full = json.loads((full / "fit.json").read_text())
    assert json.loads((out / "fit.json").read_text()) == fit_full
    run = json.loads((out / "run.json").read_text())
    assert run["settings_sources"]["grain_diameter_m"] == str((bare / SETUP_NAME).resolve())
    assert run["settings_sources"]["omega_rad_s"] == "command line"
    assert run["omega_source"] == "given"
    assert not [w for w in run["warnings"] if w["code"] == "omega_mismatch"]
    # nothing but the video: Omega measured, the fit within its error
    shutil.rmtree(out)
    assert main(["analyze", str(bare / "run.mp4"), "--jobs", "1", "--no-figures"]) == 0
    run = json.loads((out / "run.json").read_text())
    fit = json.loads((out / "fit.json").read_text())
    om, err = run["omega_rpm_measured"], run["omega_rpm_measured_err"]
    assert run["omega_source"] == "measured"
    assert abs(om - truth["omega_rpm"]) <= err
    assert fit["omega_rad_s"] == pytest.approx(om * RPM, rel=1e-12)
    assert "omega_measured" in [w["code"] for w in run["warnings"]]
    # the fit moves with Omega: within the error's effect on it (a few % of lambda)
    assert fit["z0_over_H"] == pytest.approx(fit_full["z0_over_H"], abs=0.01)
    assert fit["lambda_over_H"] == pytest.approx(fit_full["lambda_over_H"], rel=0.05)
    prof = pd.read_csv(out / "profile.csv")
    assert len(prof) == len(pd.read_csv(full / "profile.csv"))  # the same bins


def test_a_wrong_omega_is_flagged_with_both_numbers(lab, tmp_path):
    """A run filmed at 4 rpm labelled 4.83: omega_mismatch, both numbers in the message."""
    video, truth = lab
    out = tmp_path / "out"
    assert main(["analyze", str(video), "--out", str(out), "--omega-rpm", "4.83", "--jobs", "1",
                 "--no-figures"]) == 0
    run = json.loads((out / "run.json").read_text())
    mism = [w for w in run["warnings"] if w["code"] == "omega_mismatch"]
    assert mism, run["warnings"]
    assert "4.83" in mism[0]["message"] and "4.0" in mism[0]["message"]
    assert run["omega_rpm_measured"] == pytest.approx(truth["omega_rpm"], rel=0.01)


def test_no_grain_diameter_is_estimated_and_said(lab, tmp_path):
    video, truth = lab
    out = tmp_path / "out"
    assert main(["analyze", str(video), "--out", str(out), "--calibration", truth["calibration"],
                 "--omega-rpm", "4", "--jobs", "1", "--no-figures", "--setup",
                 str(_write(tmp_path / "empty.toml", ""))]) == 0
    run = json.loads((out / "run.json").read_text())
    assert "grain_diameter_estimated" in [w["code"] for w in run["warnings"]]
    est = run["grain_diameter_estimate"]
    assert est["d_m"] == pytest.approx(truth["d_m"], rel=0.10)
    assert json.loads((out / "fit.json").read_text())["d_m"] == est["d_m"]
    assert run["settings_sources"]["grain_diameter_m"] == "estimated"


# -- batch: the set-up file under the config and the manifest ----------------------------------


def test_batch_reads_the_set_up_and_needs_only_video_eta_repeat(tmp_path):
    """A manifest of video, eta, repeat; the drum and grains from drumpiv.toml; Omega measured
    (the fake measurement returns the truth's) and each condition labelled by it."""
    import _batch_fake as F

    from drumpiv.campaign import batch as B

    man = F.write_campaign(tmp_path)
    table = pd.read_csv(man)
    table = table[table["omega_rpm"] == 2.0].drop(columns=["omega_rpm"])  # one speed per eta
    table.to_csv(man, index=False)
    setup = _write(tmp_path / SETUP_NAME, f"[drum]\ninner_diameter_m = {2 * F.R_M}\n"
                   f"[grains]\ndiameter_m = {F.D_M}\n[model]\nk = 3.0\n")
    camp = B.load_campaign(man, None)
    assert camp.setup_path == setup
    st = camp.settings[0]
    assert st.drum_diameter_m == 2 * F.R_M and st.grain_diameter_m == F.D_M
    assert st.omega_rad_s is None and st.sources["grain_diameter_m"] == str(setup)
    assert camp.k_imposed is None  # the set-up's k is analyze's: a batch fits its own
    res, _ = B.run_batch(man, tmp_path / "out", measure=F.fake_measure, figures=False)
    assert sorted(res.results["omega_rpm"]) == [2.0, 2.0]
    assert (res.results["n_repeats"] == 3).all()
    # a manifest's omega_rpm over the set-up's, the config's grain diameter over the file's
    st = B.run_settings({"omega_rpm": 5.0}, {"grain_diameter_m": 0.01},
                        B.setup_fields(read_setup(setup)))
    assert st.omega_rad_s == pytest.approx(5 * RPM) and st.grain_diameter_m == 0.01
    assert st.sources["omega_rad_s"] == "manifest" and st.sources["grain_diameter_m"] == "config"


def test_calibrate_takes_the_drum_diameter_from_the_set_up(tmp_path):
    from drumpiv.camera.calibration import read_calibration
    from drumpiv.synthetic.synth import write_synth_video

    video = tmp_path / "lab" / "run.mp4"
    truth = write_synth_video(video, small_synth_params(duration_s=0.5))
    out = tmp_path / "lab" / "drum.toml"
    assert main(["calibrate", str(video), "--out", str(out), "--roll-deg", "0"]) == 2  # no drum
    write_setup(video.parent, drum_diameter_m=truth["drum_diameter_m"],
                grain_diameter_m=truth["d_m"])
    assert main(["calibrate", str(video), "--out", str(out), "--roll-deg", "0"]) == 0
    cal = read_calibration(out)
    assert cal.drum_diameter_m == truth["drum_diameter_m"]


def test_repeats_at_different_measured_speeds_are_refused(tmp_path):
    """Two videos given as repeats, filmed at 4 and 10 rpm, no speed typed: not one condition."""
    from drumpiv.synthetic.synth import write_synth_video

    a, b = tmp_path / "run_1.mp4", tmp_path / "run_2.mp4"
    truth = write_synth_video(a, small_synth_params(omega_rad_s=4 * RPM))
    write_synth_video(b, small_synth_params(omega_rad_s=10 * RPM))
    args = ["analyze", str(a), str(b), "--calibration", truth["calibration"],
            "--grain-diameter", "0.012", "--jobs", "1", "--no-figures"]
    assert main(args) == 1
    assert not (tmp_path / "run.drumpiv" / "run.json").exists()
