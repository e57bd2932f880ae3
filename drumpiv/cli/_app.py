"""The typer application and the error handling shared by every command.

The CLI only parses, calls the library and prints. Errors meant for the user
(:class:`drumpiv.errors.DrumpivError`) become one line on stderr and an exit code;
a traceback is shown only with ``--debug``.
"""

from __future__ import annotations

import sys

import typer
from rich.console import Console

from drumpiv import __version__
from drumpiv.errors import UsageError

app = typer.Typer(
    name="drumpiv",
    help="Rotating-drum granular flow: free-surface angle, velocity profile in the central "
    "slice, and the fluidity model of Wang et al. (SI units inside; rpm and degrees here).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

console = Console()
err_console = Console(stderr=True)


def _version(value: bool) -> None:
    if value:
        console.print(f"drumpiv {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
    debug: bool = typer.Option(
        False, "--debug", help="Show the Python traceback when something goes wrong."
    ),
) -> None:
    """drumpiv command line."""


def not_built(command: str, issue: str) -> None:
    """Refuse a command that is not built yet, plainly, with exit code 2 and no output."""
    raise UsageError(f"`drumpiv {command}` is not built yet ({issue}); nothing was written.")


def debug_requested(argv: list[str] | None = None) -> bool:
    argv = sys.argv[1:] if argv is None else argv
    return "--debug" in argv
