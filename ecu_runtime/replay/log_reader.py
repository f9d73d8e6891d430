"""Reading a python-can log of any format (`can.LogReader`: .log, .asc, .blf, .csv, .trc, ... , .gz),
without letting one bad record end the replay, into the columns the replay works on (`FrameTable`).

candump logs (.log, .log.gz), the format of `candump -l` and `ecu-runtime record`'s default, are
parsed with array operations (`candump`), each line that is not a regular frame line by python-can's
reader alone; every other format goes through python-can's reader.

python-can's text readers raise on a malformed line (a truncated candump line, a non-hex byte) and
their generator is then finished. Here the reader's file is wrapped in a line tap that remembers
the line being parsed; after a parse error the record is noted (line number, text, error) and the
reader's iteration is started again on the same file, which resumes at the next line. A restarted
iteration begins with each reader's preamble (a header-line skip or scan), so the tap first hands
it one blank line to consume. Binary formats (.blf) cannot be resynchronised after a corrupt
object: reading stops there and the reason is reported with the frames read so far.
"""

from __future__ import annotations

import functools
import gzip
import struct
import zlib
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import can
import cantools
import numpy as np
from can.io.blf import BLFParseError
from can.io.generic import MessageReader, TextIOMessageReader

from ecu_runtime.can.contract import load_contract
from ecu_runtime.replay.candump import read_candump
from ecu_runtime.replay.collector import collector_paused
from ecu_runtime.replay.frame_table import FrameTable

PARSE_ERRORS = (
    ValueError,
    IndexError,
    KeyError,
    TypeError,
    struct.error,
    zlib.error,
    EOFError,
    BLFParseError,
)
KEPT_SKIPPED = 20
"""Malformed records kept with their text for the report; all are counted."""


@dataclass(frozen=True)
class SkippedRecord:
    where: str
    text: str
    error: str


@dataclass
class LogContents:
    path: Path
    table: FrameTable
    """Every frame read, in timestamp order (stable: equal timestamps keep the file's order)."""
    skipped: list[SkippedRecord] = field(default_factory=list)
    skipped_count: int = 0
    truncated: str | None = None
    """Why reading stopped before the end of the file (binary formats), else None."""
    reordered: int = 0
    """Frames whose timestamp was earlier than the frame before them in the file."""
    relative_times: bool = False
    """The format's times count from the first frame (python-can's .asc reader), not on the bus
    clock: the grid a latched live ECU ran on cannot be placed on them."""

    def note_skipped(self, record: SkippedRecord) -> None:
        self.skipped_count += 1
        if len(self.skipped) < KEPT_SKIPPED:
            self.skipped.append(record)

    @functools.cached_property
    def frames(self) -> list[can.Message]:
        """The table's frames as python-can Messages (made on first use: a real-time playback)."""
        return self.table.messages()


class _LineTap:
    """A text reader's file that remembers the line being parsed and can replay a blank line."""

    def __init__(self, file: TextIO) -> None:
        self._file = file
        self.line_number = 0
        self.last_line = ""
        self._blank_pending = False

    def __iter__(self) -> _LineTap:
        return self

    def __next__(self) -> str:
        if self._blank_pending:
            self._blank_pending = False
            return "\n"
        line = next(self._file)
        self.line_number += 1
        self.last_line = line
        return line

    def restart(self) -> None:
        self._blank_pending = True

    def close(self) -> None:
        self._file.close()


def read_log(path: str | Path) -> LogContents:
    """All frames of the log at `path`; malformed records are skipped and reported.

    Raises ValueError for a file type python-can cannot read, OSError if the file cannot be opened.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such log file: {path}")
    suffixes = [s.lower() for s in path.suffixes[-2:]]
    if suffixes[-1:] == [".log"] or suffixes == [".log", ".gz"]:
        contents = _read_candump(path, suffixes[-1] == ".gz")
    else:
        contents = _read_with_python_can(path)
    table = contents.table
    finite = np.isfinite(table.timestamp)
    if not finite.all():
        for i in np.flatnonzero(~finite).tolist():
            contents.note_skipped(SkippedRecord(f"frame {i}", repr(table.message(i)), "timestamp not finite"))
        table = table.take(finite)
    contents.reordered = int(np.count_nonzero(np.diff(table.timestamp) < 0))
    if contents.reordered:
        table = table.take(np.argsort(table.timestamp, kind="stable"))
    contents.table = table
    return contents


def read_with_contract(
    path: str | Path, contract: str | Path | None = None
) -> tuple[LogContents, cantools.database.Database]:
    """`read_log(path)` and `load_contract(contract)`, the contract parsed on a second thread
    meanwhile: parsing the DBC is 15-50 ms of pure Python, which fits in the time the read's
    numpy loops leave a core idle. The cyclic collector is paused meanwhile: the parse makes
    enough objects to start full collections of the whole heap, 20-50 ms of a 10-minute log's
    read (measured), and neither makes cycles."""
    with collector_paused(), ThreadPoolExecutor(1) as pool:
        db = pool.submit(load_contract, contract)
        log = read_log(path)
        return log, db.result()


def _read_candump(path: Path, compressed: bool) -> LogContents:
    raw = gzip.decompress(path.read_bytes()) if compressed else path.read_bytes()
    read = read_candump(raw)
    contents = LogContents(path, read.table)
    for line in read.odd_lines:
        if line.error is not None:
            contents.note_skipped(SkippedRecord(f"line {line.line_number}", line.text, line.error))
    return contents


def _read_with_python_can(path: Path) -> LogContents:
    reader = can.LogReader(path)
    contents = LogContents(
        path, FrameTable.from_messages([]), relative_times=isinstance(reader, can.ASCReader)
    )
    frames: list[can.Message] = []
    try:
        for msg in _messages(reader, contents, frames):
            frames.append(msg)
    finally:
        reader.stop()
    contents.table = FrameTable.from_messages(frames)
    return contents


def _messages(reader: MessageReader, contents: LogContents, read: list[can.Message]) -> Iterator[can.Message]:
    """The reader's frames, resuming after each malformed record (`read`: those so far)."""
    tap = None
    if isinstance(reader, TextIOMessageReader):
        tap = _LineTap(reader.file)
        reader.file = tap
    last_failure = -1
    while True:
        try:
            yield from reader
            return
        except PARSE_ERRORS as exc:
            error = f"{type(exc).__name__}: {exc}"
            if tap is None:
                contents.truncated = f"unreadable after {len(read)} frames: {error}"
                return
            if tap.line_number == last_failure:
                continue  # the preamble refused the blank line itself: go on with the next real line
            last_failure = tap.line_number
            contents.note_skipped(SkippedRecord(f"line {last_failure}", tap.last_line.strip()[:200], error))
            tap.restart()
