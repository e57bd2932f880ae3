"""The command-line contract: help, version, exit codes."""

import subprocess
import sys

from drumpiv import __version__
from drumpiv.cli import main

COMMANDS = ["analyze", "calibrate", "fit", "batch", "simulate", "render", "synth"]


def test_help_lists_every_command_of_the_design(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for cmd in COMMANDS:
        assert cmd in out


def test_version(capsys):
    assert main(["--version"]) == 0
    assert __version__ in capsys.readouterr().out


def test_unknown_command_is_usage_error():
    assert main(["no-such-command"]) == 2


def test_entry_point_runs_as_a_program():
    res = subprocess.run(
        [sys.executable, "-c", "from drumpiv.cli import _entry; _entry()", "--version"],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0
    assert __version__ in res.stdout
