"""frtc_data's imports go one way: no module cycles, the CLI on top, nothing from frtc_train.

Read from the source (every ``import`` statement, also those inside functions), so a lazy
import that dodges a cycle at run time still counts as an arrow.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2] / "frtc_data"

KNOWN_PACKAGE_CYCLES: set[frozenset[str]] = set()  # none: keep it that way


def _modules() -> dict[str, Path]:
    out = {}
    for path in ROOT.rglob("*.py"):
        parts = path.relative_to(ROOT.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """frtc modules that ``name`` imports (its own parent packages left out)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, base] if base else parts)
            names = [f"{base}.{alias.name}" for alias in node.names]
            targets = [n if n in modules else base for n in names]
        else:
            continue
        for target in targets:
            if target.startswith("frtc_train"):
                found.add(target)
                continue
            while target and target not in modules:
                target = target.rpartition(".")[0]
            if target and target != name and not name.startswith(target + "."):
                found.add(target)
    return found


@functools.cache
def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one node (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in graph:
                    continue
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    out.append(sorted(component))
    return out


def _subpackage(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_the_cycle_finder_finds_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(graph) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_module_imports_another_that_imports_it_back():
    assert _cycles(_graph()) == []


def test_subpackages_import_one_way():
    graph = _graph()
    arrows = {
        (_subpackage(a), _subpackage(b))
        for a, targets in graph.items()
        for b in targets
        if b.startswith("frtc_data") and _subpackage(a) != _subpackage(b)
    }
    both_ways = {frozenset(pair) for pair in arrows if pair[::-1] in arrows}
    assert both_ways <= KNOWN_PACKAGE_CYCLES, sorted(map(sorted, both_ways))


def test_the_cli_is_on_top_and_frtc_train_is_never_imported():
    graph = _graph()
    for module, targets in graph.items():
        assert not any(t.startswith("frtc_train") for t in targets), module
        if _subpackage(module) != "cli":
            assert not any(_subpackage(t) == "cli" for t in targets), module
