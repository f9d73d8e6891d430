"""Reading a log of any format the replay takes (candump .log, .asc, .blf, .csv, .trc, .mf4, each
also .gz) into the columns the replay works on (`FrameTable`), without letting one bad record end
the replay and without a silent answer about a bad file.

The file is first loaded as whole records (`log_file`): a file that is empty or not of its
format's kind is refused in one line naming it, and a file cut off inside a record is read up to
that record and reported (`Truncation`). candump logs, the format of `candump -l` and `ecu-runtime
record`'s default, are then parsed with array operations (`candump`), each line that is not a
regular frame line by python-can's reader alone; every other format goes through python-can's
reader.

python-can's text readers raise on a malformed line (a non-hex byte, a missing field) and their
generator is then finished. Here the reader's file is wrapped in a line tap that remembers the
line being parsed; after a parse error the record is noted (line number, text, error) and the
reader's iteration is started again on the same file, which resumes at the next line. A restarted
iteration begins with each reader's preamble (a header-line skip or scan), so the tap first hands
it one blank line to consume. The lines python-can's readers drop with a logged warning instead
(the TRC reader's) are noted the same way. Binary formats (.blf) cannot be resynchronised after a
corrupt object: reading stops there and is reported as a truncation with the frames read so far.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import io
import logging
import struct
import zlib
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import can
import cantools
import numpy as np
from can.io.blf import BLFParseError
from can.io.generic import MessageReader, TextIOMessageReader

from ecu_runtime.can.contract import load_contract
from ecu_runtime.replay.candump import read_candump
from ecu_runtime.replay.collector import collector_paused
from ecu_runtime.replay.frame_table import FrameTable
from ecu_runtime.replay.log_file import LogBytes, LogFileError, load_log_bytes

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
PYTHON_CAN_READERS: dict[str, type[MessageReader]] = {
    ".log": can.CanutilsLogReader,  # its odd lines (`candump`), and as the reference in tests
    ".asc": can.ASCReader,
    ".blf": can.BLFReader,
    ".csv": can.CSVReader,
    ".trc": can.TRCReader,
    ".mf4": can.MF4Reader,
}
READER_LOGGER = "can.io"
"""python-can's readers log the records they drop here (the TRC reader: a line it cannot parse)."""


@dataclass(frozen=True)
class SkippedRecord:
    where: str
    text: str
    error: str


@dataclass(frozen=True)
class Truncation:
    """A log that ends inside a record: where, why, and how many frames were read before it."""

    frames: int
    reason: str
    at_line: int | None = None
    """Text formats: the line the file ends inside (not read)."""
    at_byte: int | None = None
    """Binary formats: where reading stopped: the offset of an incomplete or misplaced object, or
    the end of one whose content is corrupt (its frames before the damage are read)."""

    def as_dict(self) -> dict[str, Any]:
        where = {"at_line": self.at_line} if self.at_line is not None else {"at_byte": self.at_byte}
        return {**where, "frames": self.frames, "reason": self.reason}

    def describe(self) -> str:
        where = f"line {self.at_line}" if self.at_line is not None else f"byte {self.at_byte}"
        return f"truncated at {where} ({self.reason}); {self.frames} frames read before it"


@dataclass
class LogContents:
    path: Path
    table: FrameTable
    """Every frame read, in timestamp order (stable: equal timestamps keep the file's order)."""
    skipped: list[SkippedRecord] = field(default_factory=list)
    skipped_count: int = 0
    truncated: Truncation | None = None
    """Where the file was cut short (the frames before it are read), else None."""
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
    """All frames of the log at `path`; malformed records are skipped and reported, a cut-off end
    is reported as `truncated`.

    Raises FileNotFoundError if there is no such file, LogFileError (a ValueError, one line naming
    the file) for a format the replay does not read, an empty file, or one of which no record is
    a frame of its format.
    """
    raw = load_log_bytes(path)
    contents = _read_candump(raw) if raw.suffix == ".log" else _read_with_python_can(raw)
    if raw.cut is not None and contents.truncated is None:
        cut = raw.cut
        contents.truncated = Truncation(len(contents.table), cut.reason, cut.at_line, cut.at_byte)
    if not len(contents.table):
        raise LogFileError(raw.path, _no_frame(raw, contents))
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


def _no_frame(raw: LogBytes, contents: LogContents) -> str:
    """Why a file with content holds no frame, in one line."""
    if contents.truncated is not None and not contents.skipped:
        return f"no whole record before the file is cut short: {contents.truncated.describe()}"
    what = f"not a {raw.format_name} log: no record of it is a frame"
    if contents.skipped:
        first = contents.skipped[0]
        what += f" ({first.where}: {first.text[:60]!r}: {first.error})"
    if contents.truncated is not None:
        what += f"; {contents.truncated.describe()}"
    return what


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


def _read_candump(raw: LogBytes) -> LogContents:
    read = read_candump(raw.data)
    contents = LogContents(raw.path, read.table)
    for line in read.odd_lines:
        if line.error is not None:
            contents.note_skipped(SkippedRecord(f"line {line.line_number}", line.text, line.error))
    return contents


def _read_with_python_can(raw: LogBytes) -> LogContents:
    reader_type = PYTHON_CAN_READERS[raw.suffix]
    contents = LogContents(
        raw.path, FrameTable.from_messages([]), relative_times=reader_type is can.ASCReader
    )
    file: io.IOBase
    if raw.suffix in {".blf", ".mf4"}:
        file = io.BytesIO(raw.data)
    else:
        file = io.StringIO(raw.data.decode("utf-8", errors="replace"))
    frames: list[can.Message] = []
    with _dropped_records(contents):
        reader = _open_reader(raw, reader_type, file)
        try:
            for msg in _messages(reader, contents, frames):
                frames.append(msg)
        finally:
            reader.stop()
    contents.table = FrameTable.from_messages(frames)
    return contents


def _open_reader(raw: LogBytes, reader_type: type[MessageReader], file: io.IOBase) -> MessageReader:
    """python-can's reader of the format on `file`; LogFileError if its preamble is refused."""
    try:
        return reader_type(file=file)
    except NotImplementedError:  # python-can's MF4 reader without asammdf
        raise LogFileError(
            raw.path, f"reading {raw.format_name} needs asammdf: pip install 'ecu-runtime[mdf]'"
        ) from None
    except (*PARSE_ERRORS, *_mdf_errors(raw), OSError) as exc:
        raise LogFileError(raw.path, f"not a {raw.format_name} log: {type(exc).__name__}: {exc}") from None


def _mdf_errors(raw: LogBytes) -> tuple[type[Exception], ...]:
    """asammdf's own exception, which it raises for a file that is no MDF (where it is installed)."""
    if raw.suffix != ".mf4" or importlib.util.find_spec("asammdf") is None:
        return ()
    from asammdf.blocks.utils import MdfException  # noqa: PLC0415 - asammdf: 0.5 s to import

    return (MdfException,)


@contextlib.contextmanager
def _dropped_records(contents: LogContents) -> Iterator[None]:
    """The records python-can's readers drop with a logged warning, noted as skipped (and kept
    off the console: the report has them)."""

    class Note(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            contents.note_skipped(SkippedRecord("record", record.getMessage()[:200], "dropped by python-can"))

    logger = logging.getLogger(READER_LOGGER)
    handler, propagate = Note(logging.WARNING), logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.propagate = propagate


def _messages(reader: MessageReader, contents: LogContents, read: list[can.Message]) -> Iterator[can.Message]:
    """The reader's frames, resuming after each malformed record (`read`: those so far)."""
    tap = None
    if isinstance(reader, TextIOMessageReader):
        tap = _LineTap(reader.file)
        reader.file = tap
    last_failure, again = -1, False
    while True:
        try:
            yield from reader
            return
        except PARSE_ERRORS as exc:
            error = f"{type(exc).__name__}: {exc}"
            if tap is None:
                at_byte = reader.file.tell() if hasattr(reader.file, "tell") else None
                contents.truncated = Truncation(len(read), f"unreadable: {error}", at_byte=at_byte)
                return
            if tap.line_number == last_failure:
                if again:  # it fails without reading a line (its preamble at the end): nothing is left
                    return
                again = True
                continue  # the preamble refused the blank line itself: go on with the next real line
            last_failure, again = tap.line_number, False
            contents.note_skipped(SkippedRecord(f"line {last_failure}", tap.last_line.strip()[:200], error))
            tap.restart()
