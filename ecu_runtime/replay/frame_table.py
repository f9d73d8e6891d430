"""A log's frames as columns: what a replay reads without one `can.Message` per frame.

Building a python-can Message costs about a microsecond and a half, more than a 1000x replay has
per frame for everything. So the replay keeps the frames as numpy columns (time, id, flags,
length, and object columns of payloads and channels), selects and decodes them with array
operations, and makes Messages only for what needs them (`messages`: a real-time playback, error
frames fed to the runtime). The columns hold what python-can's readers give (`from_messages` and
`messages` convert both ways without loss). Beside the payload objects, each payload's first
eight bytes are a row of a uint8 matrix (`head`), which the column decoding of classic frames
reads: one object per frame, scattered over a log's worth of memory, costs a cache miss or
more each time it is touched.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from operator import attrgetter

import can
import numpy as np

Channel = str | int | None
HEAD_BYTES = 8
"""Payload bytes `FrameTable.head` keeps: a classic frame's."""

FLAGS = (
    "is_extended_id",
    "is_remote_frame",
    "is_error_frame",
    "is_fd",
    "bitrate_switch",
    "error_state_indicator",
    "is_rx",
)


@dataclass(frozen=True, eq=False)
class FrameTable:
    timestamp: np.ndarray
    """Seconds (float64), as the log's reader gives them."""
    arbitration_id: np.ndarray
    """int64."""
    dlc: np.ndarray
    """int64: python-can's dlc (the data length; a remote frame's requested length)."""
    data: np.ndarray
    """object: one bytes object per frame."""
    length: np.ndarray
    """int64: the payload's length, len(data)."""
    head: np.ndarray
    """(n, `HEAD_BYTES`) uint8: the payload's first bytes, zero past its end."""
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

    def __eq__(self, other: object) -> bool:
        """Equal in every column, payloads and channels by value."""
        if not isinstance(other, FrameTable):
            return NotImplemented
        return all(np.array_equal(getattr(self, f.name), getattr(other, f.name)) for f in fields(self))

    __hash__ = None  # type: ignore[assignment]  # columns of arrays: no hash

    @classmethod
    def from_messages(cls, messages: Sequence[can.Message]) -> FrameTable:
        n = len(messages)
        rows = list(map(_ROW, messages))
        columns = list(zip(*rows, strict=True)) if rows else [()] * (5 + len(FLAGS))
        timestamp, arbitration_id, dlc, data, channel, *flags = columns
        payloads = [bytes(d) for d in data]
        length, head = _heads(payloads)
        return cls(
            timestamp=np.array(timestamp, dtype=np.float64).reshape(n),
            arbitration_id=np.array(arbitration_id, dtype=np.int64).reshape(n),
            dlc=np.array(dlc, dtype=np.int64).reshape(n),
            data=objects(payloads),
            length=length,
            head=head,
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
        length, head = _heads(payloads)
        return cls(
            timestamp=np.asarray(timestamps, dtype=np.float64),
            arbitration_id=np.broadcast_to(np.asarray(frame_ids, dtype=np.int64), (n,)).copy(),
            dlc=length,
            data=objects(payloads),
            length=length,
            head=head,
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
        """The rows of `index` (positions, or a boolean mask), in its order (by `np.take`: of the
        head matrix ten times as fast as indexing)."""
        rows = np.flatnonzero(index) if index.dtype == bool else np.asarray(index, dtype=np.int64)
        return FrameTable(**{f.name: np.take(getattr(self, f.name), rows, axis=0) for f in fields(self)})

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
        rows = np.flatnonzero(self.length == length)
        if length <= HEAD_BYTES:
            return rows, np.take(self.head, rows, axis=0)[:, :length]
        payloads = self.data[rows].tolist()
        return rows, np.frombuffer(b"".join(payloads), dtype=np.uint8).reshape(len(rows), length)


_ROW = attrgetter("timestamp", "arbitration_id", "dlc", "data", "channel", *FLAGS)


def _heads(payloads: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """The `length` and `head` columns of these payloads."""
    n = len(payloads)
    length = np.fromiter(map(len, payloads), dtype=np.int64, count=n)
    if not (length == HEAD_BYTES).all():
        payloads = [p[:HEAD_BYTES].ljust(HEAD_BYTES, b"\0") for p in payloads]
    return length, np.frombuffer(b"".join(payloads), dtype=np.uint8).reshape(n, HEAD_BYTES)


def objects(values: Sequence[object]) -> np.ndarray:
    """`values` as a 1-D object array (np.array would make bytes an 'S' array, dropping trailing
    zero bytes, and nest sequences)."""
    column = np.empty(len(values), dtype=object)
    column[:] = values
    return column
