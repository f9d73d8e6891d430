"""Measured, not asserted: 25 ms loop lateness and a SocketCAN send→receive on this kernel.

The figures go to the end-of-run summary. Under the VM harness they describe qemu's TCG guest,
not a deployed box; on a native vcan host, that host. The tests fail only if frames are lost or
mangled, or the loop does not run its releases.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import can
import numpy as np

from ecu_runtime.can.bus import BusConfig, drain, open_bus, send
from ecu_runtime.runtime.clock import RealTimeClock
from ecu_runtime.runtime.executive import Executive
from tests.vcan.conftest import CHANNEL

PERIOD_S = 0.025
LOOP_S = 4.0
ROUND_TRIPS = 300


def percentiles_ms(samples_s: list[float]) -> str:
    p50, p99 = np.percentile(np.asarray(samples_s) * 1e3, [50, 99])
    return f"p50 {p50:.3f} ms, p99 {p99:.3f} ms, max {max(samples_s) * 1e3:.3f} ms (n={len(samples_s)})"


def test_sleep_loop_lateness_at_25_ms(report_figure: Callable[[str], None]) -> None:
    """A plain loop sleeping to absolute 25 ms deadlines: how late the kernel wakes Python."""
    releases = int(LOOP_S / PERIOD_S)
    start = time.monotonic() + PERIOD_S
    lateness: list[float] = []
    for k in range(releases):
        release = start + k * PERIOD_S
        delay = release - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        lateness.append(time.monotonic() - release)
    assert len(lateness) == releases
    assert min(lateness) >= 0.0
    report_figure(f"25 ms time.sleep loop lateness: {percentiles_ms(lateness)}")


class _EchoInputs:
    """Input stage: drains the frames the task sent the step before (received through the kernel)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.frames: list[can.Message] = []

    def on_message(self, msg: can.Message, t_s: float) -> None:
        self.frames.append(msg)

    def before_step(self, now_s: float) -> None:
        drain(self.bus, self, now_s)


class _SendTask:
    period_steps = 1

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.sent = 0

    def on_step(self, now_s: float) -> None:
        data = self.sent.to_bytes(4, "little") + bytes(4)
        if send(self.bus, can.Message(arbitration_id=0x100, data=data, is_extended_id=False)):
            self.sent += 1


def test_executive_on_vcan_at_25_ms(report_figure: Callable[[str], None]) -> None:
    """The runtime's executive and real-time clock, sending each step and draining the loop-back."""
    rx = open_bus(BusConfig("socketcan", CHANNEL, receive_ids=(0x100,)))
    tx = open_bus(BusConfig("socketcan", CHANNEL))
    try:
        inputs, task = _EchoInputs(rx), _SendTask(tx)
        executive = Executive(RealTimeClock(), PERIOD_S, inputs, [task])
        summary = executive.run(duration_s=LOOP_S)
        time.sleep(0.05)
        inputs.before_step(0.0)  # the last step's frame
    finally:
        rx.shutdown()
        tx.shutdown()
    releases = round(LOOP_S / PERIOD_S)
    assert summary.steps + summary.skipped_releases >= releases  # an overrun at the end may skip past it
    assert task.sent == summary.steps
    assert [int.from_bytes(m.data[:4], "little") for m in inputs.frames] == list(range(task.sent))
    report_figure(
        f"25 ms executive (RealTimeClock) on vcan0: lateness p50 {summary.lateness_p50_ms:.3f} ms, "
        f"p99 {summary.lateness_p99_ms:.3f} ms, max {summary.lateness_max_ms:.3f} ms; "
        f"step p50 {summary.execution_p50_us:.0f} µs, p99 {summary.execution_p99_us:.0f} µs; "
        f"overruns {summary.overruns} ({summary.steps} steps)"
    )


def test_send_to_receive_latency(
    socketcan_pair: tuple[can.BusABC, can.BusABC], report_figure: Callable[[str], None]
) -> None:
    """One frame at a time: python-can send on one socket to recv on another, through the kernel."""
    tx, rx = socketcan_pair
    latency: list[float] = []
    for i in range(ROUND_TRIPS):
        data = i.to_bytes(8, "little")
        started = time.perf_counter()
        tx.send(can.Message(arbitration_id=0x101, data=data, is_extended_id=False))
        got = rx.recv(timeout=2.0)
        latency.append(time.perf_counter() - started)
        assert got is not None and bytes(got.data) == data
    report_figure(f"python-can SocketCAN send -> recv: {percentiles_ms(latency)}")
