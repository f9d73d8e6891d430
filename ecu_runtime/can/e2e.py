"""E2E protection of the contract (see the DBC's file comment).

Checksum (byte 0) is CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xorout 0xFF) over data bytes 1..n-1
followed by the low byte of the frame id, so a frame routed to the wrong id fails; Counter is the
low nibble of byte 1, +1 mod 16 per frame, so a frozen sender is seen as stale.

The checksum runs for every frame sent and received. It is computed here from the CRC's byte
table, a loop over the payload itself that the compiled build runs natively: no slice, no
concatenation with the id byte, no call into another extension per frame (in the replay loop
those took about three times the loop's own work). The tests check it against crccheck; the
virtual engine computes its checksums with fastcrc, independently, and the two meet on the bus.
"""

from __future__ import annotations

import enum
from typing import Final

COUNTER_MODULO = 16
CRC_POLY = 0x1D
CRC_INIT = CRC_XOROUT = 0xFF


def _crc_table() -> bytes:
    """The CRC register after one byte, for each register value XOR that byte (MSB first); bytes,
    which the compiled loop indexes natively (a tuple's items are objects to unbox)."""
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC_POLY if crc & 0x80 else crc << 1) & 0xFF
        table.append(crc)
    return bytes(table)


CRC_TABLE: Final[bytes] = _crc_table()


def e2e_checksum(frame_id: int, data: bytes) -> int:
    """CRC-8 SAE J1850 over data[1:] and then the low byte of `frame_id` (`data` is bytes: the
    compiled loop reads bytes natively; `checksum_ok` takes a bytearray too)."""
    crc = CRC_INIT
    for i in range(1, len(data)):
        crc = CRC_TABLE[crc ^ data[i]]
    return CRC_TABLE[crc ^ (frame_id & 0xFF)] ^ CRC_XOROUT


def protect(frame_id: int, data: bytearray, counter: int) -> None:
    """Write the counter nibble (keeping the high nibble of byte 1), then the checksum over it."""
    data[1] = (data[1] & 0xF0) | (counter & 0x0F)
    data[0] = e2e_checksum(frame_id, bytes(data))


def checksum_ok(frame_id: int, data: bytes | bytearray) -> bool:
    """False also for frames too short to carry checksum and counter."""
    return len(data) >= 2 and data[0] == e2e_checksum(frame_id, bytes(data))


def counter_of(data: bytes | bytearray) -> int:
    return data[1] & 0x0F


class CounterResult(enum.Enum):
    FIRST = enum.auto()
    OK = enum.auto()
    REPEATED = enum.auto()
    JUMP = enum.auto()


CounterState = tuple[int | None, int]
"""A `CounterCheck`'s last counter and its count of frames lost, for `CounterCheck.restore`."""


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

    def state(self) -> CounterState:
        return self._last, self.lost

    def restore(self, state: CounterState) -> None:
        """Back to a `state` of this check, e.g. at a replay's checkpoint."""
        self._last, self.lost = state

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
