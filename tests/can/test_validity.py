"""RX validity: drop and count bad frames, debounce per signal, time out, honour SNA and SensorState."""

from __future__ import annotations

import random
from collections.abc import Mapping

import cantools
import pytest

from ecu_runtime.can.codec import TxMessage
from ecu_runtime.can.contract import ContractError
from ecu_runtime.can.e2e import protect
from ecu_runtime.can.layout import Reason, sna_raw
from ecu_runtime.can.validity import RxMessageMonitor, ValidityConfig

CYCLE_S = 0.010
LAMBDA_OK = {"SensorState": "OK", "Lambda": 1.0}


class Sender:
    """A sender of one message and the monitor receiving it."""

    def __init__(self, db: cantools.database.Database, name: str, **monitor_kwargs: object) -> None:
        message = db.get_message_by_name(name)
        self.tx = TxMessage(message)
        self.monitor = RxMessageMonitor(message, ValidityConfig(), **monitor_kwargs)
        self.last = b""

    def send(self, values: Mapping[str, float | str], t_s: float) -> bool:
        self.last = self.tx.encode(values)
        return self.monitor.on_frame(self.last, t_s)

    def send_raw(self, data: bytes, t_s: float) -> bool:
        return self.monitor.on_frame(data, t_s)


@pytest.fixture
def speed(db: cantools.database.Database) -> Sender:
    return Sender(db, "ENGINE_SPEED")


@pytest.fixture
def lam(db: cantools.database.Database) -> Sender:
    return Sender(db, "LAMBDA", state_signal="SensorState")


def make_valid(sender: Sender, values: Mapping[str, float | str], t0_s: float = 0.0) -> float:
    """Three good frames one cycle apart; returns the time of the last."""
    for k in range(3):
        sender.send(values, t0_s + k * CYCLE_S)
    return t0_s + 2 * CYCLE_S


def test_never_received_is_invalid(speed: Sender) -> None:
    state = speed.monitor.signal("EngineSpeed")
    assert (state.valid, state.reason, state.value, state.last_good_s) == (
        False,
        Reason.NEVER_RECEIVED,
        None,
        None,
    )


def test_valid_after_three_good_frames_not_before(speed: Sender) -> None:
    speed.send({"EngineSpeed": 1000}, 0.00)
    speed.send({"EngineSpeed": 1010}, 0.01)
    assert not speed.monitor.signal("EngineSpeed").valid
    speed.send({"EngineSpeed": 1020}, 0.02)
    state = speed.monitor.signal("EngineSpeed")
    assert (state.valid, state.reason, state.value, state.last_good_s) == (True, Reason.OK, 1020.0, 0.02)


def test_bad_checksum_is_dropped_and_counted(speed: Sender) -> None:
    t = make_valid(speed, {"EngineSpeed": 1000})
    corrupt = bytearray(speed.tx.encode({"EngineSpeed": 2000}))
    corrupt[3] ^= 0x01
    assert not speed.send_raw(bytes(corrupt), t + CYCLE_S)
    state = speed.monitor.signal("EngineSpeed")
    assert state.valid and state.value == 1000.0
    assert speed.monitor.counters.checksum_errors == 1


def test_burst_of_bad_checksums_between_good_frames_changes_nothing(speed: Sender) -> None:
    t = make_valid(speed, {"EngineSpeed": 1000})
    for k in range(20):
        data = bytearray(speed.tx.encode({"EngineSpeed": 4000}))
        data[0] ^= 0xFF
        speed.send_raw(bytes(data), t + 0.0001 * k)
    assert speed.send({"EngineSpeed": 1000}, t + CYCLE_S)
    speed.monitor.poll(t + CYCLE_S)
    state = speed.monitor.signal("EngineSpeed")
    assert (state.valid, state.value) == (True, 1000.0)
    assert speed.monitor.counters.checksum_errors == 20


def test_only_bad_checksums_time_out_with_checksum_as_reason(speed: Sender) -> None:
    t = make_valid(speed, {"EngineSpeed": 1000})
    for k in range(1, 4):
        data = bytearray(speed.tx.encode({"EngineSpeed": 1000}))
        data[0] ^= 0xFF
        speed.send_raw(bytes(data), t + k * CYCLE_S)
    assert speed.monitor.signal("EngineSpeed").valid
    speed.monitor.poll(t + 3 * CYCLE_S + 0.0001)
    state = speed.monitor.signal("EngineSpeed")
    assert (state.valid, state.reason) == (False, Reason.CHECKSUM)


def test_good_frame_breaks_the_bad_streak(speed: Sender) -> None:
    t = make_valid(speed, {"EngineSpeed": 1000})
    for k in range(1, 7):
        data = speed.tx.encode({"EngineSpeed": 1000})
        speed.send_raw(data if k % 3 == 0 else b"\x00" + data[1:], t + k * CYCLE_S)
    assert speed.monitor.signal("EngineSpeed").valid


def test_repeated_counter_is_stale_dropped_and_not_fresh(speed: Sender) -> None:
    t = make_valid(speed, {"EngineSpeed": 1000})
    assert not speed.send_raw(speed.last, t + 0.005)
    assert not speed.send_raw(speed.last, t + 0.015)
    assert speed.monitor.counters.stale == 2
    assert speed.monitor.signal("EngineSpeed").valid
    speed.monitor.poll(t + 0.0301)
    assert speed.monitor.signal("EngineSpeed").reason is Reason.STALE_COUNTER  # why no frame was fresh


def test_frozen_counter_times_out_with_stale_counter_as_reason(speed: Sender) -> None:
    t = make_valid(speed, {"EngineSpeed": 1000})
    for k in range(1, 4):
        speed.send_raw(speed.last, t + k * CYCLE_S)
    speed.monitor.poll(t + 3 * CYCLE_S + 0.0001)
    state = speed.monitor.signal("EngineSpeed")
    assert (state.valid, state.reason) == (False, Reason.STALE_COUNTER)


def test_counter_jump_is_accepted_and_lost_frames_counted(speed: Sender) -> None:
    t = make_valid(speed, {"EngineSpeed": 1000})
    for _ in range(4):
        speed.tx.encode({"EngineSpeed": 1000})  # four frames lost on the way
    assert speed.send({"EngineSpeed": 1100}, t + CYCLE_S)
    assert speed.monitor.counters.lost == 4
    assert speed.monitor.signal("EngineSpeed").value == 1100.0


def test_timeout_after_exactly_three_missed_cycles(speed: Sender) -> None:
    t = make_valid(speed, {"EngineSpeed": 1000})
    speed.monitor.poll(t + 0.0299)
    assert speed.monitor.signal("EngineSpeed").valid
    speed.monitor.poll(t + 0.0301)
    state = speed.monitor.signal("EngineSpeed")
    assert (state.valid, state.reason, state.value) == (False, Reason.TIMEOUT, 1000.0)
    assert speed.monitor.counters.timeouts == 1


def test_recovery_after_timeout_needs_three_good_frames(speed: Sender) -> None:
    t = make_valid(speed, {"EngineSpeed": 1000})
    speed.monitor.poll(t + 0.5)
    for k in range(3):
        speed.send({"EngineSpeed": 1000}, t + 0.5 + k * CYCLE_S)
        assert speed.monitor.signal("EngineSpeed").valid is (k == 2)


def test_frames_drained_late_are_fresh(speed: Sender) -> None:
    """Frames that queued while the executive stalled arrived in time: no timeout for them."""
    t = make_valid(speed, {"EngineSpeed": 1000})
    for _ in range(3):
        speed.send({"EngineSpeed": 1200}, t + 0.2)
    speed.monitor.poll(t + 0.2)
    state = speed.monitor.signal("EngineSpeed")
    assert (state.valid, state.value) == (True, 1200.0)


def test_timeout_scales_with_the_dbc_cycle_time(db: cantools.database.Database) -> None:
    regen = Sender(db, "LNT_REGEN_REQUEST")
    assert regen.monitor.timeout_s == pytest.approx(0.300)


def test_out_of_dbc_range_is_invalid_after_debounce(speed: Sender) -> None:
    t = make_valid(speed, {"EngineSpeed": 1000})
    message = speed.tx.message
    for k in range(1, 4):
        data = bytearray(message.encode({"Checksum": 0, "Counter": 0, "EngineSpeed": 9000}, strict=False))
        protect(message.frame_id, data, (2 + k) % 16)
        speed.send_raw(bytes(data), t + k * CYCLE_S)
    state = speed.monitor.signal("EngineSpeed")
    assert (state.valid, state.reason, state.value) == (False, Reason.OUT_OF_RANGE, 1000.0)
    assert speed.monitor.counters.out_of_range == 3


def test_plausible_range_narrows_the_dbc_range(db: cantools.database.Database) -> None:
    speed = Sender(db, "ENGINE_SPEED", plausible={"EngineSpeed": (0.0, 7000.0)})
    for k in range(3):
        speed.send({"EngineSpeed": 7500}, k * CYCLE_S)
    state = speed.monitor.signal("EngineSpeed")
    assert (state.valid, state.reason) == (False, Reason.OUT_OF_RANGE)


def test_plausible_range_of_unknown_signal_is_rejected(db: cantools.database.Database) -> None:
    with pytest.raises(ValueError, match="Rpm"):
        RxMessageMonitor(db.get_message_by_name("ENGINE_SPEED"), ValidityConfig(), plausible={"Rpm": (0, 1)})


def test_sna_is_invalid_after_debounce_and_counted(speed: Sender) -> None:
    t = make_valid(speed, {"EngineSpeed": 1000})
    for k in range(1, 4):
        speed.send({"EngineSpeed": "SNA"}, t + k * CYCLE_S)
    state = speed.monitor.signal("EngineSpeed")
    assert (state.valid, state.reason, state.value) == (False, Reason.SNA, 1000.0)
    assert speed.monitor.counters.sna == 3


@pytest.mark.parametrize("sensor_state", ["FAULT", "WARMUP"])
def test_sensor_state_not_ok_invalidates_at_once(lam: Sender, sensor_state: str) -> None:
    t = make_valid(lam, LAMBDA_OK)
    lam.send({"SensorState": sensor_state, "Lambda": 1.0}, t + CYCLE_S)
    state = lam.monitor.signal("Lambda")
    assert (state.valid, state.reason) == (False, Reason.SENSOR_STATE)
    assert lam.monitor.signal("SensorState").valid


def test_sensor_state_sna_invalidates_lambda_and_itself(lam: Sender) -> None:
    t = make_valid(lam, LAMBDA_OK)
    for k in range(1, 4):
        lam.send({"SensorState": "SNA", "Lambda": 1.0}, t + k * CYCLE_S)
    assert lam.monitor.signal("Lambda").reason is Reason.SENSOR_STATE
    assert lam.monitor.signal("SensorState").reason is Reason.SNA


def test_lambda_recovers_three_frames_after_sensor_ok(lam: Sender) -> None:
    lam.send({"SensorState": "WARMUP", "Lambda": 1.0}, 0.0)
    for k in range(1, 4):
        lam.send(LAMBDA_OK, k * CYCLE_S)
        assert lam.monitor.signal("Lambda").valid is (k == 3)


def test_wrong_length_is_malformed(speed: Sender) -> None:
    data = bytearray(7)
    protect(0x0C0, data, 0)
    assert not speed.send_raw(bytes(data), 0.0)
    assert speed.monitor.counters.malformed == 1
    assert speed.monitor.signal("EngineSpeed").reason is Reason.MALFORMED


def test_counters_add_up(speed: Sender) -> None:
    speed.send({"EngineSpeed": 1000}, 0.0)
    speed.send_raw(speed.last, 0.001)
    speed.send_raw(b"\x00" * 8, 0.002)
    speed.send_raw(b"\x00", 0.003)
    c = speed.monitor.counters
    assert (c.frames, c.accepted, c.stale, c.checksum_errors, c.malformed) == (4, 1, 1, 1, 1)


def test_counters_are_a_snapshot(speed: Sender) -> None:
    before = speed.monitor.counters
    speed.send({"EngineSpeed": 1000}, 0.0)
    assert before.frames == 0 and speed.monitor.counters.frames == 1


def test_invalid_config_is_rejected() -> None:
    with pytest.raises(ValueError):
        ValidityConfig(good_frames_to_valid=0)


@pytest.mark.parametrize("name", ["ENGINE_SPEED", "MAF", "LAMBDA", "LNT_REGEN_REQUEST", "ECU_STATUS"])
def test_fuzz_never_raises_and_counts_every_frame(db: cantools.database.Database, name: str) -> None:
    sender = Sender(db, name)
    frame_id, length = sender.tx.frame_id, sender.tx.message.length
    rng = random.Random(name)
    t = 0.0
    for n in range(5000):
        t += rng.uniform(0.0, 0.05)
        kind = rng.random()
        data = bytearray(rng.randbytes(rng.randrange(0, 70) if kind < 0.3 else length))
        if kind >= 0.3:
            protect(frame_id, data, rng.randrange(16))
            if kind > 0.9:
                data[rng.randrange(length)] ^= 1 << rng.randrange(8)
        sender.send_raw(bytes(data), t)
        if n % 3 == 0:
            sender.monitor.poll(t)
    c = sender.monitor.counters
    assert c.frames == 5000 == c.accepted + c.checksum_errors + c.stale + c.malformed
    assert c.accepted > 0 and c.checksum_errors > 0 and c.malformed > 0


@pytest.mark.parametrize("name", ["ENGINE_SPEED", "MAF", "LAMBDA", "LNT_REGEN_REQUEST", "ECU_STATUS"])
def test_values_equal_the_cantools_decode(db: cantools.database.Database, name: str) -> None:
    sender = Sender(db, name)
    message = sender.tx.message
    rng = random.Random(name)
    for k in range(200):
        data = bytearray(rng.randbytes(message.length))
        protect(message.frame_id, data, k)
        sender.send_raw(bytes(data), k * 0.001)
        physical = message.decode(bytes(data), decode_choices=False)
        for sig in message.signals[2:]:
            state = sender.monitor.signal(sig.name)
            if state.last_good_s == k * 0.001:
                assert state.value == pytest.approx(physical[sig.name], abs=1e-12), sig.name


@pytest.mark.parametrize(("state_signal", "state_ok"), [("Nope", "OK"), ("SensorState", "FINE")])
def test_bad_state_signal_setup_is_rejected(
    db: cantools.database.Database, state_signal: str, state_ok: str
) -> None:
    with pytest.raises(ValueError, match=state_signal if state_signal == "Nope" else state_ok):
        RxMessageMonitor(
            db.get_message_by_name("LAMBDA"), ValidityConfig(), state_signal=state_signal, state_ok=state_ok
        )


@pytest.mark.parametrize("name", ["ENGINE_SPEED", "MAF", "LAMBDA", "LNT_REGEN_REQUEST"])
def test_the_values_taken_are_cantools_decode_of_the_frame(db: cantools.database.Database, name: str) -> None:
    """The monitor reads each raw code from the payload as one little-endian integer: on random
    payloads of every RX message, each value it takes is cantools' decode of the frame, and what it
    does not take is SNA or out of range."""
    message = db.get_message_by_name(name)
    monitor = RxMessageMonitor(message, ValidityConfig(good_frames_to_valid=1, bad_frames_to_invalid=1))
    rng = random.Random(7)
    signals = [s for s in message.signals if s.name not in ("Checksum", "Counter")]
    taken = 0
    for k in range(300):
        data = bytearray(rng.randbytes(message.length))
        protect(message.frame_id, data, k % 16)
        assert monitor.on_frame(bytes(data), k * CYCLE_S)
        value = message.decode(bytes(data), decode_choices=False)
        raw = message.decode(bytes(data), decode_choices=False, scaling=False)
        for sig in signals:
            state = monitor.signal(sig.name)
            if state.last_good_s == k * CYCLE_S:
                assert state.value == pytest.approx(value[sig.name], rel=1e-12, abs=1e-12)
                taken += 1
            else:
                assert raw[sig.name] == sna_raw(sig) or not sig.minimum <= value[sig.name] <= sig.maximum
    assert taken > 0


def test_a_signed_rx_signal_is_refused() -> None:
    db = cantools.database.load_string(
        """VERSION ""
BO_ 256 M: 8 Vector__XXX
 SG_ Checksum : 0|8@1+ (1,0) [0|255] "" Vector__XXX
 SG_ Counter : 8|4@1+ (1,0) [0|15] "" Vector__XXX
 SG_ Torque : 16|16@1- (1,0) [-100|100] "" Vector__XXX
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 10000;
BA_ "GenMsgCycleTime" BO_ 256 10;
""",
        database_format="dbc",
    )
    with pytest.raises(ContractError, match="unsigned Intel"):
        RxMessageMonitor(db.get_message_by_name("M"), ValidityConfig())
