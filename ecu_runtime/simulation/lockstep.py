"""Closed loop on the embedded virtual engine, in lockstep over an in-process python-can bus.

The runtime and `hil_sim` meet only on the bus: the engine sends sensor frames and reads
INJECTOR_CMD, the runtime does the reverse, exactly as two processes on vcan0 would. The bus is
the single-threaded `lockstep` interface by default (`lockstep_bus`) or python-can's `virtual`;
both carry the same frames in the same order, so they give the same numbers. The
simulated clock hands control to the engine before each release (`advance_to`), so the run is
deterministic and as fast as the machine allows. Ground truth for the metrics comes from the
engine's `truth` snapshot (the same values it puts on HIL_TRUTH), read by the recorder only.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterable
from dataclasses import asdict, dataclass

import can

import hil_sim
from ecu_runtime.calibration import Calibration
from ecu_runtime.can.bus import BusConfig, open_bus
from ecu_runtime.can.contract import load_contract
from ecu_runtime.knock import KnockResult
from ecu_runtime.runtime.app import Runtime, build_runtime, receive_ids
from ecu_runtime.runtime.clock import SimulatedClock
from ecu_runtime.runtime.timing import TimingSummary
from ecu_runtime.simulation.knock_record import CYCLE_MODULUS, KnockRecorder, KnockTrace, join
from ecu_runtime.simulation.metrics import Metrics, compute_metrics
from ecu_runtime.simulation.recorder import Recorder, Trace, engine_truth
from ecu_runtime.simulation.transports import TRANSPORTS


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


@dataclass(frozen=True)
class KnockExample:
    cycle: hil_sim.diesel.DieselCycle
    result: KnockResult


def run_scenario(
    cal: Calibration,
    scenario_name: str | hil_sim.Scenario,
    seed: int | None = None,
    transport: str = "lockstep",
) -> SimulationResult:
    """Run one scenario (a name, a file, or a `Scenario`) to its end: trace, metrics, timing."""
    if transport not in TRANSPORTS:
        raise ValueError(f"transport {transport!r} is not one of {', '.join(TRANSPORTS)}")
    scenario = (
        scenario_name if isinstance(scenario_name, hil_sim.Scenario) else hil_sim.load_scenario(scenario_name)
    )
    db = load_contract()
    channel = f"lockstep-{uuid.uuid4().hex}"
    engine_bus = can.Bus(interface=transport, channel=channel, preserve_timestamps=True)
    ecu_bus = open_bus(BusConfig(interface=transport, channel=channel, receive_ids=receive_ids(db, cal)))
    try:
        engine = hil_sim.VirtualEngine(engine_bus, scenario, seed=seed)
        clock = SimulatedClock(on_advance=engine.advance_to)
        runtime = build_runtime(cal, ecu_bus, clock, db)
        period = cal.plant.sample_time_s
        steps = round(scenario.duration_s / period) + 1

        recorder = Recorder(runtime.afr, engine_truth(engine), steps, period)
        runtime.executive.tasks.append(recorder)
        knock = KnockRecorder() if runtime.knock is not None and engine.diesel is not None else None
        if knock is not None:
            runtime.knock.on_result = knock.on_result
        started = time.perf_counter()
        timing = runtime.executive.run(duration_s=scenario.duration_s)
        wall = time.perf_counter() - started
    finally:
        engine_bus.shutdown()
        ecu_bus.shutdown()
    trace = recorder.trace()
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
    )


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
