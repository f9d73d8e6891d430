"""The bus a replayed runtime sends on: what it sends is kept, stamped with the simulated time of
the step that sent it. It receives nothing: the log's frames reach the runtime through its input
stage (`frame_feed`)."""

from __future__ import annotations

import copy
from collections.abc import Callable

import can


class ReplayBus(can.BusABC):
    def __init__(self, now: Callable[[], float]) -> None:
        """`now` is the simulated clock that stamps what the runtime sends."""
        super().__init__(channel="replay")
        self.channel_info = "replay of a recorded log"
        self.sent: list[can.Message] = []
        self.now = now

    def __deepcopy__(self, memo: dict[int, object]) -> ReplayBus:
        """A checkpoint's bus (`following`): what was sent so far is copied as a list of the
        same (already sent) frames."""
        twin = copy.copy(self)
        memo[id(self)] = twin
        twin.sent = list(self.sent)
        twin.now = copy.deepcopy(self.now, memo)
        return twin

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        msg.timestamp = self.now()
        self.sent.append(msg)
