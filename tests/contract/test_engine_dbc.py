"""The DBC as the contract: two independent parsers agree, and it has what the runtime relies on."""

from __future__ import annotations

import math
import random
import re

import canmatrix
import cantools
import pytest
from cantools.database.can import Message, Signal

from ecu_runtime.can.codec import TxMessage, decode, is_sna
from ecu_runtime.can.contract import DEFAULT_DBC, ContractError, load_contract
from ecu_runtime.can.e2e import checksum_ok, counter_of
from ecu_runtime.can.layout import sna_raw

CONTRACT_IDS = {
    "ENGINE_SPEED": 0x0C0,
    "MAF": 0x0C1,
    "LAMBDA": 0x0C2,
    "LNT_REGEN_REQUEST": 0x0C3,
    "INJECTOR_CMD": 0x100,
    "CRANK_SYNC": 0x110,
    "KNOCK_SAMPLES": 0x111,
    "ECU_STATUS": 0x200,
    "ECU_KNOCK": 0x201,
    "HIL_TRUTH": 0x7F0,
}
CAN_FD = {"KNOCK_SAMPLES"}
EVENT_DRIVEN = {"CRANK_SYNC", "KNOCK_SAMPLES", "ECU_KNOCK"}  # once per combustion cycle
MULTIPLEXED = {"HIL_TRUTH"}  # TruthPage 0: AFR truth, 1: combustion truth
MODE_NAMES = ["INIT", "OPEN_LOOP", "REGEN", "LIMP"]
SENSOR_STATE_NAMES = ["OK", "WARMUP", "FAULT", "SNA"]
SNA_CODES = {
    ("ENGINE_SPEED", "EngineSpeed"): 0xFFFF,
    ("MAF", "AirMassFlow"): 0xFFFF,
    ("LAMBDA", "SensorState"): 3,
    ("LAMBDA", "Lambda"): 0xFFFF,
    ("LNT_REGEN_REQUEST", "TargetLambda"): 0xFFFF,
    ("ECU_STATUS", "AlphaHat"): 0x3FFF,
    ("ECU_STATUS", "LambdaEstimate"): 0xFFF,
    ("CRANK_SYNC", "EngineSpeed"): 0x1FFF,
    ("ECU_KNOCK", "Mfb75Angle"): 0xFFF,
    ("ECU_KNOCK", "KnockIntegral"): 0xFFF,
    ("ECU_KNOCK", "BlendEstimate"): 0xFF,
    ("ECU_KNOCK", "BlendClass"): 3,
    ("HIL_TRUTH", "TrueMfb75"): 0xFFF,
}


def names_of(choices: dict | None) -> dict[int, str]:
    return {int(raw): str(name) for raw, name in (choices or {}).items()}


def test_message_ids_are_the_contract_table(db: cantools.database.Database) -> None:
    assert {m.name: m.frame_id for m in db.messages} == CONTRACT_IDS


def test_all_ids_are_11_bit_and_only_knock_samples_is_can_fd(db: cantools.database.Database) -> None:
    for m in db.messages:
        assert not m.is_extended_frame and m.frame_id <= 0x7FF, m.name
        assert m.is_fd == (m.name in CAN_FD), m.name
        assert m.length == (64 if m.is_fd else 8), m.name


def test_parsers_agree_on_can_fd(db: cantools.database.Database, cm: canmatrix.CanMatrix) -> None:
    assert {f.name for f in cm.frames if f.is_fd} == CAN_FD == {m.name for m in db.messages if m.is_fd}


def test_knock_samples_are_28_consecutive_int16_after_an_8_byte_header(
    db: cantools.database.Database,
) -> None:
    message = db.get_message_by_name("KNOCK_SAMPLES")
    samples = [s for s in message.signals if re.fullmatch(r"Sample\d\d", s.name)]
    assert [s.name for s in samples] == [f"Sample{i:02d}" for i in range(28)]
    assert [(s.start, s.length, s.is_signed, s.scale) for s in samples] == [
        (64 + 16 * i, 16, True, 1) for i in range(28)
    ]


def test_canmatrix_reads_it_without_errors(cm: canmatrix.CanMatrix) -> None:
    assert not cm.load_errors


def test_parsers_agree_on_messages(db: cantools.database.Database, cm: canmatrix.CanMatrix) -> None:
    ours = {(m.name, m.frame_id, m.length, tuple(m.senders)) for m in db.messages}
    theirs = {
        (f.name, f.arbitration_id.id, f.size, tuple(f.transmitters))
        for f in cm.frames
        if not f.arbitration_id.extended
    }
    assert ours == theirs
    assert len(cm.frames) == len(db.messages)


@pytest.mark.parametrize("name", CONTRACT_IDS)
def test_parsers_agree_on_signals(db: cantools.database.Database, cm: canmatrix.CanMatrix, name: str) -> None:
    message = db.get_message_by_name(name)
    frame = cm.frame_by_name(name)
    assert sorted(s.name for s in message.signals) == sorted(s.name for s in frame.signals)
    for ours in message.signals:
        theirs = frame.signal_by_name(ours.name)
        assert ours.start == theirs.start_bit, ours.name
        assert ours.length == theirs.size, ours.name
        assert ours.byte_order == "little_endian" and theirs.is_little_endian, ours.name
        assert ours.is_signed == theirs.is_signed, ours.name
        assert math.isclose(ours.scale, float(theirs.factor)), ours.name
        assert math.isclose(ours.offset, float(theirs.offset)), ours.name
        assert math.isclose(ours.minimum, float(theirs.min)), ours.name
        assert math.isclose(ours.maximum, float(theirs.max)), ours.name
        assert names_of(ours.choices) == {int(k): str(v) for k, v in theirs.values.items()}, ours.name
        assert sorted(ours.receivers) == sorted(theirs.receivers), ours.name
        assert ours.is_multiplexer == bool(theirs.is_multiplexer), ours.name
        assert ours.multiplexer_ids == ([theirs.mux_val] if theirs.mux_val is not None else None), ours.name


def test_parsers_agree_on_cycle_times(db: cantools.database.Database, cm: canmatrix.CanMatrix) -> None:
    for m in db.messages:
        frame = cm.frame_by_name(m.name)
        if m.name in EVENT_DRIVEN:
            assert m.send_type == "Event" and not m.cycle_time, m.name
            assert frame.attributes["GenMsgSendType"] in ("1", 1, "Event"), m.name
        else:
            assert m.send_type == "Cyclic" and m.cycle_time, f"{m.name}: no GenMsgCycleTime"
            assert int(frame.attributes["GenMsgCycleTime"]) == m.cycle_time


def test_only_hil_truth_is_multiplexed_by_truth_page(db: cantools.database.Database) -> None:
    assert {m.name for m in db.messages if m.is_multiplexed()} == MULTIPLEXED
    truth = db.get_message_by_name("HIL_TRUTH")
    pages = {s.name: s.multiplexer_ids for s in truth.signals if s.multiplexer_ids}
    assert {name for name, ids in pages.items() if ids == [0]} == {
        "TrueAlpha",
        "TrueLambda",
        "TrueEthanol",
        "TrueRegenActive",
        "TrueSensorAged",
    }
    assert {name for name, ids in pages.items() if ids == [1]} == {
        "TrueCycleCounter",
        "TrueMfb75",
        "TrueBlend",
        "TrueImep",
    }


@pytest.mark.parametrize("name", ["INJECTOR_CMD", "ECU_STATUS"])
def test_mode_value_table(db: cantools.database.Database, name: str) -> None:
    mode = db.get_message_by_name(name).get_signal_by_name("Mode")
    assert names_of(mode.choices) == dict(enumerate(MODE_NAMES))


def test_sensor_state_value_table(db: cantools.database.Database) -> None:
    state = db.get_message_by_name("LAMBDA").get_signal_by_name("SensorState")
    assert names_of(state.choices) == dict(enumerate(SENSOR_STATE_NAMES))


@pytest.mark.parametrize("name", CONTRACT_IDS)
def test_e2e_layout(db: cantools.database.Database, name: str) -> None:
    message = db.get_message_by_name(name)
    checksum = message.get_signal_by_name("Checksum")
    counter = message.get_signal_by_name("Counter")
    assert (checksum.start, checksum.length, checksum.is_signed) == (0, 8, False)
    assert (counter.start, counter.length, counter.is_signed) == (8, 4, False)


def raw_limits(sig: Signal) -> tuple[int, int]:
    return (
        (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1)
        if sig.is_signed
        else (0, (1 << sig.length) - 1)
    )


@pytest.mark.parametrize("name", CONTRACT_IDS)
def test_ranges_fit_the_fields_and_sna_is_outside_them(db: cantools.database.Database, name: str) -> None:
    """Otherwise a plausible value could not be sent, or would read as "not available"."""
    for sig in db.get_message_by_name(name).signals:
        lo, hi = raw_limits(sig)
        assert lo * sig.scale + sig.offset <= sig.minimum <= sig.maximum <= hi * sig.scale + sig.offset
        sna = sna_raw(sig)
        if sna is not None and names_of(sig.choices) == {sna: "SNA"}:
            assert not sig.minimum <= sna * sig.scale + sig.offset <= sig.maximum, sig.name


def sample_values(sig: Signal, rng: random.Random) -> list[float | str]:
    if sig.choices:
        return [str(c) for c in sig.choices.values()]
    return [sig.minimum, sig.maximum, (sig.minimum + sig.maximum) / 2, rng.uniform(sig.minimum, sig.maximum)]


@pytest.mark.parametrize("name", sorted(set(CONTRACT_IDS) - MULTIPLEXED))
def test_round_trip_within_half_a_step(
    db: cantools.database.Database, cm: canmatrix.CanMatrix, name: str
) -> None:
    message: Message = db.get_message_by_name(name)
    tx = TxMessage(message)
    rng = random.Random(name)
    payload = [s for s in message.signals if s.name not in ("Checksum", "Counter")]
    samples = {s.name: sample_values(s, rng) for s in payload}
    for k in range(max(len(v) for v in samples.values())):
        values = {n: v[k % len(v)] for n, v in samples.items()}
        data = tx.encode(values)
        assert checksum_ok(message.frame_id, data) and counter_of(data) == k % 16
        assert_decodes_to(message, cm, data, values, payload)


@pytest.mark.parametrize("page", [0, 1])
def test_hil_truth_pages_round_trip(
    db: cantools.database.Database, cm: canmatrix.CanMatrix, page: int
) -> None:
    message: Message = db.get_message_by_name("HIL_TRUTH")
    rng = random.Random(page)
    payload = [s for s in message.signals if s.multiplexer_ids == [page]]
    samples = {s.name: sample_values(s, rng) for s in payload}
    for k in range(max(len(v) for v in samples.values())):
        values = {n: v[k % len(v)] for n, v in samples.items()}
        data = message.encode({"Checksum": 0, "Counter": 0, "TruthPage": page, **values})
        assert decode(message, data)["TruthPage"] == page
        assert_decodes_to(message, cm, data, values, payload)


def assert_decodes_to(
    message: Message, cm: canmatrix.CanMatrix, data: bytes, values: dict, payload: list[Signal]
) -> None:
    """cantools and canmatrix both read back what was sent, within half a step."""
    decoded = decode(message, data)
    independent = cm.frame_by_name(message.name).decode(data)
    for sig in payload:
        sent, got = values[sig.name], decoded[sig.name]
        if isinstance(sent, str):
            assert str(got) == sent and independent[sig.name].named_value == sent, sig.name
        else:
            assert abs(got - sent) <= sig.scale / 2 + 1e-12, sig.name
            assert math.isclose(float(independent[sig.name].phys_value), got, abs_tol=1e-9), sig.name


def test_sna_codes_are_the_contract_table(db: cantools.database.Database) -> None:
    found = {(m.name, s.name): sna_raw(s) for m in db.messages for s in m.signals if sna_raw(s) is not None}
    assert found == SNA_CODES


@pytest.mark.parametrize(("name", "signal"), SNA_CODES)
def test_sna_round_trips(db: cantools.database.Database, name: str, signal: str) -> None:
    message = db.get_message_by_name(name)
    page = message.get_signal_by_name(signal).multiplexer_ids
    values: dict[str, float | str] = {
        s.name: s.minimum
        for s in message.signals
        if s.name not in ("Checksum", "Counter") and s.multiplexer_ids in (None, page)
    }
    values[signal] = "SNA"
    if page is None:
        data = TxMessage(message).encode(values)
    else:  # the ECU never sends a multiplexed message: cantools encodes the page directly
        data = message.encode({"Checksum": 0, "Counter": 0, **values, "TruthPage": page[0]})
    assert is_sna(decode(message, data)[signal])
    assert message.decode(data, decode_choices=False, scaling=False)[signal] == SNA_CODES[name, signal]


def test_missing_contract_is_a_contract_error(tmp_path) -> None:
    with pytest.raises(ContractError, match="not found"):
        load_contract(tmp_path / "nope.dbc")


def test_broken_contract_is_a_contract_error(tmp_path) -> None:
    broken = tmp_path / "broken.dbc"
    broken.write_text(DEFAULT_DBC.read_text().replace("BO_ 193 MAF: 8 ENGINE", "BO_ 193 MAF: x ENGINE"))
    with pytest.raises(ContractError, match="does not parse"):
        load_contract(broken)


def test_overlapping_signals_are_a_contract_error(tmp_path) -> None:
    overlapping = tmp_path / "overlapping.dbc"
    overlapping.write_text(DEFAULT_DBC.read_text().replace("EngineSpeed : 16|16@1+", "EngineSpeed : 8|16@1+"))
    with pytest.raises(ContractError, match="overlapping"):
        load_contract(overlapping)
