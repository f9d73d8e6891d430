"""The array-parsed candump reader gives what python-can's reader gives, line for line."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import can
import numpy as np
import pytest

from ecu_runtime.replay.candump import read_candump
from ecu_runtime.replay.frame_table import FrameTable
from ecu_runtime.replay.log_file import load_log_bytes
from ecu_runtime.replay.log_reader import _read_with_python_can, read_log

REGULAR = [
    "(1608000000.123456) vcan0 0C0#B600601700000000",
    "(0.000000) vcan0 0C1#8100240100000000 R",
    "(0.010000) can1 123#DEADBEEF T",
    "(0.020000) can1 1ABCDEF0#0102 t",
    "(0.030000) vcan0 7FF#",
    "(0.040000) 3 0C0#00112233445566778899aabbccddeeff",
    "(0.050000) vcan0 0C4##1" + "ab" * 64,
    "(0.060000) vcan0 0C4##3" + "CD" * 12,
    "(0.070000) vcan0 0C4##0",
    "(12.5) vcan0 0C2#0011 r",
]
ODD = [
    "(0.080000) vcan0 123#R",  # remote frame
    "(0.081000) vcan0 123#R8",
    "(0.090000) vcan0 20000080#0000000000000000",  # error frame
    "  (0.100000) vcan0 0C0#00  ",  # surrounding blanks
    "(0.110000)\tvcan0 0C0#0011",  # a tab
    "(0.120000) vcan0 0C0#001",  # odd digit count: python-can's own reading
    "(0.130000) vcan0 12#00",  # a 2-digit id
    "(1e-3) vcan0 0C0#00",
    "(0.140000) vcän0 0C0#00",
]
BROKEN = [
    "(0.150000) vcan0 0C1#0G",
    "(0.160000) vcan0",
    "(0.17) vcan0 0C4##A00",
    "garbage",
    "(0.180000) vcan0 0C0#00 X",
]


def table_of(text: str) -> tuple[FrameTable, list]:
    read = read_candump(text.encode())
    return read.table, read.odd_lines


def assert_same(mine: FrameTable, reference: FrameTable) -> None:
    assert len(mine) == len(reference)
    for f in fields(FrameTable):
        a, b = getattr(mine, f.name), getattr(reference, f.name)
        if a.dtype == object:
            assert a.tolist() == b.tolist(), f.name
            assert [type(x) for x in a] == [type(x) for x in b], f.name
        else:
            assert np.array_equal(a, b), f.name


def python_can(path: Path) -> FrameTable:
    return FrameTable.from_messages(list(can.LogReader(path)))


def test_regular_lines_equal_python_can_in_every_field(tmp_path: Path):
    path = tmp_path / "x.log"
    path.write_text("\n".join(REGULAR) + "\n")
    table, odd = table_of(path.read_text())
    assert odd == []  # all of them parsed with array operations
    assert_same(table, python_can(path))


@pytest.mark.parametrize("line", ODD)
def test_lines_of_other_shapes_are_python_cans_alone(tmp_path: Path, line: str):
    path = tmp_path / "x.log"
    text = "\n".join([REGULAR[0], line, REGULAR[1]]) + "\n"
    path.write_text(text)
    table, odd = table_of(text)
    assert [o.line_number for o in odd] == [2]
    assert_same(table, python_can(path))


def test_a_file_of_every_shape_reads_as_the_python_can_path(tmp_path: Path):
    lines = [*REGULAR, *ODD, *BROKEN, "", "   ", *REGULAR[::-1]]
    path = tmp_path / "x.log"
    path.write_bytes(("\r\n".join(lines) + "\r\n").encode())  # CR LF line ends
    fast = read_log(path)
    slow = _read_with_python_can(load_log_bytes(path))
    assert len(fast.table) == len(REGULAR) * 2 + len(ODD)
    assert [s.where for s in fast.skipped] == [
        f"line {len(REGULAR) + len(ODD) + k + 1}" for k in range(len(BROKEN))
    ]
    assert [s.text for s in fast.skipped] == BROKEN
    order = np.argsort(slow.table.timestamp, kind="stable")
    assert_same(fast.table, slow.table.take(order))


def test_times_are_the_floats_python_parses(tmp_path: Path):
    rng = np.random.default_rng(5)
    stamps = [f"{t:.6f}" for t in rng.uniform(0, 2e9, 2000)] + [f"{t:.3f}" for t in rng.uniform(0, 1e3, 50)]
    stamps += ["9007199254.740993", "1608000000.1234567", "123456789012345678.5", "0.1", "7.", ".5", "00.25"]
    text = "".join(f"({s}) vcan0 0C0#00\n" for s in stamps)
    table, _ = table_of(text)
    assert table.timestamp.tolist() == [float(s) for s in stamps]


def test_empty_and_blank_files_have_no_frames():
    for text in ("", "\n\n", "  \n"):
        table, odd = table_of(text)
        assert len(table) == 0 and odd == []


def test_messages_are_python_cans(tmp_path: Path):
    path = tmp_path / "x.log"
    path.write_text("\n".join(REGULAR + ODD) + "\n")
    mine = read_log(path).frames
    theirs = sorted(can.LogReader(path), key=lambda m: m.timestamp)
    assert len(mine) == len(theirs)
    for a, b in zip(mine, theirs, strict=True):
        assert a.equals(b, timestamp_delta=None) and a.timestamp == b.timestamp
        assert (a.channel, a.is_rx, a.dlc) == (b.channel, b.is_rx, b.dlc)


def test_lines_mutated_at_random_read_as_the_python_can_path(tmp_path: Path):
    """Regular lines with a byte inserted, removed or replaced (separators, hex and other
    characters, anywhere): each is either still parsed with array operations exactly as
    python-can reads it, or handed to python-can; the file reads as python-can's path reads it."""
    rng = np.random.default_rng(11)
    alphabet = list(" #().\trRtT0aF9gx\u00e4")
    lines = []
    for k in range(3000):
        line = list(REGULAR[k % len(REGULAR)])
        at = int(rng.integers(len(line) + 1))
        what = rng.integers(3)
        if what == 0:
            line.insert(at, str(rng.choice(alphabet)))
        elif at < len(line):
            if what == 1:
                del line[at]
            else:
                line[at] = str(rng.choice(alphabet))
        lines.append("".join(line))
    path = tmp_path / "mutated.log"
    path.write_bytes(("\n".join(lines) + "\n").encode())
    fast = read_log(path)
    slow = _read_with_python_can(load_log_bytes(path))
    assert 0 < len(fast.skipped) < len(lines) // 2
    assert [(s.where, s.text) for s in fast.skipped] == [(s.where, s.text) for s in slow.skipped]
    order = np.argsort(slow.table.timestamp, kind="stable")
    assert_same(fast.table, slow.table.take(order))


@pytest.mark.parametrize(("block_bytes", "workers"), [(1, 1), (60, 1), (60, 3), (500, 2)])
def test_blocks_and_threads_read_as_one_block(block_bytes: int, workers: int):
    """Parsed in blocks of lines (here down to one line each), on one thread or several, a file
    gives the same frames, line numbers and odd lines as in one block."""
    lines = [*REGULAR, *ODD, *BROKEN, "", "   ", *REGULAR[::-1]] * 3
    raw = "\r\n".join(lines).encode()  # CR LF, no final line end
    whole = read_candump(raw, block_bytes=len(raw) + 1, workers=1)
    blocks = read_candump(raw, block_bytes=block_bytes, workers=workers)
    assert_same(blocks.table, whole.table)
    assert blocks.odd_lines == whole.odd_lines
    assert whole.odd_lines[-1].line_number == len(lines) - len(REGULAR) - 2  # the last BROKEN line
