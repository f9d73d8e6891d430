"""A log file's bytes as the replay reads them: its format by extension, decompressed, and cut at
the end of its last whole record.

A recording that was cut off (a recorder killed, a copy that stopped, a disk that filled) ends
inside a record: a text log inside a line, a BLF file inside an object, a gzip file inside its
stream. A parser handed such a tail may read a shorter frame out of it, or give up on the whole
file; so the tail is cut here, before any parser sees it, and reported (`Cut`), and the frames
before it are replayed. A file that is no log of its format at all is refused with one line
naming it (`LogFileError`), never a traceback.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from pathlib import Path

from can.io.blf import FILE_HEADER_STRUCT, OBJ_HEADER_BASE_STRUCT

FORMAT_NAMES = {
    ".log": "candump",
    ".asc": "Vector ASC",
    ".blf": "Vector BLF",
    ".csv": "python-can CSV",
    ".trc": "PEAK TRC",
    ".mf4": "ASAM MDF4",
}
"""The formats the replay reads, by extension (each optionally gzip-compressed: `.log.gz`)."""
TEXT_FORMATS = (".log", ".asc", ".csv", ".trc")
GZIP_MAGIC = b"\x1f\x8b"
GZIP_CHUNK = 1 << 20
"""Compressed bytes decompressed at a time: a corrupt stream keeps what came before the damage."""
BLF_SIGNATURE = b"LOGG"
BLF_OBJECT = b"LOBJ"


class LogFileError(ValueError):
    """A file the replay cannot read as a log; the message is one line naming the file."""

    def __init__(self, path: Path, problem: str) -> None:
        super().__init__(f"{path}: {problem}")


@dataclass(frozen=True)
class Cut:
    """Where a file stops being readable: its text's incomplete last line, or the offset of a
    binary file's first incomplete or corrupt record."""

    reason: str
    at_line: int | None = None
    at_byte: int | None = None


@dataclass(frozen=True)
class LogBytes:
    path: Path
    suffix: str
    """The format's extension (`FORMAT_NAMES`), lower case, without `.gz`."""
    data: bytes
    """The (decompressed) content up to the end of its last whole record."""
    cut: Cut | None
    """Where the file was cut short, or None if it ends with a whole record."""

    @property
    def format_name(self) -> str:
        return FORMAT_NAMES[self.suffix]


def log_suffix(path: Path) -> tuple[str, bool]:
    """The format's extension of `path` and whether it is gzip-compressed; LogFileError for a
    format the replay does not read."""
    suffixes = [s.lower() for s in path.suffixes[-2:]]
    compressed = suffixes[-1:] == [".gz"]
    suffix = (suffixes[0] if len(suffixes) == 2 else "") if compressed else (suffixes[-1:] or [""])[0]
    if suffix not in FORMAT_NAMES:
        known = ", ".join(FORMAT_NAMES)
        shown = suffix or "(no extension)"
        raise LogFileError(path, f"unknown log format {shown}: the replay reads {known}, each also as .gz")
    return suffix, compressed


def load_log_bytes(path: str | Path) -> LogBytes:
    """The readable content of the log at `path`: FileNotFoundError if there is no such file,
    LogFileError if it is empty or not of its format's kind at all."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such log file: {path}")
    suffix, compressed = log_suffix(path)
    data = path.read_bytes()
    if not data:
        raise LogFileError(path, "empty file")
    cut = None
    if compressed:
        data, cut = _gunzip(path, data)
        if not data:
            raise LogFileError(path, "empty file" if cut is None else f"nothing readable ({cut.reason})")
    if suffix in TEXT_FORMATS:
        if not data.strip():
            raise LogFileError(path, "empty file" if cut is None else f"nothing readable ({cut.reason})")
        data, cut = _whole_lines(data, cut)
    elif suffix == ".blf":
        data, cut = _whole_blf_objects(path, data, cut)
    return LogBytes(path, suffix, data, cut)


def _gunzip(path: Path, data: bytes) -> tuple[bytes, Cut | None]:
    """The decompressed members of a gzip file, up to a stream that ends early or is corrupt."""
    if not data.startswith(GZIP_MAGIC):
        raise LogFileError(path, "not a gzip file (its name ends in .gz)")
    parts: list[bytes] = []
    rest = data
    while rest:
        stream = zlib.decompressobj(16 + zlib.MAX_WBITS)
        for start in range(0, len(rest), GZIP_CHUNK):
            try:
                parts.append(stream.decompress(rest[start : start + GZIP_CHUNK]))
            except zlib.error as exc:
                offset = len(data) - len(rest) + start
                return b"".join(parts), Cut(f"corrupt gzip data in the block at byte {offset}: {exc}")
            if stream.eof:
                break
        if not stream.eof:
            return b"".join(parts), Cut("the gzip stream ends early")
        rest = stream.unused_data  # a further member (concatenated gzip files), or nothing
    return b"".join(parts), None


def _whole_lines(data: bytes, cut: Cut | None) -> tuple[bytes, Cut | None]:
    """Text up to its last line end: a writer ends every line, so a last line without one is
    the place the file was cut (with a gzip stream that ended early, the line after the text)."""
    if data.endswith(b"\n"):
        return data, None if cut is None else Cut(cut.reason, at_line=data.count(b"\n") + 1)
    end = data.rfind(b"\n") + 1
    line = data.count(b"\n", 0, end) + 1
    reason = "the last line is incomplete" if cut is None else f"{cut.reason}, inside a line"
    return data[:end], Cut(reason, at_line=line)


def _whole_blf_objects(path: Path, data: bytes, cut: Cut | None) -> tuple[bytes, Cut | None]:
    """BLF up to its last whole object: the file header, then objects of the size each one's
    header gives (python-can's reader would take a cut container's compressed tail as the end
    of the file, silently)."""
    header_size = FILE_HEADER_STRUCT.size
    if len(data) < header_size or not data.startswith(BLF_SIGNATURE):
        raise LogFileError(path, "not a BLF file (no LOGG signature at its start)")
    pos = int.from_bytes(data[4:6], "little")  # the header's own size
    base = OBJ_HEADER_BASE_STRUCT.size
    while pos < len(data):
        if len(data) - pos < base:
            return data[:pos], Cut("the last object's header is incomplete", at_byte=pos)
        signature, _, _, size, _ = OBJ_HEADER_BASE_STRUCT.unpack_from(data, pos)
        if signature != BLF_OBJECT or size < base:
            return data[:pos], Cut("corrupt: no object header where the next object starts", at_byte=pos)
        if pos + size > len(data):
            return data[:pos], Cut("the last object is incomplete", at_byte=pos)
        pos += size + size % 4  # objects are padded to 4 bytes as python-can writes them
    if cut is not None:
        return data, Cut(cut.reason, at_byte=len(data))
    return data, None
