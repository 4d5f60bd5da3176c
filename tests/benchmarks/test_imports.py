"""The benchmark scripts are not run by the suite (they are timed), but every name they import
from the project must exist: a moved module would otherwise only fail when someone measures."""
from __future__ import annotations

import ast
import importlib
import importlib.util

import pytest

from repo import ROOT

SCRIPTS = sorted((ROOT / "benchmarks").glob("*.py"))
PROJECT = ("crlb", "devtools", "replay")   # the packages and the development tooling


@pytest.mark.parametrize("script", SCRIPTS, ids=[s.name for s in SCRIPTS])
def test_project_imports_resolve(script) -> None:
    tree = ast.parse(script.read_text())
    checked = 0
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and (ROOT / "benchmarks" / f"{node.module}.py").exists():
            helper = ast.parse((ROOT / "benchmarks" / f"{node.module}.py").read_text())
            defined = {n.name for n in helper.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
            for alias in node.names:           # a shared helper of the benchmarks (benchmarks/_*.py)
                assert alias.name in defined, f"{script.name}: from {node.module} import {alias.name}"
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in PROJECT:
            module = importlib.import_module(node.module)
            for alias in node.names:
                assert hasattr(module, alias.name) or importlib.util.find_spec(f"{node.module}.{alias.name}"), \
                    f"{script.name}: from {node.module} import {alias.name}"
                checked += 1
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] in PROJECT:
                    importlib.import_module(alias.name)
                    checked += 1
    assert checked or script.name.startswith("_")
