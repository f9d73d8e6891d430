"""The wired runtime on a virtual bus against a scripted sensor feed: modes, LIMP and recovery.

The feed encodes frames with the contract (its own TxMessage per message) and can corrupt them,
stop them or mark the sensor faulty; a listener reads what the ECU sends.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import can
import pytest

from ecu_runtime.can.codec import TxMessage, decode
from ecu_runtime.can.contract import load_contract
from ecu_runtime.can.e2e import checksum_ok, protect
from ecu_runtime.runtime.app import build_runtime
from ecu_runtime.runtime.clock import SimulatedClock
from ecu_runtime.runtime.modes import Mode

DB = load_contract()
_channels = itertools.count()


class SensorFeed:
    """Sends ENGINE_SPEED, MAF, LAMBDA every 10 ms and LNT_REGEN_REQUEST every 100 ms."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.tx = {
            name: TxMessage(DB.get_message_by_name(name))
            for name in ("ENGINE_SPEED", "MAF", "LAMBDA", "LNT_REGEN_REQUEST")
        }
        self.now_ms = 0
        self.lambda_value = 1.3
        self.sensor_state = "OK"
        self.regen = 0
        self.silent: set[str] = set()
        self.corrupt: set[str] = set()

    def send(self, name: str, values: dict) -> None:
        if name in self.silent:
            return
        frame = self.tx[name].frame(values)
        if name in self.corrupt:
            frame.data[0] ^= 0xFF
        self.bus.send(frame)

    def advance_to(self, t_s: float) -> None:
        while self.now_ms + 1 <= round(t_s * 1000):
            self.now_ms += 1
            if self.now_ms % 10 == 0:
                self.send("ENGINE_SPEED", {"EngineSpeed": 1500.0})
                self.send("MAF", {"AirMassFlow": 5.0})
                self.send("LAMBDA", {"SensorState": self.sensor_state, "Lambda": self.lambda_value})
            if self.now_ms % 100 == 0:
                self.send(
                    "LNT_REGEN_REQUEST", {"RegenRequest": self.regen, "TargetLambda": 1.0, "NoxStorage": 10.0}
                )


@pytest.fixture
def rig(calibration):
    channel = f"rt-{next(_channels)}"
    ecu_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    feed_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    listener = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    feed = SensorFeed(feed_bus)
    clock = SimulatedClock(on_advance=feed.advance_to)
    runtime = build_runtime(calibration, ecu_bus, clock, DB)
    yield runtime, feed, listener
    for bus in (ecu_bus, feed_bus, listener):
        bus.shutdown()


def run(runtime, seconds: float) -> None:
    runtime.executive.run(duration_s=seconds)


def sent(listener: can.BusABC, name: str) -> list[can.Message]:
    frame_id = DB.get_message_by_name(name).frame_id
    frames = []
    while (msg := listener.recv(timeout=0)) is not None:
        if msg.arbitration_id == frame_id:
            frames.append(msg)
    return frames


def mode(runtime) -> Mode:
    return runtime.afr.status.mode


def test_open_loop_after_start_and_injector_cmd_every_25_ms(rig):
    runtime, _, listener = rig
    run(runtime, 1.0)
    assert mode(runtime) is Mode.OPEN_LOOP
    frames = sent(listener, "INJECTOR_CMD")
    assert len(frames) == 40
    assert all(checksum_ok(0x100, bytes(f.data)) for f in frames)
    last = decode(DB.get_message_by_name("INJECTOR_CMD"), bytes(frames[-1].data))
    assert last["PhiCommand"] == pytest.approx(1 / 1.3, abs=1e-4)
    assert str(last["Mode"]) == "OPEN_LOOP"


def test_ecu_status_every_100_ms(rig):
    runtime, _, listener = rig
    run(runtime, 1.0)
    frames = sent(listener, "ECU_STATUS")
    assert len(frames) == 10
    status = decode(DB.get_message_by_name("ECU_STATUS"), bytes(frames[-1].data))
    assert status["AlphaHat"] == pytest.approx(1.0, abs=0.01)
    assert status["LambdaValid"] == 1


def test_regen_request_closes_the_loop(rig):
    runtime, feed, _ = rig
    run(runtime, 1.0)
    feed.regen = 1
    run(runtime, 0.5)
    assert mode(runtime) is Mode.REGEN


def wait_for(runtime, condition: Callable[[], bool], limit_s: float) -> float:
    """Simulated seconds until `condition` holds (checked every step)."""
    start = runtime.executive.clock.now()
    while not condition():
        run(runtime, 0.025)
        if runtime.executive.clock.now() - start > limit_s:
            raise AssertionError("condition not reached")
    return runtime.executive.clock.now() - start


def test_silent_lambda_goes_limp_after_three_cycles_and_recovers(rig):
    runtime, feed, _ = rig
    run(runtime, 1.0)
    feed.silent.add("LAMBDA")
    elapsed = wait_for(runtime, lambda: mode(runtime) is Mode.LIMP, 0.2)
    assert 0.025 <= elapsed <= 0.075  # 30 ms timeout, seen at the next 25 ms release
    feed.silent.clear()
    wait_for(runtime, lambda: mode(runtime) is Mode.OPEN_LOOP, 0.1)


def test_single_bad_checksum_is_dropped_without_limp(rig):
    runtime, feed, _ = rig
    run(runtime, 1.0)
    feed.corrupt.add("LAMBDA")
    feed.advance_to(runtime.executive.clock.now() + 0.01)  # exactly one corrupted LAMBDA frame
    feed.corrupt.clear()
    run(runtime, 0.2)
    assert runtime.monitors["LAMBDA"].counters.checksum_errors == 1
    assert mode(runtime) is Mode.OPEN_LOOP


def test_burst_of_bad_checksums_goes_limp_and_freezes_alpha(rig):
    runtime, feed, _ = rig
    run(runtime, 1.0)
    alpha = runtime.afr.status.alpha_hat
    feed.corrupt.add("LAMBDA")
    feed.lambda_value = 2.5  # what the corrupted frames claim must not be acted on
    run(runtime, 0.5)
    assert mode(runtime) is Mode.LIMP
    assert runtime.afr.status.alpha_hat == alpha
    assert runtime.afr.status.phi_command == pytest.approx(1 / 1.3, abs=1e-6)


def test_sensor_fault_goes_limp_immediately(rig):
    runtime, feed, _ = rig
    run(runtime, 1.0)
    feed.sensor_state = "FAULT"
    elapsed = wait_for(runtime, lambda: mode(runtime) is Mode.LIMP, 0.1)
    assert elapsed <= 0.025


def test_implausible_lambda_goes_limp(rig):
    runtime, feed, _ = rig
    run(runtime, 1.0)
    feed.silent.add("LAMBDA")  # replaced by hand-built frames: TxMessage would saturate 5.5 to 5
    message = DB.get_message_by_name("LAMBDA")
    for counter in range(6):
        data = bytearray(
            message.encode({"Checksum": 0, "Counter": 0, "SensorState": 0, "Lambda": 5.5}, strict=False)
        )
        protect(message.frame_id, data, counter)
        feed.bus.send(can.Message(arbitration_id=message.frame_id, data=data, is_extended_id=False))
    run(runtime, 0.025)
    assert mode(runtime) is Mode.LIMP
    assert runtime.monitors["LAMBDA"].counters.out_of_range >= 3


def test_regen_refused_while_lambda_invalid(rig):
    runtime, feed, _ = rig
    run(runtime, 1.0)
    feed.silent.add("LAMBDA")
    feed.regen = 1
    run(runtime, 0.5)
    assert mode(runtime) is Mode.LIMP
    assert not runtime.afr.controller.tracker.engaged


def test_maf_silence_keeps_fuelling_on_speed_density(rig):
    runtime, feed, _listener = rig
    run(runtime, 2.0)
    before = runtime.afr.status.fuel_mg
    feed.silent.add("MAF")
    run(runtime, 0.5)
    assert mode(runtime) is Mode.LIMP
    assert runtime.afr.status.fuel_mg == pytest.approx(before, rel=0.02)


class KnockLike:
    """An event task on a frame id the 25 ms task does not consume."""

    frame_ids = (0x111,)

    def __init__(self, fail: bool = False) -> None:
        self.seen: list[tuple[int, float]] = []
        self.fail = fail

    def on_frame(self, msg: can.Message, now_s: float) -> None:
        self.seen.append((msg.data[0], now_s))
        if self.fail:
            raise RuntimeError("bad window")


def event_rig(calibration, task: KnockLike):
    channel = f"rt-ev-{next(_channels)}"
    ecu_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    feed_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    feed = SensorFeed(feed_bus)
    clock = SimulatedClock(on_advance=feed.advance_to)
    runtime = build_runtime(calibration, ecu_bus, clock, DB, event_tasks=[task])
    return runtime, feed_bus, (ecu_bus, feed_bus)


def test_event_task_gets_its_frames_in_order_at_the_drain(calibration):
    task = KnockLike()
    runtime, feed_bus, buses = event_rig(calibration, task)
    run(runtime, 0.5)
    for index in range(5):
        feed_bus.send(can.Message(arbitration_id=0x111, data=bytes([index] * 8), is_extended_id=False))
    run(runtime, 0.025)
    assert task.seen == [(index, 0.5) for index in range(5)]
    assert mode(runtime) is Mode.OPEN_LOOP
    for bus in buses:
        bus.shutdown()


def test_failing_event_task_does_not_stop_the_afr_task(calibration):
    task = KnockLike(fail=True)
    runtime, feed_bus, buses = event_rig(calibration, task)
    for _ in range(3):
        feed_bus.send(can.Message(arbitration_id=0x111, data=bytes(8), is_extended_id=False))
    run(runtime, 1.0)
    assert len(task.seen) == 3
    assert runtime.executive.inputs.router.event_faults == 3
    assert mode(runtime) is Mode.OPEN_LOOP
    for bus in buses:
        bus.shutdown()


def test_a_runtime_without_a_bus_needs_its_input_stage_and_its_transmit(calibration):
    with pytest.raises(ValueError, match="transmit"):
        build_runtime(calibration, None, SimulatedClock(), DB)
    with pytest.raises(ValueError, match="input stage"):
        build_runtime(calibration, None, SimulatedClock(), DB, transmit=lambda *frame: True)
