"""Per-signal validity of received messages, debounced (opendbc style), with the reason it is invalid.

A frame is dropped (and counted) if its length, checksum or counter is wrong. A dropped frame
carries nothing, so it changes no signal: a burst of corrupted frames from a faulty or hostile
node between good ones changes nothing, and if no good frame comes any more the timeout
(3 cycle times) invalidates, naming the drop reason. Each signal of an accepted frame is good or
bad (SNA, implausible): a signal turns valid only after a streak of good frames and invalid only
after a streak of bad ones, so one implausible value neither takes a sensor away nor one lucky
frame gives it back. A timeout, and a sensor that reports its own state as not OK, invalidate at
once: they are already certain. So does a signal's own timeout: no good value of it for the
timeout while its frames still come, carrying bad values too seldom for the debounce (a sender
that falls silent but for a stray bad frame must not keep the last good value alive).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final, NamedTuple

import can
from cantools.database.can import Message

from ecu_runtime.can.contract import ContractError, cycle_time_s
from ecu_runtime.can.e2e import CounterCheck, CounterState
from ecu_runtime.can.layout import MessageLayout, Reason, SignalLayout, count_drop


@dataclass(frozen=True)
class ValidityConfig:
    timeout_cycles: float = 3.0
    """Invalid once no frame was accepted for this many cycle times (GenMsgCycleTime)."""
    good_frames_to_valid: int = 3
    bad_frames_to_invalid: int = 3

    def __post_init__(self) -> None:
        if self.timeout_cycles <= 0 or self.good_frames_to_valid < 1 or self.bad_frames_to_invalid < 1:
            raise ValueError(f"invalid {self}: need timeout_cycles > 0 and frame counts >= 1")


@dataclass(slots=True)
class SignalState:
    value: float | None
    """Last good value (None before the first); held while the signal is still valid."""
    valid: bool
    reason: Reason
    """OK while valid; otherwise why not (the latest cause)."""
    last_good_s: float | None


@dataclass(slots=True)
class RxCounters:
    """Cumulative counts of one message, for status and run summaries."""

    frames: int = 0
    accepted: int = 0
    checksum_errors: int = 0
    stale: int = 0
    lost: int = 0
    malformed: int = 0
    out_of_range: int = 0
    sna: int = 0
    timeouts: int = 0


_RX_COUNTS: Final = tuple(f.name for f in dataclasses.fields(RxCounters))


class TrackState(NamedTuple):
    """Where one signal's debounce stood (`_Track`)."""

    value: float | None
    valid: bool
    reason: Reason
    last_good_s: float | None
    last_bad: Reason
    good_streak: int
    bad_streak: int


class _Track:
    """Debounce state of one signal; mutated in place on the hot path."""

    __slots__ = (
        "bad_streak",
        "field",
        "good_streak",
        "hi",
        "last_bad",
        "last_good_s",
        "lo",
        "reason",
        "valid",
        "value",
    )

    def __init__(self, field: SignalLayout, bounds: tuple[float, float]) -> None:
        self.field = field
        """Where the signal's raw code lies in the payload, its scale, offset and SNA code."""
        self.lo, self.hi = bounds
        self.value: float | None = None
        self.valid = False
        self.reason = Reason.NEVER_RECEIVED
        self.last_good_s: float | None = None
        self.last_bad = Reason.TIMEOUT
        """Why the last bad value was bad: the reason a signal that went stale reports."""
        self.good_streak = 0
        self.bad_streak = 0

    def state(self) -> TrackState:
        return TrackState(*_values(self, TrackState._fields))

    def restore(self, state: TrackState) -> None:
        _set_values(self, TrackState._fields, state)

    def good(self, value: float, t_s: float, needed: int) -> None:
        self.bad_streak = 0
        self.good_streak += 1
        self.value = value
        self.last_good_s = t_s
        if not self.valid and self.good_streak >= needed:
            self.valid = True
            self.reason = Reason.OK

    def bad(self, reason: Reason, needed: int) -> None:
        self.good_streak = 0
        self.bad_streak += 1
        self.last_bad = reason
        if self.valid:
            if self.bad_streak >= needed:
                self.valid = False
                self.reason = reason
        else:
            self.reason = reason

    def invalidate(self, reason: Reason) -> None:
        self.valid = False
        self.reason = reason
        self.good_streak = 0


class MonitorState(NamedTuple):
    """Where one message's monitor stood: its signals (in DBC order), alive counter and counts."""

    tracks: tuple[TrackState, ...]
    counter: CounterState
    counters: tuple[int, ...]
    last_accepted_s: float | None
    timed_out: bool
    drop_reason: Reason | None


class RxMessageMonitor:
    """Validity of every signal of one received message (Checksum and Counter excluded).

    `plausible` narrows the DBC min/max of named signals. If `state_signal` is given (LAMBDA's
    SensorState), every other signal is invalid while it decodes to something else than `state_ok`.
    `on_frame` and `poll` never raise on any input: a bad frame is a count, not a crash.
    """

    def __init__(
        self,
        message: Message,
        config: ValidityConfig,
        plausible: Mapping[str, tuple[float, float]] | None = None,
        state_signal: str | None = None,
        state_ok: str = "OK",
    ) -> None:
        self.message = message
        self.layout = MessageLayout(message)
        self.config = config
        self.frame_id: int = message.frame_id
        self.cycle_s = cycle_time_s(message)
        self.timeout_s = config.timeout_cycles * self.cycle_s
        plausible = dict(plausible or {})
        self._tracks: dict[str, _Track] = {}
        for field in self.layout.fields:
            if field.name in plausible:
                lo, hi = plausible.pop(field.name)
            elif math.isfinite(field.minimum) and math.isfinite(field.maximum):
                lo, hi = field.minimum, field.maximum
            else:
                raise ValueError(f"{message.name}.{field.name}: no plausible range (DBC min/max or given)")
            if field.is_signed:
                raise ContractError(f"{message.name}.{field.name}: RX takes unsigned Intel signals only")
            self._tracks[field.name] = _Track(field, (lo, hi))
        if plausible:
            raise ValueError(f"{message.name}: plausible ranges for unknown signals {sorted(plausible)}")
        self._state: _Track | None = None
        self._state_ok_raw = 0
        if state_signal is not None:
            if state_signal not in self._tracks:
                raise ValueError(f"{message.name}: no state signal {state_signal!r}")
            self._state = self._tracks[state_signal]
            choices: Mapping[int, object] = message.get_signal_by_name(state_signal).choices or {}
            ok = [raw for raw, name in choices.items() if str(name) == state_ok]
            if not ok:
                raise ValueError(f"{message.name}.{state_signal}: no value {state_ok!r} in its value table")
            self._state_ok_raw = int(ok[0])
        self._track_list = tuple(self._tracks.values())
        self._counter = CounterCheck()
        self._counters = RxCounters()
        self._last_accepted_s: float | None = None
        self._timed_out = False
        self._drop_reason: Reason | None = None
        self._good_needed = config.good_frames_to_valid
        self._bad_needed = config.bad_frames_to_invalid

    @property
    def counters(self) -> RxCounters:
        """A snapshot of the cumulative counts."""
        return dataclasses.replace(self._counters)

    def signal(self, name: str) -> SignalState:
        """A snapshot of one signal's state (KeyError for a name not in the message)."""
        t = self._tracks[name]
        return SignalState(t.value, t.valid, t.reason, t.last_good_s)

    def valid_value(self, name: str) -> float | None:
        """The signal's value if it is valid, else None: `signal` without the snapshot, for the
        25 ms step (KeyError for a name not in the message)."""
        track = self._tracks[name]
        return track.value if track.valid else None

    def state(self) -> MonitorState:
        """All that frames and polls change, for `restore` (a replay's checkpoint)."""
        return MonitorState(
            tuple([track.state() for track in self._track_list]),
            self._counter.state(),
            _values(self._counters, _RX_COUNTS),
            self._last_accepted_s,
            self._timed_out,
            self._drop_reason,
        )

    def restore(self, state: MonitorState) -> None:
        """Back to a `state` of this monitor, in place (the ones holding it keep it); the state
        stays as it was, to be restored again."""
        for track, track_state in zip(self._track_list, state.tracks, strict=True):
            track.restore(track_state)
        self._counter.restore(state.counter)
        _set_values(self._counters, _RX_COUNTS, state.counters)
        self._last_accepted_s = state.last_accepted_s
        self._timed_out = state.timed_out
        self._drop_reason = state.drop_reason

    def on_frame(self, data: bytes, t_s: float) -> bool:
        """Check and take one frame received at `t_s`; True if accepted (fresh and intact).

        Freshness is `poll`'s alone: frames that queued up while the caller was late arrived in
        time, so taking them does not time the message out.
        """
        counters = self._counters
        counters.frames += 1
        dropped = self.layout.e2e_check(data, self._counter)
        if dropped is not None:
            count_drop(counters, dropped)
            return self._drop(dropped)
        counters.lost += self._counter.lost
        counters.accepted += 1
        self._last_accepted_s = t_s
        self._timed_out = False
        self._drop_reason = None
        self._take(MessageLayout.payload(data), t_s)
        return True

    def poll(self, t_s: float) -> None:
        """Time out every signal once no frame was accepted for `timeout_s` (strictly longer),
        and a valid signal whose last good value is that old (its frames carried bad ones)."""
        last = self._last_accepted_s
        if last is None or self._timed_out:
            return
        timeout = self.timeout_s
        if t_s - last <= timeout:
            for track in self._track_list:
                good = track.last_good_s
                if track.valid and good is not None and t_s - good > timeout:
                    track.invalidate(track.last_bad)
            return
        self._timed_out = True
        self._counters.timeouts += 1
        self._counter.reset()
        reason = self._drop_reason or Reason.TIMEOUT
        for track in self._track_list:
            track.invalidate(reason)

    def _drop(self, reason: Reason) -> bool:
        """Remember why frames were dropped: the timeout reports it if no good frame follows, and a
        signal that is not valid anyway shows it at once. Valid signals are not touched."""
        self._drop_reason = reason
        for track in self._track_list:
            if not track.valid:
                track.reason = reason
        return False

    def _take(self, payload: int, t_s: float) -> None:
        """Each signal's raw code from the payload read as one little-endian integer, as its
        layout places it."""
        counters = self._counters
        good_needed, bad_needed = self._good_needed, self._bad_needed
        state = self._state
        state_bad = state is not None and state.field.raw(payload) != self._state_ok_raw
        for track in self._track_list:
            if state_bad and track is not state:
                track.invalidate(Reason.SENSOR_STATE)
                continue
            field = track.field
            raw = field.raw(payload)
            if raw == field.sna:
                counters.sna += 1
                track.bad(Reason.SNA, bad_needed)
                continue
            value = raw * field.scale + field.offset
            if track.lo <= value <= track.hi:
                track.good(value, t_s, good_needed)
            else:
                counters.out_of_range += 1
                track.bad(Reason.OUT_OF_RANGE, bad_needed)


@dataclass(slots=True)
class DispatchCounters:
    messages: int = 0
    unknown_id: int = 0
    extended_id: int = 0
    error_frames: int = 0
    remote_frames: int = 0


_DISPATCH_COUNTS: Final = tuple(f.name for f in dataclasses.fields(DispatchCounters))


class DispatcherState(NamedTuple):
    """Where a receive path stood: its counts and each monitor's state (in the monitors' order)."""

    counters: tuple[int, ...]
    monitors: tuple[MonitorState, ...]


class RxDispatcher:
    """Routes received frames to their message monitor by 11-bit id; everything else is counted."""

    def __init__(self, monitors: Mapping[int, RxMessageMonitor]) -> None:
        self.monitors = dict(monitors)
        self.counters = DispatchCounters()

    def state(self) -> DispatcherState:
        """All that frames and polls change, as immutable values, for `restore`."""
        return DispatcherState(
            _values(self.counters, _DISPATCH_COUNTS),
            tuple([monitor.state() for monitor in self.monitors.values()]),
        )

    def restore(self, state: DispatcherState) -> None:
        """Back to a `state` of this receive path, in place: whoever holds a monitor keeps it. A
        state can be restored any number of times."""
        _set_values(self.counters, _DISPATCH_COUNTS, state.counters)
        for monitor, monitor_state in zip(self.monitors.values(), state.monitors, strict=True):
            monitor.restore(monitor_state)

    def on_message(self, msg: can.Message, t_s: float) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            counters = self.counters
            counters.messages += 1
            if msg.is_error_frame:
                counters.error_frames += 1
            elif msg.is_remote_frame:
                counters.remote_frames += 1
            else:
                counters.extended_id += 1
        else:
            self.on_data(msg.arbitration_id, bytes(msg.data), t_s)

    def on_data(self, frame_id: int, data: bytes, t_s: float) -> None:
        """A standard-id data frame given as id and payload (a replay's, with no Message made)."""
        counters = self.counters
        counters.messages += 1
        monitor = self.monitors.get(frame_id)
        if monitor is None:
            counters.unknown_id += 1
        else:
            monitor.on_frame(data, t_s)

    def poll(self, t_s: float) -> None:
        for monitor in self.monitors.values():
            monitor.poll(t_s)


def _values(record: object, names: tuple[str, ...]) -> tuple[Any, ...]:
    """The attributes `names` of `record`, for `_set_values`: a state is taken and restored by one
    list of names, not by two that could drift apart."""
    return tuple([getattr(record, name) for name in names])


def _set_values(record: object, names: tuple[str, ...], values: tuple[Any, ...]) -> None:
    for name, value in zip(names, values, strict=True):
        setattr(record, name, value)
