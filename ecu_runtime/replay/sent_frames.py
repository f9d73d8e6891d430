"""What a replayed runtime sends, kept as columns and stamped with the simulated time of the step
that sent it. The replay has no bus: the log's frames reach the runtime through its input stage
(`frame_feed`) and the runtime's own frames come here (its `Transmit`), without a python-can
Message per frame (more than a microsecond each, where a 1000x replay has 25 µs a step)."""

from __future__ import annotations

import copy

import numpy as np
from mypy_extensions import mypyc_attr

from ecu_runtime.replay.frame_table import Channel, FrameTable
from ecu_runtime.runtime.clock import SimulatedClock


@mypyc_attr(serializable=True)
class SentFrames:
    def __init__(self, clock: SimulatedClock) -> None:
        """`clock` stamps what the runtime sends. The clock, not its bound `now`: a compiled
        clock's bound method is a builtin, which a checkpoint's deepcopy would not rebind."""
        self.clock = clock
        self.times: list[float] = []
        self.ids: list[int] = []
        self.data: list[bytes] = []
        self.fd: list[bool] = []

    def __call__(self, frame_id: int, data: bytes, is_fd: bool) -> bool:
        self.times.append(self.clock.now())
        self.ids.append(frame_id)
        self.data.append(data)
        self.fd.append(is_fd)
        return True

    def __len__(self) -> int:
        return len(self.ids)

    def __deepcopy__(self, memo: dict[int, object]) -> SentFrames:
        """A checkpoint's record (`following`): what was sent so far, copied as lists of the
        same (immutable) values, stamped from then on by the checkpoint's clock."""
        twin = copy.copy(self)
        memo[id(self)] = twin
        twin.times, twin.ids, twin.data, twin.fd = (
            list(self.times),
            list(self.ids),
            list(self.data),
            list(self.fd),
        )
        twin.clock = copy.deepcopy(self.clock, memo)
        return twin

    def table(self, origin_s: float = 0.0, channel: Channel = None) -> FrameTable:
        """Everything sent, as transmitted frames on `channel`, stamped `origin_s` + simulated time."""
        stamps = np.array(self.times, dtype=np.float64) + origin_s
        return FrameTable.of_data(self.ids, stamps, self.data, self.fd, channel, is_rx=False)
