"""The library's errors: one base, a subclass per kind of bad input.

Library code raises these; only the command line turns them into one line on
stderr and exit status 2.  Each message names the offending key, option, flag
or file and says how to fix it.  The subclasses also derive from the builtin
they refine (``ValueError``, ``KeyError``) so callers catching those keep working.
"""

from __future__ import annotations


class MpcTrackError(Exception):
    """Base of every error this toolkit raises on bad input."""


class ScenarioError(MpcTrackError, ValueError):
    """A scenario value is invalid.  ``key`` is the dotted path of the offending key."""

    def __init__(self, key: str, message: str):
        self.key = key
        super().__init__(f"{key}: {message}" if key else message)


class OptionError(MpcTrackError, ValueError):
    """A controller or experiment option is invalid; the message names the option."""


class UnknownSolverError(MpcTrackError, KeyError):
    """No registered solver has this name, or its dependencies are missing."""

    def __str__(self) -> str:  # KeyError quotes its message; we want it plain
        return str(self.args[0])


class PolicyFileError(MpcTrackError, ValueError):
    """A GPI policy file is missing, unreadable, of another format or solved for another problem."""


class GridError(MpcTrackError, ValueError):
    """A GPI grid specification is invalid."""


class ExperimentError(MpcTrackError, ValueError):
    """A comparison or sweep setting (seeds, workers, grid axes) is invalid."""
