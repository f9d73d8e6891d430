"""The message layouts decode as cantools does, judge E2E as the contract says, and their column
form over a log equals their form for one frame."""

from __future__ import annotations

import dataclasses
import math

import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecu_runtime.can.columns import checksums_ok, counters, physical_column, raw_column, words
from ecu_runtime.can.contract import ContractError, load_contract
from ecu_runtime.can.e2e import CounterCheck, checksum_ok, counter_of, protect
from ecu_runtime.can.layout import MessageLayout, Reason, count_drop, physical_values
from ecu_runtime.can.validity import RxCounters

DB = load_contract()
LAYOUTS = {m.name: MessageLayout(m) for m in DB.messages}
CLASSIC = [m for m in DB.messages if m.length == 8]


def _payloads(data: st.DataObject, message: cantools.database.can.Message) -> bytes:
    """A random frame of `message`; of a multiplexed one, on one of its pages (cantools decodes no other)."""
    frame = data.draw(st.binary(min_size=message.length, max_size=message.length), label=message.name)
    for mux in (s for s in message.signals if s.is_multiplexer):
        pages = sorted({i for s in message.signals for i in s.multiplexer_ids or ()})
        page = data.draw(st.sampled_from(pages), label=mux.name)
        payload = int.from_bytes(frame, "little") & ~(((1 << mux.length) - 1) << mux.start)
        frame = (payload | page << mux.start).to_bytes(message.length, "little")
    return frame


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_raw_and_physical_equal_cantools_for_every_signal_of_every_message(data: st.DataObject) -> None:
    message = data.draw(st.sampled_from(DB.messages), label="message")
    frame = _payloads(data, message)
    layout = LAYOUTS[message.name]
    raw = message.decode(frame, decode_choices=False, scaling=False)
    scaled = message.decode(frame, decode_choices=False, scaling=True)
    payload = MessageLayout.payload(frame)
    assert isinstance(raw, dict) and isinstance(scaled, dict)
    for name, expected in raw.items():  # of a multiplexed message, the signals of the frame's page
        field = layout.signal(name)
        assert field.raw(payload) == expected
        if expected == field.sna:
            assert math.isnan(field.physical(payload))
        else:
            assert field.physical(payload) == scaled[name]
    page = raw.keys() - {"Checksum", "Counter"}
    assert physical_values(layout.select(sorted(page)), frame).keys() == page


def test_every_signal_has_its_dbc_range_and_sna_code() -> None:
    for message in DB.messages:
        for signal in message.signals:
            field = LAYOUTS[message.name].signal(signal.name)
            assert (field.minimum, field.maximum) == (signal.minimum, signal.maximum)
            sna = [raw for raw, name in (signal.choices or {}).items() if str(name) == "SNA"]
            assert field.sna == (sna[0] if sna else None)
    assert LAYOUTS["ENGINE_SPEED"].signal("EngineSpeed").sna == 0xFFFF


def _protected(name: str, counter: int, fill: int = 0x5A, frame_id: int | None = None) -> bytes:
    message = DB.get_message_by_name(name)
    data = bytearray([fill] * message.length)
    protect(message.frame_id if frame_id is None else frame_id, data, counter)
    return bytes(data)


@pytest.mark.parametrize("name", ["LAMBDA", "KNOCK_SAMPLES"])
def test_e2e_verdicts_on_hand_made_frames(name: str) -> None:
    layout = LAYOUTS[name]
    counter = CounterCheck()
    good = _protected(name, 3)
    assert layout.e2e_check(good, counter) is None
    assert layout.e2e_check(good, counter) is Reason.STALE_COUNTER  # the same counter again
    assert layout.e2e_check(good[:-1], counter) is Reason.MALFORMED
    assert layout.e2e_check(good + b"\x00", counter) is Reason.MALFORMED
    flipped = bytearray(_protected(name, 4))
    flipped[-1] ^= 0x01
    assert layout.e2e_check(bytes(flipped), counter) is Reason.CHECKSUM
    other_id = _protected(name, 4, frame_id=layout.frame_id + 1)  # intact, but another id's
    assert layout.e2e_check(other_id, counter) is Reason.CHECKSUM
    assert layout.e2e_check(_protected(name, 4), counter) is None and counter.lost == 0
    assert layout.e2e_check(_protected(name, 9), counter) is None and counter.lost == 4
    assert layout.e2e_check(_protected(name, 9, fill=0x00), counter) is Reason.STALE_COUNTER


def test_a_dropped_frame_leaves_the_alive_counter_alone() -> None:
    layout, counter = LAYOUTS["MAF"], CounterCheck()
    assert layout.e2e_check(_protected("MAF", 7), counter) is None
    corrupt = bytearray(_protected("MAF", 8))
    corrupt[0] ^= 0xFF
    assert layout.e2e_check(bytes(corrupt), counter) is Reason.CHECKSUM
    assert layout.e2e_check(_protected("MAF", 8)[:5], counter) is Reason.MALFORMED
    assert layout.e2e_check(_protected("MAF", 8), counter) is None and counter.lost == 0


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_columns_equal_the_layout_frame_by_frame(data: st.DataObject) -> None:
    message = data.draw(st.sampled_from(CLASSIC), label="message")
    frames = data.draw(st.lists(st.binary(min_size=8, max_size=8), min_size=1, max_size=40), label="frames")
    layout = LAYOUTS[message.name]
    payloads = np.frombuffer(b"".join(frames), dtype=np.uint8).reshape(len(frames), 8)
    word = words(payloads)
    ints = [MessageLayout.payload(f) for f in frames]
    for field in layout.signals.values():
        assert raw_column(field, word).tolist() == [field.raw(p) for p in ints]
        np.testing.assert_array_equal(physical_column(field, word), [field.physical(p) for p in ints])
    assert counters(payloads).tolist() == [counter_of(f) for f in frames]


def test_column_checksums_equal_the_per_frame_check() -> None:
    rng = np.random.default_rng(7)
    for name in ("MAF", "KNOCK_SAMPLES"):
        layout = LAYOUTS[name]
        payloads = rng.integers(0, 256, (2000, layout.length)).astype(np.uint8)
        for row in payloads[::2]:
            data = bytearray(row.tobytes())
            protect(layout.frame_id, data, int(row[1]) & 0x0F)
            row[:] = np.frombuffer(bytes(data), dtype=np.uint8)
        expected = [checksum_ok(layout.frame_id, row.tobytes()) for row in payloads]
        assert checksums_ok(layout, payloads).tolist() == expected
        assert sum(expected) >= 1000


def test_columns_need_8_byte_frames() -> None:
    with pytest.raises(ValueError, match="8-byte"):
        words(np.zeros((3, 64), dtype=np.uint8))


def _one_message_db(signal: str) -> cantools.database.can.Message:
    db = cantools.database.load_string(
        f"""VERSION ""
BO_ 256 M: 8 Vector__XXX
 SG_ Checksum : 0|8@1+ (1,0) [0|255] "" Vector__XXX
 SG_ Counter : 8|4@1+ (1,0) [0|15] "" Vector__XXX
 {signal}
""",
        database_format="dbc",
    )
    return db.get_message_by_name("M")


def test_a_motorola_signal_is_a_contract_error() -> None:
    with pytest.raises(ContractError, match=r"M\.Torque: .*integer Intel"):
        MessageLayout(_one_message_db('SG_ Torque : 23|16@0+ (1,0) [0|100] "" Vector__XXX'))


def test_an_unknown_signal_name_is_a_contract_error() -> None:
    with pytest.raises(ContractError, match="LAMBDA: no signal 'Lamda'"):
        LAYOUTS["LAMBDA"].select(["Lambda", "Lamda"])


def test_a_signed_field_decodes_alike_in_columns_frames_and_cantools() -> None:
    message = _one_message_db('SG_ Torque : 16|12@1- (0.5,-3) [-1000|1000] "" Vector__XXX')
    field = MessageLayout(message).signal("Torque")
    frames = [bytes([0, 0, k, k % 16]) + bytes(4) for k in range(256)]  # sign bit (27) set, and not
    frames += [bytes(2) + b"\xff\x0f" + bytes(4), np.random.default_rng(3).bytes(8)]
    word = words(np.frombuffer(b"".join(frames), dtype=np.uint8).reshape(len(frames), 8))
    expected = [message.decode(f, decode_choices=False, scaling=True)["Torque"] for f in frames]
    assert [field.physical(MessageLayout.payload(f)) for f in frames] == expected
    assert physical_column(field, word).tolist() == expected
    assert min(expected) < 0 < max(expected)


@pytest.mark.parametrize(
    ("reason", "name"),
    [(Reason.MALFORMED, "malformed"), (Reason.CHECKSUM, "checksum_errors"), (Reason.STALE_COUNTER, "stale")],
)
def test_each_drop_reason_is_counted_under_the_name_the_status_reports(reason: Reason, name: str) -> None:
    counts = RxCounters()
    count_drop(counts, reason)
    assert dataclasses.asdict(counts) == {**dataclasses.asdict(RxCounters()), name: 1}
