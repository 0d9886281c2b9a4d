"""The package's structure: its import graph has no circle, the package's own modules are imported at the top
of a module (the CLI defers them for a fast --help), and the kinds of motion have one table."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import networkx as nx
import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "waamopt"
DEFERRING = {"waamopt.cli"}  # imports inside its commands: `waamopt --help` loads nothing heavy


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imported(node: ast.AST, name: str, is_package: bool, known: set) -> list[str]:
    """The package's own modules an import statement loads (a `from X import y` of a submodule y: X.y)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name.split(".")[0] == "waamopt"]
    if not isinstance(node, ast.ImportFrom):
        return []
    if node.level:
        base = name.split(".") if is_package else name.split(".")[:-1]
        base = base[: len(base) - (node.level - 1)]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    if target.split(".")[0] != "waamopt":
        return []
    submodules = [f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in known]
    return submodules if node.module is None else [target] + submodules  # `from . import a`: just a


def import_graph(local: bool = False) -> nx.DiGraph:
    """Module -> the package's modules it imports: at module level (TYPE_CHECKING blocks included: a type hint
    is a dependency), or with local=True only the imports inside functions and classes."""
    found = modules()
    graph = nx.DiGraph()
    graph.add_nodes_from(found)
    for name, path in found.items():
        tree = ast.parse(path.read_text(), str(path))
        top = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                continue
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.Import, ast.ImportFrom)) and not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                    top.add(id(child))
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)) and (id(node) in top) != local:
                for target in imported(node, name, path.name == "__init__.py", set(found)):
                    if target != name and target in found:
                        graph.add_edge(name, target, line=node.lineno)
    return graph


def test_the_import_graph_has_no_circle():
    graph = import_graph()
    circles = list(nx.simple_cycles(graph))
    assert not circles, "import circles: " + "; ".join(" -> ".join(c + [c[0]]) for c in circles[:5])


def test_the_package_imports_its_own_modules_at_the_top():
    local = import_graph(local=True)
    hidden = [(a, b, local.edges[a, b]["line"]) for a, b in local.edges if a not in DEFERRING]
    assert not hidden, "imports of the package's own modules inside functions: " + ", ".join(
        f"{a}:{line} -> {b}" for a, b, line in hidden)


def test_the_graph_reader_sees_a_circle(tmp_path, monkeypatch):
    """The checks above can fail: two modules that import each other (one behind TYPE_CHECKING) are a circle."""
    package = tmp_path / "waamopt"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "a.py").write_text("from .b import B\n")
    (package / "b.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .a import A\n"
                                  "def f():\n    from . import a\n")
    monkeypatch.setattr(__import__(__name__), "PACKAGE", package)
    assert list(nx.simple_cycles(import_graph())) != []
    assert ("waamopt.b", "waamopt.a") in import_graph(local=True).edges


KIND_FILTER = re.compile(r"""\.kind\s*(==|!=|in|not in)\s*[\("']+(weld|scan|move|approach|retract)\b""")


@pytest.mark.parametrize("path", sorted(PACKAGE.rglob("*.py")), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_motion_kinds_are_asked_not_spelt(path):
    """What a kind of motion is lives in MotionKind (paths.py); a plan's welds are `plan.welds()`."""
    offending = [f"{path.name}:{i}: {line.strip()}" for i, line in enumerate(path.read_text().splitlines(), 1)
                 if KIND_FILTER.search(line)]
    assert not offending, offending


def test_the_stages_import_each_other_without_a_circle():
    """The same one floor up: each stage (a folder of the package, or a module at its top) imports only stages
    below it (problem.py once imported the simulator's scenario files, whose stage imported the plan's)."""
    stage = lambda name: ".".join(name.split(".")[:2])
    graph = nx.DiGraph()
    for a, b in import_graph().edges:
        if stage(a) != stage(b):
            graph.add_edge(stage(a), stage(b))
    circles = list(nx.simple_cycles(graph))
    assert not circles, "stage circles: " + "; ".join(" -> ".join(c + [c[0]]) for c in circles[:5])
