"""A log's frames as columns: what a replay reads without one `can.Message` per frame.

Building a python-can Message costs about a microsecond and a half, more than a 1000x replay has
per frame for everything. So the replay keeps the frames as numpy columns (time, id, flags,
length, and object columns of payloads and channels), selects and decodes them with array
operations, and
makes Messages only for what needs them (`messages`: a real-time playback, error frames fed to
the runtime). The columns hold what python-can's readers give (`from_messages` and `messages`
convert both ways without loss).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from operator import attrgetter

import can
import numpy as np

Channel = str | int | None

FLAGS = (
    "is_extended_id",
    "is_remote_frame",
    "is_error_frame",
    "is_fd",
    "bitrate_switch",
    "error_state_indicator",
    "is_rx",
)


@dataclass(frozen=True)
class FrameTable:
    timestamp: np.ndarray
    """Seconds (float64), as the log's reader gives them."""
    arbitration_id: np.ndarray
    """int64."""
    dlc: np.ndarray
    """int64: python-can's dlc (the data length; a remote frame's requested length)."""
    data: np.ndarray
    """object: one bytes object per frame."""
    channel: np.ndarray
    """object: each frame's `Channel`."""
    is_extended_id: np.ndarray
    is_remote_frame: np.ndarray
    is_error_frame: np.ndarray
    is_fd: np.ndarray
    bitrate_switch: np.ndarray
    error_state_indicator: np.ndarray
    is_rx: np.ndarray

    def __len__(self) -> int:
        return len(self.timestamp)

    @classmethod
    def from_messages(cls, messages: Sequence[can.Message]) -> FrameTable:
        n = len(messages)
        rows = list(map(_ROW, messages))
        columns = list(zip(*rows, strict=True)) if rows else [()] * (5 + len(FLAGS))
        timestamp, arbitration_id, dlc, data, channel, *flags = columns
        return cls(
            timestamp=np.array(timestamp, dtype=np.float64).reshape(n),
            arbitration_id=np.array(arbitration_id, dtype=np.int64).reshape(n),
            dlc=np.array(dlc, dtype=np.int64).reshape(n),
            data=objects([bytes(d) for d in data]),
            channel=objects(channel),
            **{
                flag: np.array(column, dtype=bool).reshape(n)
                for flag, column in zip(FLAGS, flags, strict=True)
            },
        )

    @classmethod
    def of_data(
        cls,
        frame_ids: int | Sequence[int],
        timestamps: np.ndarray,
        payloads: Sequence[bytes],
        is_fd: Sequence[bool] | None = None,
        channel: Channel = None,
        is_rx: bool = True,
    ) -> FrameTable:
        """Standard-id data frames on `channel`: of one id or one id per frame, classic frames
        unless `is_fd` says per frame, received unless `is_rx` is False (a runtime's own)."""
        n = len(payloads)
        no = np.zeros(n, dtype=bool)
        return cls(
            timestamp=np.asarray(timestamps, dtype=np.float64),
            arbitration_id=np.broadcast_to(np.asarray(frame_ids, dtype=np.int64), (n,)).copy(),
            dlc=np.fromiter(map(len, payloads), dtype=np.int64, count=n),
            data=objects(payloads),
            channel=np.full(n, channel, dtype=object),
            is_extended_id=no,
            is_remote_frame=no,
            is_error_frame=no,
            is_fd=no if is_fd is None else np.array(is_fd, dtype=bool),
            bitrate_switch=no,
            error_state_indicator=no,
            is_rx=np.full(n, is_rx, dtype=bool),
        )

    @classmethod
    def concatenate(cls, tables: Sequence[FrameTable]) -> FrameTable:
        return cls(**{f.name: np.concatenate([getattr(t, f.name) for t in tables]) for f in fields(cls)})

    def take(self, index: np.ndarray) -> FrameTable:
        """The rows of `index` (positions, or a boolean mask), in its order."""
        rows = np.flatnonzero(index) if index.dtype == bool else np.asarray(index, dtype=np.int64)
        return FrameTable(**{f.name: getattr(self, f.name)[rows] for f in fields(self)})

    def message(self, i: int) -> can.Message:
        """Row `i` as python-can's reader would have given it."""
        return can.Message(
            timestamp=float(self.timestamp[i]),
            arbitration_id=int(self.arbitration_id[i]),
            is_extended_id=bool(self.is_extended_id[i]),
            is_remote_frame=bool(self.is_remote_frame[i]),
            is_error_frame=bool(self.is_error_frame[i]),
            channel=self.channel[i],
            dlc=int(self.dlc[i]),
            data=None if self.is_remote_frame[i] else self.data[i],
            is_fd=bool(self.is_fd[i]),
            is_rx=bool(self.is_rx[i]),
            bitrate_switch=bool(self.bitrate_switch[i]),
            error_state_indicator=bool(self.error_state_indicator[i]),
        )

    def messages(self) -> list[can.Message]:
        return [self.message(i) for i in range(len(self))]

    def payloads_of_length(self, length: int) -> tuple[np.ndarray, np.ndarray]:
        """The rows whose payload has `length` bytes, and those payloads as an (n, length) uint8 array."""
        payloads = self.data.tolist()
        lengths = np.fromiter(map(len, payloads), dtype=np.int64, count=len(payloads))
        rows = np.flatnonzero(lengths == length)
        if len(rows) < len(payloads):
            payloads = self.data[rows].tolist()
        return rows, np.frombuffer(b"".join(payloads), dtype=np.uint8).reshape(len(rows), length)


_ROW = attrgetter("timestamp", "arbitration_id", "dlc", "data", "channel", *FLAGS)


def objects(values: Sequence[object]) -> np.ndarray:
    """`values` as a 1-D object array (np.array would make bytes an 'S' array, dropping trailing
    zero bytes, and nest sequences)."""
    column = np.empty(len(values), dtype=object)
    column[:] = values
    return column
