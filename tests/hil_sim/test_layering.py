"""The virtual engine's layers: the model knows no bus, nothing imports in a circle, the runtime is
never imported (the two share only the DBC)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "hil_sim"
MODEL_MAY_IMPORT = ("hil_sim.model", "hil_sim.scenario", "hil_sim.diesel")
BUS_LIBRARIES = ("can", "cantools", "fastcrc")


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path) -> set[str]:
    """Every module ``path`` imports, TYPE_CHECKING blocks and function bodies included."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module is not None and node.level == 0:
            found.add(node.module)
    return found


MODULES = {module_name(path): imports_of(path) for path in PACKAGE.rglob("*.py")}


def within(name: str, packages: tuple[str, ...]) -> bool:
    return any(name == package or name.startswith(package + ".") for package in packages)


def internal_graph() -> dict[str, set[str]]:
    """hil_sim module -> the hil_sim modules it imports (a package import counts as its __init__)."""
    return {
        module: {name for name in imported if name in MODULES and name != module}
        for module, imported in MODULES.items()
    }


@pytest.mark.parametrize("module", sorted(m for m in MODULES if within(m, ("hil_sim.model",))))
def test_the_engine_model_imports_no_bus_code(module: str) -> None:
    outside = {
        name for name in MODULES[module] if name.startswith("hil_sim") and not within(name, MODEL_MAY_IMPORT)
    }
    assert not outside, f"{module} imports {sorted(outside)}"
    assert not {name for name in MODULES[module] if within(name, BUS_LIBRARIES)}


def test_no_hil_sim_module_imports_the_runtime_or_the_campaigns() -> None:
    offending = {
        module: sorted(n for n in imported if within(n, ("ecu_runtime", "campaigns")))
        for module, imported in MODULES.items()
    }
    assert not {module: names for module, names in offending.items() if names}


def test_hil_sim_has_no_circular_import() -> None:
    graph = internal_graph()
    state: dict[str, str] = {}

    def visit(module: str, path: list[str]) -> None:
        state[module] = "open"
        for dependency in sorted(graph[module]):
            if state.get(dependency) == "open":
                cycle = [*path[path.index(dependency) :], dependency]
                pytest.fail("circular import: " + " -> ".join(cycle))
            if dependency not in state:
                visit(dependency, [*path, dependency])
        state[module] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])


def test_the_import_walk_counts_type_checking_and_local_imports(tmp_path: Path) -> None:
    """The fuel <-> scenario cycle was a TYPE_CHECKING import: the walk must see those too."""
    probe = tmp_path / "probe.py"
    probe.write_text(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from hil_sim.scenario import Scenario\n"
        "def later():\n    import hil_sim.codec\n"
    )
    assert {"hil_sim.scenario", "hil_sim.codec"} <= imports_of(probe)
