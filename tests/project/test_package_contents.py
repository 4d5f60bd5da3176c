"""What the wheel installs: the packages pyproject.toml selects, with their type-hint markers,
and none of the development tooling (fuzzing, the lock scripts), which lives in devtools/.

The file list is built the way setuptools builds it from pyproject's `[tool.setuptools]` tables
(packages.find, namespace packages by default, then package-data), without running a build:
a build needs setuptools >= 77 in the environment and writes into the source tree."""
from __future__ import annotations

import re
import tomllib
from pathlib import Path

from setuptools import find_namespace_packages, find_packages

from repo import ROOT


def _installed_files() -> list[str]:
    """Paths relative to the repository root of every file the wheel would install."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    find = config["packages"]["find"]
    finder = find_namespace_packages if find.get("namespaces", True) else find_packages
    packages = finder(where=str(ROOT / find.get("where", ["."])[0]), include=find.get("include", ("*",)),
                      exclude=find.get("exclude", ()))
    files: set[str] = set()
    for package in packages:
        folder = ROOT / package.replace(".", "/")
        files.update(str(p.relative_to(ROOT)) for p in folder.glob("*.py"))
        for pattern in config.get("package-data", {}).get(package, []):
            files.update(str(p.relative_to(ROOT)) for p in folder.glob(pattern) if p.is_file())
    return sorted(files)


def test_the_wheel_holds_the_two_packages_and_the_simulator() -> None:
    files = _installed_files()
    assert {f.split("/")[0] for f in files} == {"crlb", "replay"}
    for needed in ("replay/cli.py", "crlb/__init__.py", "replay/sim/mission.py", "replay/sim/writers.py"):
        assert needed in files


def test_no_development_tooling_is_installed() -> None:
    files = _installed_files()
    tooling = [f for f in files if f.startswith("devtools/") or Path(f).stem in ("mutants", "harness")]
    assert tooling == []


def test_the_packages_ship_their_type_hint_markers() -> None:
    files = _installed_files()
    assert "replay/py.typed" in files and "crlb/py.typed" in files
    assert (ROOT / "replay" / "py.typed").is_file() and (ROOT / "crlb" / "py.typed").is_file()


def test_the_installed_packages_never_import_devtools() -> None:
    """An installed survey-replay has no devtools to import: such an import would fail for users."""
    importing = [f for f in _installed_files() if f.endswith(".py") and
                 re.search(r"^\s*(from|import)\s+devtools\b", (ROOT / f).read_text(), re.M)]
    assert importing == []
