"""The lock (requirements-lock.txt) pins every package the project installs, so a fresh clone
installs what the tests passed with, whatever was released since."""
from __future__ import annotations

import re
import tomllib

from packaging.requirements import Requirement

from repo import ROOT

LOCK = ROOT / "requirements-lock.txt"


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _locked() -> dict[str, str]:
    pins = {}
    for line in LOCK.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            assert "==" in line, f"{LOCK.name}: {line!r} is not an exact pin"
            name, version = line.split("==", 1)
            assert _canonical(name) not in pins, f"{LOCK.name}: {name} pinned twice"
            pins[_canonical(name)] = version
    return pins


def _declared() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    build = project["build-system"]["requires"]
    deps = project["project"]["dependencies"]
    extras = [r for reqs in project["project"]["optional-dependencies"].values() for r in reqs]
    reqs = [Requirement(r) for r in build + deps + extras]
    return [r for r in reqs if _canonical(r.name) != "survey-replay"]


def test_every_declared_requirement_is_pinned_within_its_range() -> None:
    pins = _locked()
    for req in _declared():
        name = _canonical(req.name)
        assert name in pins, f"{req.name} is declared in pyproject.toml but not in {LOCK.name}: run make lock"
        assert req.specifier.contains(pins[name], prereleases=True), \
            f"{LOCK.name} pins {req.name}=={pins[name]}, outside pyproject.toml's {req.specifier}"


def test_the_install_uses_the_lock() -> None:
    makefile = (ROOT / "Makefile").read_text()
    assert "PIP_CONSTRAINT=$(CURDIR)/$(LOCK)" in makefile and "LOCK   := requirements-lock.txt" in makefile
    assert (ROOT / ".ci" / "run").read_text().count("make test") == 1


def test_the_package_states_the_version_of_pyproject() -> None:
    import replay

    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert replay.__version__ == version
    assert f"## [{version}]" in (ROOT / "CHANGELOG.md").read_text(), "CHANGELOG.md has no entry for this version"
