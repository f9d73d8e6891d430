"""TX encoding: E2E filled in, rolling counter, saturation, range report, SNA; the raw RX decoder."""

from __future__ import annotations

import math
import random

import cantools
import pytest

from ecu_runtime.can.codec import TxMessage, decode, is_sna
from ecu_runtime.can.contract import ContractError
from ecu_runtime.can.e2e import checksum_ok, counter_of

INJ = {"Mode": "OPEN_LOOP", "InjectorPulse": 3.2, "FuelMass": 12.5, "PhiCommand": 1.5}


@pytest.fixture
def injector(db: cantools.database.Database) -> TxMessage:
    return TxMessage(db.get_message_by_name("INJECTOR_CMD"))


def test_encode_fills_checksum_and_rolling_counter(injector: TxMessage) -> None:
    counters = []
    for _ in range(18):
        data = injector.encode(INJ)
        assert checksum_ok(0x100, data)
        counters.append(counter_of(data))
    assert counters == [*range(16), 0, 1]


def test_encode_values_round_trip(injector: TxMessage) -> None:
    decoded = decode(injector.message, injector.encode(INJ))
    assert str(decoded["Mode"]) == "OPEN_LOOP"
    assert decoded["PhiCommand"] == pytest.approx(1.5)
    assert decoded["FuelMass"] == pytest.approx(12.5)


def test_numeric_choice_values_are_accepted(injector: TxMessage) -> None:
    assert str(decode(injector.message, injector.encode({**INJ, "Mode": 3}))["Mode"]) == "LIMP"


def test_out_of_range_is_saturated_to_the_dbc_range(injector: TxMessage) -> None:
    decoded = decode(injector.message, injector.encode({**INJ, "PhiCommand": 7.0, "FuelMass": -4.0}))
    assert decoded["PhiCommand"] == pytest.approx(2.0)
    assert decoded["FuelMass"] == 0


def test_nan_encodes_as_sna_where_there_is_one(db: cantools.database.Database) -> None:
    speed = TxMessage(db.get_message_by_name("ENGINE_SPEED"))
    assert is_sna(decode(speed.message, speed.encode({"EngineSpeed": math.nan}))["EngineSpeed"])


def test_nan_without_sna_raises(injector: TxMessage) -> None:
    with pytest.raises(ValueError, match="PhiCommand"):
        injector.encode({**INJ, "PhiCommand": math.nan})


def test_missing_signal_raises(injector: TxMessage) -> None:
    with pytest.raises(KeyError):
        injector.encode({"Mode": "INIT"})


def test_check_ranges_reports_each_problem(injector: TxMessage) -> None:
    problems = injector.check_ranges({"Mode": "FAST", "InjectorPulse": 51.0, "PhiCommand": 1.0, "Bogus": 1})
    assert problems == [
        "Bogus: unknown signal",
        "Mode: 'FAST' is not in the value table",
        "InjectorPulse: 51.0 outside [0.0, 50.0]",
        "FuelMass: missing",
    ]


def test_check_ranges_accepts_valid_values(injector: TxMessage) -> None:
    assert injector.check_ranges(INJ) == []


def test_frame_is_classic_11_bit(injector: TxMessage) -> None:
    msg = injector.frame(INJ)
    assert (msg.arbitration_id, msg.is_extended_id, msg.is_fd, msg.dlc) == (0x100, False, False, 8)
    assert checksum_ok(0x100, msg.data)


def test_send_hands_the_encoded_frame_to_the_transmit(injector: TxMessage) -> None:
    sent: list[tuple[int, bytes, bool]] = []
    assert injector.send(lambda *frame: sent.append(frame) is None, INJ)
    ((frame_id, data, is_fd),) = sent
    assert (frame_id, is_fd) == (0x100, False) and checksum_ok(0x100, data) and counter_of(data) == 0
    assert data == TxMessage(injector.message).encode(INJ)  # what a fresh encoder's first frame is


def test_message_without_e2e_is_a_contract_error() -> None:
    bare = cantools.database.can.Message(
        frame_id=0x10, name="BARE", length=8, signals=[cantools.database.can.Signal("X", 0, 8)]
    )
    with pytest.raises(ContractError, match="no Checksum"):
        TxMessage(bare)


def test_encode_equals_cantools_encode_on_every_message_it_can_send(db: cantools.database.Database) -> None:
    rng = random.Random(11)
    senders = [
        m for m in db.messages if not m.is_multiplexed() and {"Checksum", "Counter"} <= set(m.signal_tree)
    ]
    assert {m.name for m in senders} >= {"INJECTOR_CMD", "ECU_STATUS", "ECU_KNOCK"}
    for message in senders:
        tx = TxMessage(message)
        for k in range(100):
            values: dict[str, float | str] = {}
            for sig in message.signals:
                if sig.name in ("Checksum", "Counter"):
                    continue
                if sig.choices and rng.random() < 0.5:
                    values[sig.name] = str(rng.choice(list(sig.choices.values())))
                else:
                    values[sig.name] = rng.uniform(sig.minimum, sig.maximum)
            data = tx.encode(values)
            expected = message.encode(
                {**values, "Checksum": data[0], "Counter": k % 16}, scaling=True, padding=False, strict=False
            )
            assert data == expected, message.name
            assert checksum_ok(message.frame_id, data), message.name


def _one_message(signal_line: str) -> cantools.database.can.Message:
    return cantools.database.load_string(
        f"""VERSION ""
BO_ 256 M: 8 Vector__XXX
 SG_ Checksum : 0|8@1+ (1,0) [0|255] "" Vector__XXX
 SG_ Counter : 8|4@1+ (1,0) [0|15] "" Vector__XXX
 {signal_line}
""",
        database_format="dbc",
    ).get_message_by_name("M")


def test_a_signed_field_encodes_in_twos_complement_as_cantools_does() -> None:
    message = _one_message('SG_ Torque : 16|12@1- (0.5,0) [-1000|1000] "Nm" Vector__XXX')
    tx = TxMessage(message)
    for k, torque in enumerate((-1000.0, -0.5, 0.0, 12.5, 999.5)):
        data = tx.encode({"Torque": torque})
        expected = message.encode({"Torque": torque, "Checksum": data[0], "Counter": k}, strict=False)
        assert data == expected


def test_a_range_beyond_the_fields_bits_is_a_contract_error() -> None:
    with pytest.raises(ContractError, match="beyond its 8 bits"):
        TxMessage(_one_message('SG_ Level : 16|8@1+ (1,0) [0|300] "" Vector__XXX'))
