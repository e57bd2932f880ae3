"""The typer application and the error handling shared by every command.

The CLI only parses, calls the library and prints. Errors meant for the user
(:class:`drumpiv.errors.DrumpivError`) become one line on stderr and an exit code;
a traceback is shown only with ``--debug``.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import sys

import typer
from rich.console import Console, ConsoleDimensions
from rich.logging import RichHandler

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

# Off a terminal (a pipe, a log file, a test's capture) a message is one line, whatever its
# length: a script that greps a log, or reads it line by line, never gets a message cut in two.
# On a terminal, rich wraps at the terminal's width as usual.
OFF_TERMINAL_WIDTH = 1 << 16  # wide enough that no table row of ours is folded


class LineConsole(Console):
    """A rich console that never wraps what it prints when its stream is not a terminal.

    Text is printed with ``soft_wrap`` (no line breaks inserted, nothing cropped) and tables at
    their natural width (the console's width off a terminal is :data:`OFF_TERMINAL_WIDTH`, not
    ``$COLUMNS`` nor the 80 columns rich assumes). Nothing printed here expands to the full
    width (no panels or rules), so the large width never pads a line. Whether the stream is a
    terminal is asked at each print: the stream may be swapped (pytest's capture, a redirect).
    """

    @property
    def size(self):
        if self._width is None and not self.is_terminal:
            return ConsoleDimensions(OFF_TERMINAL_WIDTH, super().size.height)
        return super().size

    def print(self, *objects, soft_wrap=None, **kwargs) -> None:  # noqa: D102 (rich's)
        if soft_wrap is None and not self.is_terminal:
            soft_wrap = True
        super().print(*objects, soft_wrap=soft_wrap, **kwargs)


console = LineConsole()
err_console = LineConsole(stderr=True)


def _version(value: bool) -> None:
    if value:
        console.print(f"drumpiv {__version__}")
        raise typer.Exit(0)


# -- logging and verbosity: one state for the whole command line --------------------------------
# -q/--quiet, -v/--verbose and --debug are accepted before the subcommand (the root callback) and
# after it (added to every command by install_common_options), so their effects add up here.
_VERBOSITY = {"quiet": False, "verbose": 0, "debug": False}
_HELP_QUIET = "Print only errors (no tables, no progress bars)."
_HELP_VERBOSE = "Say more: -v logs each step, -vv everything (drumpiv's DEBUG log)."
_HELP_DEBUG = "Show the Python traceback when something goes wrong (and the DEBUG log)."


def log_level() -> int:
    """The level of the ``drumpiv`` logger the options ask for."""
    if _VERBOSITY["debug"] or _VERBOSITY["verbose"] >= 2:
        return logging.DEBUG
    if _VERBOSITY["verbose"] == 1:
        return logging.INFO
    return logging.ERROR if _VERBOSITY["quiet"] else logging.WARNING


class LineLogHandler(logging.Handler):
    """The ``drumpiv`` log on ``console``: rich's rendering on a terminal, one plain line per
    record off it (``LEVEL name: message``, the message's own line breaks folded to spaces).

    rich's :class:`~rich.logging.RichHandler` lays a record out in a grid as wide as the
    console, which off a terminal would either wrap at 80 columns or pad to the console's width.
    """

    def __init__(self, console: Console, level: int = logging.NOTSET) -> None:
        super().__init__(level)
        self.console = console
        self._rich = RichHandler(console=console, show_time=False, show_path=False,
                                 markup=False, rich_tracebacks=False)

    def setFormatter(self, fmt) -> None:  # noqa: N802 (logging's name)
        super().setFormatter(fmt)
        self._rich.setFormatter(fmt)

    def emit(self, record: logging.LogRecord) -> None:
        if self.console.is_terminal:
            self._rich.emit(record)
            return
        try:
            text = self.format(record)
            if not record.exc_info:  # a traceback (--debug) keeps its lines; a message has one
                text = " ".join(text.splitlines())
            self.console.file.write(f"{record.levelname} {text}\n")
            self.console.file.flush()
        except Exception:  # logging's contract: a failing handler does not raise
            self.handleError(record)


def configure_logging() -> None:
    """Send the ``drumpiv`` loggers to stderr at the level the options ask for.

    The library only creates loggers (``logging.getLogger(__name__)``); the command line is the
    one place that attaches a handler, so a script or notebook that imports drumpiv keeps its
    own logging set-up.
    """
    logger = logging.getLogger("drumpiv")
    if not any(getattr(h, "_drumpiv_cli", False) for h in logger.handlers):
        handler = LineLogHandler(err_console)
        handler.setFormatter(logging.Formatter("%(name)s: %(message)s"))
        handler._drumpiv_cli = True
        logger.addHandler(handler)
    logger.setLevel(log_level())
    quiet = _VERBOSITY["quiet"] and not (_VERBOSITY["verbose"] or _VERBOSITY["debug"])
    console.quiet = quiet  # results tables and progress bars; errors still go to err_console


def reset_verbosity() -> None:
    """Back to the defaults (each ``main()`` call starts from them)."""
    _VERBOSITY.update(quiet=False, verbose=0, debug=False)
    configure_logging()


def _set(name):
    def callback(value):
        if name == "verbose":
            _VERBOSITY["verbose"] += int(value or 0)
        elif value:
            _VERBOSITY[name] = True
        configure_logging()
        return value

    return callback


_COMMON_FLAGS = frozenset({"-q", "--quiet", "-v", "--verbose", "--debug"})
COMMON_EPILOG = ("Also on every command, before or after its name: -q/--quiet, -v/--verbose "
                 "(-vv for the debug log), --debug (the Python traceback).")


def _is_common_flag(token: str) -> bool:
    return token in _COMMON_FLAGS or (len(token) > 2 and token[0] == "-" and token[1] != "-"
                                      and set(token[1:]) == {"v"})


def hoist_common_options(argv: list[str]) -> list[str]:
    """Move ``-q/--quiet``, ``-v``/``-vv``/``--verbose`` and ``--debug`` to before the command.

    They are options of the root command (one state for the whole run), and a user types them
    anywhere: ``drumpiv --debug fit ...`` and ``drumpiv fit ... --debug`` mean the same. Tokens
    after ``--`` are left alone.
    """
    argv = list(argv)
    end = argv.index("--") if "--" in argv else len(argv)
    flags = [t for t in argv[:end] if _is_common_flag(t)]
    rest = [t for t in argv[:end] if not _is_common_flag(t)]
    return flags + rest + argv[end:]


def install_common_options(group):
    """Say in every command's help that the common options work there too, and have every help
    text shown as written (:func:`help_as_written`). Returns the group."""
    for cmd in group.commands.values():
        if COMMON_EPILOG not in (cmd.epilog or ""):
            cmd.epilog = ((cmd.epilog + "\n\n") if cmd.epilog else "") + COMMON_EPILOG
    help_as_written(group)
    return group


def help_as_written(group) -> None:
    """Escape rich markup in every help text of ``group`` and its commands, in place.

    typer renders help as rich markup, so ``[piv]`` in "TOML with a [piv] table" was taken for
    a style tag and vanished. No help text of drumpiv uses markup: each is escaped once (a
    flag on the object: typer builds fresh objects per ``get_command``, but a caller may pass
    the same group twice).
    """
    from rich.markup import escape

    def _escape(obj, *names):
        if getattr(obj, "_drumpiv_help_escaped", False):
            return
        for name in names:
            text = getattr(obj, name, None)
            if isinstance(text, str):
                setattr(obj, name, escape(text))
        obj._drumpiv_help_escaped = True

    _escape(group, "help", "short_help", "epilog")
    for cmd in group.commands.values():
        _escape(cmd, "help", "short_help", "epilog")
        for param in cmd.params:
            _escape(param, "help")


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
    debug: bool = typer.Option(False, "--debug", callback=_set("debug"), help=_HELP_DEBUG),
    quiet: bool = typer.Option(False, "-q", "--quiet", callback=_set("quiet"), help=_HELP_QUIET),
    verbose: int = typer.Option(0, "-v", "--verbose", count=True, callback=_set("verbose"),
                                help=_HELP_VERBOSE),
) -> None:
    """drumpiv command line."""


# Context managers a command holds until it returns (output locks); main() closes them.
_HELD = contextlib.ExitStack()


def json_mode(on: bool) -> None:
    """``--json``: the results go to stdout as one JSON object (:func:`print_json`), so the
    tables and progress bars are silenced there; errors and warnings still go to stderr."""
    if on:
        console.quiet = True


def print_json(obj) -> None:
    """One JSON object on one line of stdout (NaN as null: JSON has none)."""
    import json

    from drumpiv.io import to_jsonable

    sys.stdout.write(json.dumps(to_jsonable(obj), sort_keys=False) + "\n")
    sys.stdout.flush()


JSON_HELP = ("Print the summary as one JSON object on stdout (what the output files say, "
             "warnings with their codes) instead of the tables.")


def hold(cm):
    """Enter ``cm`` now and keep it until the command ends (``main`` exits it); its value."""
    return _HELD.enter_context(cm)


def release_held() -> None:
    """Exit what :func:`hold` entered (``main`` calls this when a command ends)."""
    _HELD.close()


_OS_HINTS = {
    errno.EACCES: "no permission to write there: choose another --out or change its permissions",
    errno.EPERM: "no permission to write there: choose another --out or change its permissions",
    errno.EROFS: "the file system is read-only: choose another --out",
    errno.ENOENT: "it does not exist (was it moved or removed while drumpiv ran?)",
    errno.ENOTDIR: "a part of the path is a file, not a folder",
    errno.EISDIR: "it is a folder, where a file was expected",
    errno.ENOSPC: "the disk is full",
    errno.EDQUOT: "the disk quota is exceeded",
}


def describe_os_error(exc: OSError) -> str:
    """One line for a file-system error: the path, the system's reason, what to do."""
    where = exc.filename or ""
    reason = exc.strerror or str(exc)
    hint = _OS_HINTS.get(exc.errno, "")
    text = f"{where}: {reason}" if where else reason
    if hint:
        text += f" ({hint})"
    return (text + ". Files already written are complete (each is written whole or not at all); "
            "the run is not marked finished.")


def not_built(command: str, issue: str) -> None:
    """Refuse a command that is not built yet, plainly, with exit code 2 and no output."""
    raise UsageError(f"`drumpiv {command}` is not built yet ({issue}); nothing was written.")


def debug_requested(argv: list[str] | None = None) -> bool:
    """Whether ``--debug`` was given anywhere on the command line (before or after the command)."""
    argv = sys.argv[1:] if argv is None else argv
    return "--debug" in argv or _VERBOSITY["debug"]
