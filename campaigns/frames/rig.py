"""One run of the frame-fuzzing campaign: the runtime, its twin, the virtual engine and the hostile node.

On one in-process `lockstep` channel: the virtual engine (well behaved, though its scenario may
have fault windows: silent, SNA, faulty or corrupted sensors), the ECU's endpoint, opened as
`ecu-runtime` opens it (with the kernel-style receive filters, or without, so that foreign,
extended, remote and error frames reach the dispatcher), a tap with the same filters (what the
ECU's endpoint got), and the hostile node. The simulated clock's hook runs, before each release,
the engine up to a few points between the releases and the hostile node's frames at each point.

The twin is the same runtime on a channel of its own that gets the same traffic less every frame
the judge finds is not an intact contract frame for the ECU (`judge.FrameJudge`). The checker
(`checker.FrameInvariants`) steps it through each release right after the ECU's.
"""

from __future__ import annotations

import time
import uuid
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import cache
from pathlib import Path
from typing import Protocol

import can
import cantools

import hil_sim
from campaigns.frames.checker import FrameInvariants, RecordingTransmit, Violations
from campaigns.frames.hostile import HostileFrame
from campaigns.frames.judge import FrameJudge, RxModel
from ecu_runtime.calibration import Calibration, load_calibration
from ecu_runtime.can.bus import BusConfig, FrameSink, open_bus
from ecu_runtime.can.contract import load_contract
from ecu_runtime.can.validity import ValidityConfig
from ecu_runtime.control.from_calibration import speed_design_parameters
from ecu_runtime.control.gain_table import GainTable
from ecu_runtime.runtime.app import build_runtime, needs_fd, receive_ids
from ecu_runtime.runtime.clock import SimulatedClock
from ecu_runtime.runtime.input_latch import DEFAULT_GUARD_S, BusClockGrid
from ecu_runtime.runtime.sensor_inputs import CONSUMED, STATE_SIGNALS

CALIBRATIONS = Path(__file__).resolve().parents[2] / "calibrations"


class Node(Protocol):
    """The hostile node as the rig drives it (`hostile.HostileNode`, `hostile.ScriptedNode`)."""

    def observe(self, msg: can.Message) -> None: ...

    def points(self, step: int) -> list[int]: ...

    def frames(self, step: int, at_ms: int, now_s: float) -> list[HostileFrame]: ...


@dataclass(frozen=True)
class RigConfig:
    """Everything but the hostile frames that a run depends on (a saved case's `config`)."""

    calibration: str
    """A file in `calibrations/`."""
    scenario: str
    """A shipped `hil_sim` scenario."""
    engine_seed: int
    filtered: bool
    """The ECU's endpoint has the receive filters (else every frame reaches the dispatcher)."""
    latched: bool
    """Inputs latched on a bus-clock grid by frame timestamps (else drained at the release)."""
    steps: int
    faults: tuple[tuple[str, float, float], ...] = ()
    """Engine fault windows (kind, start s, end s) on top of the scenario's own."""
    lnt_storage_percent: float | None = None
    """The NOx trap's storage at the start, if not the scenario's (near full: a regeneration soon)."""


@dataclass
class RunResult:
    violations: Violations
    frames: list[HostileFrame]
    """Every hostile frame sent, in order."""
    frames_to_ecu: int
    """Frames the ECU's endpoint received (the engine's and the hostile node's)."""
    releases: int
    wall_s: float
    modes: Counter[str]
    """Releases per mode, and in how many α̂ moved."""


@cache
def contract() -> cantools.database.Database:
    return load_contract()


@cache
def calibration(name: str) -> Calibration:
    return load_calibration(CALIBRATIONS / name)


@cache
def gain_table(name: str) -> GainTable:
    """Designed once per calibration and shared: every runtime of the campaign reads the same."""
    return GainTable(speed_design_parameters(calibration(name)))


class LatchedFeed:
    """Between the runtime's input latch and its dispatcher: what the dispatcher took."""

    def __init__(self, sink: FrameSink) -> None:
        self.sink = sink
        self.frames: list[can.Message] = []

    def on_message(self, msg: can.Message, t_s: float) -> None:
        self.frames.append(msg)
        self.sink.on_message(msg, t_s)

    def take(self) -> list[can.Message]:
        frames, self.frames = self.frames, []
        return frames


class Rig:
    def __init__(self, config: RigConfig, validity: ValidityConfig | None = None) -> None:
        """`validity`, if given, is the ECU's in place of the default (not the twin's, nor the
        contract's rules): a way to see that the checker catches a runtime that breaks them."""
        self.config = config
        self.validity = validity
        self.db = contract()
        self.cal = calibration(config.calibration)
        self.period_s = self.cal.plant.sample_time_s
        self.period_ms = round(self.period_s * 1000)
        self.consumed_ids = receive_ids(self.db, self.cal)
        self.judge = FrameJudge(self.db, self.consumed_ids)
        self.spared_ids = (self.db.get_message_by_name("INJECTOR_CMD").frame_id,)
        """The engine's input: a hostile command would steer the engine, not test the ECU."""

    def scenario(self) -> hil_sim.Scenario:
        scenario = hil_sim.load_scenario(self.config.scenario)
        config = self.config
        added = tuple(hil_sim.scenario.Fault(kind=k, start_s=a, end_s=b) for k, a, b in config.faults)
        lnt = scenario.lnt
        if config.lnt_storage_percent is not None:
            lnt = lnt.model_copy(update={"initial_storage_percent": config.lnt_storage_percent})
        return scenario.model_copy(update={"faults": scenario.faults + added, "lnt": lnt})

    def run(self, node: Node) -> RunResult:
        channel = f"frame-fuzz-{uuid.uuid4().hex}"
        ecu = BusConfig(
            "lockstep",
            channel,
            fd=needs_fd(self.cal),
            receive_ids=self.consumed_ids if self.config.filtered else (),
        )
        twin = replace(ecu, channel=f"{channel}-twin")
        buses = _Buses(
            engine=can.Bus(interface="lockstep", channel=channel),
            hostile=can.Bus(interface="lockstep", channel=channel),
            ecu=open_bus(ecu),
            tap=open_bus(ecu),
            twin_feed=can.Bus(interface="lockstep", channel=twin.channel),
            twin=open_bus(twin),
        )
        try:
            return _Episode(self, node, buses).run()
        finally:
            buses.shutdown()


@dataclass
class _Buses:
    engine: can.BusABC
    hostile: can.BusABC
    ecu: can.BusABC
    tap: can.BusABC
    """The same filters as the ECU's endpoint: what it received."""
    twin_feed: can.BusABC
    twin: can.BusABC

    def shutdown(self) -> None:
        for bus in (self.engine, self.hostile, self.ecu, self.tap, self.twin_feed, self.twin):
            bus.shutdown()


class _Episode:
    """One run of a rig: the engine, the node and both runtimes wired on the buses."""

    def __init__(self, rig: Rig, node: Node, buses: _Buses) -> None:
        self.rig, self.node, self.buses = rig, node, buses
        config, db, cal = rig.config, rig.db, rig.cal
        self.engine = hil_sim.VirtualEngine(buses.engine, rig.scenario(), seed=config.engine_seed)
        grid = BusClockGrid.of_period(rig.period_s, guard_s=DEFAULT_GUARD_S) if config.latched else None
        self.start_s = grid.first_release(0.0) if grid is not None else 0.0
        self.sent_frames: list[HostileFrame] = []
        self.harness_errors: list[Exception] = []
        self.frames_to_ecu = 0
        self.sent, twin_sent = RecordingTransmit(buses.ecu), RecordingTransmit()
        self.clock = SimulatedClock(on_advance=self.advance)
        table = gain_table(config.calibration)
        self.runtime = build_runtime(
            cal,
            buses.ecu,
            self.clock,
            db,
            validity=rig.validity,
            grid=grid,
            gain_table=table,
            transmit=self.sent,
        )
        twin = build_runtime(
            cal, buses.twin, SimulatedClock(), db, grid=grid, gain_table=table, transmit=twin_sent
        )
        self.latched: LatchedFeed | None = None
        if self.runtime.latch is not None:
            self.latched = LatchedFeed(self.runtime.latch.sink)
            self.runtime.latch.sink = self.latched
        self.violations = Violations()
        model = RxModel(db, CONSUMED, STATE_SIGNALS, ValidityConfig())
        self.checker = FrameInvariants(
            self.runtime, twin, cal, db, model, self.taken, self.sent, twin_sent, self.violations
        )
        self.runtime.executive.tasks.append(self.checker)

    def run(self) -> RunResult:
        checker = self.checker
        started = time.perf_counter()
        try:
            self.runtime.executive.run(
                duration_s=self.rig.config.steps * self.rig.period_s,
                stop=lambda: checker.error is not None or bool(self.harness_errors),
            )
        except Exception as exc:  # escaped the runtime: the first invariant
            self.violations.add(
                "exception", checker.release, self.clock.now(), f"{type(exc).__name__}: {exc}"
            )
        wall = time.perf_counter() - started
        if checker.error is not None:
            raise checker.error
        if self.harness_errors:
            raise self.harness_errors[0]
        return RunResult(
            self.violations, self.sent_frames, self.frames_to_ecu, checker.release, wall, checker.modes
        )

    def advance(self, t_s: float) -> None:
        """Before the release at `t_s`: the engine and the hostile node up to it, in turns."""
        try:
            step = round((t_s - self.start_s) / self.rig.period_s)
            t_prev = t_s - self.rig.period_s
            for at_ms in self.node.points(step) if step >= 1 else ():
                t_point = t_prev + at_ms / 1000.0
                self.engine.advance_to(t_point)
                self.observe()
                for frame in self.node.frames(step, at_ms, t_point):
                    self.send(frame)
            self.engine.advance_to(t_s)
            self.observe()
        except Exception as exc:  # the engine's or the node's: not the ECU's, so not counted
            self.harness_errors.append(exc)

    def send(self, frame: HostileFrame) -> None:
        msg = frame.message()
        self.buses.hostile.send(msg)
        self.sent_frames.append(frame)
        if self.rig.judge.intact(msg):
            self.buses.twin_feed.send(msg)

    def observe(self) -> None:
        """What the hostile endpoint heard: the node learns from it, the twin gets its intact frames."""
        while (msg := self.buses.hostile.recv(timeout=0.0)) is not None:
            self.node.observe(msg)
            if self.rig.judge.intact(msg):
                self.buses.twin_feed.send(msg)

    def taken(self) -> list[can.Message]:
        """The frames the ECU's dispatcher took in this release (the ECU's own sends left out)."""
        own = {id(msg) for msg in self.sent.messages}
        tapped = list(_drained(self.buses.tap, lambda msg: id(msg) not in own))
        self.frames_to_ecu += len(tapped)
        return self.latched.take() if self.latched is not None else tapped


def _drained(bus: can.BusABC, keep: Callable[[can.Message], bool]) -> Sequence[can.Message]:
    out = []
    while (msg := bus.recv(timeout=0.0)) is not None:
        if keep(msg):
            out.append(msg)
    return out
