"""The reference pages and the command line agree: every option of every sub-command is on the
page that documents it, and no page names an option the command does not have, in its options
tables or in the `survey-replay ...` command lines it quotes. The options come from the real
parsers (replay.cli.build_parsers), the names from the pages' text."""
from __future__ import annotations

import argparse
import re

import pytest

from replay.cli import COMMANDS, build_parsers

from repo import ROOT

#: The page holding each sub-command's options table.
PAGES = {"analyze": "docs/analyze.md", "info": "docs/logs.md", "design": "docs/design.md",
         "simulate": "docs/simulate.md", "batch": "docs/distributed.md"}
#: Every page that may quote a command line of the tool.
QUOTING = ["README.md", "CONTRIBUTING.md", "CHANGELOG.md", "sample_data/README.md",
           *(f"docs/{p.name}" for p in sorted((ROOT / "docs").glob("*.md")))]
OPTION = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")
TOP_LEVEL = {"--help", "--version"}


def option_strings(parser: argparse.ArgumentParser) -> set[str]:
    """The long options of a parser, aliases included, without --help."""
    # argparse lists its actions only in the attribute `_actions` (there is no public accessor).
    return {s for action in parser._actions for s in action.option_strings
            if s.startswith("--") and s != "--help"}


@pytest.fixture(scope="module")
def commands() -> dict[str, set[str]]:
    return {name: option_strings(p) for name, p in build_parsers()[1].items()}


def page(path: str) -> str:
    return (ROOT / path).read_text()


def named(text: str) -> set[str]:
    return set(OPTION.findall(text))


def test_every_command_has_a_page(commands):
    assert set(PAGES) == set(commands) == set(COMMANDS)


@pytest.mark.parametrize("command", sorted(PAGES))
def test_every_option_is_on_its_page(commands, command):
    # batch shares the analysis options: those are documented once, on the analysis page.
    own = commands[command] - (commands["analyze"] if command == "batch" else set())
    missing = own - named(page(PAGES[command]))
    assert not missing, f"{PAGES[command]} does not name {sorted(missing)} of `survey-replay {command}`"


def options_tables(text: str) -> list[str]:
    """The first cells of the rows of every table whose header's first cell is 'option'."""
    cells, in_table = [], False
    for line in text.splitlines():
        if not line.startswith("|"):
            in_table = False
            continue
        first = line.strip("|").split(" | ")[0].strip()
        if first == "option":
            in_table = True
        elif in_table and not set(first) <= {"-", " "}:
            cells.append(first)
    return cells


@pytest.mark.parametrize("command", sorted(PAGES))
def test_options_tables_name_only_real_options(commands, command):
    cells = options_tables(page(PAGES[command]))
    assert cells, f"{PAGES[command]} has no options table"
    unknown = named(" ".join(cells)) - commands[command]
    assert not unknown, (f"{PAGES[command]}'s options table names {sorted(unknown)}, which "
                         f"`survey-replay {command}` lacks")


def quoted_command_lines(text: str) -> list[str]:
    """`survey-replay ...` as code: inline code spans, and lines of fenced blocks (with their
    backslash continuations)."""
    lines = [m.group(1) for m in re.finditer(r"`((?:\S*/)?survey-replay [^`]*)`", text)]
    fenced = re.findall(r"^```[^\n]*\n(.*?)^```", text, flags=re.S | re.M)
    for block in fenced:
        for line in block.replace("\\\n", " ").splitlines():
            line = line.lstrip("$ ").split("#")[0]
            if re.match(r"(\S*/)?survey-replay ", line):
                lines.append(line)
    return lines


def command_of(line: str) -> str:
    words = line.split()[1:]
    return words[0] if words and words[0] in COMMANDS else "analyze"


@pytest.mark.parametrize("path", QUOTING)
def test_quoted_command_lines_use_real_options(commands, path):
    if not (ROOT / path).exists():
        pytest.skip(f"{path} does not exist")
    for line in quoted_command_lines(page(path)):
        unknown = named(line) - commands[command_of(line)] - TOP_LEVEL
        assert not unknown, f"{path}: `{line.strip()}` uses {sorted(unknown)}, unknown to " \
                            f"`survey-replay {command_of(line)}`"


def test_the_checks_see_what_they_check():
    # The readers above on a page of known content, so that a page they cannot parse does not
    # pass unseen.
    text = ("| option | meaning |\n| --- | --- |\n| `--out DIR`, `--no-rrd` | x |\n\n"
            "Run `survey-replay info LOG --json` or:\n\n```\n$ survey-replay design --d 0.1 \\\n"
            "    --h 0.2   # a comment --not-an-option\nrerun --other\n```\n")
    assert options_tables(text) == ["`--out DIR`, `--no-rrd`"]
    lines = quoted_command_lines(text)
    assert [command_of(li) for li in lines] == ["info", "design"]
    assert named(" ".join(lines)) == {"--json", "--d", "--h"}
