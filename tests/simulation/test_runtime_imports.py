"""The product does not carry its test harness: the runtime's packages (the service, the offline
replay, the CAN codecs, the control math, XCP) and the compiled per-step path never import the
virtual engine or the campaigns, neither themselves nor through any ecu_runtime module they import.
The runtime and `hil_sim` share only the DBC; the lockstep wiring lives in `ecu_runtime.simulation`."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from ecu_runtime.compiled import COMPILED_MODULES

ROOT = Path(__file__).resolve().parents[2]
RUNTIME_PACKAGES = tuple(
    f"ecu_runtime.{name}" for name in ("replay", "runtime", "can", "control", "service", "xcp")
)
HARNESS = ("hil_sim", "campaigns")


def imported(source: str) -> set[str]:
    """The modules a source imports (function bodies and TYPE_CHECKING blocks too): `from a import b`
    counts `a` and `a.b` (b may be a module), and importing a module imports its parent packages."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module is not None and node.level == 0:
            names.update([node.module, *(f"{node.module}.{alias.name}" for alias in node.names)])
    return {".".join(name.split(".")[: i + 1]) for name in names for i in range(name.count(".") + 1)}


def package_imports() -> dict[str, set[str]]:
    """Every ecu_runtime module -> what it imports."""
    graph = {}
    for path in (ROOT / "ecu_runtime").rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        graph[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = imported(path.read_text())
    return graph


def harness_chain(module: str, graph: dict[str, set[str]]) -> list[str] | None:
    """The import chain from `module` through the graph's modules to a harness module, or None."""
    seen = {module}
    paths = [[module]]
    while paths:
        path = paths.pop()
        for name in sorted(graph.get(path[-1], ())):
            if any(name == h or name.startswith(h + ".") for h in HARNESS):
                return [*path, name]
            if name in graph and name not in seen:
                seen.add(name)
                paths.append([*path, name])
    return None


GRAPH = package_imports()
RUNTIME_MODULES = sorted(m for m in GRAPH if any(m == p or m.startswith(p + ".") for p in RUNTIME_PACKAGES))


@pytest.mark.parametrize("module", RUNTIME_MODULES)
def test_no_runtime_module_imports_the_virtual_engine_or_the_campaigns(module: str) -> None:
    chain = harness_chain(module, GRAPH)
    assert chain is None, " -> ".join(chain)


@pytest.mark.parametrize("module", COMPILED_MODULES)
def test_the_compiled_per_step_path_imports_no_virtual_engine(module: str) -> None:
    assert module in GRAPH, f"{module} is listed as compiled but is no module of the package"
    chain = harness_chain(module, GRAPH)
    assert chain is None, " -> ".join(chain)


def test_every_runtime_package_is_read() -> None:
    assert set(RUNTIME_PACKAGES) <= set(RUNTIME_MODULES)
    assert "ecu_runtime.replay.offline" in RUNTIME_MODULES and "ecu_runtime.runtime.app" in RUNTIME_MODULES


def test_the_walk_follows_submodules_parents_and_local_imports_to_the_harness() -> None:
    """A recorder that imported hil_sim inside a function, reached from the replay by
    `from package import module`, is found, with the chain that leads to it."""
    assert imported("from ecu_runtime.simulation import recorder\n") >= {
        "ecu_runtime",
        "ecu_runtime.simulation",
        "ecu_runtime.simulation.recorder",
    }
    graph = {
        "ecu_runtime.replay.offline": imported("from ecu_runtime.simulation import recorder\n"),
        "ecu_runtime.simulation": set(),
        "ecu_runtime.simulation.recorder": imported("def truth():\n    import hil_sim.node\n"),
    }
    assert harness_chain("ecu_runtime.replay.offline", graph) == [
        "ecu_runtime.replay.offline",
        "ecu_runtime.simulation.recorder",
        "hil_sim",
    ]
    graph["ecu_runtime.simulation.recorder"] = imported("import numpy\n")
    assert harness_chain("ecu_runtime.replay.offline", graph) is None
