"""The knock processing takes plain settings: of `ecu_runtime.knock`, only `from_calibration` reads
the calibration model, so that the processing, its fitters and their tests need none."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.simulation.test_runtime_imports import imported

PACKAGE = Path(__file__).resolve().parents[2] / "ecu_runtime" / "knock"
READER = "from_calibration.py"
MODULES = sorted(path.name for path in PACKAGE.glob("*.py"))


@pytest.mark.parametrize("name", [name for name in MODULES if name != READER])
def test_no_knock_module_but_its_reader_imports_the_calibration(name: str) -> None:
    calibration = sorted(
        module
        for module in imported((PACKAGE / name).read_text())
        if module == "ecu_runtime.calibration" or module.startswith("ecu_runtime.calibration.")
    )
    assert not calibration, f"ecu_runtime/knock/{name} imports {calibration}"


def test_the_reader_is_read_and_does_import_it() -> None:
    """The check above reads the package it means: the reader's own import is seen."""
    assert READER in MODULES and "blend.py" in MODULES and "cumulative.py" in MODULES
    assert "ecu_runtime.calibration.knock_section" in imported((PACKAGE / READER).read_text())
