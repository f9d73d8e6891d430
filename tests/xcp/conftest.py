"""Fixtures of the XCP tests (helpers in helpers.py)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pya2l
import pytest
from pya2l import model

from ecu_runtime.calibration import Calibration
from ecu_runtime.xcp.a2l import CanSettings, generate_a2l
from ecu_runtime.xcp.layout import CalibrationLayout
from ecu_runtime.xcp.measurements import MeasurementRegistry, measurement_registry
from ecu_runtime.xcp.protocol import SlaveIdentity, slave_identity

from .helpers import DB, Stack, make_stack


@pytest.fixture
def stack(calibration: Calibration, tmp_path: Path) -> Iterator[Stack]:
    s = make_stack(calibration, tmp_path)
    yield s
    s.service.close()


@dataclass
class ParsedA2l:
    """The A2L of the shipped calibration and what an independent parser (pya2ldb) reads from it."""

    layout: CalibrationLayout
    registry: MeasurementRegistry
    identity: SlaveIdentity
    path: Path
    session: model.SessionProxy


def parse_a2l(path: Path) -> model.SessionProxy:
    return pya2l.import_a2l(str(path), in_memory=True, progress_bar=False, encoding="ascii", loglevel="ERROR")


@pytest.fixture(scope="session")
def parsed_a2l(calibration: Calibration, tmp_path_factory: pytest.TempPathFactory) -> ParsedA2l:
    layout = CalibrationLayout.from_calibration(calibration)
    registry = measurement_registry(layout, DB)
    identity = slave_identity(layout, registry)
    path = tmp_path_factory.mktemp("a2l") / f"{identity.mc2_name}.a2l"
    text = generate_a2l(layout, registry, identity, CanSettings(0x7E0, 0x7E1, 500_000))
    path.write_text(text, encoding="ascii")
    return ParsedA2l(layout, registry, identity, path, parse_a2l(path))
