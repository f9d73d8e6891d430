"""A log's sensor frames handed to the runtime's frame router as simulated time passes.

The runtime under replay is the one `build_runtime` wires; only its input stage differs: instead of
draining a bus it is handed the log's frames, each a standard data frame as id and payload
(`FrameRouter.on_data`: no python-can Message per frame, which would cost more than the whole
replay has per frame), the rest (error frames, an event task's frames) as the Messages a bus would
have given. Then, as after a drain, validity is aged (`RxDispatcher.poll`).

Which frames a release sees follows the lockstep simulation, whose logs a replay must reproduce bit
for bit: the first release (the ECU's start) sees only frames stamped strictly before it, every
later release all frames stamped up to and including it (within `TIME_TOLERANCE_S`: text logs keep
whole microseconds, and a latched live ECU's frames come here on them, see `stamps`). Frames older
than one period before the start would never have reached a runtime that was not yet listening; they
are counted and not fed. A release's horizon is given per release: its own time, or the live ECU's
(see `offline`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import can
import numpy as np

from ecu_runtime.runtime.app import FrameRouter

PROGRESS_EVERY_STEPS = 400
TIME_TOLERANCE_S = 0.5e-6
"""Half the logs' microsecond: a frame on the microsecond of a release's horizon is taken, one on
the next is not, whatever the float arithmetic of the times did to either."""


class FrameFeed:
    def __init__(
        self,
        frame_ids: Sequence[int],
        payloads: Sequence[bytes],
        plain: Sequence[bool],
        message: Callable[[int], can.Message],
        times_s: np.ndarray,
        period_s: float,
        horizons_s: np.ndarray,
    ) -> None:
        """Frames in time order: their ids, payloads, whether each is a standard data frame, and
        `message(i)`, frame i as a Message; their replay times `times_s` (sorted; the first release
        is at 0). Release k takes the frames up to `horizons_s[k]`, a release past them up to its
        own time. Which frames each release takes is found for all of them at once here, so a
        step compares no times."""
        times = np.asarray(times_s, dtype=np.float64)
        horizons = np.asarray(horizons_s, dtype=np.float64)
        self._ids = list(frame_ids)
        self._payloads = list(payloads)
        self._plain = list(plain)
        self._message = message
        self._times = times
        self._period = period_s
        self._ends: list[int] = np.searchsorted(times, horizons + TIME_TOLERANCE_S, side="right").tolist()
        self.before_start = int(np.searchsorted(times, -period_s, side="left"))
        self._next = self.before_start
        start = float(horizons[0]) if len(horizons) else 0.0
        self._end = int(np.searchsorted(times, start - TIME_TOLERANCE_S, side="right"))  # strictly before

    def state(self) -> tuple[int, int]:
        """Where the feed stands (the next frame, the end of the released ones), for `restore`: a
        replay's checkpoint (`following`). The log's frames and times never change."""
        return self._next, self._end

    def restore(self, state: tuple[int, int]) -> None:
        self._next, self._end = state

    @property
    def remaining(self) -> int:
        return len(self._ids) - self._next

    def release_until(self, t_s: float) -> None:
        """Release at `t_s` (the simulated clock's on_advance): its frames are handed over next."""
        k = round(t_s / self._period)
        if 0 <= k < len(self._ends):
            self._end = self._ends[k]
        else:
            self._end = int(np.searchsorted(self._times, t_s + TIME_TOLERANCE_S, side="right"))

    def hand_over(self, router: FrameRouter, now_s: float) -> int:
        """Every released frame not yet handed over, stamped `now_s`; how many."""
        ids, payloads, plain = self._ids, self._payloads, self._plain
        end = self._end
        i = first = self._next
        while i < end:
            if not (plain[i] and router.on_data(ids[i], payloads[i], now_s)):
                router.on_message(self._message(i), now_s)
            i += 1
        self._next = i
        return i - first


class FeedInputStage:
    """The replay's input stage: the feed's released frames to the router, then validity aged
    (what `CanInputStage` does after a drain)."""

    def __init__(self, feed: FrameFeed, router: FrameRouter) -> None:
        self.feed = feed
        self.router = router

    def before_step(self, now_s: float) -> None:
        self.feed.hand_over(self.router, now_s)
        self.router.dispatcher.poll(now_s)


class ReleaseFeed:
    """The simulated clock's on_advance: release the feed's frames up to t, and report progress
    every `PROGRESS_EVERY_STEPS` releases."""

    def __init__(self, feed: FrameFeed, duration_s: float, progress: Callable[[float], None] | None) -> None:
        self.feed, self.duration_s, self.progress = feed, duration_s, progress
        self.steps = 0

    def __call__(self, t_s: float) -> None:
        self.feed.release_until(t_s)
        self.steps += 1
        if self.progress is not None and self.steps % PROGRESS_EVERY_STEPS == 0:
            self.progress(t_s / self.duration_s)
