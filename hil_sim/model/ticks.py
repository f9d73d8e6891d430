"""The model's clock: a fixed 1 ms tick, the unit every event of the virtual engine is scheduled in."""

from __future__ import annotations

__all__ = ["NEVER", "TICKS_PER_S", "TICK_S"]

TICK_S = 0.001
TICKS_PER_S = 1000
NEVER = 1 << 62  # a tick no run reaches
