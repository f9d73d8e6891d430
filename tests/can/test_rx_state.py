"""A receive path's state and its restore: a replay's checkpoint of the RX monitors.

The state is taken after random frame sequences (good, implausible, SNA and corrupted values,
repeated and jumping alive counters, short frames, unknown ids, polls through timeouts), the
receive path runs on, goes back, and must then behave exactly as one that never left it.
"""

from __future__ import annotations

import dataclasses

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecu_runtime.can.contract import load_contract
from ecu_runtime.can.e2e import COUNTER_MODULO, protect
from ecu_runtime.can.validity import RxDispatcher, RxMessageMonitor, ValidityConfig

DB = load_contract()
MESSAGES = [DB.get_message_by_name(n) for n in ("ENGINE_SPEED", "MAF", "LAMBDA", "LNT_REGEN_REQUEST")]
STATE_SIGNALS = {"LAMBDA": "SensorState"}
UNKNOWN_ID = 0x123
POLL = None
KINDS = ("fresh", "fresh", "fresh", "repeat", "jump", "checksum", "short", "poll")

Event = tuple[int, bytes | None, float]
"""(frame id, payload or POLL, time in s)."""


def dispatcher() -> RxDispatcher:
    return RxDispatcher(
        {
            m.frame_id: RxMessageMonitor(m, ValidityConfig(), state_signal=STATE_SIGNALS.get(m.name))
            for m in MESSAGES
        }
    )


@st.composite
def raw_codes(draw: st.DrawFn, message: cantools.database.can.Message) -> int:
    """The payload word of a frame: each signal's raw code in its DBC range (SensorState OK) or,
    half the time, anything its field holds (SNA, implausible, a sensor state not OK)."""
    word = 0
    for signal in message.signals:
        if signal.name in ("Checksum", "Counter"):
            continue
        top = (1 << signal.length) - 1
        lo = max(0, round((signal.minimum - signal.offset) / signal.scale))
        hi = min(top, round((signal.maximum - signal.offset) / signal.scale))
        plausible = st.just(0) if signal.name == "SensorState" else st.integers(lo, hi)
        word |= draw(st.one_of(plausible, st.integers(0, top))) << signal.start
    return word


@st.composite
def events(draw: st.DrawFn, start_s: float, counters: dict[int, int]) -> list[Event]:
    """Frames of every message and polls, `counters` the senders' alive counters (updated)."""
    out: list[Event] = []
    t_s = start_s
    for _ in range(draw(st.integers(0, 40))):
        t_s += draw(st.sampled_from((0.0, 0.002, 0.01, 0.012, 0.05, 0.2)))
        kind = draw(
            st.sampled_from(("fresh", "fresh", "fresh", "repeat", "jump", "checksum", "short", "poll"))
        )
        if kind == "poll":
            out.append((0, POLL, t_s))
            continue
        message = draw(st.sampled_from(MESSAGES))
        frame_id = message.frame_id
        step = {"repeat": 0, "jump": draw(st.integers(2, COUNTER_MODULO - 1))}.get(kind, 1)
        counters[frame_id] = (counters.get(frame_id, 0) + step) % COUNTER_MODULO
        data = bytearray(draw(raw_codes(message)).to_bytes(message.length, "little"))
        protect(frame_id, data, counters[frame_id])
        if kind == "checksum":
            data[0] ^= 1 << draw(st.integers(0, 7))
        if kind == "short":
            data = data[: draw(st.integers(0, message.length - 1))]
        out.append((UNKNOWN_ID if draw(st.integers(0, 19)) == 0 else frame_id, bytes(data), t_s))
    return out


def run(rx: RxDispatcher, sequence: list[Event]) -> list[object]:
    """Feed `sequence`; after each event, what the step and the status read of the receive path."""
    seen: list[object] = []
    for frame_id, data, t_s in sequence:
        if data is POLL:
            rx.poll(t_s)
        else:
            rx.on_data(frame_id, data, t_s)
        seen.append(observed(rx))
    return seen


def observed(rx: RxDispatcher) -> object:
    return dataclasses.astuple(rx.counters), [
        [m.counters, *((m.signal(f.name), m.valid_value(f.name)) for f in m.layout.fields)]
        for m in rx.monitors.values()
    ]


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_a_receive_path_back_at_its_state_runs_on_as_one_that_never_left_it(data: st.DataObject) -> None:
    counters: dict[int, int] = {}
    before = data.draw(events(0.0, counters), label="before")
    end_s = before[-1][2] if before else 0.0
    detour = data.draw(events(end_s, dict(counters)), label="detour")
    after = data.draw(events(end_s, counters), label="after")
    straight, rewound = dispatcher(), dispatcher()
    run(straight, before)
    run(rewound, before)
    saved = rewound.state()
    for _ in range(2):  # a state restores any number of times
        run(rewound, detour)
        rewound.restore(saved)
        assert rewound.state() == straight.state() == saved
    assert run(rewound, after) == run(straight, after)


def test_a_state_is_immutable_values_only() -> None:
    """Hashable all through: no list, dict or monitor of the receive path in it to alias."""
    rx = dispatcher()
    speed = MESSAGES[0]
    for k in range(1, 5):
        data = bytearray(8)
        protect(speed.frame_id, data, k)
        rx.on_data(speed.frame_id, bytes(data), 0.01 * k)
    rx.on_data(UNKNOWN_ID, bytes(8), 0.05)
    state = rx.state()
    assert hash(state) == hash(rx.state())
    assert state.counters == (5, 1, 0, 0, 0) and len(state.monitors) == len(MESSAGES)


def test_a_state_of_another_receive_path_is_refused() -> None:
    fewer = RxDispatcher({MESSAGES[0].frame_id: RxMessageMonitor(MESSAGES[0], ValidityConfig())})
    with pytest.raises(ValueError):
        fewer.restore(dispatcher().state())
