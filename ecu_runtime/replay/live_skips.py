"""The live ECU's skipped releases, followed by the replayed one (see `following`).

Where the live ECU ran no release for a while (it overran and skipped to the next aligned one, so
no command is logged), `LiveSkips` lets simulated time pass within the replayed step to just
before its next release; the executive's own overrun rule then skips the same ones.
"""

from __future__ import annotations

import numpy as np

from ecu_runtime.runtime.clock import SimulatedClock

SKIP_MARGIN = 1e-3
"""Fraction of a period past the last skipped release where a replayed step ends (float-safe)."""


class LiveSkips:
    """The last task of each replayed release: the live ECU's skips (see the module docstring).
    A command lost on its way to the log (a send error) looks the same, and its release is
    skipped too: the log cannot tell them apart."""

    period_steps = 1

    def __init__(self, clock: SimulatedClock, ran: np.ndarray, period_s: float) -> None:
        self._clock = clock
        self._period = period_s
        self.ran = ran.copy()
        """Per release, whether the live ECU ran it."""
        self.stalled_past: set[int] = set()
        """Releases skipped because an earlier one stalled past them (`take_for`)."""
        self._next_ran = _next_true(self.ran)

    def next_ran(self, k: int) -> int | None:
        """The first release after `k` that the live ECU ran, if any."""
        following = self._next_ran[k] if k < len(self._next_ran) else len(self._next_ran)
        return following if following < len(self._next_ran) else None

    def take_for(self, stalled: int, k: int) -> None:
        """Read release k's command as that of the skipped release `stalled`, which stalled past
        every release up to k (all skipped)."""
        self.ran[stalled], self.ran[k] = True, False
        self.stalled_past.update(range(stalled + 1, k + 1))
        self._next_ran = _next_true(self.ran)

    def state(self) -> tuple[np.ndarray, frozenset[int]]:
        """The releases read as run and as stalled past, copied, for `restore` (`following`)."""
        return self.ran.copy(), frozenset(self.stalled_past)

    def restore(self, state: tuple[np.ndarray, frozenset[int]]) -> None:
        ran, stalled_past = state
        self.ran = ran.copy()
        self.stalled_past = set(stalled_past)
        self._next_ran = _next_true(self.ran)

    def on_step(self, now_s: float) -> None:
        k = round(now_s / self._period)
        following = self.next_ran(k)
        if following is not None and following > k + 1:
            self._clock.elapse_to((following - 1 + SKIP_MARGIN) * self._period)


def _next_true(flags: np.ndarray) -> list[int]:
    """Per index, the first later index whose flag is set (len(flags): none); a list, which the
    step indexes faster than an array."""
    n = len(flags)
    at = np.where(flags, np.arange(n), n)
    later = np.minimum.accumulate(at[::-1])[::-1]
    return np.append(later[1:], n).tolist()
