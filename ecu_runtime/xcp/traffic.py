"""Calibration traffic from a real master, to measure what XCP costs the 25 ms loop.

``calibration_traffic`` keeps one pyxcp session busy the way a calibration engineer's tool does:
a SHORT_UPLOAD of a measurement every ``read_period_s`` (a gauge) and, every ``write_every``
reads, a DOWNLOAD of a parameter cycling through ``values`` (each one validated, persisted and
applied at a step boundary by the ECU). It returns the round trips it measured; run it in a
thread or a process of its own against ``ecu-runtime run`` (in-process virtual bus, vcan0, can0).
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

from ecu_runtime.xcp.client import CalibrationClient


@dataclass
class TrafficReport:
    """Round trips in seconds, and what went wrong."""

    read_s: list[float] = field(default_factory=list)
    write_s: list[float] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)


def calibration_traffic(
    client: CalibrationClient,
    stop: threading.Event,
    read_address: int,
    write_path: str,
    values: Sequence[float],
    read_period_s: float = 0.025,
    write_every: int = 10,
    read_length: int = 4,
) -> TrafficReport:
    """Reads and writes through ``client`` (entered, calibration unlocked) until ``stop`` is set."""
    report = TrafficReport()
    master = client.master
    image = client.read_bytes(client.layout.base, client.layout.size)
    cycle = itertools.cycle(values)
    clock = time.perf_counter
    next_read = clock()
    for count in itertools.count(1):
        if stop.is_set():
            break
        started = clock()
        try:
            master.shortUpload(read_length, read_address)
            report.read_s.append(clock() - started)
            if count % write_every == 0:
                started = clock()
                client.write({write_path: next(cycle)}, current=image)
                report.write_s.append(clock() - started)
        except Exception as exc:  # keep the traffic going; the report has it
            report.errors.append(f"{type(exc).__name__}: {exc}")
        next_read += read_period_s
        stop.wait(max(0.0, next_read - clock()))
    return report
