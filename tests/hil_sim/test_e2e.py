"""The engine's E2E code against the contract and an independent CRC implementation."""

from __future__ import annotations

import numpy as np
from crccheck.crc import Crc8SaeJ1850

from hil_sim.e2e import checksum, crc8


def test_crc8_is_sae_j1850_by_its_check_value() -> None:
    assert crc8(b"123456789") == 0x4B == Crc8SaeJ1850.calc(b"123456789")


def test_checksum_covers_bytes_1_to_7_then_the_id_low_byte() -> None:
    rng = np.random.default_rng(3)
    for frame_id in (0xC0, 0xC2, 0x100, 0x7F0):
        for _ in range(200):
            data = bytes(rng.integers(0, 256, 8, dtype=np.uint8))
            assert checksum(data, frame_id) == Crc8SaeJ1850.calc(data[1:] + bytes([frame_id & 0xFF]))
