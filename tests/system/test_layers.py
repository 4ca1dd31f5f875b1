"""The package graph of DESIGN.md §2: imports flow one way, with no cycles and no hidden
function-local imports (only the optional extras are imported where they are used)."""

from __future__ import annotations

import ast
from graphlib import CycleError, TopologicalSorter
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("optctl", "planning", "perception", "robot_io")
#: layer of each package group; a module imports its own group and lower layers only
LAYERS = {"optctl.core": 0, "perception": 1, "robot_io": 1, "planning": 2,
          "optctl.control": 3, "optctl.app": 4}
#: imported inside the function that needs them, so a core install runs without them
OPTIONAL_EXTRAS = ("matplotlib", "foxglove", "cvxpy", "pyastar2d")


def group_of(module: str) -> str:
    if module in ("optctl", "optctl.__main__"):  # the entry point belongs to the application
        return "optctl.app"
    for group in sorted(LAYERS, key=len, reverse=True):
        if module == group or module.startswith(group + "."):
            return group
    raise KeyError(module)


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def resolve(module: str, node: ast.ImportFrom | ast.Import, is_package: bool) -> list[str]:
    """Project modules an import statement names (``from pkg import module`` included)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name.split(".")[0] in PACKAGES]
    if node.level:
        base = module.split(".")[: len(module.split(".")) - node.level + (1 if is_package
                                                                              else 0)]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    if target.split(".")[0] not in PACKAGES:
        return []
    names = [target]
    for alias in node.names:
        candidate = REPO / Path(*f"{target}.{alias.name}".split("."))
        if candidate.with_suffix(".py").is_file() or (candidate / "__init__.py").is_file():
            names.append(f"{target}.{alias.name}")
    return names


def scan():
    """(module -> imported project modules, [(module, line, text) of local imports])."""
    graph: dict[str, set[str]] = {}
    local: list[tuple[str, int, str]] = []
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            module = module_name(path)
            tree = ast.parse(path.read_text(), filename=str(path))
            imports: set[str] = set()

            def visit(node, in_function, module=module, path=path, imports=imports):
                for child in ast.iter_child_nodes(node):
                    inner = in_function or isinstance(child, (ast.FunctionDef,
                                                              ast.AsyncFunctionDef))
                    if isinstance(child, (ast.Import, ast.ImportFrom)):
                        named = ([a.name for a in child.names] if isinstance(child, ast.Import)
                                 else [child.module or ""])
                        optional = any(n.split(".")[0] in OPTIONAL_EXTRAS for n in named)
                        if in_function and not optional:
                            local.append((module, child.lineno, ast.unparse(child)))
                        if not in_function:
                            imports.update(resolve(module, child,
                                                   path.name == "__init__.py"))
                    visit(child, inner)

            visit(tree, False)
            graph[module] = {m for m in imports if m != module}
    return graph, local


GRAPH, LOCAL_IMPORTS = scan()


def violations(graph: dict[str, set[str]]) -> list[str]:
    """Imports against the layers (perception and robot_io, one layer, import neither)."""
    against = []
    for module, imports in graph.items():
        own = group_of(module)
        for imported in imports:
            other = group_of(imported)
            if other != own and LAYERS[other] >= LAYERS[own]:
                against.append(f"{module} imports {imported} ({own} may not import {other})")
    return sorted(against)


def cycle(graph: dict[str, set[str]]) -> list[str] | None:
    try:
        tuple(TopologicalSorter(graph).static_order())
    except CycleError as error:
        return list(error.args[1])
    return None


def test_imports_flow_one_way_through_the_layers():
    assert not violations(GRAPH), "\n".join(violations(GRAPH))


def test_there_is_no_import_cycle():
    found = cycle(GRAPH)
    assert found is None, f"import cycle: {' -> '.join(found)}"


def test_no_function_local_imports_but_the_optional_extras():
    assert not LOCAL_IMPORTS, "\n".join(f"{m}:{line}: {text}" for m, line, text in LOCAL_IMPORTS)


def test_the_checks_catch_upward_peer_and_cyclic_imports():
    graph = {"planning.planner": {"optctl.control.steering", "optctl.core.bus"},
             "perception.fusion": {"robot_io.ros"},
             "optctl.control.steering": {"planning.planner"}}
    assert violations(graph) == [
        "perception.fusion imports robot_io.ros (perception may not import robot_io)",
        "planning.planner imports optctl.control.steering (planning may not import "
        "optctl.control)"]
    assert set(cycle(graph)) == {"planning.planner", "optctl.control.steering"}
    assert cycle({"optctl.app.cli": {"optctl.core.bus"}, "optctl.core.bus": set()}) is None
