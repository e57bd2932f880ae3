"""Exceptions that carry a message meant for the user.

The command line turns :class:`InputError` into a one-line message and exit code 1
(the input could not be analysed); :class:`UsageError` into exit code 2 (bad usage).
Anything else is a bug and shows a traceback only with ``--debug``.
"""


class DrumpivError(Exception):
    """Base class of errors whose message is written for the user."""

    exit_code = 1


class InputError(DrumpivError):
    """The input (file, video, profile, parameters) cannot be analysed; the message says why."""

    exit_code = 1


class UsageError(DrumpivError):
    """The command was called wrongly (incompatible options, a command not built yet)."""

    exit_code = 2


class NotRollingError(InputError):
    """A video is not in the rolling regime: the profile and the fit are refused.

    ``runs`` holds what was measured (the per-video results), so that the caller can still
    write the surface series: the regime gate is for the model, not for the surface.
    """

    def __init__(self, message: str, runs=()):
        super().__init__(message)
        self.runs = list(runs)
