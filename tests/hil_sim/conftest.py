"""A test rig for the virtual engine: the runtime's end of a virtual bus, commands and frame logs.

Commands are encoded with cantools and protected with crccheck's CRC-8 SAE J1850, independently
of hil_sim's own E2E code, so the two check each other.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import cantools
import pytest
from crccheck.crc import Crc8SaeJ1850

from hil_sim import Scenario, VirtualEngine, load_scenario, parse_scenario

DBC_PATH = Path(__file__).resolve().parents[2] / "dbc" / "engine.dbc"
DB = cantools.database.load_file(DBC_PATH)
_channels = itertools.count()


def reference_checksum(data: bytes | bytearray, frame_id: int) -> int:
    """The contract's checksum computed with crccheck (independent of hil_sim.e2e)."""
    return Crc8SaeJ1850.calc(bytes(data[1:8]) + bytes([frame_id & 0xFF]))


def scenario_with(name: str, **sections: dict[str, Any] | Any) -> Scenario:
    """A shipped scenario with some sections or keys replaced (dicts are merged one level deep)."""
    data = load_scenario(name).model_dump()
    for key, value in sections.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    return parse_scenario(data)


def steady(speed_rpm: float = 1500.0, load: float = 0.58, **sections: Any) -> Scenario:
    """steady-gasoline at another operating point, with overrides."""
    return scenario_with(
        "steady-gasoline", profile=[{"t_s": 0.0, "speed_rpm": speed_rpm, "load": load}], **sections
    )


class Rig:
    """One engine on its own virtual channel, and the runtime's end of that channel."""

    def __init__(self, scenario: Scenario, seed: int | None = None, fd: bool = False) -> None:
        channel = f"hil-test-{next(_channels)}"
        self.engine_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        self.bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        self.engine = VirtualEngine(self.engine_bus, scenario, seed=seed, fd=fd)
        self.frames: list[can.Message] = []
        self._counter = 0

    def run_to(self, t_s: float, keep: bool = True) -> list[can.Message]:
        """Advance the engine and collect what it sent (returned, and logged when ``keep``)."""
        self.engine.advance_to(t_s)
        received = []
        while (msg := self.bus.recv(0.0)) is not None:
            received.append(msg)
        if keep:
            self.frames.extend(received)
        return received

    def command(self, pulse_ms: float, *, bad_checksum: bool = False, repeat_counter: bool = False) -> None:
        """Send one INJECTOR_CMD (applied at the engine's next advance)."""
        message = DB.get_message_by_name("INJECTOR_CMD")
        if not repeat_counter:
            self._counter = (self._counter + 1) % 16
        values = {"Checksum": 0, "Counter": self._counter, "Mode": 1, "InjectorPulse": pulse_ms}
        data = bytearray(message.encode({**values, "FuelMass": 0.0, "PhiCommand": 0.0}))
        data[0] = reference_checksum(data, message.frame_id) ^ (0x5A if bad_checksum else 0)
        self.bus.send(can.Message(arbitration_id=message.frame_id, is_extended_id=False, data=data))

    def of(self, name: str) -> list[can.Message]:
        frame_id = DB.get_message_by_name(name).frame_id
        return [frame for frame in self.frames if frame.arbitration_id == frame_id]

    def decoded(self, name: str) -> list[tuple[float, dict[str, Any]]]:
        """(timestamp, raw-free physical values with choices as numbers) of every logged frame."""
        message = DB.get_message_by_name(name)
        return [(f.timestamp, message.decode(f.data, decode_choices=False)) for f in self.of(name)]

    def close(self) -> None:
        self.engine_bus.shutdown()
        self.bus.shutdown()


@pytest.fixture
def make_rig() -> Iterator[Any]:
    rigs: list[Rig] = []

    def make(scenario: Scenario, seed: int | None = None, fd: bool = False) -> Rig:
        rigs.append(Rig(scenario, seed, fd))
        return rigs[-1]

    yield make
    for rig in rigs:
        rig.close()


def pulse_for_lambda(rig: Rig, target_lambda: float) -> float:
    """Injector pulse that gives ``target_lambda`` in the cylinder with the engine's true air and fuel."""
    truth = rig.engine.truth
    scenario = rig.engine.scenario
    air_g = truth.air_g_per_s * 120.0 / (truth.speed_rpm * scenario.engine.cylinders)
    fuel_mg = 1000.0 * air_g / (14.6 * truth.alpha * target_lambda)
    return scenario.injector.dead_time_ms + fuel_mg / scenario.injector.static_flow_g_per_s
