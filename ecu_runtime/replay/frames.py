"""A log's frames sorted by role, and vectorised decoding of the messages the replay reads itself.

The runtime is fed what a deployed ECU on SocketCAN receives: standard-id frames of the ids it
consumes (its kernel receive filter), whatever their content (a bad checksum or length is for the
validity layer to reject and count), plus error frames, which the kernel delivers past the filter.
HIL_TRUTH (the virtual engine's ground truth) goes to the metrics, the messages the contract has
the ECU node send (INJECTOR_CMD, ECU_STATUS, ...) are the live ECU's own output (the reference a
replay is compared with, whose commands place its releases), and everything else is counted by id
and left out. A frame on one of the ECU's ids that fails E2E (length, checksum, or a counter that
continues neither the frame before it nor the one after) is not the live ECU's: another node sent
it, or it was damaged, so it is counted and never taken as a live command.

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
from ecu_runtime.can.e2e import COUNTER_MODULO, CRC_INIT, CRC_TABLE, CRC_XOROUT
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
    rejected_by_id: Counter[int] = field(default_factory=Counter)
    """Frames on the live ECU's ids that fail E2E, by arbitration id (left out of `ecu`)."""


def sort_frames(
    frames: FrameTable, db: cantools.database.Database, cal: Calibration | None = None
) -> SortedFrames:
    """By role for a runtime of `cal`: with a [knock] section it consumes the knock frames too."""
    ids, extended = frames.arbitration_id, frames.is_extended_id
    standard = ~extended
    consumed = np.isin(ids, receive_ids(db, cal), kind="sort")  # ten times the default's speed here
    sensor = frames.is_error_frame | (consumed & standard)
    truth = ~sensor & standard & (ids == db.get_message_by_name(TRUTH_MESSAGE).frame_id)
    ignored = ~(sensor | truth)
    ecu: dict[str, np.ndarray] = {}
    rejected: Counter[int] = Counter()
    for message in (db.get_message_by_frame_id(i) for i in ecu_messages(db)):
        on_id = np.flatnonzero(~sensor & standard & (ids == message.frame_id))
        ignored[on_id] = False
        ecu[message.name] = on_id[e2e_intact(message, frames.take(on_id))]
        if len(ecu[message.name]) < len(on_id):
            rejected[message.frame_id] = len(on_id) - len(ecu[message.name])
    return SortedFrames(
        sensor=frames.take(sensor),
        truth=frames.take(truth),
        ecu={name: frames.take(rows) for name, rows in ecu.items()},
        ignored_by_id=_count_ids(ids[ignored]),
        rejected_by_id=rejected,
    )


def _count_ids(ids: np.ndarray) -> Counter[int]:
    kinds, counts = np.unique(ids, return_counts=True)
    return Counter(dict(zip(kinds.tolist(), counts.tolist(), strict=True)))


def e2e_intact(message: Message, frames: FrameTable) -> np.ndarray:
    """Per frame (all of `message`'s id, in time order): whether it passes E2E as its sender's
    frame: the message's length, the checksum, and an alive counter that continues its sender's.
    A sender counts up by one a frame, so among the frames with a good checksum one whose
    neighbours continue each other without it (and which does not continue the one before it) was
    put in between, and is left out; of the rest, a frame is its sender's if its counter is one
    past the one before it or one short of the one after it. A foreign frame that passes the
    checksum by chance (1 in 256 for a random payload) is so still refused 15 times in 16, and a
    lone gap in the sender's frames (a send that failed) costs no frame."""
    intact = np.zeros(len(frames), dtype=bool)
    rows, payload = frames.payloads_of_length(message.length)
    rows = rows[checksums_ok(message.frame_id, payload)]
    counters = frames.head[rows, 1].astype(np.int64) & (COUNTER_MODULO - 1)
    if len(rows) >= 3:
        bridged = (counters[2:] - counters[:-2]) % COUNTER_MODULO == 1
        continues = (counters[1:-1] - counters[:-2]) % COUNTER_MODULO == 1
        inserted = np.concatenate(([False], bridged & ~continues, [False]))
        rows, counters = rows[~inserted], counters[~inserted]
    if len(rows) <= 1:
        intact[rows] = True
        return intact
    follows = (np.diff(counters) % COUNTER_MODULO) == 1
    intact[rows] = np.concatenate(([False], follows)) | np.concatenate((follows, [False]))
    return intact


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
