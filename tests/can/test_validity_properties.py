"""Properties of the RX path for any input: what a hostile or broken sender can and cannot do.

Frames are built here field by field from the DBC (raw codes at their start bits, then the E2E
checksum and counter), so each property holds for every value, length and id hypothesis finds.
"""

from __future__ import annotations

import math

import can
import cantools
import pytest
from cantools.database.can import Message, Signal
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from ecu_runtime.can.e2e import e2e_checksum, protect
from ecu_runtime.can.validity import RxDispatcher, RxMessageMonitor, ValidityConfig
from ecu_runtime.runtime.sensor_inputs import CONSUMED, STATE_SIGNALS

CONFIG = ValidityConfig()
PROPERTY = settings(max_examples=100, deadline=None)
NAMES = st.sampled_from(CONSUMED)


def monitor(db: cantools.database.Database, name: str) -> RxMessageMonitor:
    return RxMessageMonitor(db.get_message_by_name(name), CONFIG, state_signal=STATE_SIGNALS.get(name))


def payload_signals(message: Message) -> list[Signal]:
    return [s for s in message.signals if s.name not in ("Checksum", "Counter")]


def in_range_codes(signal: Signal) -> tuple[int, int]:
    return (
        math.ceil((signal.minimum - signal.offset) / signal.scale - 1e-9),
        math.floor((signal.maximum - signal.offset) / signal.scale + 1e-9),
    )


def sna(signal: Signal) -> int | None:
    return next((int(raw) for raw, name in (signal.choices or {}).items() if str(name) == "SNA"), None)


def good_code(signal: Signal) -> st.SearchStrategy[int]:
    """A raw code whose value lies in the DBC range and is not SNA (SensorState: OK)."""
    if signal.name == "SensorState":
        return st.just(0)
    lo, hi = in_range_codes(signal)
    return st.integers(lo, hi).filter(lambda raw: raw != sna(signal))


def has_bad_code(signal: Signal) -> bool:
    lo, hi = in_range_codes(signal)
    return sna(signal) is not None or lo > 0 or hi < (1 << signal.length) - 1


def bad_code(signal: Signal) -> st.SearchStrategy[int]:
    """SNA, or a code outside the DBC range that the field can hold."""
    lo, hi = in_range_codes(signal)
    top = (1 << signal.length) - 1
    options = [st.just(code) for code in (sna(signal),) if code is not None]
    if hi < top:
        options.append(st.integers(hi + 1, top))
    if lo > 0:
        options.append(st.integers(0, lo - 1))
    return st.one_of(options)


def frame(message: Message, codes: dict[str, int], counter: int) -> bytes:
    word = sum(raw << message.get_signal_by_name(name).start for name, raw in codes.items())
    data = bytearray(word.to_bytes(message.length, "little"))
    protect(message.frame_id, data, counter)
    return bytes(data)


def debounced(message: Message) -> list[Signal]:
    """The signals a bad value can make invalid through the debounce (not the state itself)."""
    return [s for s in payload_signals(message) if s.name != "SensorState" and has_bad_code(s)]


@st.composite
def good_frames(draw: st.DrawFn, message: Message) -> dict[str, int]:
    return {s.name: draw(good_code(s)) for s in payload_signals(message)}


def states(m: RxMessageMonitor) -> dict[str, tuple[float | None, bool, float | None]]:
    out = {}
    for s in payload_signals(m.message):
        state = m.signal(s.name)
        out[s.name] = (state.value, state.valid, state.last_good_s)
    return out


@PROPERTY
@given(
    frames=st.lists(
        st.tuples(
            st.integers(0, (1 << 29) - 1),
            st.booleans(),
            st.sampled_from(("data", "remote", "error")),
            st.binary(max_size=64),
            st.floats(allow_nan=True, allow_infinity=True),
        ),
        max_size=40,
    )
)
def test_any_id_any_length_any_bytes_never_raise_and_every_frame_is_counted(
    db: cantools.database.Database, frames: list[tuple[int, bool, str, bytes, float]]
) -> None:
    monitors = {m.frame_id: m for m in (monitor(db, name) for name in CONSUMED)}
    dispatcher = RxDispatcher(monitors)
    for k, (frame_id, extended, kind, data, t_s) in enumerate(frames):
        consumed = list(monitors)[k % len(monitors)]
        msg = can.Message(
            arbitration_id=frame_id if extended or k % 2 else consumed,
            is_extended_id=extended,
            is_remote_frame=kind == "remote",
            is_error_frame=kind == "error",
            is_fd=len(data) > 8,
            data=b"" if kind == "remote" else data,
            check=False,
        )
        dispatcher.on_message(msg, t_s)
        dispatcher.poll(t_s)
    assert dispatcher.counters.messages == len(frames)


@PROPERTY
@given(data=st.data(), name=NAMES)
def test_a_rejected_frame_changes_no_signal(
    db: cantools.database.Database, data: st.DataObject, name: str
) -> None:
    m, history = fed_good_frames(db, data, name, first_counter=0)
    message = m.message
    before = states(m)
    t = 0.01 * len(history)
    kind = data.draw(st.sampled_from(("length", "checksum", "counter")))
    if kind == "length":
        rejected = data.draw(st.binary(max_size=64).filter(lambda b: len(b) != message.length))
    elif kind == "checksum":
        raw = data.draw(st.binary(min_size=message.length, max_size=message.length))
        rejected = bytes([e2e_checksum(message.frame_id, raw) ^ data.draw(st.integers(1, 255))]) + raw[1:]
    else:  # any content with the counter of the last accepted frame: a stale sender
        rejected = frame(message, data.draw(good_frames(message)), len(history) - 1)
    assert not m.on_frame(rejected, t)
    assert states(m) == before


@PROPERTY
@given(data=st.data(), name=NAMES)
def test_good_frames_make_the_signal_valid_after_the_streak_with_the_last_value(
    db: cantools.database.Database, data: st.DataObject, name: str
) -> None:
    m, frames = fed_good_frames(db, data, name, first_counter=data.draw(st.integers(0, 15)))
    for s in payload_signals(m.message):
        value = m.valid_value(s.name)
        if len(frames) < CONFIG.good_frames_to_valid:
            assert value is None
        else:
            assert value == pytest.approx(frames[-1][s.name] * s.scale + s.offset, rel=1e-12)


def fed_good_frames(
    db: cantools.database.Database, data: st.DataObject, name: str, first_counter: int
) -> tuple[RxMessageMonitor, list[dict[str, int]]]:
    """A monitor of `name` that took one to six good frames (their codes), 0.01 s apart."""
    m = monitor(db, name)
    frames = data.draw(st.lists(good_frames(m.message), min_size=1, max_size=6))
    for k, codes in enumerate(frames):
        assert m.on_frame(frame(m.message, codes, first_counter + k), 0.01 * k)
    return m, frames


def made_valid(
    db: cantools.database.Database, data: st.DataObject, name: str
) -> tuple[RxMessageMonitor, Signal, dict[str, int]]:
    """A monitor of `name` after the good-frame streak (0.01 s apart from t = 0), one of its
    debounced signals, and the codes of the good frames."""
    m = monitor(db, name)
    target = data.draw(st.sampled_from(debounced(m.message)))
    codes = data.draw(good_frames(m.message))
    for k in range(CONFIG.good_frames_to_valid):
        m.on_frame(frame(m.message, codes, k), 0.01 * k)
    assert m.valid_value(target.name) is not None
    return m, target, codes


@PROPERTY
@given(data=st.data(), name=NAMES)
def test_fewer_bad_values_than_the_debounce_keep_a_signal_and_as_many_take_it_away(
    db: cantools.database.Database, data: st.DataObject, name: str
) -> None:
    """One implausible value does not take a sensor away; the debounce's count of them in a row does."""
    m, target, codes = made_valid(db, data, name)
    bad = data.draw(st.integers(1, CONFIG.bad_frames_to_invalid))
    for j in range(bad):
        k = CONFIG.good_frames_to_valid + j
        m.on_frame(frame(m.message, codes | {target.name: data.draw(bad_code(target))}, k), 0.01 * k)
    assert (m.valid_value(target.name) is None) == (bad == CONFIG.bad_frames_to_invalid)


@PROPERTY
@given(data=st.data(), name=NAMES)
def test_a_signal_without_a_good_value_for_the_timeout_is_invalid_whatever_bad_frames_come(
    db: cantools.database.Database, data: st.DataObject, name: str
) -> None:
    """Bad values too seldom for the debounce keep the message alive, not the signal's last value."""
    m, target, codes = made_valid(db, data, name)
    message = m.message
    last_good = 0.01 * (CONFIG.good_frames_to_valid - 1)
    gaps = data.draw(st.lists(st.floats(0.01, 0.99), min_size=1, max_size=CONFIG.bad_frames_to_invalid - 1))
    t = last_good
    for j, gap in enumerate(gaps):  # each within the message's timeout of the one before
        t += gap * m.timeout_s
        bad = codes | {target.name: data.draw(bad_code(target))}
        assert m.on_frame(frame(message, bad, CONFIG.good_frames_to_valid + j), t)
        m.poll(t)
    # The message is still alive (its last frame at t is within the timeout), the signal is not.
    poll_at = last_good + m.timeout_s + data.draw(st.floats(0.001, 1.0)) * (t - last_good)
    assume(poll_at - t <= m.timeout_s < poll_at - last_good)
    m.poll(poll_at)
    assert m.valid_value(target.name) is None
