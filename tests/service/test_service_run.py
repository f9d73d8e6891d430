"""`run_service` in real time on python-can's virtual bus, against the virtual engine in a thread:
INJECTOR_CMD every 25 ms, the safe last command and a summary on stop, and an interface outage
that the loop survives.

python-can's virtual bus connects buses of one process only, so the engine, a listener and the
service run as threads here; the cross-process runs on vcan0 are the VM suite's (tests/vcan).
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections.abc import Iterator

import can
import numpy as np
import pytest

import hil_sim
from ecu_runtime.calibration import Calibration
from ecu_runtime.can.bus import BusConfig, open_bus
from ecu_runtime.can.codec import decode
from ecu_runtime.can.contract import load_contract
from ecu_runtime.can.e2e import checksum_ok
from ecu_runtime.runtime.app import receive_ids
from ecu_runtime.service.service import ServiceSettings, run_service
from ecu_runtime.service.signals import StopRequest
from tests.service.faulty_bus import FaultyBus

DB = load_contract()
INJECTOR_CMD = DB.get_message_by_name("INJECTOR_CMD")


class Background(threading.Thread):
    def __init__(self, body) -> None:
        super().__init__(daemon=True)
        self.body = body
        self.stop = threading.Event()

    def run(self) -> None:
        self.body(self.stop)


@pytest.fixture
def rig() -> Iterator[tuple[str, list[tuple[float, can.Message]]]]:
    """A channel with the engine playing steady-gasoline in real time and a listener stamping arrivals."""
    channel = f"run-{uuid.uuid4().hex}"
    engine_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    listen_bus = can.Bus(interface="virtual", channel=channel)
    engine = hil_sim.VirtualEngine(engine_bus, hil_sim.load_scenario("steady-gasoline"))
    commands: list[tuple[float, can.Message]] = []

    def drive(stop: threading.Event) -> None:
        start = time.monotonic()
        while not stop.is_set():
            engine.advance_to(time.monotonic() - start)
            time.sleep(0.001)

    def listen(stop: threading.Event) -> None:
        while not stop.is_set():
            msg = listen_bus.recv(timeout=0.05)
            if msg is not None and msg.arbitration_id == INJECTOR_CMD.frame_id:
                commands.append((time.monotonic(), msg))

    threads = [Background(drive), Background(listen)]
    for thread in threads:
        thread.start()
    yield channel, commands
    for thread in threads:
        thread.stop.set()
        thread.join()
    engine_bus.shutdown()
    listen_bus.shutdown()


def start_service(
    cal: Calibration, bus: can.BusABC, stop: StopRequest, settings: ServiceSettings | None = None
) -> tuple[threading.Thread, dict]:
    result: dict = {}
    settings = settings if settings is not None else ServiceSettings()
    thread = threading.Thread(
        target=lambda: result.update(run_service(cal, bus, stop, settings, db=DB)), daemon=True
    )
    thread.start()
    return thread, result


def modes(commands: list[tuple[float, can.Message]]) -> list[str]:
    return [str(decode(INJECTOR_CMD, bytes(m.data))["Mode"]) for _, m in commands]


@pytest.mark.parametrize("latch_inputs", [False, True])
def test_commands_every_25_ms_then_the_safe_command_and_a_summary(calibration, rig, caplog, latch_inputs):
    """Also with the input latch on a bus whose stamps are not on its clock (the engine's own
    time, kept by the virtual bus): such frames are never held, and the loop runs as without."""
    caplog.set_level(logging.INFO)
    channel, commands = rig
    bus = open_bus(BusConfig("virtual", channel, receive_ids=receive_ids(DB)))
    stop = StopRequest()
    thread, summary = start_service(calibration, bus, stop, ServiceSettings(latch_inputs=latch_inputs))
    time.sleep(2.5)
    stop.request("SIGTERM")
    thread.join(timeout=5)
    time.sleep(0.1)  # the listener takes the last frame
    bus.shutdown()
    assert not thread.is_alive()
    arrivals = np.array([t for t, _ in commands])
    assert 90 <= len(commands) <= 102
    assert np.median(np.diff(arrivals)) == pytest.approx(0.025, abs=0.002)
    assert all(checksum_ok(INJECTOR_CMD.frame_id, bytes(m.data)) for _, m in commands)
    seen = modes(commands)
    assert seen[0] == "INIT" and "OPEN_LOOP" in seen  # λ valid after the 1 s sensor warm-up
    assert seen[-2] == "OPEN_LOOP" and seen[-1] == "LIMP"
    last = decode(INJECTOR_CMD, bytes(commands[-1][1].data))
    assert last["PhiCommand"] == pytest.approx(1.0 / calibration.references.open_loop_lambda, abs=1e-4)
    assert last["InjectorPulse"] > 0.0
    assert summary["reason"] == "SIGTERM"
    assert summary["timing"]["steps"] == len(commands) - 1
    # Every release is accounted for, run or skipped (a loaded host may overrun one):
    timing = summary["timing"]
    released = (arrivals[-2] - arrivals[0]) / 0.025 + 1
    assert timing["steps"] + timing["skipped_releases"] == pytest.approx(released, abs=2)
    assert timing["skipped_releases"] <= 5
    assert summary["task_faults"]["count"] == 0
    assert summary["rx"]["LAMBDA"]["accepted"] > 150
    safe = [r.fields for r in caplog.records if getattr(r, "event", "") == "safe_command"]
    assert safe and safe[0]["sent"] and safe[0]["mode"] == "LIMP"
    running = [r.fields for r in caplog.records if getattr(r, "event", "") == "running"]
    assert running[0]["input_latch"] == ("bus-clock grid" if latch_inputs else "off")
    assert running[0]["input_guard_ms"] == (2.0 if latch_inputs else None)
    # the engine's stamps (its own time) are off the grid's clock: never held, nor counted late
    no_late = {"late_frames": 0, "late_age_max_ms": 0.0, "first_late_stamp_s": None}
    assert summary["input_latch"] == (no_late if latch_inputs else None)


def test_an_interface_outage_is_counted_and_the_loop_resumes(calibration, rig, caplog):
    caplog.set_level(logging.INFO)
    channel, commands = rig
    bus = FaultyBus(open_bus(BusConfig("virtual", channel, receive_ids=receive_ids(DB))))
    stop = StopRequest()
    thread, summary = start_service(calibration, bus, stop)
    time.sleep(1.5)
    bus.down = True
    time.sleep(0.3)
    bus.down = False
    outage_end = time.monotonic()
    time.sleep(0.7)
    stop.request("test")
    thread.join(timeout=5)
    time.sleep(0.1)
    bus.shutdown()
    assert not thread.is_alive()
    assert summary["bus"]["outages"] == 1
    assert summary["bus"]["send_errors"] >= 10  # ≈ 12 INJECTOR_CMD and 3 ECU_STATUS in 0.3 s
    assert summary["bus"]["receive_errors"] >= 10
    timing = summary["timing"]  # the loop never stopped (a loaded machine may skip a release)
    assert timing["steps"] + timing["skipped_releases"] >= summary["wall_s"] / 0.025 - 2
    after = [m for t, m in commands if t > outage_end + 0.2]
    assert len(after) >= 15
    assert "OPEN_LOOP" in modes([(0.0, m) for m in after])  # inputs valid again
    names = [r.event for r in caplog.records if getattr(r, "event", "") in ("bus_error", "bus_recovered")]
    assert names == ["bus_error", "bus_recovered"]
