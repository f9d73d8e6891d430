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

`decode_columns` turns many frames of one message into numpy columns with the message's layout
(`ecu_runtime.can.layout`, the one the receive path decodes with; 8-byte messages, which is what
those messages are; of a multiplexed message one page at a time); frames that fail length or
checksum are dropped, SNA codes become NaN.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import cantools
import numpy as np
from cantools.database.can import Message

from ecu_runtime.calibration import Calibration
from ecu_runtime.can.columns import checksums_ok, counters, physical_column, raw_column, words
from ecu_runtime.can.e2e import COUNTER_MODULO
from ecu_runtime.can.layout import MessageLayout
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
    layout = MessageLayout(message)
    rows, payload = frames.payloads_of_length(layout.length)
    good = checksums_ok(layout, payload)
    rows, counter = rows[good], counters(payload[good])
    if len(rows) >= 3:
        bridged = (counter[2:] - counter[:-2]) % COUNTER_MODULO == 1
        continues = (counter[1:-1] - counter[:-2]) % COUNTER_MODULO == 1
        inserted = np.concatenate(([False], bridged & ~continues, [False]))
        rows, counter = rows[~inserted], counter[~inserted]
    if len(rows) <= 1:
        intact[rows] = True
        return intact
    follows = (np.diff(counter) % COUNTER_MODULO) == 1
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
    layout = MessageLayout(message)
    if layout.length != 8:
        raise ValueError(f"{message.name}: column decoding needs an 8-byte message, not {layout.length}")
    rows, payload = frames.payloads_of_length(8)
    good = checksums_ok(layout, payload)
    t = frames.timestamp[rows][good] - time_offset_s
    word = words(payload[good])
    fields = layout.fields
    if layout.multiplexer is not None:
        on_page = raw_column(layout.multiplexer, word) == page
        t, word = t[on_page], word[on_page]
        fields = tuple(f for f in fields if f.multiplexer_ids is None or page in f.multiplexer_ids)
    values = {field.name: physical_column(field, word) for field in fields}
    return Columns(t, values, len(frames) - int(good.sum()))


def sample_at(columns: Columns, name: str, t: np.ndarray) -> np.ndarray:
    """The latest value of `name` at or before each time of `t` (NaN before the first frame)."""
    index = np.searchsorted(columns.t, t + 1e-9, side="right") - 1
    out = np.full(len(t), np.nan)
    have = index >= 0
    out[have] = columns.values[name][index[have]]
    return out
