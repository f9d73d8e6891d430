"""Seed & key: HMAC-SHA256 keys from a hex secret, no secret no unlock, back-off after wrong keys."""

from __future__ import annotations

import hashlib
import hmac

import pytest

from ecu_runtime.xcp.security import (
    BackoffError,
    KeyFileError,
    NoSecretError,
    SeedKeyGuard,
    compute_key,
    load_secret,
)

SECRET = bytes(range(16, 48))


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def test_key_is_the_first_8_bytes_of_hmac_sha256():
    seed = bytes.fromhex("0011223344556677")
    assert compute_key(SECRET, seed) == hmac.new(SECRET, seed, hashlib.sha256).digest()[:8]


def test_key_file_is_hex_with_whitespace_ignored(tmp_path):
    path = tmp_path / "xcp.key"
    path.write_text(SECRET[:16].hex() + "\n  " + SECRET[16:].hex() + "\n")
    assert load_secret(path) == SECRET


@pytest.mark.parametrize(
    ("content", "message"),
    [("zz" * 20, "hex digits only"), ("00" * 8, "has 8 bytes, at least 16")],
)
def test_bad_key_files_are_refused_without_quoting_them(tmp_path, content, message):
    path = tmp_path / "xcp.key"
    path.write_text(content)
    with pytest.raises(KeyFileError, match=message) as info:
        load_secret(path)
    assert content not in str(info.value)


def test_missing_key_file_names_the_file(tmp_path):
    with pytest.raises(KeyFileError, match="cannot read the XCP key file"):
        load_secret(tmp_path / "absent.key")


def test_seeds_are_random_and_8_bytes():
    guard = SeedKeyGuard(SECRET)
    seeds = {guard.new_seed() for _ in range(20)}
    assert len(seeds) == 20
    assert all(len(seed) == 8 for seed in seeds)


def test_without_a_secret_nothing_can_be_unlocked():
    guard = SeedKeyGuard(None)
    with pytest.raises(NoSecretError):
        guard.new_seed()
    assert not guard.check(bytes(8), bytes(8))


def test_right_key_is_accepted_and_clears_failures():
    clock = FakeClock()
    guard = SeedKeyGuard(SECRET, clock=clock)
    seed = guard.new_seed()
    assert not guard.check(seed, bytes(8))
    clock.t += 10.0
    seed = guard.new_seed()
    assert guard.check(seed, compute_key(SECRET, seed))
    assert guard.failures == 0


def test_wrong_keys_back_off_doubling_up_to_the_maximum():
    clock = FakeClock()
    guard = SeedKeyGuard(SECRET, clock=clock, first_backoff_s=1.0, max_backoff_s=4.0)
    waits = []
    for _ in range(4):
        seed = guard.new_seed()
        assert not guard.check(seed, bytes(8))
        with pytest.raises(BackoffError) as info:
            guard.new_seed()
        waits.append(info.value.remaining_s)
        clock.t += info.value.remaining_s + 1e-6
    assert waits == pytest.approx([1.0, 2.0, 4.0, 4.0])


def test_the_back_off_holds_after_any_number_of_wrong_keys():
    """2^(failures - 1) overflows a float at 1025 failures: the check must still answer, capped."""
    clock = FakeClock()
    guard = SeedKeyGuard(SECRET, clock=clock, first_backoff_s=1.0, max_backoff_s=60.0)
    for _ in range(1100):
        seed = guard.new_seed()
        assert not guard.check(seed, bytes(8))
        with pytest.raises(BackoffError) as info:
            guard.new_seed()
        clock.t += info.value.remaining_s + 1e-6
    assert info.value.remaining_s == pytest.approx(60.0)
