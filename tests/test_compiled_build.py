"""Each run tests the build it says it tests: tools/test-compiled.sh (ECU_RUNTIME_EXPECT_COMPILED=1)
the compiled extensions of every listed module, any other run the pure-Python modules."""

from __future__ import annotations

import importlib.util
import os

from ecu_runtime.compiled import COMPILED_MODULES, compiled_now

EXPECT_COMPILED = os.environ.get("ECU_RUNTIME_EXPECT_COMPILED") == "1"


def test_every_listed_module_exists():
    assert [name for name in COMPILED_MODULES if importlib.util.find_spec(name) is None] == []


def test_the_run_loads_the_build_it_tests():
    assert compiled_now() == (list(COMPILED_MODULES) if EXPECT_COMPILED else [])
