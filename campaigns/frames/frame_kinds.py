"""The kinds of frame the hostile node sends, and the record of one (`HostileFrame`).

Each kind draws one frame from the node's generator: noise on foreign, extended, remote and error
frames and on the contract's ids at any length, or an intact frame the node saw on the bus,
corrupted (bit flips, a bad checksum, a wrong length with a right checksum), repeated, with its
counter moved on (which makes the engine's next frame a repeat), with a signal set to SNA, out of
range or anywhere in range, with a lying sensor state, or replayed later as it was.
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import ClassVar

import can
import cantools
from cantools.database.can import Signal

from campaigns.frames.judge import E2E_FIELDS, FrameJudge, e2e_checksum, sna_code

STANDARD_IDS = 1 << 11
EXTENDED_IDS = 1 << 29
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
MAX_LENGTH = 64
REPLAY_AGE_S = 0.2
HISTORY = 512


@dataclass(frozen=True, slots=True)
class HostileFrame:
    """One frame the hostile node sent: before release `step`, `at_ms` after the previous one."""

    step: int
    at_ms: int
    kind: str
    timing: str
    """How its stamp was drawn ("on_time", "backwards", "ahead", ...; "" until it is)."""
    arbitration_id: int
    data: bytes
    stamp_s: float
    is_extended: bool = False
    is_remote: bool = False
    is_error: bool = False
    is_fd: bool = False
    dlc: int | None = None
    """A remote frame's requested length (it carries no data); else the data's length."""

    def message(self) -> can.Message:
        return can.Message(
            timestamp=self.stamp_s,
            arbitration_id=self.arbitration_id,
            is_extended_id=self.is_extended,
            is_remote_frame=self.is_remote,
            is_error_frame=self.is_error,
            is_fd=self.is_fd,
            dlc=self.dlc if self.dlc is not None else len(self.data),
            data=self.data,
            check=False,
        )


def _shape(
    frame_id: int,
    data: bytearray,
    *,
    is_extended: bool = False,
    is_remote: bool = False,
    is_error: bool = False,
    is_fd: bool = False,
    dlc: int | None = None,
) -> HostileFrame:
    """A frame's content; the node fills in when it goes out, its kind and its stamp."""
    return HostileFrame(
        0, 0, "", "", frame_id, bytes(data), math.nan, is_extended, is_remote, is_error, is_fd, dlc
    )


class FrameKinds:
    """The kinds, by name, each a maker of one frame (None: nothing seen yet to corrupt)."""

    WEIGHTS: ClassVar[Mapping[str, int]] = {
        "foreign_std": 6,
        "foreign_ext": 6,
        "remote": 3,
        "error": 3,
        "fd_on_classic": 4,
        "any_length": 6,
        "wrong_length": 3,
        "random_payload": 4,
        "bit_flip": 6,
        "bad_checksum": 4,
        "counter_repeat": 4,
        "counter_jump": 4,
        "sna": 3,
        "out_of_range": 3,
        "in_range_jump": 2,
        "sensor_state": 2,
        "replay": 4,
    }

    def __init__(
        self, rng: random.Random, db: cantools.database.Database, judge: FrameJudge, spared_ids: Sequence[int]
    ) -> None:
        self.rng = rng
        self.judge = judge
        self.consumed = tuple(judge.messages)
        self.spared = frozenset(spared_ids)
        self.contract_others = tuple(
            m.frame_id
            for m in db.messages
            if m.frame_id not in self.consumed and m.frame_id not in self.spared
        )
        """The contract's other ids: frames of the right shape that are not for this ECU."""
        self.recent: dict[int, can.Message] = {}
        """The last intact frame of each consumed id (the engine's: its stamp is its send time)."""
        self.history: deque[can.Message] = deque(maxlen=HISTORY)
        self.now_s = 0.0
        self._signals = {
            frame_id: [s for s in message.signals if s.name not in E2E_FIELDS]
            for frame_id, message in judge.messages.items()
        }
        lambda_id = db.get_message_by_name("LAMBDA").frame_id
        self._lambda_id = lambda_id if lambda_id in self.consumed else None
        self.makers: tuple[tuple[str, Callable[[], HostileFrame | None]], ...] = tuple(
            (name, getattr(self, f"_{name}")) for name in self.WEIGHTS
        )
        """Each kind's maker is the method of its name."""
        weights = list(self.WEIGHTS.values())
        self.cum_weights = [sum(weights[: i + 1]) for i in range(len(weights))]

    def observe(self, msg: can.Message) -> None:
        """A frame on the bus; an intact contract frame is kept to be corrupted and replayed."""
        if self.judge.intact(msg):
            self.recent[msg.arbitration_id] = msg
            self.history.append(msg)

    def draw(self) -> tuple[str, HostileFrame]:
        """A kind by its weight and the frame it makes (a foreign one while nothing was seen)."""
        name, make = self.rng.choices(self.makers, cum_weights=self.cum_weights)[0]
        frame = make()
        if frame is None:
            return "foreign_std", self._foreign_std()
        return name, frame

    def _random_bytes(self, length: int) -> bytearray:
        return bytearray(self.rng.getrandbits(8) for _ in range(length))

    def _foreign_std(self) -> HostileFrame:
        """A standard id the ECU does not consume: a third of them the contract's own."""
        rng = self.rng
        if rng.random() < 1 / 3:
            frame_id = rng.choice(self.contract_others)
            length = rng.choice((8, 64, rng.randint(0, MAX_LENGTH)))
            return _shape(frame_id, self._random_bytes(length), is_fd=length > 8)
        frame_id = rng.randrange(STANDARD_IDS)
        while frame_id in self.consumed or frame_id in self.spared:
            frame_id = rng.randrange(STANDARD_IDS)
        return _shape(frame_id, self._random_bytes(rng.randint(0, 8)))

    def _foreign_ext(self) -> HostileFrame:
        """Half of them carry a consumed id in their low 11 bits and an intact frame's payload."""
        rng = self.rng
        seen = self._seen()
        if seen is not None and rng.random() < 0.5:
            frame_id = seen.arbitration_id | rng.randrange(1, EXTENDED_IDS >> 11) << 11
            return _shape(frame_id, bytearray(seen.data), is_extended=True)
        return _shape(rng.randrange(EXTENDED_IDS), self._random_bytes(rng.randint(0, 8)), is_extended=True)

    def _remote(self) -> HostileFrame:
        rng = self.rng
        frame_id = rng.choice(self.consumed) if rng.random() < 0.7 else rng.randrange(STANDARD_IDS)
        return _shape(frame_id, bytearray(), is_remote=True, dlc=rng.randint(0, 8))

    def _error(self) -> HostileFrame:
        rng = self.rng
        seen = self._seen()
        if seen is not None and rng.random() < 0.5:
            return _shape(seen.arbitration_id, bytearray(seen.data), is_error=True)
        return _shape(rng.randrange(EXTENDED_IDS), self._random_bytes(8), is_extended=True, is_error=True)

    def _fd_on_classic(self) -> HostileFrame:
        """An intact payload with the next counter (passes E2E), or any FD length of noise."""
        rng = self.rng
        seen = self._seen()
        if seen is not None and rng.random() < 0.4 and len(seen.data) <= 8:
            data = self._next_counter(seen)
            return _shape(seen.arbitration_id, data, is_fd=True)
        length = rng.choice(FD_LENGTHS)
        return _shape(rng.choice(self.consumed), self._random_bytes(length), is_fd=True)

    def _any_length(self) -> HostileFrame:
        rng = self.rng
        length = rng.randint(0, MAX_LENGTH)
        fd = length > 8 or rng.random() < 0.1
        return _shape(rng.choice(self.consumed), self._random_bytes(length), is_fd=fd)

    def _wrong_length(self) -> HostileFrame | None:
        """An intact frame cut or padded, its checksum right for the new length: only the length is wrong."""
        seen = self._seen()
        if seen is None:
            return None
        rng = self.rng
        data = self._next_counter(seen)
        length = rng.randint(2, MAX_LENGTH)
        while length == len(data):
            length = rng.randint(2, MAX_LENGTH)
        data = (data + self._random_bytes(length))[:length]
        data[0] = e2e_checksum(seen.arbitration_id, bytes(data))
        return _shape(seen.arbitration_id, data, is_fd=length > 8)

    def _random_payload(self) -> HostileFrame:
        frame_id = self.rng.choice(self.consumed)
        length = self.judge.messages[frame_id].length
        return _shape(frame_id, self._random_bytes(length), is_fd=length > 8)

    def _bit_flip(self) -> HostileFrame | None:
        seen = self._seen()
        if seen is None:
            return None
        rng = self.rng
        data = bytearray(seen.data)
        for _ in range(rng.randint(1, 4)):
            bit = rng.randrange(8 * len(data))
            data[bit // 8] ^= 1 << (bit % 8)
        return self._like(seen, data)

    def _bad_checksum(self) -> HostileFrame | None:
        seen = self._seen()
        if seen is None:
            return None
        data = self._next_counter(seen)
        data[0] ^= self.rng.randint(1, 255)
        return self._like(seen, data)

    def _counter_repeat(self) -> HostileFrame | None:
        seen = self._seen()
        return None if seen is None else self._like(seen, bytearray(seen.data))

    def _counter_jump(self) -> HostileFrame | None:
        seen = self._seen()
        if seen is None:
            return None
        return self._like(seen, self._next_counter(seen, self.rng.randint(2, 15)))

    def _sna(self) -> HostileFrame | None:
        return self._with_signal(sna_code)

    def _out_of_range(self) -> HostileFrame | None:
        return self._with_signal(self._out_of_range_code)

    def _in_range_jump(self) -> HostileFrame | None:
        return self._with_signal(self._in_range_code)

    def _sensor_state(self) -> HostileFrame | None:
        if self._lambda_id is None or self._lambda_id not in self.recent:
            return None
        seen = self.recent[self._lambda_id]
        state = next(s for s in self._signals[self._lambda_id] if s.name == "SensorState")
        data = _with_field(self._next_counter(seen), state, self.rng.randint(0, 3))
        return self._like(seen, _protected(seen.arbitration_id, data))

    def _replay(self) -> HostileFrame | None:
        """An intact frame seen a while ago, sent again as it was, with its old stamp or a new one."""
        old = [seen for seen in self.history if seen.timestamp <= self.now_s - REPLAY_AGE_S]
        if not old:
            return None
        seen = self.rng.choice(old)
        frame = self._like(seen, bytearray(seen.data))
        if self.rng.random() < 0.5:
            return replace(frame, timing="replayed_stamp", stamp_s=seen.timestamp)
        return frame

    # ---------------------------------------------------------------- helpers
    def _seen(self) -> can.Message | None:
        """A recent intact frame of a random consumed id."""
        if not self.recent:
            return None
        return self.recent[self.rng.choice(sorted(self.recent))]

    def _like(self, seen: can.Message, data: bytearray) -> HostileFrame:
        return _shape(seen.arbitration_id, data, is_fd=seen.is_fd)

    def _next_counter(self, seen: can.Message, step: int = 1) -> bytearray:
        """The frame with its counter moved on by `step` and the checksum redone: the next frame
        the engine sends then repeats a counter the ECU has already taken."""
        data = bytearray(seen.data)
        data[1] = (data[1] & 0xF0) | ((data[1] + step) & 0x0F)
        return _protected(seen.arbitration_id, data)

    def _with_signal(self, code: Callable[[Signal], int | None]) -> HostileFrame | None:
        """An intact frame with the next counter and one signal set to `code(signal)` (None: this
        signal has no such code)."""
        seen = self._seen()
        if seen is None:
            return None
        signal = self.rng.choice(self._signals[seen.arbitration_id])
        raw = code(signal)
        if raw is None:
            return None
        data = _with_field(self._next_counter(seen), signal, raw)
        return self._like(seen, _protected(seen.arbitration_id, data))

    def _out_of_range_code(self, signal: Signal) -> int | None:
        low, high = _field_codes(signal)
        first, last = _range_codes(signal)
        sna = sna_code(signal)
        candidates = [(low, first - 1), (last + 1, high)]
        spans = [(a, b) for a, b in candidates if a <= b and not a == b == sna]
        if not spans:
            return None
        a, b = self.rng.choice(spans)
        raw = self.rng.randint(a, b)
        return None if raw == sna else raw

    def _in_range_code(self, signal: Signal) -> int | None:
        first, last = _range_codes(signal)
        raw = self.rng.randint(first, last)
        return None if raw == sna_code(signal) else raw


def _protected(frame_id: int, data: bytearray) -> bytearray:
    data[0] = e2e_checksum(frame_id, bytes(data))
    return data


def _field_codes(signal: Signal) -> tuple[int, int]:
    if signal.is_signed:
        return -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    return 0, (1 << signal.length) - 1


def _range_codes(signal: Signal) -> tuple[int, int]:
    """The raw codes whose physical values lie in the DBC's [min, max], clipped to the field."""
    low, high = _field_codes(signal)
    first = math.ceil((signal.minimum - signal.offset) / signal.scale - 1e-9)
    last = math.floor((signal.maximum - signal.offset) / signal.scale + 1e-9)
    return max(first, low), min(last, high)


def _with_field(data: bytearray, signal: Signal, raw: int) -> bytearray:
    """`data` with the Intel field of `signal` set to `raw` (two's complement if signed)."""
    mask = (1 << signal.length) - 1
    word = int.from_bytes(data, "little")
    word = (word & ~(mask << signal.start)) | ((raw & mask) << signal.start)
    return bytearray(word.to_bytes(len(data), "little"))
