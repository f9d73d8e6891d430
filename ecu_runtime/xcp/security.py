"""Seed & key: who may unlock calibration and DAQ.

GET_SEED hands out 8 random bytes; the key is the first 8 bytes of HMAC-SHA256(secret, seed), the
secret being the bytes of a hex key file. Without a key file nothing can be unlocked (secure by
default). A wrong key ends the attempt (the protocol then disconnects, as XCP prescribes) and
starts a back-off that doubles with every consecutive failure, so guessing costs time; the back-off
is global, not per connection, because a new CONNECT is free. Neither seeds, keys nor the secret
are ever logged.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import os
import time
from collections.abc import Callable
from pathlib import Path

from ecu_runtime.xcp.constants import KEY_LENGTH, SEED_LENGTH

MIN_SECRET_BYTES = 16
"""Shortest accepted secret: an HMAC key below 128 bits is guessable."""


class KeyFileError(ValueError):
    """The key file is missing, unreadable or not a hex secret of at least 16 bytes."""


class NoSecretError(RuntimeError):
    """No key file was given: nothing can be unlocked."""


class BackoffError(RuntimeError):
    """Unlocking is refused for ``remaining_s`` more seconds after wrong keys."""

    def __init__(self, remaining_s: float) -> None:
        super().__init__(f"unlock refused for {remaining_s:.1f} s after wrong keys")
        self.remaining_s = remaining_s


def load_secret(path: str | os.PathLike[str]) -> bytes:
    """The secret in a key file: hex digits, whitespace ignored. The message never quotes the content."""
    source = Path(path)
    try:
        text = source.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as exc:
        raise KeyFileError(f"{source}: cannot read the XCP key file: {exc}") from None
    digits = "".join(text.split())
    try:
        secret = bytes.fromhex(digits)
    except ValueError:
        raise KeyFileError(f"{source}: the XCP key file must contain hex digits only") from None
    if len(secret) < MIN_SECRET_BYTES:
        raise KeyFileError(
            f"{source}: the XCP secret has {len(secret)} bytes, at least {MIN_SECRET_BYTES} are required"
        )
    return secret


def compute_key(secret: bytes, seed: bytes) -> bytes:
    """The key a master must send for ``seed``: the first 8 bytes of HMAC-SHA256(secret, seed)."""
    return hmac.new(secret, seed, hashlib.sha256).digest()[:KEY_LENGTH]


class SeedKeyGuard:
    """Seeds, key checks and the back-off after wrong keys."""

    def __init__(
        self,
        secret: bytes | None,
        clock: Callable[[], float] = time.monotonic,
        random_bytes: Callable[[int], bytes] = os.urandom,
        first_backoff_s: float = 1.0,
        max_backoff_s: float = 60.0,
    ) -> None:
        self._secret = secret
        self._clock = clock
        self._random = random_bytes
        self.first_backoff_s = first_backoff_s
        self.max_backoff_s = max_backoff_s
        self.failures = 0
        self._blocked_until = -float("inf")

    @property
    def has_secret(self) -> bool:
        return self._secret is not None

    def new_seed(self) -> bytes:
        """A fresh seed, unless there is no secret or a back-off is running."""
        if self._secret is None:
            raise NoSecretError("no XCP key file: calibration and DAQ cannot be unlocked")
        remaining = self._blocked_until - self._clock()
        if remaining > 0:
            raise BackoffError(remaining)
        return self._random(SEED_LENGTH)

    def check(self, seed: bytes, key: bytes) -> bool:
        """Whether ``key`` answers ``seed``; a wrong key starts or doubles the back-off."""
        if self._secret is None:
            return False
        if hmac.compare_digest(compute_key(self._secret, seed), key):
            self.failures = 0
            return True
        self.failures += 1
        self._blocked_until = self._clock() + self._backoff_s()
        return False

    def _backoff_s(self) -> float:
        """first · 2^(failures - 1), capped; decided on the exponent, since 2^1024 overflows a float
        (a guesser 1025 wrong keys in would otherwise make every check raise, with no back-off)."""
        if self.first_backoff_s <= 0.0:
            return 0.0
        if self.failures - 1 >= math.log2(self.max_backoff_s / self.first_backoff_s):
            return self.max_backoff_s
        return self.first_backoff_s * 2.0 ** (self.failures - 1)
