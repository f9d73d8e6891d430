"""What the contract says about each frame and each signal, worked out without the runtime's code.

The checksum is the virtual engine's (fastcrc, not the runtime's table), raw values come from
cantools' decoder (not the runtime's bit arithmetic), and the validity rules are written from the
contract's description (`ecu_runtime/can/validity.py`'s docstring): a frame of the wrong length, a
wrong checksum or a repeated counter is dropped and changes nothing; an accepted frame restarts the
timeout and makes each signal good (in range, not SNA) or bad; a signal turns valid after a streak
of good frames and invalid after a streak of bad ones, at once on a timeout (no accepted frame for
three cycle times, or no good value of the signal for as long) or when the sensor reports a
state other than OK.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import can
import cantools
from cantools.database.can import Message, Signal

from ecu_runtime.can.validity import ValidityConfig
from hil_sim.e2e import crc8

E2E_FIELDS = ("Checksum", "Counter")
SNA = "SNA"
STATE_OK = "OK"


def e2e_checksum(frame_id: int, data: bytes) -> int:
    """CRC-8 SAE J1850 over data[1:] and the id's low byte, as the DBC's file comment defines it."""
    return crc8(bytes(data[1:]) + bytes((frame_id & 0xFF,)))


def passes_e2e(message: Message, data: bytes) -> bool:
    """The contract's length and checksum (the counter needs the history: `MessageModel`)."""
    return len(data) == message.length and data[0] == e2e_checksum(message.frame_id, data)


def is_data_frame(msg: can.Message) -> bool:
    """A standard-id data frame: what can carry a contract message at all."""
    return not (msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id)


class FrameJudge:
    """Which frames carry an intact contract message for the ECU (standard data frame of a consumed
    id, the DBC's length, a correct checksum), the rest being what must change nothing."""

    def __init__(self, db: cantools.database.Database, consumed_ids: Iterable[int]) -> None:
        self.messages = {frame_id: db.get_message_by_frame_id(frame_id) for frame_id in consumed_ids}

    def intact(self, msg: can.Message) -> bool:
        if not is_data_frame(msg):
            return False
        message = self.messages.get(msg.arbitration_id)
        return message is not None and passes_e2e(message, bytes(msg.data))


@dataclass(slots=True)
class SignalModel:
    """One signal under the contract's debounce; `last_good_s` is the last frame that carried a
    good value of it (the age a stale signal is judged by)."""

    name: str
    lo: float
    hi: float
    scale: float
    offset: float
    sna: int | None
    valid: bool = False
    value: float | None = None
    good_streak: int = 0
    bad_streak: int = 0
    last_good_s: float | None = None

    def good(self, value: float, t_s: float, needed: int) -> None:
        self.value, self.last_good_s = value, t_s
        self.good_streak += 1
        self.bad_streak = 0
        self.valid = self.valid or self.good_streak >= needed

    def bad(self, needed: int) -> None:
        self.good_streak = 0
        self.bad_streak += 1
        self.valid = self.valid and self.bad_streak < needed

    def drop(self) -> None:
        self.valid = False
        self.good_streak = 0


class MessageModel:
    """The contract's rules for one received message, fed the frames the ECU's dispatcher took."""

    def __init__(self, message: Message, config: ValidityConfig, state_signal: str | None = None) -> None:
        self.message = message
        self.cycle_s = message.cycle_time / 1000.0
        self.timeout_s = config.timeout_cycles * self.cycle_s
        self.good_needed = config.good_frames_to_valid
        self.bad_needed = config.bad_frames_to_invalid
        self.signals = {
            s.name: SignalModel(s.name, s.minimum, s.maximum, s.scale, s.offset, sna_code(s))
            for s in message.signals
            if s.name not in E2E_FIELDS
        }
        self.state = state_signal
        self.state_ok = None
        if state_signal is not None:
            choices = message.get_signal_by_name(state_signal).choices or {}
            self.state_ok = next(raw for raw, name in choices.items() if str(name) == STATE_OK)
        self.counter: int | None = None
        self.last_accepted_s: float | None = None
        self.timed_out = False

    def take(self, data: bytes, t_s: float) -> None:
        if not passes_e2e(self.message, data):
            return
        counter = data[1] & 0x0F
        if counter == self.counter:
            return
        self.counter, self.last_accepted_s, self.timed_out = counter, t_s, False
        raw = self.message.decode(data, decode_choices=False, scaling=False)
        state_bad = self.state is not None and raw[self.state] != self.state_ok
        for name, signal in self.signals.items():
            if state_bad and name != self.state:
                signal.drop()
                continue
            code = raw[name]
            value = code * signal.scale + signal.offset
            if code != signal.sna and signal.lo <= value <= signal.hi:
                signal.good(value, t_s, self.good_needed)
            else:
                signal.bad(self.bad_needed)

    def poll(self, t_s: float) -> None:
        """After a release's frames: the timeout, which also forgets the counter, and each
        signal's own (no good value of it for as long)."""
        last = self.last_accepted_s
        if last is None or self.timed_out:
            return
        if t_s - last > self.timeout_s:
            self.timed_out, self.counter = True, None
        for signal in self.signals.values():
            stale = (
                signal.valid and signal.last_good_s is not None and t_s - signal.last_good_s > self.timeout_s
            )
            if self.timed_out or stale:
                signal.drop()


class RxModel:
    """The contract's rules for every message the ECU consumes, keyed by frame id."""

    def __init__(
        self,
        db: cantools.database.Database,
        names: Iterable[str],
        state_signals: Mapping[str, str],
        config: ValidityConfig,
    ) -> None:
        self.by_name = {
            name: MessageModel(db.get_message_by_name(name), config, state_signals.get(name))
            for name in names
        }
        self.by_id = {model.message.frame_id: model for model in self.by_name.values()}

    def take(self, msg: can.Message, t_s: float) -> None:
        """A frame as the dispatcher got it (anything else than a consumed data frame is ignored)."""
        if is_data_frame(msg):
            model = self.by_id.get(msg.arbitration_id)
            if model is not None:
                model.take(bytes(msg.data), t_s)

    def poll(self, t_s: float) -> None:
        for model in self.by_name.values():
            model.poll(t_s)


def sna_code(signal: Signal) -> int | None:
    """The raw code the signal's value table names SNA (signal not available), if any."""
    return next((int(raw) for raw, name in (signal.choices or {}).items() if str(name) == SNA), None)
