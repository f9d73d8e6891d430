"""The replay bus releases frames the way lockstep delivers them, and stamps what is sent."""

from __future__ import annotations

import can
import pytest

from ecu_runtime.replay.replay_bus import ReplayBus
from ecu_runtime.runtime.clock import SimulatedClock


def frames(times: list[float]) -> list[can.Message]:
    return [can.Message(timestamp=t, arbitration_id=0xC0, data=bytes(8), is_extended_id=False) for t in times]


def received(bus: can.BusABC) -> list[float]:
    out = []
    while (msg := bus.recv(timeout=0.0)) is not None:
        out.append(msg.timestamp)
    return out


@pytest.fixture
def bus_and_clock():
    times = [-0.5, -0.01, 0.0, 0.010, 0.025, 0.0250004, 0.0251, 0.05]
    clock = SimulatedClock()
    bus = ReplayBus(frames(times), times, 0.025, clock.now)
    clock.on_advance = bus.release_until
    yield bus, clock
    bus.shutdown()


def test_first_release_sees_only_frames_strictly_before_it(bus_and_clock):
    bus, _ = bus_and_clock
    assert bus.before_start == 1  # older than one period before the start: never fed
    assert received(bus) == [-0.01]


def test_later_releases_see_frames_up_to_and_including_them(bus_and_clock):
    bus, clock = bus_and_clock
    received(bus)
    clock.wait_until(0.025)
    assert received(bus) == [0.0, 0.010, 0.025, 0.0250004]  # within the 1 µs log resolution
    clock.wait_until(0.05)
    assert received(bus) == [0.0251, 0.05]
    assert bus.remaining == 0


def test_sent_frames_are_kept_with_the_simulated_time(bus_and_clock):
    bus, clock = bus_and_clock
    clock.wait_until(0.075)
    msg = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)
    bus.send(msg)
    assert bus.sent == [msg] and msg.timestamp == 0.075
