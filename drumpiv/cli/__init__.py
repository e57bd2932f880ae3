"""The command line ``drumpiv``: one module per command, all on one typer app.

Each command parses its options, converts rpm and degrees to SI at once, calls the library
(:mod:`drumpiv.pipeline`, :mod:`drumpiv.campaign`, :mod:`drumpiv.dem` ...) and prints what it
gives; no science here. :func:`main` maps errors to exit codes (1 bad input, 2 bad usage) and
keeps tracebacks for ``--debug``. The library is imported inside the commands, so that
``drumpiv --help`` loads none of it.
"""

from __future__ import annotations

import sys

import typer
from rich.markup import escape

from drumpiv.cli import (  # noqa: F401  (each module registers its command on the app)
    analyze,
    batch,
    calibrate,
    fit,
    init,
    render,
    simulate,
    synth,
)
from drumpiv.cli._app import (
    app,
    debug_requested,
    describe_os_error,
    err_console,
    hoist_common_options,
    install_common_options,
    release_held,
    reset_verbosity,
)
from drumpiv.errors import DrumpivError

__all__ = ["app", "main"]


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; map user-facing errors to exit codes (1 bad input, 2 bad usage)."""
    argv = hoist_common_options(sys.argv[1:] if argv is None else list(argv))
    reset_verbosity()  # each call starts from the defaults (tests and scripts call main() often)
    debug = debug_requested(argv)
    command = install_common_options(typer.main.get_command(app))
    try:
        command.main(args=argv, prog_name="drumpiv", standalone_mode=True)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        return code
    except DrumpivError as exc:
        if debug:
            raise
        # escaped: a message quotes the user's input, which may hold [brackets]
        err_console.print(f"[bold red]error:[/bold red] {escape(str(exc))}", highlight=False)
        return exc.exit_code
    except KeyboardInterrupt:
        err_console.print("[yellow]interrupted[/yellow]")
        return 130
    except OSError as exc:  # the file system refused (read-only, vanished, full): say which
        if debug:
            raise
        err_console.print(f"[bold red]error:[/bold red] {escape(describe_os_error(exc))}",
                          highlight=False)
        return 1
    except Exception as exc:  # a bug, not a bad input: say so, keep the traceback for --debug
        if debug:
            raise
        what = escape(str(exc).rstrip("."))
        hint = ("Re-run with --debug for the traceback, and please report it.")
        if type(exc).__name__ == "BrokenProcessPool":  # a worker died: say where to look first
            hint = ("A worker process died: if a message above says drumpiv was started again "
                    "inside a worker, your script needs `if __name__ == \"__main__\":`; "
                    "otherwise the machine may be out of memory (try --jobs 1). " + hint)
        err_console.print(  # one line, as every message (see drumpiv.cli._app.LineConsole)
            f"[bold red]internal error:[/bold red] {type(exc).__name__}: {what}. {hint}",
            highlight=False,
        )
        return 1
    finally:
        release_held()
    return 0


def _entry() -> None:
    """The ``drumpiv`` console script: :func:`main`, once the script is marked as this
    package's ``__main__`` (:func:`_mark_main_as_package`)."""
    _mark_main_as_package()
    _exit(main())


def _exit(code: int) -> None:
    """End the process with ``code`` once everything it wrote is out, without the
    interpreter's teardown.

    The command has returned: its files are closed and renamed, its pool shut down. What is
    left are the ``atexit`` handlers (logging's flush, multiprocessing's, a coverage run's),
    run here, and the interpreter's finalisation: freeing every module of numpy, pandas,
    xarray, matplotlib and numba one by one, 0.3-0.6 s at the end of every ``analyze``
    (measured after the last handler on a 720p run), which changes nothing a user sees. The
    threads still running are waited for first, as the interpreter would (the import thread
    of the outputs, :mod:`drumpiv.pipeline._output_imports`).
    """
    import atexit
    import os
    import threading

    try:
        for thread in threading.enumerate():
            if thread is not threading.main_thread() and not thread.daemon:
                thread.join()
        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):  # closed, or a broken pipe: nothing more to say
                pass
        os._exit(code if isinstance(code, int) else 1)


def _mark_main_as_package() -> None:
    """Name the running console script ``drumpiv.cli.__main__`` for multiprocessing.

    A worker started by fork server or spawn re-runs the parent's main script before its first
    task (:func:`multiprocessing.spawn.prepare`), unless the parent's ``__main__`` was a
    package's ``__main__`` module (as with ``python -m drumpiv.cli``): for the console script
    that meant ``from drumpiv.cli import _entry`` in every worker of ``analyze``, typer, rich
    and the nine command modules (~100 modules, 0.05-0.13 s of CPU per worker), which no task
    uses. The script holds nothing a task needs. Left alone when ``__main__`` already has a
    module spec (``python -m``) or is not a file (the interpreter's prompt, ``-c``).
    """
    from importlib.machinery import ModuleSpec

    main_module = sys.modules.get("__main__")
    if (main_module is not None and getattr(main_module, "__spec__", None) is None
            and getattr(main_module, "__file__", None)):
        main_module.__spec__ = ModuleSpec("drumpiv.cli.__main__", None)
