"""The replayed ECU_STATUS on the releases where the live ECU sent its own.

The 100 ms status task runs on every fourth release counted from the ECU's start. A log that
begins after the live ECU started, or a replay whose first release is not the live one's first,
puts that phase anywhere on the 25 ms grid, and a live status frame would then be compared with
the replayed one of a release 25-75 ms away, whose α̂ differs by that much adaptation. So the
replayed status task runs on the live phase, read from the live status frames.
"""

from __future__ import annotations

import numpy as np

from ecu_runtime.runtime.executive import StepTask

RELEASE_TOLERANCE = 1e-6
"""Of a period: a frame stamped on its release's time (a lockstep log's) belongs to that release."""


def live_phase(times_s: np.ndarray, period_s: float, steps: int) -> int:
    """The release index mod `steps` that most live frames of a task of that period were sent on;
    a frame belongs to the last release at or before it (`times_s` relative to release 0)."""
    releases = np.floor(np.asarray(times_s) / period_s + RELEASE_TOLERANCE).astype(np.int64)
    releases = releases[releases >= 0]
    if not len(releases):
        return 0
    return int(np.argmax(np.bincount(releases % steps, minlength=steps)))


class OnPhase:
    """`task` on the releases k with k mod its period equal to `phase` (the executive runs a task
    on phase 0); the release index is read from the replay's clock, which starts at 0."""

    period_steps = 1

    def __init__(self, task: StepTask, phase: int, period_s: float) -> None:
        self.task = task
        self.phase = phase
        self.period_s = period_s

    def on_step(self, now_s: float) -> None:
        if round(now_s / self.period_s) % self.task.period_steps == self.phase:
            self.task.on_step(now_s)
