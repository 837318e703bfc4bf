"""The package's layering contract: wings import only downward, `ppo` stands alone, and the import
graph (module-level and deferred imports alike) has no cycle.

    core  <-  sim  <-  agent  <-  experiments  <-  cli (the entry points; train.py, eval.py and
                                                   benchmarks/ sit above the package)
    ppo: a generic learner; imports nothing of the package outside `apex_jax.ppo`
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "apex_jax"
RANKS = {"core": 0, "sim": 1, "agent": 2, "experiments": 3, "cli": 4}
ROOT_MODULES = {"apex_jax", "apex_jax.maps"}  # the package and its compatibility alias: core only


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path, known: set[str]) -> set[str]:
    """Every apex_jax module `path` imports anywhere in its body (also inside functions)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [f"{node.module}.{alias.name}" for alias in node.names] + [node.module]
        else:
            continue
        for name in names:
            while name and name not in known:
                name = name.rpartition(".")[0]
            if name.startswith("apex_jax"):
                found.add(name)
    return found


def import_graph() -> dict[str, set[str]]:
    files = {module_name(path): path for path in PACKAGE.rglob("*.py")}
    known = set(files)
    return {name: imported_modules(path, known) - {name} for name, path in files.items()}


def wing(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in (*RANKS, "ppo") else None


def violations(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for module, targets in graph.items():
        for target in targets:
            here, there = wing(module), wing(target)
            if here == "ppo" and there != "ppo":
                bad.append(f"{module} -> {target} (ppo imports nothing else of the package)")
            elif module in ROOT_MODULES and there != "core":
                bad.append(f"{module} -> {target} (the package root re-exports core only)")
            elif here in RANKS and there in RANKS and RANKS[there] > RANKS[here]:
                bad.append(f"{module} -> {target} (upward: {here} -> {there})")
            elif here in RANKS and there is None and target not in ROOT_MODULES:
                bad.append(f"{module} -> {target} (outside the wings)")
    return sorted(bad)


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Cycles of the import graph, one per strongly connected component (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(node):
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in graph.get(node, ()):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_wings_import_only_downward():
    graph = import_graph()
    assert {wing(m) for m in graph} >= {"core", "sim", "agent", "experiments", "cli", "ppo"}
    assert not any(m.endswith(".__main__") for m in graph)  # every entry point is in `cli`
    assert violations(graph) == []


def test_the_import_graph_has_no_cycle():
    # An import of a.b.c is an edge to module a.b.c only; the package __init__ files Python runs
    # first re-export their own modules and import nothing above them.
    assert cycles(import_graph()) == []


def test_the_checker_sees_violations_and_cycles():
    graph = {
        "apex_jax.core.maps": {"apex_jax.sim.env"},
        "apex_jax.sim.env": {"apex_jax.core.maps"},
        "apex_jax.ppo.ppo": {"apex_jax.sim.env"},
        "apex_jax.cli.tasks": {"apex_jax.experiments.difficulty"},
        "apex_jax.sim.tasks.dataset": {"apex_jax.cli.tasks"},
    }
    assert violations(graph) == [
        "apex_jax.core.maps -> apex_jax.sim.env (upward: core -> sim)",
        "apex_jax.ppo.ppo -> apex_jax.sim.env (ppo imports nothing else of the package)",
        "apex_jax.sim.tasks.dataset -> apex_jax.cli.tasks (upward: sim -> cli)",
    ]
    assert cycles(graph) == [["apex_jax.core.maps", "apex_jax.sim.env"]]


def test_old_import_path_of_the_mapping_kernels():
    from apex_jax import maps
    from apex_jax.core import maps as core_maps

    assert maps is core_maps and callable(maps.update)


def test_public_modules_declare_all():
    """Every module (packages and the alias aside) lists its public API in __all__:
    each entry is defined there, and each public top-level function or class is listed."""
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.name == "__init__.py" or path == PACKAGE / "maps.py":
            continue
        tree = ast.parse(path.read_text())
        declared, defined = None, set()
        for node in tree.body:
            targets = (
                node.targets
                if isinstance(node, ast.Assign)
                else ([node.target] if isinstance(node, ast.AnnAssign) else [])
            )
            names = {n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)}
            if "__all__" in names:
                declared = set(ast.literal_eval(node.value))
            defined |= names
            if isinstance(node, ast.FunctionDef | ast.ClassDef):
                defined.add(node.name)
            if isinstance(node, ast.Import | ast.ImportFrom):  # re-exports
                defined |= {(alias.asname or alias.name).split(".")[0] for alias in node.names}
        assert declared is not None, f"{path} has no __all__"
        assert declared <= defined, f"{path}: __all__ names {sorted(declared - defined)} undefined"
        public = {
            node.name
            for node in tree.body
            if isinstance(node, ast.FunctionDef | ast.ClassDef) and not node.name.startswith("_")
        }
        assert public <= declared, f"{path}: {sorted(public - declared)} missing from __all__"
