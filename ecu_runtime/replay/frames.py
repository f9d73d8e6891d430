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
from dataclasses import dataclass, field

import cantools
import numpy as np
from cantools.database.can import Message, Signal

from ecu_runtime.calibration import Calibration
from ecu_runtime.can.codec import E2E_SIGNALS, sna_raw
from ecu_runtime.can.e2e import CRC_INIT, CRC_TABLE, CRC_XOROUT
from ecu_runtime.replay.frame_table import FrameTable
from ecu_runtime.runtime.app import receive_ids

TRUTH_MESSAGE = "HIL_TRUTH"
ECU_NODE = "ECU"


def ecu_messages(db: cantools.database.Database) -> dict[int, str]:
    """Frame id → name of every message the contract has the ECU send."""
    return {m.frame_id: m.name for m in db.messages if ECU_NODE in m.senders}


@dataclass
class SortedFrames:
    sensor: FrameTable
    """What the runtime receives, in time order."""
    truth: FrameTable
    ecu: dict[str, FrameTable]
    """The live ECU's frames by message name."""
    ignored_by_id: Counter[int] = field(default_factory=Counter)
    """Frames of no role here (other nodes, extended ids) by arbitration id."""


def sort_frames(
    frames: FrameTable, db: cantools.database.Database, cal: Calibration | None = None
) -> SortedFrames:
    """By role for a runtime of `cal`: with a [knock] section it consumes the knock frames too."""
    ids, extended = frames.arbitration_id, frames.is_extended_id
    standard = ~extended
    consumed = np.isin(ids, receive_ids(db, cal), kind="sort")  # ten times the default's speed here
    sensor = frames.is_error_frame | (consumed & standard)
    truth = ~sensor & standard & (ids == db.get_message_by_name(TRUTH_MESSAGE).frame_id)
    ecu = {name: ~sensor & standard & (ids == frame_id) for frame_id, name in ecu_messages(db).items()}
    ignored = ~(sensor | truth)
    for mask in ecu.values():
        ignored &= ~mask
    kinds, counts = np.unique(ids[ignored], return_counts=True)
    return SortedFrames(
        sensor=frames.take(sensor),
        truth=frames.take(truth),
        ecu={name: frames.take(mask) for name, mask in ecu.items()},
        ignored_by_id=Counter(dict(zip(kinds.tolist(), counts.tolist(), strict=True))),
    )


@dataclass(frozen=True)
class Columns:
    t: np.ndarray
    values: dict[str, np.ndarray]
    dropped: int
    """Frames refused for a wrong length or checksum."""


def decode_columns(
    message: Message, frames: FrameTable, time_offset_s: float = 0.0, page: int = 0
) -> Columns:
    """Every non-E2E signal of `frames` (all of `message`) as arrays, times shifted by -offset.

    Of a multiplexed message only the frames of multiplexer value `page` and its signals.
    """
    if message.length != 8:
        raise ValueError(f"{message.name}: column decoding needs an 8-byte message, not {message.length}")
    rows, payload = frames.payloads_of_length(8)
    good = checksums_ok(message.frame_id, payload)
    t = frames.timestamp[rows][good] - time_offset_s
    words = np.ascontiguousarray(payload[good]).view("<u8").ravel()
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
    return Columns(t, values, len(frames) - int(good.sum()))


def _raw(words: np.ndarray, signal: Signal) -> np.ndarray:
    return (words >> np.uint64(signal.start)) & np.uint64((1 << signal.length) - 1)


_CRC_TABLE = np.frombuffer(CRC_TABLE, dtype=np.uint8)


def checksums_ok(frame_id: int, payloads: np.ndarray) -> np.ndarray:
    """Per row of an (n, length) uint8 array: whether byte 0 is the E2E checksum of the rest
    (`e2e.checksum_ok`: CRC-8 SAE J1850, init and xorout 0xFF, over bytes 1.. and the id's low
    byte), computed for all rows at once with the CRC's byte table."""
    crc = np.full(len(payloads), CRC_INIT, dtype=np.uint8)
    for column in (*payloads[:, 1:].T, np.full(len(payloads), frame_id & 0xFF, dtype=np.uint8)):
        crc = _CRC_TABLE[crc ^ column]
    return (crc ^ CRC_XOROUT) == payloads[:, 0]


def sample_at(columns: Columns, name: str, t: np.ndarray) -> np.ndarray:
    """The latest value of `name` at or before each time of `t` (NaN before the first frame)."""
    index = np.searchsorted(columns.t, t + 1e-9, side="right") - 1
    out = np.full(len(t), np.nan)
    have = index >= 0
    out[have] = columns.values[name][index[have]]
    return out
