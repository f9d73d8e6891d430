"""An interface that fails and comes back is one `bus_error` and one `bus_recovered` event."""

from __future__ import annotations

import logging

import can
import pytest

from ecu_runtime.can.bus import send
from ecu_runtime.service.bus_health import RECOVERY_STEPS, BusHealthTask
from tests.service.faulty_bus import FaultyBus


@pytest.fixture
def bus():
    inner = can.Bus(interface="lockstep", channel="bus-health")
    faulty = FaultyBus(inner)
    yield faulty
    faulty.shutdown()


def events(caplog: pytest.LogCaptureFixture) -> list[tuple[str, dict]]:
    return [(r.event, r.fields) for r in caplog.records if hasattr(r, "event")]


def test_outage_is_reported_once_when_it_starts_and_once_when_it_ends(bus, caplog):
    caplog.set_level(logging.INFO)
    health = BusHealthTask(bus)
    frame = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)
    t = 0.0
    for down in [False] * 3 + [True] * 5 + [False] * (RECOVERY_STEPS + 2):
        bus.down = down
        send(bus, frame)
        health.on_step(t)
        t += 0.025
    assert [name for name, _ in events(caplog)] == ["bus_error", "bus_recovered"]
    recovered = events(caplog)[1][1]
    assert recovered["send_errors"] == 5
    assert recovered["outage_s"] == pytest.approx(5 * 0.025 + (RECOVERY_STEPS - 1) * 0.025)
    assert health.outages == 1 and not health.degraded


def test_a_short_clean_spell_does_not_end_the_outage(bus, caplog):
    caplog.set_level(logging.INFO)
    health = BusHealthTask(bus)
    frame = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)
    for step, down in enumerate([True, False, True, False]):
        bus.down = down
        send(bus, frame)
        health.on_step(step * 0.025)
    assert [name for name, _ in events(caplog)] == ["bus_error"]
    assert health.degraded
