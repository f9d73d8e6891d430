"""Dynamic DAQ: lists of ODTs of (address, size) entries, sampled when their event channel fires.

The master configures lists with FREE_DAQ → ALLOC_DAQ → ALLOC_ODT → ALLOC_ODT_ENTRY (in that order,
as XCP requires), fills entries with SET_DAQ_PTR + WRITE_DAQ, binds a list to an event channel with
SET_DAQ_LIST_MODE and starts it with START_STOP_DAQ_LIST / START_STOP_SYNCH. Each time the channel
fires (the 25 ms task after its step, the knock task after a cycle) every running list on it sends
one DTO per ODT: ``[absolute ODT number][4-byte timestamp, first ODT only, if enabled][entry bytes]``,
at most MAX_DTO = 8 bytes, not padded.

All entries of one event are read from one snapshot of the measurements, so they come from the same
step. The work per event is bounded by the allocation limits below.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum

from ecu_runtime.xcp.constants import MAX_DTO, PID_MAX_DAQ, Err, XcpError

MAX_DAQ_LISTS = 8
MAX_ODT_ENTRIES = 255
MAX_ENTRIES_PER_ODT = MAX_DTO - 1
MAX_ODT_ENTRY_SIZE = MAX_DTO - 1
TIMESTAMP_SIZE = 4
TIMESTAMP_TICK_S = 1e-6

MODE_ALTERNATING = 0x01
MODE_DIRECTION_STIM = 0x02
MODE_TIMESTAMP = 0x10
MODE_PID_OFF = 0x20
NO_BIT_OFFSET = 0xFF

Reader = Callable[[int, int], bytes]


class _Phase(IntEnum):
    """How far the allocation sequence has got since the last FREE_DAQ."""

    FREED = 0
    LISTS = 1
    ODTS = 2
    ENTRIES = 3


@dataclass
class _Entry:
    address: int = 0
    size: int = 0


@dataclass
class _DaqList:
    odts: list[list[_Entry]] = field(default_factory=list)
    first_pid: int = 0
    event: int | None = None
    prescaler: int = 1
    timestamp: bool = False
    selected: bool = False
    running: bool = False
    countdown: int = 0


class DaqEngine:
    """The DAQ configuration and its sampling; every refusal raises :class:`XcpError`."""

    def __init__(self, event_count: int, readable: Callable[[int, int], bool]) -> None:
        self.event_count = event_count
        self.readable = readable
        self.lists: list[_DaqList] = []
        self._phase = _Phase.FREED
        self._pointer: tuple[int, int, int] | None = None

    @property
    def running(self) -> bool:
        return any(d.running for d in self.lists)

    def free(self) -> None:
        self.lists = []
        self._phase = _Phase.FREED
        self._pointer = None

    def alloc_daq(self, count: int) -> None:
        if self._phase is not _Phase.FREED:
            raise XcpError(Err.SEQUENCE, "ALLOC_DAQ must follow FREE_DAQ")
        if count > MAX_DAQ_LISTS:
            raise XcpError(Err.MEMORY_OVERFLOW, f"{count} DAQ lists, at most {MAX_DAQ_LISTS}")
        self.lists = [_DaqList() for _ in range(count)]
        self._phase = _Phase.LISTS

    def alloc_odt(self, daq: int, count: int) -> None:
        if self._phase not in (_Phase.LISTS, _Phase.ODTS):
            raise XcpError(Err.SEQUENCE, "ALLOC_ODT must follow ALLOC_DAQ")
        daq_list = self._list(daq)
        if daq_list.odts:
            raise XcpError(Err.SEQUENCE, f"DAQ list {daq} already has ODTs")
        if sum(len(d.odts) for d in self.lists) + count > PID_MAX_DAQ + 1:
            raise XcpError(Err.MEMORY_OVERFLOW, f"more than {PID_MAX_DAQ + 1} ODTs")
        daq_list.odts = [[] for _ in range(count)]
        pid = 0
        for d in self.lists:
            d.first_pid = pid
            pid += len(d.odts)
        self._phase = _Phase.ODTS

    def alloc_odt_entry(self, daq: int, odt: int, count: int) -> None:
        if self._phase not in (_Phase.ODTS, _Phase.ENTRIES):
            raise XcpError(Err.SEQUENCE, "ALLOC_ODT_ENTRY must follow ALLOC_ODT")
        entries = self._odt(daq, odt)
        if entries:
            raise XcpError(Err.SEQUENCE, f"ODT {odt} of DAQ list {daq} already has entries")
        if count > MAX_ENTRIES_PER_ODT:
            raise XcpError(Err.OUT_OF_RANGE, f"{count} entries, at most {MAX_ENTRIES_PER_ODT} per ODT")
        total = sum(len(o) for d in self.lists for o in d.odts)
        if total + count > MAX_ODT_ENTRIES:
            raise XcpError(Err.MEMORY_OVERFLOW, f"more than {MAX_ODT_ENTRIES} ODT entries")
        entries.extend(_Entry() for _ in range(count))
        self._phase = _Phase.ENTRIES

    def set_pointer(self, daq: int, odt: int, entry: int) -> None:
        entries = self._odt(daq, odt)
        if self.lists[daq].running:
            raise XcpError(Err.DAQ_ACTIVE, f"DAQ list {daq} is running")
        if not 0 <= entry < len(entries):
            raise XcpError(Err.OUT_OF_RANGE, f"ODT {odt} of DAQ list {daq} has no entry {entry}")
        self._pointer = (daq, odt, entry)

    def write_entry(self, bit_offset: int, size: int, extension: int, address: int) -> None:
        if self._pointer is None:
            raise XcpError(Err.SEQUENCE, "WRITE_DAQ without SET_DAQ_PTR")
        daq, odt, entry = self._pointer
        if self.lists[daq].running:
            raise XcpError(Err.DAQ_ACTIVE, f"DAQ list {daq} is running")
        entries = self.lists[daq].odts[odt]
        if entry >= len(entries):
            raise XcpError(Err.OUT_OF_RANGE, "WRITE_DAQ past the last entry of the ODT")
        if bit_offset != NO_BIT_OFFSET:
            raise XcpError(Err.OUT_OF_RANGE, "bit-wise entries are not supported")
        if not 1 <= size <= MAX_ODT_ENTRY_SIZE:
            raise XcpError(Err.OUT_OF_RANGE, f"entry size {size}, must be 1..{MAX_ODT_ENTRY_SIZE}")
        if extension != 0:
            raise XcpError(Err.OUT_OF_RANGE, "only address extension 0 exists")
        if not self.readable(address, size):
            raise XcpError(Err.ACCESS_DENIED, f"{size} bytes at {address:#x} cannot be measured")
        entries[entry] = _Entry(address, size)
        self._pointer = (daq, odt, entry + 1)

    def set_mode(self, mode: int, daq: int, event: int, prescaler: int) -> None:
        daq_list = self._list(daq)
        if daq_list.running:
            raise XcpError(Err.DAQ_ACTIVE, f"DAQ list {daq} is running")
        if mode & (MODE_ALTERNATING | MODE_DIRECTION_STIM | MODE_PID_OFF):
            raise XcpError(Err.OUT_OF_RANGE, f"mode {mode:#04x}: only DAQ with identification field")
        if not 0 <= event < self.event_count:
            raise XcpError(Err.OUT_OF_RANGE, f"no event channel {event}")
        if prescaler < 1:
            raise XcpError(Err.OUT_OF_RANGE, "prescaler must be >= 1")
        daq_list.event = event
        daq_list.prescaler = prescaler
        daq_list.timestamp = bool(mode & MODE_TIMESTAMP)

    def start_stop(self, mode: int, daq: int) -> int:
        """Mode 0 stops, 1 starts, 2 selects the list; returns its first PID."""
        daq_list = self._list(daq)
        if mode == 0:
            daq_list.running = False
        elif mode in (1, 2):
            self._check_config(daq)
            if mode == 1:
                self._start(daq_list)
            else:
                daq_list.selected = True
        else:
            raise XcpError(Err.OUT_OF_RANGE, f"START_STOP_DAQ_LIST mode {mode}")
        return daq_list.first_pid

    def start_stop_synch(self, mode: int) -> None:
        """Mode 0 stops all lists, 1 starts the selected ones, 2 stops the selected ones.

        The selected lists are checked again before any starts: a list selected, then given a
        timestamp or more entries, would otherwise send DTOs longer than MAX_DTO."""
        if mode not in (0, 1, 2):
            raise XcpError(Err.OUT_OF_RANGE, f"START_STOP_SYNCH mode {mode}")
        if mode == 1:
            for index, daq_list in enumerate(self.lists):
                if daq_list.selected:
                    self._check_config(index)
        for daq_list in self.lists:
            if mode == 0:
                daq_list.running = False
            elif daq_list.selected:
                if mode == 1:
                    self._start(daq_list)
                else:
                    daq_list.running = False
            daq_list.selected = False

    def sample(self, event: int, now_s: float, read: Reader) -> list[bytes]:
        """The DTOs of every running list on ``event`` whose prescaler is due."""
        frames: list[bytes] = []
        for daq_list in self.lists:
            if not daq_list.running or daq_list.event != event:
                continue
            if daq_list.countdown > 0:
                daq_list.countdown -= 1
                continue
            daq_list.countdown = daq_list.prescaler - 1
            for index, entries in enumerate(daq_list.odts):
                dto = bytearray((daq_list.first_pid + index,))
                if index == 0 and daq_list.timestamp:
                    dto += struct.pack("<I", round(now_s / TIMESTAMP_TICK_S) & 0xFFFFFFFF)
                for entry in entries:
                    if entry.size:
                        dto += read(entry.address, entry.size)
                frames.append(bytes(dto))
        return frames

    def _start(self, daq_list: _DaqList) -> None:
        daq_list.running = True
        daq_list.countdown = 0

    def _check_config(self, daq: int) -> None:
        daq_list = self.lists[daq]
        if daq_list.event is None:
            raise XcpError(Err.DAQ_CONFIG, f"DAQ list {daq} has no event channel (SET_DAQ_LIST_MODE)")
        for index, entries in enumerate(daq_list.odts):
            room = MAX_DTO - 1 - (TIMESTAMP_SIZE if index == 0 and daq_list.timestamp else 0)
            used = sum(e.size for e in entries)
            if used > room:
                raise XcpError(
                    Err.DAQ_CONFIG, f"ODT {index} of DAQ list {daq} needs {used} bytes, has {room}"
                )

    def _list(self, daq: int) -> _DaqList:
        if not 0 <= daq < len(self.lists):
            raise XcpError(Err.OUT_OF_RANGE, f"no DAQ list {daq}")
        return self.lists[daq]

    def _odt(self, daq: int, odt: int) -> list[_Entry]:
        daq_list = self._list(daq)
        if not 0 <= odt < len(daq_list.odts):
            raise XcpError(Err.OUT_OF_RANGE, f"DAQ list {daq} has no ODT {odt}")
        return daq_list.odts[odt]
