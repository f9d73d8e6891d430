"""E2E protection of the contract (see the DBC's file comment).

Checksum (byte 0) is CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xorout 0xFF) over data bytes 1..n-1
followed by the low byte of the frame id, so a frame routed to the wrong id fails; Counter is the
low nibble of byte 1, +1 mod 16 per frame, so a frozen sender is seen as stale.
"""

from __future__ import annotations

import enum
from typing import Final

from fastcrc import crc8
from mypy_extensions import mypyc_attr

_CRC8: Final = crc8.sae_j1850
COUNTER_MODULO = 16


def crc8_j1850(data: bytes | bytearray) -> int:
    """CRC-8 SAE J1850 in compiled code (fastcrc, Rust): 0.1 µs for a frame, against 0.33 µs for
    anycrc's C and 4.7 µs for pure-Python crccheck; it runs for every frame sent and received."""
    return _CRC8(data)


def e2e_checksum(frame_id: int, data: bytes | bytearray) -> int:
    return _CRC8(data[1:] + bytes((frame_id & 0xFF,)))


def protect(frame_id: int, data: bytearray, counter: int) -> None:
    """Write the counter nibble (keeping the high nibble of byte 1), then the checksum over it."""
    data[1] = (data[1] & 0xF0) | (counter & 0x0F)
    data[0] = e2e_checksum(frame_id, data)


def checksum_ok(frame_id: int, data: bytes | bytearray) -> bool:
    """False also for frames too short to carry checksum and counter."""
    return len(data) >= 2 and data[0] == e2e_checksum(frame_id, data)


def counter_of(data: bytes | bytearray) -> int:
    return data[1] & 0x0F


class CounterResult(enum.Enum):
    FIRST = enum.auto()
    OK = enum.auto()
    REPEATED = enum.auto()
    JUMP = enum.auto()


@mypyc_attr(serializable=True)
class CounterCheck:
    """Alive-counter supervision of one message: repeated → stale sender, jump → lost frames."""

    __slots__ = ("_last", "lost")

    def __init__(self) -> None:
        self._last: int | None = None
        self.lost = 0
        """Counters missing before the last update's frame: (new - last - 1) mod 16 on a JUMP, else 0."""

    def reset(self) -> None:
        """Forget the last counter, e.g. after a timeout, when the gap mod 16 says nothing."""
        self._last = None
        self.lost = 0

    def update(self, counter: int) -> CounterResult:
        last, self._last = self._last, counter
        if last is None:
            self.lost = 0
            return CounterResult.FIRST
        self.lost = (counter - last - 1) % COUNTER_MODULO
        if self.lost == 0:
            return CounterResult.OK
        if counter == last:
            self.lost = 0
            return CounterResult.REPEATED
        return CounterResult.JUMP
