"""`run_service` in real time on python-can's virtual bus, against the virtual engine in a thread
(`realtime_rig`): INJECTOR_CMD every 25 ms, the safe last command and a summary on stop, and an
interface outage that the loop survives."""

from __future__ import annotations

import logging
import time

import numpy as np
import pytest

from ecu_runtime.can.codec import decode
from ecu_runtime.can.e2e import checksum_ok
from ecu_runtime.service.reopening_bus import ReopeningBus
from ecu_runtime.service.service import ServiceSettings
from tests.service.realtime_rig import INJECTOR_CMD, events, modes, start_service


@pytest.mark.parametrize("latch_inputs", [False, True])
def test_commands_every_25_ms_then_the_safe_command_and_a_summary(calibration, rig, caplog, latch_inputs):
    """Also with the input latch on a bus whose stamps are not on its clock (the engine's own
    time, kept by the virtual bus): such frames are never held, and the loop runs as without."""
    caplog.set_level(logging.INFO)
    rig.start_engine()
    rig.start_listener()
    service = start_service(
        calibration, ReopeningBus(rig.config()), ServiceSettings(latch_inputs=latch_inputs)
    )
    time.sleep(2.5)
    summary = service.finish("SIGTERM")
    commands = rig.commands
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
    assert summary["task_faults"]["count"] == 0 and summary["event_faults"] == 0
    assert summary["rx"]["LAMBDA"]["accepted"] > 150
    assert summary["bus"]["silences"] == 0  # the engine's frames come from the first step
    safe = [f for _, f in events(caplog.records, "safe_command")]
    assert safe and safe[0]["sent"] and safe[0]["mode"] == "LIMP"
    running = [f for _, f in events(caplog.records, "running")]
    assert running[0]["input_latch"] == ("bus-clock grid" if latch_inputs else "off")
    assert running[0]["input_guard_ms"] == (2.0 if latch_inputs else None)
    # the engine's stamps (its own time) are off the grid's clock: never held, nor counted late
    no_late = {"late_frames": 0, "late_age_max_ms": 0.0, "first_late_stamp_s": None}
    assert summary["input_latch"] == (no_late if latch_inputs else None)


def test_an_interface_outage_is_counted_and_the_loop_resumes(calibration, rig, caplog):
    caplog.set_level(logging.INFO)
    interface, bus = rig.faulty_interface()
    service = start_service(calibration, bus)
    time.sleep(1.5)
    interface.bus.down = True
    time.sleep(0.3)
    interface.bus.down = False
    outage_end = time.monotonic()
    time.sleep(0.7)
    summary = service.finish()
    assert summary["bus"]["outages"] == 1
    assert summary["bus"]["send_errors"] >= 10  # ≈ 12 INJECTOR_CMD and 3 ECU_STATUS in 0.3 s
    assert summary["bus"]["receive_errors"] >= 10
    assert summary["bus"]["reopens"] == 0  # down is not gone: the same socket works again
    timing = summary["timing"]  # the loop never stopped (a loaded machine may skip a release)
    assert timing["steps"] + timing["skipped_releases"] >= summary["wall_s"] / 0.025 - 2
    after = [m for t, m in rig.commands if t > outage_end + 0.2]
    assert len(after) >= 15
    assert "OPEN_LOOP" in modes([(0.0, m) for m in after])  # inputs valid again
    names = [name for name, _ in events(caplog.records, "bus_error", "bus_recovered")]
    assert names == ["bus_error", "bus_recovered"]
