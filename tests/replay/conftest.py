"""A reference run for the replay tests: the 20 s scenario in lockstep, every frame logged."""

from __future__ import annotations

from pathlib import Path

import pytest

import hil_sim
from ecu_runtime.calibration import Calibration
from ecu_runtime.simulation.capture import Capture, capture_scenario

SCENARIO = Path(__file__).parent / "scenarios" / "switch-and-regen-20s.toml"


@pytest.fixture(scope="session")
def captured(calibration: Calibration, tmp_path_factory: pytest.TempPathFactory) -> Capture:
    path = tmp_path_factory.mktemp("capture") / "switch-and-regen.log"
    return capture_scenario(calibration, hil_sim.load_scenario(str(SCENARIO)), path)


def wake_lateness(k: int) -> float:
    """A real-time ECU's wake-up lateness at release k: 0.5-12 ms, fixed by k."""
    return 0.0005 + 0.0115 * ((k * 2654435761) % 1000) / 1000


@pytest.fixture(scope="session")
def captured_arrival(calibration: Calibration, tmp_path_factory: pytest.TempPathFactory) -> Capture:
    """The same run by an ECU that takes its inputs as they arrive (`ecu-runtime run` off
    SocketCAN: `input_latch=off`) and wakes up late as a real-time one does."""
    path = tmp_path_factory.mktemp("capture") / "arrival.log"
    scenario = hil_sim.load_scenario(str(SCENARIO))
    return capture_scenario(calibration, scenario, path, latched=False, wake_lateness_s=wake_lateness)
