"""End-to-end protection of the engine CAN contract (dbc/engine.dbc, top comment).

Checksum (byte 0) is CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xorout 0xFF) over data bytes 1..7
followed by the low byte of the frame id; Counter is the low nibble of byte 1, +1 mod 16 per frame.
Implemented here rather than shared with the runtime, so the two sides check each other.
"""

from __future__ import annotations

from fastcrc import crc8 as _crc8_algorithms

__all__ = ["COUNTER_MODULUS", "checksum", "crc8"]

COUNTER_MODULUS = 16

crc8 = _crc8_algorithms.sae_j1850
"""CRC-8 SAE J1850 of a byte string (fastcrc, compiled; check value 0x4B for b"123456789")."""


def checksum(data: bytes | bytearray, frame_id: int) -> int:
    """Checksum byte of an 8-byte frame (byte 0 itself is not covered)."""
    return crc8(bytes(data[1:8]) + bytes((frame_id & 0xFF,)))
