"""User-facing errors and the exit codes of DESIGN.md §7.

Raise one of these for any problem with the user's input or environment; the
CLI prints the message on one line and exits with the code. Anything else that
escapes is a bug (exit 1).
"""
from __future__ import annotations


class SurveyReplayError(Exception):
    """Base class: a problem the user can fix. `exit_code` per DESIGN.md §7."""

    exit_code = 1


class UsageError(SurveyReplayError):
    """Bad option or value (exit 2)."""

    exit_code = 2


class InputError(SurveyReplayError):
    """Input cannot be read: missing, unreadable, corrupt, unsupported (exit 3)."""

    exit_code = 3


class MissingDataError(SurveyReplayError):
    """Input read, but it lacks what the analysis needs (exit 4)."""

    exit_code = 4


class OutputError(SurveyReplayError):
    """An output cannot be written (exit 5)."""

    exit_code = 5
