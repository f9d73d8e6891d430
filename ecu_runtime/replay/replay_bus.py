"""An in-process python-can bus that releases a log's frames to the runtime as simulated time passes.

The runtime under replay is the one `build_runtime` wires, draining this bus exactly as it drains
SocketCAN; only the transport differs. Before each release the simulated clock moves the horizon to
the release time and the frames stamped up to it become receivable, in log order; what the runtime
sends is kept, stamped with the simulated time of the step that sent it.

Which frames a release sees follows the lockstep simulation, whose logs a replay must reproduce bit
for bit: the first release (the ECU's start) sees only frames stamped strictly before it, every
later release all frames stamped up to and including it (within `TIME_TOLERANCE_S`: text logs keep
whole microseconds, and a latched live ECU's frames come here on them, see `stamps`). Frames older
than one period before the start would never have reached a runtime that was not yet listening; they
are counted and not fed. A release's horizon is its own time unless `horizons` gives another one per
release (the live ECU's, see `offline`).

`recv` is overridden rather than `_recv_internal`: BusABC's timeout and software-filter loop would
add a few microseconds per frame for nothing, since nothing here blocks or filters.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence

import can

TIME_TOLERANCE_S = 0.5e-6
"""Half the logs' microsecond: a frame on the microsecond of a release's horizon is taken, one on
the next is not, whatever the float arithmetic of the times did to either."""


class ReplayBus(can.BusABC):
    def __init__(
        self,
        frames: Sequence[can.Message],
        times_s: Sequence[float],
        period_s: float,
        now: Callable[[], float],
        horizons: Sequence[float] | None = None,
    ) -> None:
        """`frames` in time order with their replay times `times_s` (the first release is at 0);
        `now` is the simulated clock that stamps what the runtime sends; `horizons[k]`, if given,
        the time up to which release k takes frames."""
        super().__init__(channel="replay")
        self.channel_info = "replay of a recorded log"
        self._frames = frames
        self._times = times_s
        self._period = period_s
        self._horizons = horizons
        first = 0
        while first < len(times_s) and times_s[first] < -period_s:
            first += 1
        self.before_start = first
        self._next = first
        start = horizons[0] if horizons else 0.0
        self._horizon = start - TIME_TOLERANCE_S  # the first release: strictly before it
        self.sent: list[can.Message] = []
        self.now = now

    def __deepcopy__(self, memo: dict[int, object]) -> ReplayBus:
        """A checkpoint's bus (`following`): the log's frames and times are shared, never changed;
        what was sent so far is copied as a list of the same (already sent) frames."""
        twin = copy.copy(self)
        memo[id(self)] = twin
        twin.sent = list(self.sent)
        twin.now = copy.deepcopy(self.now, memo)
        return twin

    @property
    def remaining(self) -> int:
        return len(self._frames) - self._next

    def release_until(self, t_s: float) -> None:
        """Release at `t_s` (the simulated clock's on_advance): make its frames receivable."""
        horizons = self._horizons
        if horizons is not None:
            k = round(t_s / self._period)
            if k < len(horizons):
                t_s = horizons[k]
        self._horizon = t_s + TIME_TOLERANCE_S

    def recv(self, timeout: float | None = None) -> can.Message | None:
        i = self._next
        if i < len(self._times) and self._times[i] <= self._horizon:
            self._next = i + 1
            return self._frames[i]
        return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        msg.timestamp = self.now()
        self.sent.append(msg)
