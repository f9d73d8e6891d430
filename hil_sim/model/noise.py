"""Pre-drawn Gaussian noise, so the tick loop never calls the random generator per sample.

Each noise source has its own child generator spawned from the scenario's one Generator: a
source's sequence depends only on the seed and on how many samples it has used, never on the
others (changing the injection count does not shift the sensor noise).
"""

from __future__ import annotations

import numpy as np

__all__ = ["NoiseStream", "noise_streams"]

BLOCK = 4096


class NoiseStream:
    """Standard normal samples, refilled a block at a time."""

    __slots__ = ("_block", "_index", "_rng")

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._block: list[float] = []
        self._index = 0

    def take(self) -> float:
        """The next sample."""
        if self._index == len(self._block):
            self._block = self._rng.standard_normal(BLOCK).tolist()
            self._index = 0
        value = self._block[self._index]
        self._index += 1
        return value


def noise_streams(seed: int, count: int) -> list[NoiseStream]:
    """``count`` independent streams from one Generator seeded with ``seed``."""
    return [NoiseStream(child) for child in np.random.default_rng(seed).spawn(count)]
