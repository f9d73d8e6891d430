"""What a replayed runtime sends, kept as columns and stamped with the simulated time of the step
that sent it. The replay has no bus: the log's frames reach the runtime through its input stage
(`frame_feed`) and the runtime's own frames come here (its `Transmit`), without a python-can
Message per frame (more than a microsecond each, where a 1000x replay has 25 µs a step)."""

from __future__ import annotations

import numpy as np

from ecu_runtime.replay.frame_table import Channel, FrameTable
from ecu_runtime.runtime.clock import SimulatedClock


class SentFrames:
    def __init__(self, clock: SimulatedClock) -> None:
        """`clock` stamps what the runtime sends."""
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

    def restore(self, sent: int) -> None:
        """Back to when `sent` frames had been sent (a replay's checkpoint, `following`, keeps
        `len`): the frames since are dropped. Only back: a later record is not kept."""
        del self.times[sent:], self.ids[sent:], self.data[sent:], self.fd[sent:]

    def table(self, origin_s: float = 0.0, channel: Channel = None) -> FrameTable:
        """Everything sent, as transmitted frames on `channel`, stamped `origin_s` + simulated time."""
        stamps = np.array(self.times, dtype=np.float64) + origin_s
        return FrameTable.of_data(self.ids, stamps, self.data, self.fd, channel, is_rx=False)
