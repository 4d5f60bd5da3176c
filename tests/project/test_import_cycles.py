"""No import circles between the project's modules (`crlb` and `replay`).

Every module is parsed with `ast` (nothing is imported), and the graph of imports between
project modules is built from every import statement, at module level and inside functions
and classes alike: a function-level import only defers a circle to the first call, it does
not remove it. The test fails naming each circle, as a path A -> B -> ... -> A.

How an import statement becomes edges:
- relative imports are resolved against the importing module's package;
- `from pkg import name` imports the submodule `pkg.name` when there is one, else `pkg`
  itself (its `__init__`);
- importing `a.b.c` also runs the `__init__` of the packages `a` and `a.b`: those count as
  imported too, except the packages the importing module is itself inside (Python has
  imported them before the module, so no circle can go through them);
- imports under `if TYPE_CHECKING:` do not count: they never run, so they cannot make a
  runtime circle, and they are the standard way for an annotation to name a type from a
  module that imports this one.
"""
from __future__ import annotations

import ast
from collections.abc import Iterable
from pathlib import Path

from repo import ROOT

PACKAGES = ("crlb", "replay")


def module_files(root: Path, packages: Iterable[str] = PACKAGES) -> dict[str, Path]:
    """Dotted module name -> source file, for every module of `packages` under `root`."""
    files = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            files[".".join(parts)] = path
    return files


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _import_nodes(tree: ast.AST) -> Iterable[ast.Import | ast.ImportFrom]:
    """Every import statement of `tree` that can run: all but the bodies of `if TYPE_CHECKING:`
    (their `else:` branches can run, so they count)."""
    stack: list[ast.AST] = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        elif isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
        else:
            stack.extend(ast.iter_child_nodes(node))


def _targets(module: str, is_package: bool, node: ast.Import | ast.ImportFrom, modules: set[str]) -> set[str]:
    """The project modules that one import statement of `module` imports directly."""
    named: set[str] = set()
    if isinstance(node, ast.Import):
        named.update(alias.name for alias in node.names)
    else:
        if node.level:
            package = module.split(".") if is_package else module.split(".")[:-1]
            base = package[:len(package) - (node.level - 1)]
            source = ".".join(base + ([node.module] if node.module else []))
        else:
            source = node.module or ""
        for alias in node.names:
            sub = f"{source}.{alias.name}"
            named.add(sub if sub in modules else source)
    own = module if is_package else module.rpartition(".")[0]
    targets = set()
    for name in named:
        parts = name.split(".")
        for k in range(1, len(parts) + 1):
            target = ".".join(parts[:k])
            inside = own == target or own.startswith(target + ".")
            if target in modules and target != module and (k == len(parts) or not inside):
                targets.add(target)
    return targets


def import_graph(root: Path, packages: Iterable[str] = PACKAGES) -> dict[str, set[str]]:
    """Module -> the project modules it imports (see the module docstring)."""
    files = module_files(root, packages)
    modules = set(files)
    graph: dict[str, set[str]] = {}
    for module, path in files.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        is_package = path.name == "__init__.py"
        graph[module] = set()
        for node in _import_nodes(tree):
            graph[module] |= _targets(module, is_package, node, modules)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One circle through each strongly connected group of more than one module (Tarjan's
    algorithm), as a path [A, B, ..., A]; sorted, so the report is stable."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    groups: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(_circle(graph, group) for group in groups)


def _circle(graph: dict[str, set[str]], group: list[str]) -> list[str]:
    """A shortest circle from the group's first module back to it, inside the group."""
    start, members = group[0], set(group)
    paths = {start: [start]}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & members):
                if w == start:
                    return paths[v] + [start]
                if w not in paths:
                    paths[w] = paths[v] + [w]
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"no circle in {group}")


def test_no_module_imports_itself_through_others():
    found = cycles(import_graph(ROOT))
    assert not found, "import circles:\n" + "\n".join(" -> ".join(c) for c in found)


def test_the_graph_sees_every_kind_of_import(tmp_path):
    """A small package with two circles made of the kinds of edge the docstring lists, and
    imports that must not count: the graph has exactly the edges built, and the circles
    found are exactly the two."""
    pkg = tmp_path / "pkg"
    for sub in ("sub", "x"):
        (pkg / sub).mkdir(parents=True)
    sources = {
        "__init__.py": "from .a import A\n",
        "a.py": "def f():\n    from .sub import c\n\n\nA = 1\n",            # function level, a submodule
        "sub/__init__.py": "",
        "sub/c.py": "from .. import a as _a\n",                               # relative, two levels up
        "x/__init__.py": "from ..d import D\n",
        "x/y.py": "import pkg.x.w\n",                                        # not its own package pkg.x
        "x/w.py": "",
        "d.py": "import pkg.x.y\n\nD = 1\n",                                 # runs pkg/x/__init__ too
        "e.py": "from pkg import A\n",                                        # a name of pkg's __init__
        "b.py": "from typing import TYPE_CHECKING\n\nif TYPE_CHECKING:\n    from . import a\n",
        "f.py": "import typing\n\nif typing.TYPE_CHECKING:\n    pass\nelse:\n    import pkg.b\n",
    }
    for name, text in sources.items():
        (pkg / name).write_text(text)
    graph = import_graph(tmp_path, ["pkg"])
    assert graph == {
        "pkg": {"pkg.a"}, "pkg.a": {"pkg.sub", "pkg.sub.c"}, "pkg.sub": set(), "pkg.sub.c": {"pkg.a"},
        "pkg.x": {"pkg.d"}, "pkg.x.y": {"pkg.x.w"}, "pkg.x.w": set(), "pkg.d": {"pkg.x", "pkg.x.y"}, "pkg.e": {"pkg"},
        "pkg.b": set(), "pkg.f": {"pkg.b"},
    }
    assert cycles(graph) == [["pkg.a", "pkg.sub.c", "pkg.a"], ["pkg.d", "pkg.x", "pkg.d"]]
