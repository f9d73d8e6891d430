"""The compiled run (tools/test-compiled.sh) tests the compiled modules, not the pure ones beside them."""

from __future__ import annotations

import os

import pytest

from ecu_runtime.compiled import COMPILED_MODULES, compiled_now


@pytest.mark.skipif(
    os.environ.get("ECU_RUNTIME_EXPECT_COMPILED") != "1",
    reason="only in the compiled run (tools/test-compiled.sh)",
)
def test_every_listed_module_runs_compiled():
    assert compiled_now() == list(COMPILED_MODULES)


def test_a_pure_checkout_lists_what_it_would_compile():
    assert "ecu_runtime.can.validity" in COMPILED_MODULES
    assert set(compiled_now()) <= set(COMPILED_MODULES)
