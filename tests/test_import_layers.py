"""Arrows one way: no import cycle between frtc_train's subpackages, no frtc_data -> frtc_train.

Every ``import`` statement counts, also the ones inside functions and ``TYPE_CHECKING`` blocks
(a lazy import hides a cycle, it does not remove it). Plugin registries that name modules as
strings (``TASK_MODULES``, the backend registries) are not imports.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# README's "Project layout": a package imports only the packages before it here
LAYERS = [
    "recipe", "trainer", "policies", "adapter", "runtime", "simeval", "serving", "cli", "demo",
    "testing",
]  # fmt: skip


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@functools.cache
def _imports(path: Path) -> frozenset[str]:
    """Absolute names of every module ``path`` imports (relative imports resolved)."""
    tree = ast.parse(path.read_text(), str(path))
    package = _module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join([*base, *([node.module] if node.module else [])])
            found.add(module)
            found.update(f"{module}.{alias.name}" for alias in node.names)
    return frozenset(found)


def _unit(module: str) -> str | None:
    """``frtc_train.simeval.loop`` -> ``frtc_train.simeval``; other packages -> None."""
    parts = module.split(".")
    if parts[0] != "frtc_train" or len(parts) < 2:
        return None
    return ".".join(parts[:2])


def _units() -> set[str]:
    return {
        name
        for path in (ROOT / "frtc_train").iterdir()
        if (name := _unit(_module_name(path))) is not None
        and (path.suffix == ".py" or (path / "__init__.py").is_file())
    }


@functools.cache
def subpackage_graph() -> dict[str, set[str]]:
    """frtc_train subpackage -> the frtc_train subpackages its modules import."""
    units = _units()
    graph: dict[str, set[str]] = {u: set() for u in units}
    for path in (ROOT / "frtc_train").rglob("*.py"):
        source = _unit(_module_name(path))
        if source is None:
            continue
        for name in _imports(path):
            target = _unit(name)
            if target in units and target != source:
                graph[source].add(target)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a path ``[a, b, ..., a]``, or None when it is acyclic."""
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_find_cycle_finds_cycles_and_passes_layers():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


def test_imports_resolve_relative_and_lazy_imports():
    graph = subpackage_graph()
    assert "frtc_train.trainer" in graph["frtc_train.cli"]  # cli/train.py imports it lazily
    assert "frtc_train.adapter" in graph["frtc_train.simeval"]


def test_frtc_train_subpackages_import_each_other_one_way():
    cycle = find_cycle(subpackage_graph())
    assert cycle is None, "import cycle between frtc_train subpackages: " + " -> ".join(cycle or [])


def test_packages_import_only_the_layers_above_them():
    graph = subpackage_graph()
    assert sorted(u.split(".")[1] for u in graph) == sorted(LAYERS), "README layout: add it"
    upward = sorted(
        f"{a} imports {b}"
        for a, targets in graph.items()
        for b in targets
        if LAYERS.index(b.split(".")[1]) > LAYERS.index(a.split(".")[1])
    )
    assert not upward, "imports against the layer order (README layout): " + "; ".join(upward)


def test_frtc_data_never_imports_frtc_train():
    offenders = sorted(
        f"{path.relative_to(ROOT)} imports {name}"
        for path in (ROOT / "frtc_data").rglob("*.py")
        for name in _imports(path)
        if name == "frtc_train" or name.startswith("frtc_train.")
    )
    assert not offenders, "frtc_data must stay below frtc_train: " + "; ".join(offenders)
