"""A log's frames sorted by role, and vectorised decoding of the messages the replay reads itself.

The runtime is fed what a deployed ECU on SocketCAN receives: standard-id frames of the ids it
consumes (its kernel receive filter), whatever their content (a bad checksum or length is for the
validity layer to reject and count), plus error frames, which the kernel delivers past the filter.
HIL_TRUTH (the virtual engine's ground truth) goes to the metrics, the messages the contract has
the ECU node send (INJECTOR_CMD, ECU_STATUS, ...) are the live ECU's own output (the reference a
replay is compared with), and everything else is counted by id and left out.

`decode_columns` turns many frames of one message into numpy columns with the DBC's signal
layout (Intel unsigned signals of an 8-byte frame, which is what those messages use; of a
multiplexed message one page at a time); frames that fail length or checksum are dropped, SNA
codes become NaN.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import can
import cantools
import numpy as np
from cantools.database.can import Message, Signal

from ecu_runtime.can.codec import E2E_SIGNALS, sna_raw
from ecu_runtime.can.e2e import checksum_ok
from ecu_runtime.runtime.app import receive_ids

TRUTH_MESSAGE = "HIL_TRUTH"
ECU_NODE = "ECU"


def ecu_messages(db: cantools.database.Database) -> dict[int, str]:
    """Frame id → name of every message the contract has the ECU send."""
    return {m.frame_id: m.name for m in db.messages if ECU_NODE in m.senders}


@dataclass
class SortedFrames:
    sensor: list[can.Message]
    """What the runtime receives, in time order."""
    truth: list[can.Message]
    ecu: dict[str, list[can.Message]]
    """The live ECU's frames by message name."""
    ignored_by_id: Counter[int] = field(default_factory=Counter)
    """Frames of no role here (other nodes, extended ids) by arbitration id."""


def sort_frames(frames: Sequence[can.Message], db: cantools.database.Database) -> SortedFrames:
    consumed = frozenset(receive_ids(db))
    truth_id = db.get_message_by_name(TRUTH_MESSAGE).frame_id
    ecu_ids = ecu_messages(db)
    sorted_frames = SortedFrames([], [], {name: [] for name in ecu_ids.values()})
    for msg in frames:
        frame_id = msg.arbitration_id
        if msg.is_error_frame or (frame_id in consumed and not msg.is_extended_id):
            sorted_frames.sensor.append(msg)
        elif msg.is_extended_id:
            sorted_frames.ignored_by_id[frame_id] += 1
        elif frame_id == truth_id:
            sorted_frames.truth.append(msg)
        elif frame_id in ecu_ids:
            sorted_frames.ecu[ecu_ids[frame_id]].append(msg)
        else:
            sorted_frames.ignored_by_id[frame_id] += 1
    return sorted_frames


@dataclass(frozen=True)
class Columns:
    t: np.ndarray
    values: dict[str, np.ndarray]
    dropped: int
    """Frames refused for a wrong length or checksum."""


def decode_columns(
    message: Message, frames: Sequence[can.Message], time_offset_s: float = 0.0, page: int = 0
) -> Columns:
    """Every non-E2E signal of `frames` (all of `message`) as arrays, times shifted by -offset.

    Of a multiplexed message only the frames of multiplexer value `page` and its signals.
    """
    if message.length != 8:
        raise ValueError(f"{message.name}: column decoding needs an 8-byte message, not {message.length}")
    frame_id = message.frame_id
    good = [m for m in frames if len(m.data) == 8 and checksum_ok(frame_id, bytes(m.data))]
    t = np.fromiter((m.timestamp for m in good), dtype=float, count=len(good)) - time_offset_s
    words = np.frombuffer(b"".join(bytes(m.data) for m in good), dtype="<u8")
    signals = [s for s in message.signals if s.name not in E2E_SIGNALS]
    for signal in signals:
        if signal.byte_order != "little_endian" or signal.is_signed or signal.is_float:
            raise ValueError(f"{message.name}.{signal.name}: only Intel unsigned signals are decoded here")
    multiplexers = [s for s in signals if s.is_multiplexer]
    if multiplexers:
        on_page = _raw(words, multiplexers[0]) == page
        t, words = t[on_page], words[on_page]
        signals = [s for s in signals if s.multiplexer_ids is None or page in s.multiplexer_ids]
    values = {}
    for signal in signals:
        raw = _raw(words, signal)
        value = raw.astype(float) * signal.scale + signal.offset
        sna = sna_raw(signal)
        if sna is not None:
            value[raw == sna] = np.nan
        values[signal.name] = value
    return Columns(t, values, len(frames) - len(good))


def _raw(words: np.ndarray, signal: Signal) -> np.ndarray:
    return (words >> np.uint64(signal.start)) & np.uint64((1 << signal.length) - 1)


def sample_at(columns: Columns, name: str, t: np.ndarray) -> np.ndarray:
    """The latest value of `name` at or before each time of `t` (NaN before the first frame)."""
    index = np.searchsorted(columns.t, t + 1e-9, side="right") - 1
    out = np.full(len(t), np.nan)
    have = index >= 0
    out[have] = columns.values[name][index[have]]
    return out
