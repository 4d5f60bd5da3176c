"""User-facing errors and the exit codes of the command line (docs/exit-codes.md).

Raise one of these for any problem with the user's input or environment; the
CLI prints the message on one line and exits with the code. Anything else that
escapes is a bug (exit 1).
"""
from __future__ import annotations


class SurveyReplayError(Exception):
    """Base class: a problem the user can fix. `exit_code` per docs/exit-codes.md."""

    exit_code = 1


class UsageError(SurveyReplayError):
    """Bad option or value (exit 2)."""

    exit_code = 2


class ConfigError(UsageError):
    """A configuration value is invalid (exit 2).

    `field` names the configuration field (e.g. "fov_deg", "topics.dvl"); `problem` says what
    is wrong with it. Only the command line knows which flag sets a field: it re-raises the
    error as a UsageError naming the flag (`for_option`).
    """

    def __init__(self, field: str, problem: str) -> None:
        self.field = field
        self.problem = problem
        super().__init__(f"{field} {problem}")

    def for_option(self, option: str) -> UsageError:
        """The same error worded for the command line: `option` in place of the field."""
        return UsageError(f"{option} {self.problem}")


class InputError(SurveyReplayError):
    """Input cannot be read: missing, unreadable, corrupt, unsupported (exit 3)."""

    exit_code = 3


class MissingDataError(SurveyReplayError):
    """Input read, but it lacks what the analysis needs (exit 4)."""

    exit_code = 4


class OutputError(SurveyReplayError):
    """An output cannot be written (exit 5)."""

    exit_code = 5
