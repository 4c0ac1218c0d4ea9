"""The import graph of the sb3_alix modules (every ``import`` statement, also those inside functions)
has no cycle, neither between modules nor between the subpackages / top-level modules of sb3_alix
(``sb3_alix.evaluation`` importing ``sb3_alix.runs.sweep`` while ``sb3_alix.runs.sweep`` imports from
``sb3_alix.evaluation`` is a cycle there). The run subsystem ``sb3_alix.runs`` sits on top: no other
module imports from it, except the package root."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "sb3_alix"


def module_names() -> dict[str, Path]:
    names = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        names[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return names


def import_graph() -> dict[str, set[str]]:
    """``{module: sb3_alix modules it imports}``; ``from a import b`` counts ``a.b`` when that is a module."""
    modules = module_names()
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*anchor, base] if base else anchor)
                targets = [
                    f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
                    for alias in node.names
                ]
            else:
                continue
            graph[name] |= {target for target in targets if target in modules and target != name}
    return graph


def package_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """``graph`` with every module merged into its first level under sb3_alix (``sb3_alix.evaluation``)."""

    def top(module: str) -> str:
        return ".".join(module.split(".")[:2])

    merged: dict[str, set[str]] = {}
    for module, targets in graph.items():
        merged.setdefault(top(module), set()).update(top(t) for t in targets if top(t) != top(module))
    return merged


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle as a list of modules (first == last), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for target in sorted(graph[node]):
            if state.get(target) == 1:
                return [*path[path.index(target) :], target]
            if target not in state and (cycle := visit(target)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_find_cycle_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_sb3_alix_import_graph_has_no_cycle():
    graph = import_graph()
    packages = package_graph(graph)
    for name, g in (("modules", graph), ("subpackages", packages)):
        print(f"sb3_alix import graph of {name}: {len(g)} nodes, {sum(map(len, g.values()))} edges")
    assert len(graph) > 30 and sum(map(len, graph.values())) > 50  # the graph was read
    assert "sb3_alix.layout" in graph["sb3_alix.evaluation.report"]  # edges across subpackages are read
    for g in (graph, packages):
        assert find_cycle(g) is None, f"import cycle: {' -> '.join(find_cycle(g))}"


def test_only_the_package_root_imports_the_run_subsystem():
    graph = import_graph()
    importers = {
        module
        for module, targets in graph.items()
        if not module.startswith("sb3_alix.runs") and any(t.startswith("sb3_alix.runs") for t in targets)
    }
    assert importers <= {"sb3_alix"}, f"modules outside sb3_alix.runs importing it: {sorted(importers)}"
    assert any(t.startswith("sb3_alix.runs") for t in graph["sb3_alix.runs.train"])  # its own edges are read


def test_the_package_uses_no_mock():
    """The package integrates with rl-zoo3 through its seam (:mod:`sb3_alix.runs.zoo`), never by patching."""
    hits = [
        f"{path.relative_to(PACKAGE.parent)}:{number}"
        for path in sorted(PACKAGE.rglob("*.py"))
        for number, line in enumerate(path.read_text().splitlines(), 1)
        if "mock" in line
    ]
    assert not hits, f"mock in the package: {hits}"
