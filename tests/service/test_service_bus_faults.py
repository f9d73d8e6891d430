"""The running service on a bus in trouble: a full TX queue, its interface deleted and
re-created, nothing to consume, error frames (`realtime_rig`: python-can's virtual bus in real
time; the same on the kernel's SocketCAN is tests/vcan/test_can_faults.py)."""

from __future__ import annotations

import logging
import time

import can
import pytest

from ecu_runtime.can.bus import BusConfig, open_bus
from ecu_runtime.runtime.app import build_runtime
from ecu_runtime.runtime.clock import SimulatedClock
from ecu_runtime.service.bus_health import REOPEN_STEPS
from ecu_runtime.service.reopening_bus import ReopeningBus
from ecu_runtime.xcp.can_transport import DEFAULT_IDS
from ecu_runtime.xcp.constants import PID_RES, Cmd
from ecu_runtime.xcp.runtime_hook import attach_xcp
from tests.service.realtime_rig import DB, PERIOD_S, events, modes, start_service

SCHEDULING_SLACK_S = 0.010
"""A release's lateness and the listener thread's wake-up on a loaded 2-core machine, with the
engine's thread beside them (p99 ≈ 1 ms, the worst of a few seconds several ms)."""


def arrived_after(commands: list[tuple[float, can.Message]], t_s: float) -> list[float]:
    """Arrival times (time.monotonic) of the commands that arrived after `t_s`."""
    return [t for t, _ in commands if t > t_s]


def test_a_full_tx_queue_is_counted_and_the_first_release_after_it_drains_sends(calibration, rig, caplog):
    caplog.set_level(logging.INFO)
    interface, bus = rig.faulty_interface()
    service = start_service(calibration, bus)
    time.sleep(1.5)
    interface.bus.queue_full = True  # every send refused with ENOBUFS
    time.sleep(0.5)
    interface.bus.queue_full = False
    drained_s = time.monotonic()
    time.sleep(0.5)
    summary = service.finish()
    first = min(arrived_after(rig.commands, drained_s))
    assert first - drained_s <= PERIOD_S + SCHEDULING_SLACK_S  # the next release sends
    bus = summary["bus"]
    assert bus["send_errors"] >= 18  # ≈ 20 INJECTOR_CMD and 5 ECU_STATUS in 0.5 s
    assert "No buffer space available" in bus["last_error"]
    assert bus["receive_errors"] == 0 and bus["outages"] == 1 and bus["reopens"] == 0
    timing = summary["timing"]  # the loop went on through it
    assert timing["steps"] + timing["skipped_releases"] >= summary["wall_s"] / PERIOD_S - 2
    assert summary["task_faults"]["count"] == 0
    assert modes(rig.commands)[-2] == "OPEN_LOOP"  # the inputs never stopped
    names = [name for name, _ in events(caplog.records, "bus_error", "bus_recovered")]
    assert names == ["bus_error", "bus_recovered"]


def xcp_connect(tool: can.BusABC, timeout_s: float = 1.0) -> bytes | None:
    """An XCP CONNECT from a master; the first response's payload, None if none came."""
    tool.send(can.Message(arbitration_id=DEFAULT_IDS.command, data=[Cmd.CONNECT, 0], is_extended_id=False))
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        msg = tool.recv(timeout=left)
        if msg is not None and msg.arbitration_id == DEFAULT_IDS.response:
            return bytes(msg.data)
    return None


def test_an_interface_deleted_and_recreated_under_the_running_service_is_reopened(calibration, rig, caplog):
    """Every holder of the bus follows: the input stage (OPEN_LOOP again), the tasks' transmit
    (commands again) and XCP on the shared bus (CONNECT answered)."""
    caplog.set_level(logging.INFO)
    interface, bus = rig.faulty_interface()
    tool = rig.bus()
    attached = []

    def attach(runtime):
        attached.append(attach_xcp(runtime, calibration, calibration, bus, None, None, None))
        return attached[-1]

    service = start_service(calibration, bus, attach=attach)
    time.sleep(1.5)
    assert xcp_connect(tool) is not None
    interface.delete()
    deleted_s = time.monotonic()
    time.sleep(0.5)
    interface.create()
    created_s = time.monotonic()
    time.sleep(1.5)
    answer = xcp_connect(tool)
    summary = service.finish()
    assert answer is not None and answer[0] == PID_RES
    during = [t for t in arrived_after(rig.commands, deleted_s) if t < created_s]
    assert len(during) <= 1  # one may have been on its way
    resumed = min(arrived_after(rig.commands, created_s))
    assert resumed - created_s <= (REOPEN_STEPS + 1) * PERIOD_S + SCHEDULING_SLACK_S
    assert modes([c for c in rig.commands if c[0] > created_s + 1.0])[-2] == "OPEN_LOOP"  # [-1]: the safe one
    assert len(interface.opened) == 2 and interface.opened[0][0] is interface.opened[1][0]
    bus_summary = summary["bus"]
    assert bus_summary["reopens"] == 1
    assert bus_summary["send_errors"] >= 15  # ≈ 20 INJECTOR_CMD and 5 ECU_STATUS in 0.5 s
    assert summary["task_faults"]["count"] == 0
    names = [name for name, _ in events(caplog.records, "bus_lost", "bus_reopened")]
    assert names == ["bus_lost", "bus_reopened"]
    reopened = dict(events(caplog.records))["bus_reopened"]
    assert 0.5 <= reopened["lost_s"] <= 0.5 + (REOPEN_STEPS + 1) * PERIOD_S + 0.1


def error_frame(classes: int) -> can.Message:
    return can.Message(arbitration_id=classes, is_error_frame=True, data=bytes(8))


def test_silence_is_reported_error_frames_do_not_end_it_and_consumed_frames_do(calibration, rig, caplog):
    caplog.set_level(logging.INFO)
    controller = rig.bus()
    service = start_service(calibration, ReopeningBus(rig.config()))
    time.sleep(1.4)  # nothing on the bus
    for _ in range(5):
        controller.send(error_frame(0x004 | 0x040))  # controller problem + bus-off
        time.sleep(0.01)
    controller.send(can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False))  # not consumed
    time.sleep(0.4)
    speed = DB.get_message_by_name("ENGINE_SPEED").frame_id
    for _ in range(5):  # consumed (if not valid: the checksum is wrong)
        controller.send(can.Message(arbitration_id=speed, data=bytes(8), is_extended_id=False))
        time.sleep(0.01)
    time.sleep(0.3)
    summary = service.finish()
    names = [name for name, _ in events(caplog.records, "bus_silent", "bus_frames_back", "bus_error_frames")]
    assert names == ["bus_silent", "bus_error_frames", "bus_frames_back"]
    reported = dict(events(caplog.records))  # at the first step that saw error frames
    first = reported["bus_error_frames"]["new"]
    assert 1 <= first <= 5 and reported["bus_error_frames"]["classes"] == {
        "controller": first,
        "bus-off": first,
    }
    assert reported["bus_frames_back"]["silent_s"] >= 1.7
    bus = summary["bus"]
    assert bus["silences"] == 1
    assert bus["error_frames"] == 5 and bus["error_classes"] == {"controller": 5, "bus-off": 5}
    assert summary["dispatch"]["error_frames"] == 5
    assert summary["rx"]["ENGINE_SPEED"]["frames"] == 5


class EventRecorder:
    def __init__(self, frame_id: int) -> None:
        self.frame_ids = (frame_id,)
        self.frames: list[can.Message] = []

    def on_frame(self, msg: can.Message, now_s: float) -> None:
        self.frames.append(msg)


@pytest.mark.parametrize("classes", [0x110, DEFAULT_IDS.command])
def test_an_error_frame_whose_classes_read_as_an_event_task_id_goes_to_the_dispatcher(
    calibration, rig, classes
):
    """0x110 (a transceiver error with a restart) is CRANK_SYNC's id; the XCP command id too
    is a set of error-class bits."""
    recorder = EventRecorder(classes)
    bus = open_bus(BusConfig("virtual", rig.channel))
    rig.buses.append(bus)
    runtime = build_runtime(calibration, bus, SimulatedClock(), DB, event_tasks=[recorder])
    rig.bus().send(error_frame(classes))
    runtime.executive.run(duration_s=PERIOD_S)
    assert recorder.frames == []
    assert runtime.dispatcher.counters.error_frames == 1
