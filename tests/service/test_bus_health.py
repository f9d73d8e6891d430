"""Bus trouble as a few events: an outage, a lost and reopened interface, error frames."""

from __future__ import annotations

import logging
import uuid

import can
import pytest

from ecu_runtime.can.bus import BusConfig, receive, send
from ecu_runtime.service.bus_health import ERROR_FRAME_REPORT_S, RECOVERY_STEPS, REOPEN_STEPS, BusHealthTask
from ecu_runtime.service.reopening_bus import ReopeningBus
from tests.service.faulty_bus import FaultyInterface

FRAME = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)
PERIOD_S = 0.025


@pytest.fixture
def interface():
    return FaultyInterface()


@pytest.fixture
def bus(interface):
    reopening = ReopeningBus(BusConfig("virtual", f"bus-health-{uuid.uuid4().hex}"), opener=interface.open)
    yield reopening
    reopening.shutdown()


def events(caplog: pytest.LogCaptureFixture) -> list[tuple[str, dict]]:
    return [(r.event, r.fields) for r in caplog.records if hasattr(r, "event")]


def test_outage_is_reported_once_when_it_starts_and_once_when_it_ends(bus, interface, caplog):
    caplog.set_level(logging.INFO)
    health = BusHealthTask(bus)
    t = 0.0
    for down in [False] * 3 + [True] * 5 + [False] * (RECOVERY_STEPS + 2):
        interface.bus.down = down
        send(bus, FRAME)
        health.on_step(t)
        t += PERIOD_S
    assert [name for name, _ in events(caplog)] == ["bus_error", "bus_recovered"]
    assert "Network is down" in events(caplog)[0][1]["error"]
    recovered = events(caplog)[1][1]
    assert recovered["send_errors"] == 5
    assert recovered["outage_s"] == pytest.approx(5 * PERIOD_S + (RECOVERY_STEPS - 1) * PERIOD_S)
    assert health.outages == 1 and not health.degraded
    assert {r.levelno for r in caplog.records} == {logging.WARNING}  # the end as visible as the start


def test_a_short_clean_spell_does_not_end_the_outage(bus, interface, caplog):
    caplog.set_level(logging.INFO)
    health = BusHealthTask(bus)
    for step, down in enumerate([True, False, True, False]):
        interface.bus.down = down
        send(bus, FRAME)
        health.on_step(step * PERIOD_S)
    assert [name for name, _ in events(caplog)] == ["bus_error"]
    assert health.degraded


def test_a_deleted_interface_is_reopened_within_reopen_steps_of_its_return(bus, interface, caplog):
    caplog.set_level(logging.INFO)
    health = BusHealthTask(bus)
    interface.delete()
    step = 0
    for _ in range(3 * REOPEN_STEPS):  # gone for a while: attempts fail quietly
        send(bus, FRAME)
        health.on_step(step * PERIOD_S)
        step += 1
    assert bus.lost and len(interface.opened) == 1
    interface.create()
    back_at = step
    while bus.lost:
        send(bus, FRAME)
        health.on_step(step * PERIOD_S)
        step += 1
        assert step - back_at <= REOPEN_STEPS
    for _ in range(RECOVERY_STEPS):
        assert send(bus, FRAME)
        health.on_step(step * PERIOD_S)
        step += 1
    names = [name for name, _ in events(caplog)]
    assert names == ["bus_lost", "bus_error", "bus_reopened", "bus_recovered"]
    reopened = dict(events(caplog))["bus_reopened"]
    assert reopened["reopens"] == 1
    assert reopened["lost_s"] == pytest.approx((step - RECOVERY_STEPS - 1) * PERIOD_S)


def error_frame(classes: int, t_s: float = 0.0) -> can.Message:
    return can.Message(arbitration_id=classes, is_error_frame=True, data=bytes(8), timestamp=t_s)


def test_error_frames_are_reported_at_once_then_at_most_once_a_second_with_their_classes(bus, caplog):
    caplog.set_level(logging.INFO)
    health = BusHealthTask(bus)
    with can.Bus(interface="virtual", channel=bus.config.channel) as controller:
        t = 0.0
        for step in range(120):  # 3 s; bus-off with a restart every 5 steps
            if step % 5 == 0:
                controller.send(error_frame(0x040 | 0x100))
            while receive(bus, 0.0) is not None:
                pass
            health.on_step(t)
            t += PERIOD_S
    reports = [fields for name, fields in events(caplog) if name == "bus_error_frames"]
    assert len(reports) == pytest.approx(3 / ERROR_FRAME_REPORT_S, abs=1)
    assert reports[0]["new"] == 1
    assert sum(r["new"] for r in reports) == reports[-1]["total"] <= 24
    assert reports[-1]["classes"] == {"bus-off": reports[-1]["total"], "restarted": reports[-1]["total"]}
