"""XCP attached to the wired runtime on a virtual bus: a write through pyxcp changes INJECTOR_CMD at a
step boundary, DAQ streams the AFR task's α̂ at the 25 ms event, and start-up reloads the persisted
calibration.

The executive runs in simulated time in a thread of its own, each release spaced by 1 ms of wall
time so that pyxcp (which waits in real time) gets its answers at the next release's drain.
"""

from __future__ import annotations

import itertools
import logging
import struct
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import can
import numpy as np
import pytest
from pyxcp.daq_stim import DaqList, DaqOnlinePolicy

from ecu_runtime.calibration import with_updates
from ecu_runtime.can.codec import decode
from ecu_runtime.knock import KnockResult
from ecu_runtime.runtime.app import Runtime, build_runtime
from ecu_runtime.runtime.clock import SimulatedClock
from ecu_runtime.runtime.modes import Mode
from ecu_runtime.xcp.calibration_service import design_checked_table
from ecu_runtime.xcp.layout import CalibrationLayout
from ecu_runtime.xcp.persistence import AuditLog, CalibrationStore, calibration_digest
from ecu_runtime.xcp.protocol import EVENT_KNOCK, EVENT_STEP
from ecu_runtime.xcp.runtime_hook import XcpAttachment, XcpState, attach_xcp, load_working_calibration

from .helpers import DB, SECRET, SensorFeed, master, unique_channel
from .test_layout import KNOCK

INJECTOR_CMD = DB.get_message_by_name("INJECTOR_CMD")


@dataclass
class Rig:
    runtime: Runtime
    xcp: XcpAttachment
    listener: can.BusABC
    channel: str
    stop: threading.Event

    def run_until(self, condition, timeout_s: float = 20.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError("the runtime did not get there in time")
            time.sleep(0.005)

    def phi_commands(self) -> list[float]:
        values = []
        while (msg := self.listener.recv(timeout=0)) is not None:
            if msg.arbitration_id == INJECTOR_CMD.frame_id:
                values.append(decode(INJECTOR_CMD, bytes(msg.data))["PhiCommand"])
        return values


@contextmanager
def rig(calibration, tmp_path) -> Iterator[Rig]:
    channel = unique_channel("rt")
    ecu_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    feed_bus = can.Bus(interface="virtual", channel=channel)
    listener = can.Bus(interface="virtual", channel=channel)
    feed = SensorFeed(feed_bus)

    def advance(t_s: float) -> None:
        feed.advance_to(t_s)
        time.sleep(0.001)

    store = CalibrationStore(tmp_path / "working.toml")
    working, _ = load_working_calibration(calibration, store, CalibrationLayout.from_calibration(calibration))
    runtime = build_runtime(working, ecu_bus, SimulatedClock(on_advance=advance), DB)
    xcp = attach_xcp(
        runtime, calibration, working, ecu_bus, SECRET, store, AuditLog(tmp_path / "audit.jsonl")
    )
    stop = threading.Event()
    thread = threading.Thread(target=runtime.executive.run, kwargs={"stop": stop.is_set}, daemon=True)
    thread.start()
    try:
        yield Rig(runtime, xcp, listener, channel, stop)
    finally:
        stop.set()
        thread.join(timeout=10)
        xcp.close()
        for bus in (ecu_bus, feed_bus, listener):
            bus.shutdown()


def open_loop(r: Rig) -> bool:
    status = r.runtime.afr.status
    return status is not None and status.mode is Mode.OPEN_LOOP


def unlock(x) -> None:
    x.connect()
    x.getCommModeInfo()
    x.cond_unlock("CALPAG")


def write_open_loop_lambda(r: Rig, x, value: float) -> None:
    x.push(r.xcp.layout.by_path["references.open_loop_lambda"].address, 0, struct.pack("<d", value))


def test_a_write_changes_the_injector_command_at_a_step_boundary(calibration, tmp_path):
    with rig(calibration, tmp_path) as r:
        r.run_until(lambda: open_loop(r))
        with master(r.channel) as x:
            unlock(x)
            r.phi_commands()
            write_open_loop_lambda(r, x, 1.25)
        r.run_until(lambda: r.runtime.afr.status.lambda_reference == 1.25)
        r.phi_commands()  # up to the switch
        time.sleep(0.05)
        phis = r.phi_commands()
        assert r.runtime.afr.modes.settings.open_loop_lambda == 1.25
        assert r.xcp.input_stage.applied == 1
        assert r.runtime.afr.status.mode is Mode.OPEN_LOOP
    assert phis and all(phi == pytest.approx(0.8, abs=1e-4) for phi in phis)


def test_every_command_is_the_old_or_the_new_value(calibration, tmp_path):
    with rig(calibration, tmp_path) as r:
        r.run_until(lambda: open_loop(r))
        with master(r.channel) as x:
            unlock(x)
            r.phi_commands()
            write_open_loop_lambda(r, x, 1.25)
            r.run_until(lambda: r.runtime.afr.status.lambda_reference == 1.25)
            time.sleep(0.05)
        phis = r.phi_commands()
    before = [phi for phi in phis if phi == pytest.approx(1 / 1.3, abs=1e-4)]
    after = [phi for phi in phis if phi == pytest.approx(0.8, abs=1e-4)]
    assert len(before) + len(after) == len(phis)
    assert phis == before + after  # one switch, between two steps
    assert before and after


class Collect(DaqOnlinePolicy):
    def __init__(self, daq_lists) -> None:
        super().__init__(daq_lists, logger=logging.getLogger("pyxcp.daq"))
        self.rows: list[tuple[int, list]] = []

    def on_daq_list(self, daq_list: int, timestamp0: int, timestamp1: int, payload: list) -> None:
        self.rows.append((timestamp1, payload))


def test_daq_streams_alpha_of_every_25_ms_step(calibration, tmp_path):
    with rig(calibration, tmp_path) as r:
        alpha = next(m for m in r.xcp.registry.measurements if m.name == "afr.alpha_hat")
        daq = DaqList(
            name="afr",
            event_num=EVENT_STEP,
            stim=False,
            enable_timestamps=True,
            measurements=[("alpha_hat", alpha.address, 0, "F32")],
            priority=0,
            prescaler=1,
        )
        policy = Collect([daq])
        r.run_until(lambda: open_loop(r))
        with master(r.channel, policy=policy) as x:
            x.connect()
            x.getCommModeInfo()
            x.cond_unlock("DAQ")
            policy.setup()
            policy.start()
            r.run_until(lambda: len(policy.rows) >= 20)
            policy.stop()
    stamps = [row[0] for row in policy.rows[:20]]
    assert [b - a for a, b in itertools.pairwise(stamps)] == [25_000_000] * 19
    assert all(0.6 <= row[1][0] <= 1.1 for row in policy.rows)


def test_a_restart_runs_the_persisted_calibration(calibration, tmp_path):
    with rig(calibration, tmp_path) as r:
        r.run_until(lambda: open_loop(r))
        with master(r.channel) as x:
            unlock(x)
            write_open_loop_lambda(r, x, 1.25)
    with rig(calibration, tmp_path) as r:
        r.run_until(lambda: open_loop(r))
        assert r.runtime.afr.status.lambda_reference == 1.25
        with master(r.channel) as x:
            x.connect()
            x.setMta(r.xcp.layout.by_path["references.open_loop_lambda"].address)
            assert struct.unpack("<d", x.upload(8)) == (1.25,)


def test_run_state_keeps_its_files_next_to_the_calibration(calibration, tmp_path):
    calibration_file = tmp_path / "engine.toml"
    state = XcpState.open(calibration, calibration_file)
    assert (state.working, state.messages) == (calibration, [])
    assert state.store.path == tmp_path / "engine.working.toml"
    assert state.audit.path == tmp_path / "engine.calibration-log.jsonl"
    state.store.save(with_updates(calibration, {"references.regen_lambda": 0.98}))
    reopened = XcpState.open(calibration, calibration_file)
    assert reopened.working.references.regen_lambda == 0.98
    channel = unique_channel("state")
    bus = can.Bus(interface="virtual", channel=channel)
    runtime = build_runtime(reopened.working, bus, SimulatedClock(), DB)
    attachment = reopened.attach(runtime, bus, SECRET, designer=design_checked_table)
    try:
        assert attachment.service.working.references.regen_lambda == 0.98
        assert attachment.service.reference == calibration
    finally:
        attachment.close()
        bus.shutdown()


@pytest.mark.parametrize(("renamed", "outcome"), [(True, "accepted"), (False, "lost")])
def test_a_start_resolves_the_write_the_last_run_stopped_in(calibration, tmp_path, renamed, outcome):
    """A power cut after the pending line: the start runs the new file if it was renamed into place,
    and the audit log then says the write was accepted (or lost, if it runs the old one)."""
    calibration_file = tmp_path / "engine.toml"
    state = XcpState.open(calibration, calibration_file)
    old = with_updates(calibration, {"references.regen_lambda": 0.98})
    new = with_updates(old, {"references.regen_lambda": 0.97})
    state.store.save(old)
    state.audit.begin("vcan0 session 1", {"references.regen_lambda": (0.98, 0.97)}, calibration_digest(new))
    if renamed:
        state.store.save(new)
    reopened = XcpState.open(calibration, calibration_file)
    assert reopened.working == (new if renamed else old)
    assert reopened.recovered is not None
    assert reopened.recovered == state.audit.read().entries[-1]
    assert [e["outcome"] for e in state.audit.entries()] == [outcome]
    assert reopened.recovered["who"] == "vcan0 session 1"
    assert XcpState.open(calibration, calibration_file).recovered is None  # resolved once


def test_an_unreadable_audit_log_does_not_stop_the_start(calibration, tmp_path, caplog):
    calibration_file = tmp_path / "engine.toml"
    (tmp_path / "engine.calibration-log.jsonl").mkdir()
    state = XcpState.open(calibration, calibration_file)
    assert (state.working, state.recovered) == (calibration, None)
    assert "cannot resolve an interrupted calibration write" in caplog.text


def test_knock_results_are_measured_and_fire_the_knock_event(calibration):
    cal = with_updates(calibration, {"knock": KNOCK})
    channel = unique_channel("knock")
    bus = can.Bus(interface="virtual", channel=channel)
    runtime = build_runtime(cal, bus, SimulatedClock(), DB)
    seen = []
    runtime.knock.on_result = lambda result, now_s: seen.append(("previous", result.cycle))
    attachment = attach_xcp(runtime, cal, cal, bus, SECRET, None, None)
    fired = []
    attachment.transport.on_event = lambda channel, now_s: fired.append((channel, now_s))
    try:
        result = KnockResult(7, None, 12.5, 33.0, np.empty(0), 0, 0.5, "B50", 0.5)
        runtime.knock.last_result = result
        runtime.knock.on_result(result, 3.0)
        assert seen == [("previous", 7)]
        assert fired == [(EVENT_KNOCK, 3.0)]
        names = {m.name: m for m in attachment.registry.measurements}
        snapshot = attachment.registry.snapshot()

        def value(name):
            m = names[name]
            start = m.address - attachment.registry.base
            return m.dtype.unpack(snapshot[start : start + m.dtype.size])

        assert (value("knock_result.cycle"), value("knock_result.mfb75_deg")) == (7, 12.5)
        assert value("knock_result.blend_percent") == 50.0
        assert value("knock_result.valid") == 1
    finally:
        attachment.close()
        bus.shutdown()
