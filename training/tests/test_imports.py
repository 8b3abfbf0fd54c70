"""The package's import graph is acyclic: every `import` / `from ... import` of a package module by another, at
module level or inside a function (an import inside a function must not hide a cycle), read with `ast`. Imports
under a module-level `if __name__ == "__main__":` run only when that module is the program (`python -m
adamesh_train.golden` forwarding to adamesh_train/__main__.py), never on import, so they are not edges. Library
modules import package modules at the top; every module imports."""
from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

PACKAGE_DIR = Path(__file__).resolve().parents[1] / "adamesh_train"


def _is_main_guard(node: ast.stmt) -> bool:
    t = node.test if isinstance(node, ast.If) else None
    return (isinstance(t, ast.Compare) and isinstance(t.left, ast.Name) and t.left.id == "__name__"
            and len(t.comparators) == 1 and isinstance(t.comparators[0], ast.Constant)
            and t.comparators[0].value == "__main__")


def modules(pkg_dir: Path) -> dict[str, tuple[Path, bool]]:
    """Dotted module name -> (file, is a package's __init__)."""
    out = {}
    for p in sorted(pkg_dir.rglob("*.py")):
        parts = [pkg_dir.name, *p.relative_to(pkg_dir).with_suffix("").parts]
        is_pkg = parts[-1] == "__init__"
        out[".".join(parts[:-1] if is_pkg else parts)] = (p, is_pkg)
    return out


def import_graph(pkg_dir: Path) -> dict[str, set[str]]:
    """Module -> the package modules it imports (a `from X import name` where X.name is a module imports that)."""
    mods = modules(pkg_dir)
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, (path, is_pkg) in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        here = mod.split(".") if is_pkg else mod.split(".")[:-1]
        stack = [n for n in tree.body if not _is_main_guard(n)]
        while stack:
            node = stack.pop()
            stack.extend(ast.iter_child_nodes(node))
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = ".".join(here[: len(here) - node.level + 1] + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            else:
                continue
            for t in targets:
                while t not in mods and "." in t:  # `import pkg.mod.attr` style: the longest module prefix
                    t = t.rsplit(".", 1)[0]
                if t in mods and t != mod:
                    graph[mod].add(t)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as [a, b, ..., a], or None (iterative depth-first search)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    for root in sorted(graph):
        if root in state:
            continue
        path, its = [root], [iter(sorted(graph[root]))]
        state[root] = 1
        while path:
            nxt = next(its[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                its.pop()
            elif state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            elif nxt not in state:
                state[nxt] = 1
                path.append(nxt)
                its.append(iter(sorted(graph.get(nxt, ()))))
    return None


def test_package_import_graph_is_acyclic():
    graph = import_graph(PACKAGE_DIR)
    assert len(graph) > 50 and graph["adamesh_train.pose.export"] >= {"adamesh_train.pose.gpt",
                                                                      "adamesh_train.common"}
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_cycle_check_sees_relative_function_level_imports(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .sub import b\n")
    (pkg / "sub" / "b.py").write_text("def f():\n    from ..a import x\n")
    (pkg / "c.py").write_text("import pkg.a\nif __name__ == '__main__':\n    from .sub.b import f\n")
    graph = import_graph(pkg)
    assert graph["pkg.a"] == {"pkg.sub.b"} and graph["pkg.sub.b"] == {"pkg.a"} and graph["pkg.c"] == {"pkg.a"}
    assert find_cycle(graph) in (["pkg.a", "pkg.sub.b", "pkg.a"], ["pkg.sub.b", "pkg.a", "pkg.sub.b"])
    (pkg / "sub" / "b.py").write_text("import json\n\n\ndef f():\n    from .. import __name__ as n\n")
    graph = import_graph(pkg)
    assert graph["pkg.sub.b"] == {"pkg"} and find_cycle(graph) is None


def test_library_modules_import_the_package_at_the_top():
    """Only the CLIs (`__main__.py`) import package modules when a subcommand needs them (torch loads slowly)."""
    late = []
    for mod, (path, _) in modules(PACKAGE_DIR).items():
        if mod.endswith(".__main__"):
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                late += [f"{mod}:{n.lineno}" for n in ast.walk(node) if isinstance(n, ast.ImportFrom)
                         and (n.level or (n.module or "").startswith(PACKAGE_DIR.name))]
    assert not late, f"package imports inside functions: {late}"


@pytest.mark.parametrize("name", sorted(modules(PACKAGE_DIR)))
def test_every_module_imports(name):
    importlib.import_module(name)
