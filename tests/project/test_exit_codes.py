"""One table of exit codes: docs/exit-codes.md lists exactly the codes the command line returns
(each user error class of replay/errors.py, a bug, an interrupt, success), and the summary in
`survey-replay --help` gives the same codes."""
from __future__ import annotations

import re

import pytest

import replay.commands.info as info_command
from replay import errors
from replay.cli import EPILOG, main

from repo import ROOT


def documented_codes() -> set[int]:
    """The first column of docs/exit-codes.md's table."""
    text = (ROOT / "docs" / "exit-codes.md").read_text()
    return {int(m) for m in re.findall(r"^\| (\d+) \|", text, flags=re.M)}


def error_classes() -> list[type[errors.SurveyReplayError]]:
    """Every user error class of replay.errors, the base included."""
    found, todo = [], [errors.SurveyReplayError]
    while todo:
        cls = todo.pop()
        found.append(cls)
        todo.extend(cls.__subclasses__())
    return found


def returned_code(monkeypatch: pytest.MonkeyPatch, exc: BaseException | None) -> int:
    """What `survey-replay info LOG` exits with when the command raises `exc` (None: returns)."""
    def run(args: object) -> int:
        if exc is not None:
            raise exc
        return 0

    monkeypatch.setattr(info_command, "run", run)
    return main(["info", "mission.mcap"])


def test_the_errors_module_has_user_errors():
    # InputError, MissingDataError, OutputError, UsageError, ConfigError at least.
    assert len(error_classes()) >= 6


def test_every_code_the_command_line_returns_is_in_the_table(monkeypatch, capsys):
    returned = {returned_code(monkeypatch, None)}
    for cls in error_classes():
        exc = cls("field", "problem") if cls is errors.ConfigError else cls("problem")
        code = returned_code(monkeypatch, exc)
        assert code == cls.exit_code
        returned.add(code)
    returned.add(returned_code(monkeypatch, KeyboardInterrupt()))
    returned.add(returned_code(monkeypatch, RuntimeError("a bug")))
    capsys.readouterr()
    assert returned == documented_codes()


def test_help_summarises_the_same_codes():
    codes = {int(c) for c in re.findall(r"^  (\d+) ", EPILOG, flags=re.M)}
    assert codes == documented_codes()
    assert "docs/exit-codes.md" in EPILOG
