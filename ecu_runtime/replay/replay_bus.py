"""The bus a replayed runtime sends on: what it sends is kept, stamped with the simulated time of
the step that sent it. It receives nothing: the log's frames reach the runtime through its input
stage (`frame_feed`)."""

from __future__ import annotations

import copy

import can

from ecu_runtime.runtime.clock import SimulatedClock


class ReplayBus(can.BusABC):
    def __init__(self, clock: SimulatedClock) -> None:
        """`clock` stamps what the runtime sends. The clock, not its bound `now`: a compiled
        clock's bound method is a builtin, which a checkpoint's deepcopy would not rebind."""
        super().__init__(channel="replay")
        self.channel_info = "replay of a recorded log"
        self.sent: list[can.Message] = []
        self.clock = clock

    def __deepcopy__(self, memo: dict[int, object]) -> ReplayBus:
        """A checkpoint's bus (`following`): what was sent so far is copied as a list of the
        same (already sent) frames."""
        twin = copy.copy(self)
        memo[id(self)] = twin
        twin.sent = list(self.sent)
        twin.clock = copy.deepcopy(self.clock, memo)
        return twin

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        msg.timestamp = self.clock.now()
        self.sent.append(msg)
