"""E2E: CRC-8 SAE J1850 over bytes 1..n-1 and the id low byte; 4-bit alive counter."""

from __future__ import annotations

import random

import pytest
from crccheck.crc import Crc8SaeJ1850

from ecu_runtime.can.e2e import (
    CounterCheck,
    CounterResult,
    checksum_ok,
    counter_of,
    e2e_checksum,
    protect,
)


def test_crc_check_value() -> None:
    """CRC-8 SAE J1850 of "123456789" is 0x4B: here as bytes 1.. of a payload and the id byte "9"."""
    assert e2e_checksum(ord("9"), b"\x00" + b"12345678") == 0x4B


def test_crc_matches_crccheck_on_random_data() -> None:
    rng = random.Random(1)
    for _ in range(2000):
        data = rng.randbytes(rng.randrange(0, 65))
        frame_id = rng.randrange(0x800)
        assert e2e_checksum(frame_id, data) == Crc8SaeJ1850.calc(data[1:] + bytes([frame_id & 0xFF]))


def test_checksum_covers_bytes_1_to_n_then_id_low_byte() -> None:
    rng = random.Random(2)
    for frame_id in (0x0C0, 0x0C2, 0x100, 0x7F0):
        data = rng.randbytes(8)
        assert e2e_checksum(frame_id, data) == Crc8SaeJ1850.calc(data[1:] + bytes([frame_id & 0xFF]))


def test_protect_writes_counter_keeps_high_nibble_and_checksums() -> None:
    data = bytearray([0x00, 0xA7, 1, 2, 3, 4, 5, 6])
    protect(0x0C2, data, 0x13)
    assert data[1] == 0xA3
    assert counter_of(data) == 3
    assert data[0] == e2e_checksum(0x0C2, bytes(data))
    assert checksum_ok(0x0C2, data)


def test_every_single_bit_flip_is_detected() -> None:
    data = bytearray(b"\x00\x05\x10\x27\x00\x00\x00\x00")
    protect(0x0C0, data, 5)
    for bit in range(64):
        flipped = bytearray(data)
        flipped[bit // 8] ^= 1 << (bit % 8)
        assert not checksum_ok(0x0C0, flipped), bit


def test_checksum_fails_under_another_id() -> None:
    data = bytearray(8)
    protect(0x0C0, data, 0)
    assert not checksum_ok(0x0C1, data)


@pytest.mark.parametrize("data", [b"", b"\x00"])
def test_frames_too_short_for_e2e_fail(data: bytes) -> None:
    assert not checksum_ok(0x0C0, data)


def test_first_counter_then_consecutive_with_wrap() -> None:
    check = CounterCheck()
    assert check.update(14) is CounterResult.FIRST
    assert check.update(15) is CounterResult.OK
    assert check.update(0) is CounterResult.OK
    assert check.lost == 0


def test_repeated_counter_is_stale() -> None:
    check = CounterCheck()
    check.update(7)
    assert check.update(7) is CounterResult.REPEATED
    assert check.lost == 0


@pytest.mark.parametrize(("last", "new", "lost"), [(3, 5, 1), (3, 2, 14), (15, 1, 1), (0, 15, 14)])
def test_jump_reports_missing_counters(last: int, new: int, lost: int) -> None:
    check = CounterCheck()
    check.update(last)
    assert check.update(new) is CounterResult.JUMP
    assert check.lost == lost


def test_reset_makes_the_next_counter_first() -> None:
    check = CounterCheck()
    check.update(4)
    check.reset()
    assert check.update(4) is CounterResult.FIRST
