"""The [piv] table: OpenPIV's names, one message per bad key or value, the printed defaults."""

from __future__ import annotations

import tomllib

import pytest

from drumpiv.cli import main
from drumpiv.errors import InputError
from drumpiv.piv.config import normalize_piv_table, piv_settings_from_table, resolved_piv_toml
from drumpiv.piv.strip import PIVSettings, window_sizes_for_grain


def test_openpiv_names_map_to_the_same_settings():
    s = piv_settings_from_table(
        {
            "windowsizes": [64, 32, 16],
            "overlap": [32, 16, 8],
            "num_iterations": 2,  # OpenPIV runs the first two entries
            "sig2noise_threshold": 1.2,
            "median_threshold": 3,
            "filter_method": "disk",
            "max_filter_iteration": 6,
            "interpolation_order": 3,
            "min_max_u_disp": [-10, 12],
        }
    )
    assert s.window_sizes == ((64, 64), (32, 32))
    assert s.overlaps == ((32, 32), (16, 16))
    assert s.sig2noise_threshold == 1.2 and s.median_threshold == 3.0
    assert s.replace_method == "disk" and s.replace_max_iter == 6
    assert s.interpolation == "cubic"
    assert s.max_displacement_px == 12.0


def test_drumpiv_names_and_rectangular_windows_are_accepted():
    s = piv_settings_from_table(
        {"window_sizes": [[24, 96], [12, 96]], "overlaps": [[12, 48], [6, 0]]}
    )
    assert s.window_sizes == ((24, 96), (12, 96))


def test_every_bad_key_and_value_is_named_in_one_message():
    with pytest.raises(InputError) as e:
        normalize_piv_table(
            {
                "windowsize": [64, 32],  # typo
                "median_threshold": -1,
                "subpixel_method": "spline",
                "std_threshold": 5,  # OpenPIV's, not here
                "validation_first_pass": False,
            }
        )
    msg = str(e.value)
    assert "'windowsize'" in msg and "did you mean 'windowsizes'" in msg
    assert "'median_threshold' must be > 0" in msg
    assert "'subpixel_method' must be one of" in msg and "'spline'" in msg
    assert "'std_threshold' (OpenPIV) has no drumpiv equivalent" in msg
    assert "'validation_first_pass' can only be True" in msg


@pytest.mark.parametrize(
    "table, needle",
    [
        ({"windowsizes": [64, 32]}, "give both 'windowsizes' and 'overlap'"),
        ({"windowsizes": [64, 32], "overlap": [64, 16]}, "pass 1"),
        ({"mask_threshold": 1.5}, "'mask_threshold' must be in (0.0, 1.0]"),
        ({"passes": 4}, "'passes' must be in [2, 3]"),
        ({"search_area_size": 128}, "'search_area_size' larger than the first window"),
        ({"normalized_correlation": "yes"}, "must be true or false"),
    ],
)
def test_bad_values_are_input_errors_not_internal_errors(table, needle):
    with pytest.raises(InputError, match=None) as e:
        piv_settings_from_table(table)
    assert needle in str(e.value)


def test_printed_defaults_read_back_to_the_resolved_settings():
    text = resolved_piv_toml(PIVSettings(), 20.0)
    table = tomllib.loads(text)["piv"]
    ws, ov = window_sizes_for_grain(20.0, 2)
    # the grain-size rule written out in px (the docs: 32x64 then 16x64 for 20 px grains)
    assert table["windowsizes"] == [[32, 64], [16, 64]] == [list(w) for w in ws]
    assert piv_settings_from_table(table) == PIVSettings().resolved(20.0)


def _write(path, text):
    path.write_text(text)
    return path


def test_cli_print_piv_config_exits_0_without_analysing(tmp_path, capsys):
    cal = _write(
        tmp_path / "cal.toml",
        'drum_diameter_m = 0.2\ncenter_px = [160.0, 120.0]\nradius_px = 100.0\n'
        "m_per_px = 0.001\nfps = 60.0\nimage_width_px = 320\nimage_height_px = 240\n"
        "[piv]\nmedian_threshold = 2.5\n",
    )
    rc = main(["analyze", "--print-piv-config", "--grain-diameter", "0.032", "--calibration",
               str(cal)])
    out = capsys.readouterr().out
    assert rc == 0
    table = tomllib.loads(out)["piv"]
    assert table["median_threshold"] == 2.5  # the calibration's own [piv] table applies
    assert table["windowsizes"] == [list(w) for w in window_sizes_for_grain(32.0, 2)[0]]
    assert "grains of 32.0 px" in out
    assert not (tmp_path / "out").exists()


def test_cli_bad_piv_config_is_usage_error(tmp_path, capsys):
    cfg = _write(tmp_path / "piv.toml", "[piv]\nwindowsizes = [64, 32]\noverlap = [32]\n"
                 "sig2noise_treshold = 1.1\n")
    rc = main(["analyze", str(tmp_path / "v.mp4"), "--out", str(tmp_path / "o"),
               "--grain-diameter", "0.003", "--omega-rpm", "5", "--drum-diameter", "0.2",
               "--piv-config", str(cfg)])
    err = " ".join(capsys.readouterr().err.split())  # rich wraps long lines
    assert rc == 2
    assert "did you mean 'sig2noise_threshold'" in err
    assert "'windowsizes' has 2 entries and 'overlap' 1" in err
    assert "Traceback" not in err


def test_batch_config_and_calibration_piv_tables_are_checked_up_front(tmp_path):
    from drumpiv.campaign.batch import run_settings
    from drumpiv.pipeline.settings import AnalyzeSettings

    cfg = {"grain_diameter_m": 0.01, "drum_diameter_m": 0.28, "piv": {"median_treshold": 2}}
    with pytest.raises(InputError, match="did you mean 'median_threshold'"):
        run_settings({"omega_rpm": 4.0}, cfg)
    cfg["piv"] = {"windowsizes": [48, 24], "overlap": [24, 12]}
    s = run_settings({"omega_rpm": 4.0}, cfg).piv_settings()
    assert s.window_sizes == ((48, 48), (24, 24))
    cal = _write(
        tmp_path / "cal.toml",
        'drum_diameter_m = 0.2\ncenter_px = [160.0, 120.0]\nradius_px = 100.0\n'
        "m_per_px = 0.001\nfps = 60.0\nimage_width_px = 320\nimage_height_px = 240\n"
        "[piv]\nsubpixel_method = 'spline'\n",
    )
    with pytest.raises(InputError, match="'subpixel_method' must be one of"):
        AnalyzeSettings(grain_diameter_m=0.01, omega_rad_s=0.4, calibration=str(cal))
