"""Each run tests the build it says it tests: tools/test-compiled.sh (ECU_RUNTIME_EXPECT_COMPILED=1)
the compiled extensions of every listed module, any other run the pure-Python modules."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

from ecu_runtime.compiled import COMPILED_MODULES, compiled_now

EXPECT_COMPILED = os.environ.get("ECU_RUNTIME_EXPECT_COMPILED") == "1"


def test_every_listed_module_exists():
    assert [name for name in COMPILED_MODULES if importlib.util.find_spec(name) is None] == []


def test_the_run_loads_the_build_it_tests():
    assert compiled_now() == (list(COMPILED_MODULES) if EXPECT_COMPILED else [])


def test_every_class_of_a_compiled_module_can_be_copied():
    """A replay's checkpoints deep-copy the runtime: a compiled class without
    mypyc_attr(serializable=True) copies as an empty object (silently: a replay of stalls then
    read them differently), so every class of a listed module carries it (enums, protocols and
    named tuples are Python classes even there)."""
    python_classes = ("Enum):", "Protocol):", "NamedTuple):")
    missing = []
    for name in COMPILED_MODULES:
        spec = importlib.util.find_spec(name)
        assert spec is not None and spec.origin is not None
        source_path = spec.origin if spec.origin.endswith(".py") else spec.origin.split(".cpython")[0] + ".py"
        lines = Path(source_path).read_text().splitlines()
        for i, line in enumerate(lines):
            if line.startswith("class ") and not line.endswith(python_classes):
                decorators = "\n".join(lines[max(0, i - 3) : i])
                if "mypyc_attr(serializable=True" not in decorators:
                    missing.append(f"{name}: {line}")
    assert missing == []
