"""A2L measurements of a running ECU by DAQ into an MDF4 file (`ecu-runtime cal measure`).

pyxcp is the master: each event channel the chosen signals belong to gets a DAQ list with
timestamps (the 25 ms step's signals one, the knock cycle's another), pyxcp decodes the DTOs
and this recorder keeps them per list. The MDF has one channel group per event, named as the
A2L EVENT, each channel named, united and described as its A2L MEASUREMENT, enumerations with
their verbal table as value-to-text. The time axis is the ECU's: the 32-bit µs DAQ timestamp of
each sample (the executive's clock, simulated time in lockstep), unwrapped across its wrap, so
a sample's time is when the ECU computed it, whatever the bus and the host did to its arrival.
"""

from __future__ import annotations

import difflib
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import numpy as np
from asammdf import MDF, Signal
from pyxcp.daq_stim import DaqList, DaqOnlinePolicy
from pyxcp.transport.base import FrameCategory

from ecu_runtime.mdf_text import value_to_text
from ecu_runtime.xcp.daq import TIMESTAMP_SIZE, TIMESTAMP_TICK_S
from ecu_runtime.xcp.measurements import Measurement, MeasurementRegistry
from ecu_runtime.xcp.protocol import DEFAULT_EVENTS, EventChannel

TIMESTAMP_SPAN = 1 << (8 * TIMESTAMP_SIZE)
"""Ticks of the DAQ timestamp before it wraps (71.6 minutes of µs)."""
PYXCP_TYPES = {"FLOAT32_IEEE": "F32", "FLOAT64_IEEE": "F64", "UBYTE": "U8", "ULONG": "U32", "SLONG": "I32"}
NUMPY_TYPES = {"F32": np.float32, "F64": np.float64, "U8": np.uint8, "U32": np.uint32, "I32": np.int32}
GAP_FACTOR = 1.5
"""A step between two samples longer than this many event periods is a gap: releases the ECU
skipped (overruns, which ``runtime.deadline_misses`` counts) or samples lost on the way."""
CLOSE_MATCHES = 3


class MeasureError(ValueError):
    """A measurement that cannot be made as asked, in one line."""


def resolve_signals(registry: MeasurementRegistry, names: Sequence[str]) -> list[Measurement]:
    """The registry's measurements named (each once, in the order given); an unknown name is a
    MeasureError listing the close matches."""
    by_name = {m.name: m for m in registry.measurements}
    chosen: dict[str, Measurement] = {}
    for name in names:
        if name not in by_name:
            close = difflib.get_close_matches(name, list(by_name), n=CLOSE_MATCHES, cutoff=0.5)
            hint = f"; did you mean {', '.join(close)}?" if close else "; `ecu-runtime a2l` lists them"
            raise MeasureError(f"{name}: no such measurement in this ECU's A2L{hint}")
        chosen.setdefault(name, by_name[name])
    if not chosen:
        raise MeasureError("--signals names no measurement")
    return list(chosen.values())


@dataclass
class Group:
    """The signals of one event channel: one DAQ list, one MDF channel group."""

    number: int
    event: EventChannel
    signals: list[Measurement]
    samples: list[tuple[int, list[float | int]]] = field(default_factory=list)
    """Each sample's DAQ timestamp as the ECU sent it (ticks, wrapping) and its values in pyxcp's
    order of the list's entries (``order``); one append each, so a reader never sees half of one."""
    order: list[str] = field(default_factory=list)

    def daq_list(self) -> DaqList:
        return DaqList(
            name=self.event.name,
            event_num=self.number,
            stim=False,
            enable_timestamps=True,
            measurements=[(m.name, m.address, 0, PYXCP_TYPES[m.dtype.a2l_name]) for m in self.signals],
            priority=0,
            prescaler=1,
        )


def event_groups(
    signals: Sequence[Measurement], events: Sequence[EventChannel] = DEFAULT_EVENTS
) -> list[Group]:
    """The signals grouped by the event channel they belong to, in channel order."""
    numbers = {event.name: number for number, event in enumerate(events)}
    groups: dict[int, Group] = {}
    for m in signals:
        number = numbers[m.event]
        groups.setdefault(number, Group(number, events[number], [])).signals.append(m)
    return [groups[n] for n in sorted(groups)]


class DaqRecorder(DaqOnlinePolicy):
    """Keeps every decoded sample of the groups' DAQ lists with the ECU's timestamp (pyxcp calls
    it from its receive thread).

    pyxcp hands each sample's timestamp over relative to its list's first, which loses the ECU's
    clock and how the lists' clocks line up; so the timestamp is taken here from each sample's
    first DTO, ``[PID][4-byte timestamp]...`` (``daq.py``), and pyxcp decodes the values.
    """

    def __init__(self, groups: Sequence[Group]) -> None:
        self.groups = list(groups)
        super().__init__([g.daq_list() for g in self.groups], logger=logging.getLogger("pyxcp.daq"))
        self.origin: int | None = None
        """The raw timestamp of the first sample of all lists: where the unwrapped axis starts."""
        self.last_arrival = 0.0
        """time.monotonic() of the last sample, for the caller to notice an ECU that went silent."""
        self._list_of_pid: dict[int, int] = {}
        self._stamp: dict[int, int] = {}

    def arm(self) -> None:
        """Configure the lists on the ECU (pyxcp's setup), learn how pyxcp laid them out, start them."""
        self.setup()
        for group, daq_list in zip(self.groups, self.daq_lists, strict=True):
            group.order = [name for name, *_ in daq_list.headers]  # pyxcp packs ODTs in its own order
        self._list_of_pid = {pid: index for index, pid in enumerate(self.first_pids())}
        self.start()

    def feed(self, frame_cat: int, counter: int, timestamp: int, payload: bytes) -> None:
        if int(frame_cat) == int(FrameCategory.DAQ) and payload and payload[0] in self._list_of_pid:
            stamp = int.from_bytes(payload[1 : 1 + TIMESTAMP_SIZE], "little")
            self._stamp[self._list_of_pid[payload[0]]] = stamp
        super().feed(frame_cat, counter, timestamp, payload)

    def on_daq_list(self, daq_list: int, timestamp0: int, timestamp1: int, payload: list) -> None:
        stamp = self._stamp[daq_list]
        if self.origin is None:
            self.origin = stamp
        self.groups[daq_list].samples.append((stamp, payload))
        self.last_arrival = time.monotonic()

    @property
    def samples(self) -> int:
        return sum(len(g.samples) for g in self.groups)


def unwrapped_ticks(stamps: Sequence[int], origin: int) -> np.ndarray:
    """Timestamps (ticks) on the unwrapped axis from ``origin`` (the first sample's of all
    groups): each is a non-negative count of ticks after its predecessor (the first: after the
    origin), so a wrap adds the span instead of going back."""
    steps = np.mod(np.diff(np.asarray([origin, *stamps], dtype=np.int64)), TIMESTAMP_SPAN)
    return origin + np.cumsum(steps)


@dataclass(frozen=True)
class GroupSummary:
    event: str
    signals: int
    samples: int
    gaps: int | None
    """Steps longer than GAP_FACTOR periods (None: an event without a period)."""
    missing: int | None
    """Periods without a sample in the gaps."""


def summarize(group: Group, ticks: np.ndarray) -> GroupSummary:
    if not group.event.cycle_ms:
        return GroupSummary(group.event.name, len(group.signals), len(ticks), None, None)
    period = group.event.cycle_ms * 1e-3 / TIMESTAMP_TICK_S
    steps = np.diff(ticks) / period
    long = steps[steps > GAP_FACTOR]
    missing = int(np.rint(long).sum() - len(long))
    return GroupSummary(group.event.name, len(group.signals), len(ticks), len(long), missing)


def write_measurement(path: Path, recorder: DaqRecorder, started: datetime) -> list[GroupSummary]:
    """Write the recorder's groups as an MDF4 file at ``path``: one channel group per event."""
    mdf = MDF(version="4.10")
    mdf.header.start_time = started
    summaries = []
    for group in recorder.groups:
        taken = list(group.samples)
        ticks = unwrapped_ticks([stamp for stamp, _ in taken], recorder.origin or 0)
        t = ticks * TIMESTAMP_TICK_S
        columns = list(zip(*(row for _, row in taken), strict=True)) or [()] * len(group.order)
        by_name = dict(zip(group.order, columns, strict=True))
        mdf.append(
            [_signal(m, by_name[m.name], t) for m in group.signals],
            acq_name=group.event.name,
            comment=f"DAQ event {group.number} {group.event.name}: ECU timestamps, s",
        )
        summaries.append(summarize(group, ticks))
    mdf.save(path, overwrite=True, compression=0)
    mdf.close()
    return summaries


def _signal(m: Measurement, values: Sequence[float | int], t: np.ndarray) -> Signal:
    samples = np.asarray(values, dtype=NUMPY_TYPES[PYXCP_TYPES[m.dtype.a2l_name]])
    conversion = value_to_text(dict(enumerate(m.choices))) if m.choices else None
    return Signal(samples, t, name=m.name, unit=m.unit, comment=m.description, conversion=conversion)


def wait_while_streaming(
    recorder: DaqRecorder, stop: Callable[[], bool], duration_s: float | None, silence_s: float
) -> None:
    """Return at the end of ``duration_s`` (host time) or at ``stop``; raise MeasureError when a
    periodic event's samples do not come for ``silence_s`` (the ECU stopped, or never started)."""
    periodic = any(g.event.cycle_ms for g in recorder.groups)
    start = time.monotonic()
    end = float("inf") if duration_s is None else start + duration_s
    while not stop() and (now := time.monotonic()) < end:
        since = now - max(start, recorder.last_arrival)
        if periodic and since > silence_s:
            what = "stopped sending" if recorder.samples else "sent nothing"
            raise MeasureError(f"the ECU {what}: no DAQ sample for {since:.1f} s")
        time.sleep(min(0.05, max(0.0, end - now)))
