"""Recording a bus to a log (`ecu-runtime record`), like `candump -l`, with python-can's writers.

The recorder receives every id (no filter) and keeps the bus's receive timestamps: on SocketCAN the
kernel's, taken when the frame arrived, whatever the recorder was doing. python-can's virtual bus
instead passes on whatever the *sender* stamped (the runtime stamps nothing), so there the recorder
stamps the arrival time itself. Stamps are written truncated to the microsecond, as candump -l
writes the kernel's: the whole microseconds the live input latch decides on
(`input_latch.bus_microsecond`), in every format, so a replay gives each release what the live one
took even for a frame stamped within a microsecond of its grid point. An interface that fails (down,
bus-off) is counted and retried; the recording resumes when frames come again. On a stop, frames
already received are still written. What the writer holds is handed to the operating system at
least every `FLUSH_INTERVAL_S`, so a recorder killed outright (SIGKILL, a crash) leaves a log that
holds every frame older than a second; an MDF4 recording (`.mf4`, `mdf_log`) is written only when
it ends, so a killed one leaves an empty file.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can

from ecu_runtime.replay.log_writer import flush_log, open_log_writer
from ecu_runtime.runtime.input_latch import microsecond_stamp

RECV_TIMEOUT_S = 0.1
"""Longest block in recv, so a stop request or the end of the duration is seen promptly."""
ERROR_BACKOFF_S = 0.05
FLUSH_INTERVAL_S = 0.5
"""Longest time a received frame stays in the writer's buffers (plus one `RECV_TIMEOUT_S`)."""


@dataclass(frozen=True)
class RecordSummary:
    frames: int
    by_id: dict[int, int]
    receive_errors: int
    wall_s: float
    interrupted: bool


def open_recording_writer(path: Path) -> can.Listener:
    """The writer of a recording to `path`: python-can's for its extension, for `.mf4` one that
    attaches the contract and writes in blocks (ModuleNotFoundError without asammdf)."""
    if path.suffix.lower() == ".mf4":
        from ecu_runtime.replay.mdf_log import BlockMF4Writer  # noqa: PLC0415 - asammdf: 0.5 s to import

        return BlockMF4Writer(path)
    return open_log_writer(path)


def _flush(writer: can.Listener) -> None:
    write_block = getattr(writer, "write_block", None)  # an MDF4 recording's (mdf_log)
    if write_block is not None:
        write_block()
    else:
        flush_log(writer)


def record(
    bus: can.BusABC,
    writer: can.Listener,
    stop: Callable[[], bool],
    duration_s: float | None = None,
    stamp_arrival: bool = False,
) -> RecordSummary:
    """Write every received frame to `writer` until `stop()` or `duration_s` of wall time."""
    by_id: Counter[int] = Counter()
    errors = 0
    start = time.monotonic()
    end = None if duration_s is None else start + duration_s
    flushed = start
    while not stop():
        now = time.monotonic()
        if end is not None and now >= end:
            break
        if now - flushed >= FLUSH_INTERVAL_S:
            _flush(writer)
            flushed = now
        timeout = RECV_TIMEOUT_S if end is None else min(RECV_TIMEOUT_S, end - now)
        try:
            msg = bus.recv(timeout=timeout)
        except can.CanError:
            errors += 1
            time.sleep(ERROR_BACKOFF_S)
            continue
        if msg is None:
            continue
        _write(writer, msg, stamp_arrival, by_id)
    errors += _drain_queued(bus, writer, stamp_arrival, by_id)
    return RecordSummary(
        frames=sum(by_id.values()),
        by_id=dict(by_id),
        receive_errors=errors,
        wall_s=time.monotonic() - start,
        interrupted=stop(),
    )


def _write(writer: can.Listener, msg: can.Message, stamp_arrival: bool, by_id: Counter[int]) -> None:
    msg.timestamp = microsecond_stamp(time.time() if stamp_arrival else msg.timestamp)
    writer.on_message_received(msg)
    by_id[msg.arbitration_id] += 1


def _drain_queued(bus: can.BusABC, writer: can.Listener, stamp_arrival: bool, by_id: Counter[int]) -> int:
    """What was already received when the recording stopped still goes into the log."""
    try:
        while (msg := bus.recv(timeout=0.0)) is not None:
            _write(writer, msg, stamp_arrival, by_id)
    except can.CanError:
        return 1
    return 0
