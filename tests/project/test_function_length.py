"""No function of the installed package is over 100 lines: a longer one does several jobs."""
from __future__ import annotations

import ast

from repo import ROOT

LIMIT = 100


def long_functions(source: str) -> list[tuple[str, int]]:
    """(name, length in lines) of every function or method longer than LIMIT."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            assert node.end_lineno is not None
            length = node.end_lineno - node.lineno + 1
            if length > LIMIT:
                found.append((node.name, length))
    return found


def test_the_check_sees_a_long_function() -> None:
    def source(body_lines: int) -> str:
        return "def f():\n" + "".join(f"    x{i} = {i}\n" for i in range(body_lines))

    assert long_functions(source(LIMIT)) == [("f", LIMIT + 1)]
    assert long_functions(source(LIMIT - 1)) == []


def test_no_function_of_the_package_is_over_the_limit() -> None:
    offenders = [f"{path.relative_to(ROOT)}: {name} ({length} lines)"
                 for package in ("crlb", "replay") for path in sorted((ROOT / package).rglob("*.py"))
                 for name, length in long_functions(path.read_text())]
    assert not offenders, "\n".join(offenders)
