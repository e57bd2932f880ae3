"""Options every command takes: -q/--quiet, -v/--verbose, --debug, before or after the command."""

from __future__ import annotations

import logging
import math

import numpy as np
import pandas as pd
import pytest

from drumpiv.cli import main
from drumpiv.errors import InputError
from drumpiv.model import equations as m

COMMANDS = ["analyze", "calibrate", "fit", "batch", "simulate", "render", "synth"]
GEO = ["--theta-deg", "31", "--height-m", "0.1", "--drum-radius-m", "0.14",
       "--grain-diameter", "0.003", "--omega-rpm", "4"]


def _profile(path):
    z = np.linspace(0.002, 0.098, 40)
    v = m.velocity_profile(z, theta_rad=math.radians(31), H_m=0.1, R_m=0.14, d_m=0.003,
                           omega_rad_s=4 * 2 * math.pi / 60, k=1.0, xi=2.0, z_s_m=0.06,
                           lambda_m=0.018)
    v = v + 0.002 * np.random.default_rng(1).standard_normal(z.size)
    pd.DataFrame({"z_m": z, "vx_m_s": v}).to_csv(path, index=False)
    return path


@pytest.mark.parametrize("cmd", COMMANDS)
def test_every_command_help_names_the_common_options(cmd, capsys):
    assert main([cmd, "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "-q/--quiet" in out and "-v/--verbose" in out and "--debug" in out


@pytest.mark.parametrize("where", ["before", "after"])
def test_debug_before_or_after_the_command_shows_the_traceback(tmp_path, where):
    args = ["fit", str(tmp_path / "missing.csv"), *GEO, "--out", str(tmp_path / "o")]
    argv = ["--debug", *args] if where == "before" else [*args, "--debug"]
    with pytest.raises(InputError, match="no such file"):
        main(argv)  # --debug: the exception itself reaches the caller (traceback)
    assert main(args) == 1  # and without it, a one-line message and exit 1


@pytest.mark.parametrize("flag", ["-q", "--quiet"])
def test_quiet_prints_nothing_but_writes_everything(tmp_path, capsys, flag):
    csv = _profile(tmp_path / "p.csv")
    assert main(["fit", str(csv), *GEO, "--out", str(tmp_path / "o"), flag]) == 0
    captured = capsys.readouterr()
    assert captured.out == ""
    assert (tmp_path / "o" / "fit.json").is_file()
    assert (tmp_path / "o" / "profile_fit.png").is_file()
    # errors are still said under --quiet
    assert main([flag, "fit", str(tmp_path / "nope.csv"), *GEO, "--out", str(tmp_path / "x")]) == 1
    assert "no such file" in capsys.readouterr().err


def test_verbose_logs_the_library_steps(tmp_path, capsys):
    csv = _profile(tmp_path / "p.csv")
    assert main(["fit", str(csv), *GEO, "--out", str(tmp_path / "o"), "-v"]) == 0
    err = capsys.readouterr().err
    assert "drumpiv.model.fit" in err and "fit of 40 points" in err
    # the next call starts from the defaults again: no INFO log
    assert main(["fit", str(csv), *GEO, "--out", str(tmp_path / "o2")]) == 0
    assert "fit of 40 points" not in capsys.readouterr().err
    assert logging.getLogger("drumpiv").level == logging.WARNING


@pytest.mark.parametrize("columns", [None, "40", "300"])
def test_an_error_off_a_terminal_is_one_line_whatever_its_length(tmp_path, capsys, monkeypatch,
                                                                  columns):
    """A lab script greps a log for "error": the message must not be cut in two, however long
    the path it quotes and whatever $COLUMNS says (pytest's capture is not a terminal)."""
    if columns is None:
        monkeypatch.delenv("COLUMNS", raising=False)
    else:
        monkeypatch.setenv("COLUMNS", columns)
    missing = tmp_path / ("a-long-folder-name-" * 12) / "nope.csv"
    assert main(["fit", str(missing), *GEO, "--out", str(tmp_path / "x")]) == 1
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    assert lines[0].startswith("error:") and str(missing) in lines[0]
    assert "no such file" in lines[0]


def test_a_log_warning_off_a_terminal_is_one_line(capsys, monkeypatch):
    from drumpiv.cli._app import configure_logging, reset_verbosity

    monkeypatch.setenv("COLUMNS", "40")
    configure_logging()
    try:
        msg = "a warning long enough to be wrapped at forty columns " * 4
        logging.getLogger("drumpiv.some.module").warning(msg + "\nits second line")
    finally:
        reset_verbosity()
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert lines == [f"WARNING drumpiv.some.module: {msg} its second line"]


def test_on_a_terminal_messages_still_wrap_at_its_width():
    import io

    from drumpiv.cli._app import LineConsole

    out = io.StringIO()
    term = LineConsole(file=out, force_terminal=True, width=40, color_system=None)
    term.print("word " * 30)
    lines = out.getvalue().splitlines()
    assert len(lines) > 1 and all(len(ln) <= 40 for ln in lines)
