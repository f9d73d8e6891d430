"""Closed loop on the embedded virtual engine, in lockstep over an in-process python-can bus.

The world (`lockstep_world`: engine, runtime, clock and recorder on one channel) runs to the
scenario's end on the single-threaded `lockstep` interface by default (`lockstep_bus`) or
python-can's `virtual`; both carry the same frames in the same order, so they give the same
numbers. The run is deterministic and as fast as the machine allows. Ground truth for the metrics
comes from the engine's `truth` snapshot (the same values it puts on HIL_TRUTH), read by the
recorder only.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass

import hil_sim
from ecu_runtime.calibration import Calibration
from ecu_runtime.knock import KnockResult
from ecu_runtime.replay.frame_table import FrameTable
from ecu_runtime.runtime.app import Runtime
from ecu_runtime.runtime.timing import TimingSummary
from ecu_runtime.simulation.knock_record import CYCLE_MODULUS, KnockRecorder, KnockTrace, join
from ecu_runtime.simulation.lockstep_world import FrameTap, lockstep_world
from ecu_runtime.simulation.metrics import Metrics, compute_metrics
from ecu_runtime.simulation.recorder import Trace


@dataclass(frozen=True)
class SimulationResult:
    scenario: str
    scheme: str
    transport: str
    duration_s: float
    wall_time_s: float
    trace: Trace
    metrics: Metrics
    timing: TimingSummary
    task_faults: int
    rx_counters: dict[str, dict[str, int]]
    knock: KnockTrace | None = None
    """Cycle-by-cycle knock results against the truth, for a diesel scenario with a knock calibration."""
    knock_examples: tuple[KnockExample, ...] = ()
    """The last few cycles in full (sensor samples, MFB curve, KnockIntCA), for the Fig. 4-4/4-5 plot."""
    frames: FrameTable | None = None
    """Every frame on the bus, the runtime's stamped with their release (`FrameTap`), if asked for."""


@dataclass(frozen=True)
class KnockExample:
    cycle: hil_sim.diesel.DieselCycle
    result: KnockResult


def run_scenario(
    cal: Calibration,
    scenario_name: str | hil_sim.Scenario,
    seed: int | None = None,
    transport: str = "lockstep",
    frames: bool = False,
) -> SimulationResult:
    """Run one scenario (a name, a file, or a `Scenario`) to its end: trace, metrics, timing, and
    with `frames` the bus traffic (a listener on the channel: its draining counts in the wall time)."""
    scenario = (
        scenario_name if isinstance(scenario_name, hil_sim.Scenario) else hil_sim.load_scenario(scenario_name)
    )
    with lockstep_world(cal, scenario, seed=seed, transport=transport, listeners=int(frames)) as world:
        runtime, engine = world.runtime, world.engine
        tap = FrameTap(world.listeners[0], world.db) if frames else None
        if tap is not None:
            world.clock.on_advance = tapped(tap, engine)
        knock = KnockRecorder() if runtime.knock is not None and engine.diesel is not None else None
        if knock is not None:
            runtime.knock.on_result = knock.on_result
        started = time.perf_counter()
        timing = world.run()
        wall = time.perf_counter() - started
        if tap is not None:
            tap.drain()
    trace = world.recorder.trace()
    speed_x = scenario.duration_s / wall if wall > 0 else None
    return SimulationResult(
        scenario=scenario.name,
        scheme=cal.adaptation.scheme,
        transport=transport,
        duration_s=scenario.duration_s,
        wall_time_s=wall,
        trace=trace,
        metrics=compute_metrics(trace, cal.adaptation.inhibit_after_transition_s, timing.overruns, speed_x),
        timing=timing,
        task_faults=runtime.executive.faults.count,
        rx_counters=rx_counters(runtime),
        knock=None if knock is None else join(knock.results, engine.diesel.truths),
        knock_examples=() if knock is None else knock_examples(knock.results, engine.diesel.recent),
        frames=None if tap is None else FrameTable.from_messages(tap.frames),
    )


def tapped(tap: FrameTap, engine: hil_sim.VirtualEngine) -> Callable[[float], None]:
    """The clock's hand-over to the engine before each release, the tap drained first: what the
    runtime sent in the release before is stamped with that release's time."""

    def advance(t_s: float) -> None:
        tap.drain()
        tap.ecu_stamp_s = t_s
        engine.advance_to(t_s)

    return advance


def knock_examples(
    results: list[KnockResult], cycles: Iterable[hil_sim.diesel.DieselCycle]
) -> tuple[KnockExample, ...]:
    """The engine's retained cycles that have a valid ECU result, matched on the cycle counter."""
    by_counter = {r.cycle: r for r in results[-64:] if r.valid}
    return tuple(
        KnockExample(c, by_counter[c.cycle_index % CYCLE_MODULUS])
        for c in cycles
        if c.cycle_index % CYCLE_MODULUS in by_counter
    )


def rx_counters(runtime: Runtime) -> dict[str, dict[str, int]]:
    return {name: asdict(monitor.counters) for name, monitor in runtime.monitors.items()}
