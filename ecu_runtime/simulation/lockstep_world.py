"""The lockstep world: the virtual engine, the runtime and the simulated clock on one in-process
channel, with a recorder of each step beside the engine's truth. `sim` (`lockstep.run_scenario`)
and a captured log (`capture.capture_scenario`) are both built and stepped here, so what a replay
is checked against is the closed loop `sim` reports.

The runtime and `hil_sim` meet only on the bus: the engine sends sensor frames and reads
INJECTOR_CMD, the runtime does the reverse, as two processes on vcan0 would. The simulated clock
hands control to the engine before each release (`advance_to`). The engine's truth is read here,
not in the compiled recorder, so that the per-step path the runtime ships imports no virtual engine.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass

import can
import cantools

import hil_sim
from ecu_runtime.calibration import Calibration
from ecu_runtime.can.bus import BusConfig, open_bus
from ecu_runtime.can.contract import load_contract
from ecu_runtime.replay.frames import ecu_messages
from ecu_runtime.runtime.app import Runtime, build_runtime, receive_ids
from ecu_runtime.runtime.clock import SimulatedClock
from ecu_runtime.runtime.input_latch import BusClockGrid, microsecond_stamp
from ecu_runtime.runtime.timing import TimingSummary
from ecu_runtime.simulation.recorder import Recorder, TruthSample
from ecu_runtime.simulation.transports import TRANSPORTS


@dataclass(frozen=True)
class LockstepWorld:
    scenario: hil_sim.Scenario
    engine: hil_sim.VirtualEngine
    clock: SimulatedClock
    """Runs the engine to each release (`on_advance`, the engine's `advance_to` unless replaced)."""
    runtime: Runtime
    recorder: Recorder
    """The runtime's last step task: one row a step, sized for the scenario."""
    listeners: tuple[can.BusABC, ...]
    """Further nodes on the channel that receive every frame with its sender's stamp."""
    db: cantools.database.Database
    """The contract both sides run on."""

    def run(self) -> TimingSummary:
        """Step the world to the scenario's end."""
        return self.runtime.executive.run(duration_s=self.scenario.duration_s)


@contextmanager
def lockstep_world(
    cal: Calibration,
    scenario: hil_sim.Scenario,
    seed: int | None = None,
    transport: str = "lockstep",
    grid: BusClockGrid | None = None,
    listeners: int = 0,
) -> Iterator[LockstepWorld]:
    """The world of `scenario` on a fresh channel of `transport` (`lockstep` or python-can's
    `virtual`: the same frames in the same order), its buses shut down on leaving. `grid`: the
    runtime latches its inputs on it (`runtime.input_latch`), else it takes what it drains."""
    if transport not in TRANSPORTS:
        raise ValueError(f"transport {transport!r} is not one of {', '.join(TRANSPORTS)}")
    db = load_contract()
    channel = f"lockstep-{uuid.uuid4().hex}"
    with ExitStack() as buses:

        def node() -> can.BusABC:
            bus = can.Bus(interface=transport, channel=channel, preserve_timestamps=True)
            buses.callback(bus.shutdown)
            return bus

        engine_bus = node()
        ecu_bus = open_bus(BusConfig(interface=transport, channel=channel, receive_ids=receive_ids(db, cal)))
        buses.callback(ecu_bus.shutdown)
        taps = tuple(node() for _ in range(listeners))
        engine = hil_sim.VirtualEngine(engine_bus, scenario, seed=seed)
        clock = SimulatedClock(on_advance=engine.advance_to)
        runtime = build_runtime(cal, ecu_bus, clock, db, grid=grid)
        period = cal.plant.sample_time_s
        steps = round(scenario.duration_s / period) + 1
        recorder = Recorder(runtime.afr, engine_truth(engine), steps, period)
        runtime.executive.tasks.append(recorder)
        yield LockstepWorld(scenario, engine, clock, runtime, recorder, taps, db)


class FrameTap:
    """A listener node's copy of every frame, like `candump -l` on vcan0. The engine's frames carry
    their simulated send time; the runtime's carry none (python-can stamps 0), so their copies get
    `ecu_stamp_s`, the release that sent them: drain before the engine advances to the next one.
    Stamps are truncated to the microsecond, as candump's are."""

    channel = "vcan0"

    def __init__(self, bus: can.BusABC, db: cantools.database.Database) -> None:
        self._bus = bus
        self._ecu_ids = set(ecu_messages(db))
        self.frames: list[can.Message] = []
        self.ecu_stamp_s = 0.0

    def drain(self) -> None:
        while (msg := self._bus.recv(timeout=0.0)) is not None:
            stamp = self.ecu_stamp_s if msg.arbitration_id in self._ecu_ids else msg.timestamp
            self.frames.append(self._copy(msg, microsecond_stamp(stamp)))

    def _copy(self, msg: can.Message, timestamp: float) -> can.Message:
        """The tap's own frame (the in-process bus shares frames with their other receivers)."""
        return can.Message(
            timestamp=timestamp,
            arbitration_id=msg.arbitration_id,
            is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame,
            dlc=msg.dlc,
            data=bytes(msg.data),
            is_fd=msg.is_fd,
            bitrate_switch=msg.bitrate_switch,
            channel=self.channel,
        )


def engine_truth(engine: hil_sim.VirtualEngine) -> Callable[[], TruthSample]:
    """The virtual engine's ground truth for the recorder, read once per step."""
    step_truth = engine.step_truth
    return lambda: TruthSample(*step_truth())
