"""candump logs (``candump -l``, python-can's .log) read into a `FrameTable` with array operations.

python-can's `CanutilsLogReader` takes 5-12 µs a line (a Python loop over the data's hex pairs,
then a Message); a 10-minute rig log of 240 000 lines is 1.5-3 s of it, where a 1000x replay has
0.6 s for everything. Here the whole file is one byte array: the line bounds, the field bounds
(the closing parenthesis and the space after the channel searched for, the other separators
checked where the layout puts them) and the hex digits are found and converted for all lines at
once, and only the payloads become Python objects (one bytes object per frame).

The lines this parses are the regular ones, ``(SECONDS) CHANNEL ID#HEX`` with an optional
`` R``/`` T`` direction, an FD frame ``ID##FHEX``, a 3-digit standard or 8-digit extended id,
SECONDS plain digits with one point. Any other non-blank line (a remote or error frame, other
whitespace, a malformed or truncated line) is handed to python-can's reader alone, so it gives
exactly what that reader gives, or the reason it fails; the frames keep the file's order.
"""

from __future__ import annotations

import dataclasses
import io
import itertools
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from can.io.canutils import CAN_ERR_FLAG, CANFD_BRS, CANFD_ESI, CanutilsLogReader

from ecu_runtime.replay.frame_table import HEAD_BYTES, FrameTable, objects

_HEX = np.full(256, -1, dtype=np.int16)
for _digit in b"0123456789":
    _HEX[_digit] = _digit - ord("0")
for _digit in b"abcdef":
    _HEX[_digit] = _digit - ord("a") + 10
    _HEX[_digit - 32] = _digit - ord("a") + 10
_HEX_PAIR = np.zeros(1 << 16, dtype=np.uint8)
"""The byte of two hex digits read as one little-endian uint16 (first digit in the low byte)."""
_HEX_PAIR_OK = np.zeros(1 << 16, dtype=bool)
_HEX_DIGITS = np.flatnonzero(_HEX >= 0)
for _first in _HEX_DIGITS.tolist():
    _pairs = _first | (_HEX_DIGITS << 8)  # this first digit before every second one
    _HEX_PAIR[_pairs] = _HEX[_first] * 16 + _HEX[_HEX_DIGITS]
    _HEX_PAIR_OK[_pairs] = True
_SPACE, _HASH, _OPEN, _CLOSE, _POINT = (ord(c) for c in " #().")
FIELD_MAX = 160
"""Bytes a field may span here (an FD frame's 64 data bytes are 128): longer lines are odd."""
BLOCK_BYTES = 1 << 21
"""About how many bytes of lines are parsed at a time (a block ends at a line end)."""
MAX_WORKERS = 4
"""Threads parsing blocks at once, at most (the numpy loops are memory-bound beyond a few)."""
_DIRECTION = np.zeros(256, dtype=bool)
_DIRECTION[list(b"RTrt")] = True
_DIGIT = np.zeros(256, dtype=bool)
_DIGIT[list(b"0123456789")] = True


@dataclass(frozen=True)
class OddLine:
    """A line python-can's reader parsed alone: its frame, or why it failed."""

    line_number: int
    text: str
    table: FrameTable | None
    error: str | None


@dataclass(frozen=True)
class CandumpRead:
    table: FrameTable
    """Every frame, in the file's order."""
    odd_lines: list[OddLine]
    """The lines python-can's reader took alone, in the file's order."""


def _first_at_or_after(positions: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Per start, the first of `positions` at or after it (a value past every line if none)."""
    if not len(positions):
        return np.full(len(starts), 1 << 62)
    index = np.searchsorted(positions, starts)
    return np.where(index < len(positions), positions[np.minimum(index, len(positions) - 1)], 1 << 62)


def _gather(padded: np.ndarray, starts: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """Rows of `padded[start:start + width]` (widths up to FIELD_MAX), zero-padded to the widest
    (an 'S' array's padding)."""
    width = int(widths.max()) if len(widths) else 0
    windows = np.lib.stride_tricks.sliding_window_view(padded, width)
    if (widths == width).all():  # one width (one channel name, the usual case): nothing to pad
        return windows[starts]
    inside = np.arange(width)[None, :] < widths[:, None]
    return np.where(inside, windows[starts], 0).astype(np.uint8)


def _hex_values(padded: np.ndarray, starts: np.ndarray, digits: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The hexadecimal numbers of up to 15 digits at each start, and whether all were hex digits;
    the rows of one digit count at a time, as one product with the powers of 16."""
    values = np.zeros(len(starts), dtype=np.int64)
    good = np.ones(len(starts), dtype=bool)
    for count in np.flatnonzero(np.bincount(digits)).tolist():
        if count == 0:
            continue
        rows = np.flatnonzero(digits == count)
        codes = _HEX[np.lib.stride_tricks.sliding_window_view(padded, count)[starts[rows]]].astype(np.int64)
        good[rows] = _rows_all(codes >= 0)
        values[rows] = codes @ (16 ** np.arange(count - 1, -1, -1, dtype=np.int64))
    return values, good


def _rows_all(matrix: np.ndarray) -> np.ndarray | bool:
    """Per row, whether all of a boolean matrix's row is true; one True where the whole matrix is
    (a regular log's case: one pass over it, where numpy's reduction along short rows takes
    several times as long)."""
    return True if matrix.all() else matrix.all(axis=1)


def _marked(chars: np.ndarray) -> np.ndarray:
    """Where the bytes lie that lines and their layout are found by: line ends, the separators
    searched for (space, closing parenthesis) and those that make a line odd (control bytes,
    bytes beyond ASCII); one pass, as comparisons (a 256-entry table lookup is slower here)."""
    marks = chars <= ord(" ")
    marks |= chars >= 0x80
    marks |= chars == _CLOSE
    return np.flatnonzero(marks)


def _lines_holding(positions: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Per line (by its start), whether one of the sorted `positions` lies on it."""
    hit = np.zeros(len(starts), dtype=bool)
    if len(positions):
        hit[np.searchsorted(starts, positions, side="right") - 1] = True
    return hit


def read_candump(raw: bytes, block_bytes: int = BLOCK_BYTES, workers: int | None = None) -> CandumpRead:
    """Every frame of a candump log's bytes; see the module docstring for which lines are parsed
    here. The lines are parsed in blocks of about `block_bytes` (whole lines), on `workers`
    threads (default: the CPUs this process may run on, at most `MAX_WORKERS`): numpy releases
    the GIL in its array loops, so the blocks' parsing overlaps, and a block's arrays stay in
    the cache. The frames, the line numbers and the odd lines are the same for any blocks."""
    bounds = [0]
    while bounds[-1] < len(raw):
        end = raw.find(b"\n", bounds[-1] + block_bytes)
        bounds.append(len(raw) if end < 0 else end + 1)
    blocks = [_Block(raw, a, b) for a, b in itertools.pairwise(bounds)]
    threads = min(workers if workers is not None else _cpus(), MAX_WORKERS, len(blocks))
    if threads > 1:
        with ThreadPoolExecutor(threads) as pool:
            parts = list(pool.map(_read_block, blocks))
    else:
        parts = list(map(_read_block, blocks))
    if not parts:
        return CandumpRead(FrameTable.from_messages([]), [])
    table = parts[0].table if len(parts) == 1 else FrameTable.concatenate([part.table for part in parts])
    lines_before = itertools.accumulate((part.lines for part in parts), initial=0)
    odd_lines = [
        dataclasses.replace(line, line_number=line.line_number + before) if before else line
        for part, before in zip(parts, lines_before, strict=False)  # one more sum than parts
        for line in part.odd_lines
    ]
    return CandumpRead(table, odd_lines)


def _cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


@dataclass(frozen=True)
class _Block:
    """Whole lines of a file's bytes, `raw[start:stop]` (not copied)."""

    raw: bytes
    start: int
    stop: int

    def text(self, a: int, b: int) -> bytes:
        """Its bytes a to b."""
        return self.raw[self.start + a : self.start + b]


@dataclass(frozen=True)
class _BlockRead:
    table: FrameTable
    odd_lines: list[OddLine]
    """Numbered from the block's first line."""
    lines: int


def _read_block(block: _Block) -> _BlockRead:
    """The frames of a block's lines, its odd lines numbered from its first."""
    chars = np.frombuffer(block.raw, dtype=np.uint8, count=block.stop - block.start, offset=block.start)
    marked = _marked(chars)
    kinds = chars[marked]
    newlines = marked[kinds == ord("\n")]
    starts = np.concatenate(([0], newlines + 1)).astype(np.int64)
    ends = np.concatenate((newlines, [len(chars)])).astype(np.int64)
    if len(chars) and chars[-1] == ord("\n"):
        starts, ends = starts[:-1], ends[:-1]
    lines = len(starts)
    line_numbers = np.arange(1, lines + 1)
    at = np.zeros(len(chars) + 2 * FIELD_MAX, dtype=np.uint8)  # to look (and gather) past the end
    at[: len(chars)] = chars
    ends = np.where((ends > starts) & (at[np.maximum(ends - 1, 0)] == ord("\r")), ends - 1, ends)
    maybe_blank = np.flatnonzero(at[starts] != _OPEN)
    blank = np.zeros(len(starts), dtype=bool)
    blank[maybe_blank] = [
        not block.text(a, b).strip() for a, b in zip(starts[maybe_blank], ends[maybe_blank], strict=True)
    ]
    starts, ends, line_numbers = starts[~blank], ends[~blank], line_numbers[~blank]
    fields = _regular_fields(chars, at, starts, ends, marked, kinds)
    table, parsed = _table(at, fields)
    odd = ~fields.ok
    odd[np.flatnonzero(fields.ok)[~parsed]] = True
    if not parsed.all():
        table = table.take(parsed)
    odd_lines = [
        _odd_line(int(n), block.text(int(a), int(b)))
        for n, a, b in zip(line_numbers[odd], starts[odd], ends[odd], strict=True)
    ]
    read = [line for line in odd_lines if line.table is not None]
    if read:
        keys = np.concatenate((line_numbers[~odd], [line.line_number for line in read]))
        order = np.argsort(keys, kind="stable")
        parsed_alone = [line.table for line in read if line.table is not None]
        table = FrameTable.concatenate([table, *parsed_alone]).take(order)
    return _BlockRead(table, odd_lines, lines)


@dataclass(frozen=True)
class _Fields:
    ok: np.ndarray
    """Laid out as a regular line (its characters are checked as they are converted)."""
    starts: np.ndarray
    close: np.ndarray
    channel_end: np.ndarray
    id_start: np.ndarray
    id_digits: np.ndarray
    fd: np.ndarray
    data_start: np.ndarray
    data_end: np.ndarray
    direction: np.ndarray
    """The direction letter's byte (``R``/``T``, any case), 0 without one."""


def _regular_fields(
    chars: np.ndarray,
    at: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    marked: np.ndarray,
    kinds: np.ndarray,
) -> _Fields:
    """Where each line's fields lie, and whether the line is laid out as a regular one; `at`
    is `chars` with zero bytes appended (to look past the end), `marked` the positions of
    `_marked` bytes and `kinds` those bytes. Only the closing parenthesis and the space after
    the channel are searched for; the other separators must sit where the layout puts them,
    and what lies between is checked as it is converted (`_table`), so a stray separator there
    makes the line odd too."""
    close = _first_at_or_after(marked[kinds == _CLOSE], starts)
    close_at = np.minimum(close, len(chars))
    channel_end = _first_at_or_after(marked[kinds == _SPACE], close_at + 2)
    id_end = np.minimum(channel_end, len(chars))
    id_digits = np.where(at[id_end + 4] == _HASH, 3, np.where(at[id_end + 9] == _HASH, 8, 0))
    hash_ = id_end + 1 + id_digits
    direction_byte = at[np.maximum(ends - 1, 0)]
    has_direction = (
        (ends - starts >= 2) & (at[np.maximum(ends - 2, 0)] == _SPACE) & _DIRECTION[direction_byte]
    )
    content_end = np.where(has_direction, ends - 2, ends)
    ok = (at[starts] == _OPEN) & (close > starts + 2) & (at[close_at + 1] == _SPACE)
    ok &= (channel_end > close + 2) & (id_digits > 0) & (hash_ < content_end)
    fd = ok & (at[hash_ + 1] == _HASH)
    data_start = np.where(fd, hash_ + 3, hash_ + 1)
    ok &= np.where(fd, _DIGIT[at[hash_ + 2]], True)  # python-can: int(flag)
    ok &= (data_start <= content_end) & ((content_end - data_start) % 2 == 0)
    ok &= (
        (close - starts <= FIELD_MAX)
        & (channel_end - close <= FIELD_MAX)
        & (content_end - data_start <= FIELD_MAX)
    )
    # Control bytes (tabs and the other separators str.split() also splits on) and bytes beyond
    # ASCII (python-can's text decoding decides) make a line odd; a CR only where it ends one.
    odd_bytes = marked[((kinds < 0x20) | (kinds >= 0x80)) & (kinds != ord("\n"))]
    line_ending_cr = (chars[odd_bytes] == ord("\r")) & (at[odd_bytes + 1] == ord("\n"))
    ok &= ~_lines_holding(odd_bytes[~line_ending_cr], starts)
    return _Fields(
        ok,
        starts,
        close,
        channel_end,
        channel_end + 1,
        id_digits,
        fd,
        data_start,
        content_end,
        np.where(has_direction, direction_byte, 0),
    )


def _table(chars: np.ndarray, fields: _Fields) -> tuple[FrameTable, np.ndarray]:
    """The frames of the lines laid out as regular ones, and which of them hold only the
    characters their fields allow (the others are python-can's to parse)."""
    f = fields
    rows = f.ok
    if not rows.any():
        return FrameTable.from_messages([]), np.zeros(0, dtype=bool)
    starts, close = f.starts[rows], f.close[rows]
    timestamp, parsed = _seconds(chars, starts + 1, close - starts - 1)
    channel_start = close + 2
    names = _gather(chars, channel_start, f.channel_end[rows] - channel_start)
    if (names == names[0]).all():  # one channel, the usual case: no sorting of names
        channel_values = [_channel(names[0].tobytes().rstrip(b"\0").decode())]
        inverse = np.zeros(len(names), dtype=np.int64)
    else:
        unique, inverse = np.unique(names.view(f"S{names.shape[1]}").ravel(), return_inverse=True)
        channel_values = [_channel(name.decode()) for name in unique]
    id_digits = f.id_digits[rows]
    ids, good_id = _hex_values(chars, f.id_start[rows], id_digits)
    parsed &= good_id & ~((id_digits == 8) & (ids & CAN_ERR_FLAG != 0))
    fd = f.fd[rows]
    flags = np.where(fd, _HEX[chars[np.where(fd, f.data_start[rows] - 1, 0)]], 0)
    lengths = (f.data_end[rows] - f.data_start[rows]) // 2
    data, head, good_data = _payloads(chars, f.data_start[rows], lengths)
    parsed &= good_data
    direction = f.direction[rows]
    table = FrameTable(
        timestamp=timestamp,
        arbitration_id=ids & 0x1FFFFFFF,
        dlc=lengths,
        data=data,
        length=lengths,
        head=head,
        channel=objects(channel_values)[inverse],
        is_extended_id=id_digits > 3,
        is_remote_frame=np.zeros(len(ids), dtype=bool),
        is_error_frame=np.zeros(len(ids), dtype=bool),
        is_fd=fd,
        bitrate_switch=(flags & CANFD_BRS) != 0,
        error_state_indicator=(flags & CANFD_ESI) != 0,
        is_rx=(direction != ord("T")) & (direction != ord("t")),
    )
    return table, parsed


def _seconds(padded: np.ndarray, starts: np.ndarray, widths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each stamp (the `widths` bytes at `starts`) as float() reads it, and whether it is plain
    digits with one point (the others are python-can's to read). Its digits are one integer N
    over 10**k, k the digits after the point, N the product of the digits with the powers of ten
    in doubles: below 2**53 every partial sum is an exact integer, so it is N, and IEEE division
    rounds N / 10**k correctly, which is float()'s result too. A product of 2**53 or more (it
    cannot come out below) is converted as text (numpy's float parsing, slower). The stamps of
    one layout (width, point) at a time."""
    seconds = np.zeros(len(starts))
    good = np.zeros(len(starts), dtype=bool)
    for width in np.flatnonzero(np.bincount(widths)).tolist():
        rows = np.flatnonzero(widths == width)
        codes = np.lib.stride_tricks.sliding_window_view(padded, width)[starts[rows]]
        points = np.argmax(codes == _POINT, axis=1)
        for point in np.flatnonzero(np.bincount(points)).tolist():
            mine = points == point
            group, stamps = (rows, codes) if mine.all() else (rows[mine], codes[mine])
            columns = [j for j in range(width) if j != point]
            digits = stamps[:, columns] - np.uint8(ord("0"))  # uint8: the other bytes wrap past 9
            valid = (stamps[:, point] == _POINT) & _rows_all(digits < 10)
            good[group] = valid
            n = digits.astype(np.float64) @ (10.0 ** np.arange(len(columns) - 1, -1, -1))
            seconds[group] = n / 10.0 ** (width - point - 1)
            as_text = valid & (n >= 2**53)
            if as_text.any():
                seconds[group[as_text]] = stamps[as_text].view(f"S{width}").ravel().astype(np.float64)
    return seconds, good


def _payloads(
    padded: np.ndarray, starts: np.ndarray, lengths: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each row's data bytes (an object column of bytes, and the `FrameTable.head` matrix) from
    the hex digits at its start, and whether all were hex digits; the rows of one length at a
    time, each as one block of windows, whose digit pairs are looked up as uint16 (one table
    lookup a byte, not two and arithmetic)."""
    data = np.full(len(starts), b"", dtype=object)
    head = np.zeros((len(starts), HEAD_BYTES), dtype=np.uint8)
    good = np.ones(len(starts), dtype=bool)
    for length in np.flatnonzero(np.bincount(lengths)).tolist():
        if length == 0:
            continue
        rows = np.flatnonzero(lengths == length)
        pairs = np.lib.stride_tricks.sliding_window_view(padded, 2 * length)[starts[rows]].view("<u2")
        good[rows] = _rows_all(np.take(_HEX_PAIR_OK, pairs))
        octets = np.take(_HEX_PAIR, pairs)
        pieces = octets.view(f"V{length}").ravel().astype(object)  # bytes, trailing zeros kept
        if len(rows) == len(starts) and length == HEAD_BYTES:
            return pieces, octets, good
        data[rows] = pieces
        head[rows, : min(length, HEAD_BYTES)] = octets[:, :HEAD_BYTES]
    return data, head, good


def _channel(name: str) -> str | int:
    return int(name) if name.isdigit() else name


def _odd_line(line_number: int, raw_line: bytes) -> OddLine:
    text = raw_line.decode("utf-8", errors="replace")
    try:
        messages = list(CanutilsLogReader(io.StringIO(text, newline=None)))  # newlines as in a file
    except (ValueError, IndexError, KeyError, TypeError) as exc:
        return OddLine(line_number, text.strip()[:200], None, f"{type(exc).__name__}: {exc}")
    return OddLine(line_number, text.strip()[:200], FrameTable.from_messages(messages), None)
