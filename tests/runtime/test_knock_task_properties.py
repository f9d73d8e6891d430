"""The knock task for any frame that passes E2E: it never raises and answers within the contract.

A sender that gets the checksum and counter right can still put anything in the fields (a sample
count beyond a frame, an index beyond the window, a zero scale, any cycle counter): each such frame
must cost the window its validity, never the task.
"""

from __future__ import annotations

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from ecu_runtime.can.contract import load_contract
from ecu_runtime.can.e2e import protect
from ecu_runtime.runtime.knock_task import KnockTask
from tests.knock.synthetic import processing

DB = load_contract()
SYNC = DB.get_message_by_name("CRANK_SYNC")
SAMPLES = DB.get_message_by_name("KNOCK_SAMPLES")


def protected(frame_id: int, payload: bytes, counter: int) -> can.Message:
    data = bytearray(payload)
    protect(frame_id, data, counter)
    return can.Message(arbitration_id=frame_id, data=bytes(data), is_extended_id=False, is_fd=len(data) > 8)


@st.composite
def header(draw: st.DrawFn, cycle: int) -> bytes:
    """A CRANK_SYNC of `cycle` with a usable window (so that sample frames are taken)."""
    values = {"CycleCounter": cycle, "WindowStart": -10, "EngineSpeed": 1500, "SampleRate": 60_000.0}
    values["SampleCount"] = draw(st.integers(2, 2047))
    return SYNC.encode(values | {"Checksum": 0, "Counter": 0})


@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_any_e2e_correct_frames_never_raise_and_every_answer_is_in_the_dbc_range(data: st.DataObject) -> None:
    sent: list[tuple[int, bytes]] = []
    task = KnockTask(processing(), DB, lambda frame_id, payload, fd: sent.append((frame_id, payload)) or True)
    counters = {SYNC.frame_id: 0, SAMPLES.frame_id: 0}
    cycle = data.draw(st.integers(0, 4095))
    steps = data.draw(st.lists(st.sampled_from(("header", "random_header", "samples")), max_size=30))
    for k, step in enumerate(steps):
        if step == "header":
            frame_id, payload = SYNC.frame_id, data.draw(header(cycle))
            cycle = (cycle + 1) % 4096
        elif step == "random_header":
            frame_id, payload = SYNC.frame_id, data.draw(st.binary(min_size=8, max_size=8))
        else:  # any samples frame, most of them of the open cycle
            frame_id = SAMPLES.frame_id
            payload = bytearray(data.draw(st.binary(min_size=64, max_size=64)))
            if data.draw(st.booleans()):
                payload[1] = (payload[1] & 0x0F) | ((cycle - 1) % 4096 & 0x0F) << 4
                payload[2] = (cycle - 1) % 4096 >> 4
            payload = bytes(payload)
        counters[frame_id] += 1
        task.on_frame(protected(frame_id, payload, counters[frame_id]), 0.01 * k)
    knock = DB.get_message_by_name("ECU_KNOCK")
    assert task.counters.results == len(sent)
    for frame_id, payload in sent:
        assert frame_id == knock.frame_id
        decoded = knock.decode(payload, decode_choices=False)
        for signal in knock.signals:
            raw = knock.decode(payload, decode_choices=False, scaling=False)[signal.name]
            if signal.choices and raw in signal.choices:
                continue
            assert signal.minimum <= decoded[signal.name] <= signal.maximum, signal.name
