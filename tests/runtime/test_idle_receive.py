"""Between releases the real-time wait takes frames as they arrive: event tasks answer at once."""

from __future__ import annotations

import threading
import time
import uuid

import can

from ecu_runtime.calibration import Calibration
from ecu_runtime.can.bus import bus_counters
from ecu_runtime.runtime.app import build_runtime
from ecu_runtime.runtime.clock import RealTimeClock, SimulatedClock

KNOCK_ID = 0x110


class EventRecorder:
    frame_ids = (KNOCK_ID,)

    def __init__(self) -> None:
        self.handled_at: list[float] = []

    def on_frame(self, msg: can.Message, now_s: float) -> None:
        self.handled_at.append(time.monotonic())


def test_an_event_frame_is_handled_while_waiting_not_at_the_next_release(calibration: Calibration) -> None:
    channel = f"idle-{uuid.uuid4().hex}"
    ecu_bus = can.Bus(interface="virtual", channel=channel)
    tool = can.Bus(interface="virtual", channel=channel)
    recorder = EventRecorder()
    try:
        runtime = build_runtime(calibration, ecu_bus, RealTimeClock(), event_tasks=[recorder])
        runtime.executive.period_s = 0.4  # a long gap between releases to send into
        sent_at: list[float] = []

        def send_later() -> None:
            time.sleep(0.1)
            sent_at.append(time.monotonic())
            tool.send(can.Message(arbitration_id=KNOCK_ID, data=bytes(8), is_extended_id=False))

        sender = threading.Thread(target=send_later)
        sender.start()
        runtime.executive.run(duration_s=0.8)
        sender.join()
    finally:
        ecu_bus.shutdown()
        tool.shutdown()
    assert len(recorder.handled_at) == 1
    # the next release was ≈ 0.3 s after the send; taken at the release it would be that late
    assert recorder.handled_at[0] - sent_at[0] < 0.15


class FailingBus(can.BusABC):
    def __init__(self) -> None:
        super().__init__(channel="failing")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("interface down")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        raise can.CanOperationError("interface down")


def test_a_bus_failing_while_idle_is_counted_and_the_loop_keeps_its_rhythm(calibration: Calibration) -> None:
    bus = FailingBus()
    runtime = build_runtime(calibration, bus, RealTimeClock())
    summary = runtime.executive.run(duration_s=0.25)
    assert summary.steps + summary.skipped_releases == 10
    assert bus_counters(bus).receive_errors >= 10
    assert runtime.executive.faults.count == 0
    bus.shutdown()


def test_the_simulated_clock_ignores_the_idle_hook() -> None:
    calls: list[float] = []
    clock = SimulatedClock()
    clock.wait_until(1.0, calls.append)
    assert calls == [] and clock.now() == 1.0
