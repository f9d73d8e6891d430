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


def live_phase(
    times_s: np.ndarray, command_times_s: np.ndarray, command_releases: np.ndarray, steps: int
) -> int:
    """The release index mod `steps` that most of a task's live frames (`times_s`) were sent on.
    A live step sends its command, then its other frames: a frame belongs to the release of the
    last live command at or before it (`command_releases`: each command's release, -1 if none)."""
    last = np.searchsorted(command_times_s, times_s, side="right") - 1
    releases = command_releases[last[last >= 0]]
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
