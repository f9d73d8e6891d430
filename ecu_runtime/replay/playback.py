"""Real-time playback of a log onto a bus: rig replay against a deployed ECU.

Every frame except the live ECU's own (what the contract has the ECU send: the ECU under test does)
and error frames (a controller cannot send them) goes out at its recorded offset from the first
one, on absolute deadlines of the monotonic clock, so lateness does not accumulate. The ECU's
kernel receive filter keeps what it consumes. Whatever else arrives on the bus meanwhile (the ECU's
answers) is handed to `capture`, e.g. a log writer. Send failures are counted (`can.bus.send`), a
stop request ends the playback within `STOP_POLL_S` even across a long gap in the log.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import can
import cantools

from ecu_runtime.can.bus import bus_counters, send
from ecu_runtime.replay.frames import ecu_messages
from ecu_runtime.runtime.clock import Clock, RealTimeClock
from ecu_runtime.runtime.timing import LatencyHistogram

STOP_POLL_S = 0.1


@dataclass(frozen=True)
class PlaybackSummary:
    frames_played: int
    send_errors: int
    receive_errors: int
    played_s: float
    wall_s: float
    lateness_p50_ms: float
    lateness_p99_ms: float
    lateness_max_ms: float
    received_by_id: dict[int, int]
    interrupted: bool


def playable(frames: Sequence[can.Message], db: cantools.database.Database) -> list[can.Message]:
    ecu_ids = set(ecu_messages(db))
    return [
        m for m in frames if not m.is_error_frame and (m.is_extended_id or m.arbitration_id not in ecu_ids)
    ]


def play(
    frames: Sequence[can.Message],
    bus: can.BusABC,
    stop: Callable[[], bool],
    capture: Callable[[can.Message], None] | None = None,
    clock: Clock | None = None,
) -> PlaybackSummary:
    """Send `frames` (in time order) at their recorded spacing; returns timing and counts."""
    clock = clock if clock is not None else RealTimeClock()
    lateness = LatencyHistogram()
    received: Counter[int] = Counter()
    counters = bus_counters(bus)
    errors_before = counters.send_errors
    receive_errors = 0
    played = 0
    t0 = frames[0].timestamp if frames else 0.0
    start = clock.now()
    for msg in frames:
        due = start + (msg.timestamp - t0)
        if not _wait(clock, due, stop):
            break
        lateness.add(clock.now() - due)
        send(bus, msg)
        played += 1
        receive_errors += _drain(bus, capture, received)
    receive_errors += _drain(bus, capture, received)
    return PlaybackSummary(
        frames_played=played,
        send_errors=counters.send_errors - errors_before,
        receive_errors=receive_errors,
        played_s=(frames[played - 1].timestamp - t0) if played else 0.0,
        wall_s=clock.now() - start,
        lateness_p50_ms=lateness.percentile(50) * 1e3,
        lateness_p99_ms=lateness.percentile(99) * 1e3,
        lateness_max_ms=lateness.max_s * 1e3,
        received_by_id=dict(received),
        interrupted=played < len(frames),
    )


def _wait(clock: Clock, due_s: float, stop: Callable[[], bool]) -> bool:
    """Wait until `due_s` in slices, so a stop request is seen; False if stopped."""
    while True:
        if stop():
            return False
        remaining = due_s - clock.now()
        if remaining <= STOP_POLL_S:
            clock.wait_until(due_s)
            return True
        time.sleep(STOP_POLL_S)


def _drain(bus: can.BusABC, capture: Callable[[can.Message], None] | None, received: Counter[int]) -> int:
    """Take what arrived without blocking; 1 if the bus reported an error (counted, not raised)."""
    try:
        while (msg := bus.recv(timeout=0.0)) is not None:
            received[msg.arbitration_id] += 1
            if capture is not None:
                capture(msg)
    except can.CanError:
        return 1
    return 0
