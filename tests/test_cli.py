"""The command-line contract: help, version, exit codes."""

import inspect
import subprocess
import sys

import pytest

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


_EXIT_SCRIPT = """
import atexit
import sys
import threading
import time

from drumpiv.cli import _exit

atexit.register(lambda: print("atexit ran", flush=True))
late = []
threading.Thread(target=lambda: (time.sleep(0.2), late.append(1))).start()
print("pending output", end="")  # unflushed, to a pipe: _exit must flush it
atexit.register(lambda: print(" thread joined" if late else " thread NOT joined", end=""))
_exit(int(sys.argv[1]))
"""


@pytest.mark.parametrize("code", [0, 1, 130])
def test_exit_keeps_the_code_flushes_and_runs_the_exit_handlers(code):
    """The console script ends without the interpreter's teardown (:func:`drumpiv.cli._exit`):
    the exit code, the buffered output, the ``atexit`` handlers and the running threads must
    all be as a normal exit leaves them."""
    res = subprocess.run([sys.executable, "-c", _EXIT_SCRIPT, str(code)], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == code
    assert res.stdout == "pending output thread joinedatexit ran\n", res.stdout


def test_a_refused_run_still_says_why_and_exits_1(tmp_path):
    """A bad input through the console script: exit 1 and the message on stderr."""
    res = subprocess.run(
        [sys.executable, "-m", "drumpiv", "analyze", str(tmp_path / "missing.mp4"),
         "--drum-diameter", "0.28"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 1
    assert "missing.mp4" in res.stderr


_WORKER_SCRIPT = """
import multiprocessing
import sys
from concurrent.futures import ProcessPoolExecutor

from drumpiv.cli import _mark_main_as_package

if __name__ == "__main__":
    if sys.argv[1] == "mark":
        _mark_main_as_package()
    ctx = multiprocessing.get_context("forkserver")
    with ProcessPoolExecutor(1, mp_context=ctx) as ex:
        print(ex.submit(eval, "'drumpiv.cli' in __import__('sys').modules").result())
"""


@pytest.mark.parametrize("how, cli_in_worker", [("mark", "False"), ("plain", "True")])
def test_workers_of_the_console_script_do_not_import_the_cli(tmp_path, how, cli_in_worker):
    """A script run as the console script is (a file that imports drumpiv.cli): its workers
    re-run it before their first task unless :func:`_entry` marked it as a package's main."""
    script = tmp_path / "drumpiv_script.py"
    script.write_text(_WORKER_SCRIPT)
    res = subprocess.run([sys.executable, str(script), how], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == [cli_in_worker]


def _plain(text: str) -> str:
    """Rendered help without its box and line breaks: the words in order, single-spaced."""
    for ch in "│╭╮╰╯─":
        text = text.replace(ch, " ")
    return " ".join(text.split())


def test_every_help_text_is_rendered_as_written(capsys, monkeypatch):
    """typer renders help as rich markup: "TOML with a [piv] table" lost its "[piv]". Every
    command's and option's help must appear as written, brackets included."""
    import typer

    from drumpiv.cli import app

    monkeypatch.setenv("COLUMNS", "250")  # wide: no word folded, the text in order
    group = typer.main.get_command(app)  # fresh objects: the help texts as the source has them
    checked = 0
    for name, cmd in group.commands.items():
        assert main([name, "--help"]) == 0
        shown = _plain(capsys.readouterr().out)
        texts = [cmd.help] + [p.help for p in cmd.params if getattr(p, "help", None)]
        for text in filter(None, texts):
            assert _plain(inspect.cleandoc(text)) in shown, (name, text)
            checked += 1
    assert checked > 50  # every command's options, not a few


def test_the_speed_figures_in_help_are_the_records(capsys, monkeypatch):
    """Help text is documentation: a speed it quotes is one the record measured (README's
    table and docs/ensemble.md), not a hope ("~2x faster" where 1.09-1.38x was measured)."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    record = (root / "README.md").read_text() + (root / "docs" / "ensemble.md").read_text()
    monkeypatch.setenv("COLUMNS", "250")
    assert main(["analyze", "--help"]) == 0
    shown = _plain(capsys.readouterr().out)
    mode = shown[shown.index("--mode"):shown.index("--mode") + 400]
    figures = re.findall(r"(\d+\.\d+)-(\d+\.\d+)x", mode)
    assert len(figures) == 2 and "~2x" not in mode
    for lo, hi in figures:
        assert f"{lo}×" in record and f"{hi}×" in record, (lo, hi)
