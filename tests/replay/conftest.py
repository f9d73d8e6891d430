"""A reference run for the replay tests: the 20 s scenario in lockstep, every frame logged."""

from __future__ import annotations

from pathlib import Path

import pytest

import hil_sim
from ecu_runtime.calibration import Calibration
from ecu_runtime.replay.capture import Capture, capture_scenario

SCENARIO = Path(__file__).parent / "scenarios" / "switch-and-regen-20s.toml"


@pytest.fixture(scope="session")
def captured(calibration: Calibration, tmp_path_factory: pytest.TempPathFactory) -> Capture:
    path = tmp_path_factory.mktemp("capture") / "switch-and-regen.log"
    return capture_scenario(calibration, hil_sim.load_scenario(str(SCENARIO)), path)
