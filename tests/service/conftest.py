"""A runtime in lockstep with the virtual engine, stepped by hand (simulated time), and the
real-time rig of `realtime_rig`."""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import can
import pytest

import hil_sim
from ecu_runtime.calibration import Calibration
from ecu_runtime.can.bus import BusConfig, open_bus
from ecu_runtime.can.contract import load_contract
from ecu_runtime.runtime.app import Runtime, build_runtime, receive_ids
from ecu_runtime.runtime.clock import SimulatedClock
from ecu_runtime.runtime.modes import Mode
from tests.service.realtime_rig import Rig


@dataclass
class Loop:
    runtime: Runtime
    engine: hil_sim.VirtualEngine

    def run_until(self, t_s: float) -> None:
        self.runtime.executive.run(duration_s=t_s - self.runtime.executive.clock.now())

    def run_until_mode(self, mode: Mode, limit_s: float) -> None:
        while self.runtime.afr.status is None or self.runtime.afr.status.mode is not mode:
            self.runtime.executive.run(duration_s=0.025)
            assert self.runtime.executive.clock.now() < limit_s, f"no {mode.name} before {limit_s} s"


@pytest.fixture
def lockstep(calibration: Calibration) -> Iterator[Callable[[str], Loop]]:
    buses: list[can.BusABC] = []

    def make(scenario: str) -> Loop:
        db = load_contract()
        channel = f"service-{uuid.uuid4().hex}"
        engine_bus = can.Bus(interface="lockstep", channel=channel, preserve_timestamps=True)
        ecu_bus = open_bus(BusConfig("lockstep", channel, receive_ids=receive_ids(db)))
        buses.extend((engine_bus, ecu_bus))
        engine = hil_sim.VirtualEngine(engine_bus, hil_sim.load_scenario(scenario))
        runtime = build_runtime(calibration, ecu_bus, SimulatedClock(on_advance=engine.advance_to), db)
        return Loop(runtime, engine)

    yield make
    for bus in buses:
        bus.shutdown()


@pytest.fixture
def rig() -> Iterator[Rig]:
    rig = Rig()
    yield rig
    rig.close()
