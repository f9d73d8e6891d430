"""An in-process closed loop (runtime + virtual engine in lockstep, as `sim` runs it) with every bus
frame written to a log: the reference run a replay must reproduce, and the benchmark's input.

The world `sim` runs (`lockstep_world`: the same buses, clock, engine and recorder), plus a third
node on the channel that listens to everything (`FrameTap`), which stamps the runtime's frames with
the release that sent them: its wake-up time, see `wake_lateness_s`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import hil_sim
from ecu_runtime.calibration import Calibration
from ecu_runtime.replay.log_writer import write_log
from ecu_runtime.runtime.clock import SimulatedClock
from ecu_runtime.runtime.input_latch import DEFAULT_GUARD_S, BusClockGrid
from ecu_runtime.simulation.lockstep_world import FrameTap, lockstep_world
from ecu_runtime.simulation.recorder import Trace


@dataclass(frozen=True)
class Capture:
    path: Path
    frames: int
    trace: Trace
    """The live runtime's own record of the run (what a replay is checked against)."""
    late_frames: int
    """Frames the latched ECU got after the drain of their release (`InputLatch.late_frames`)."""


def capture_scenario(
    cal: Calibration,
    scenario: hil_sim.Scenario,
    path: str | Path,
    seed: int | None = None,
    transport: str = "lockstep",
    wake_lateness_s: Callable[[int], float] | None = None,
    step_time_s: Callable[[int], float] | None = None,
    latched: bool = True,
    guard_s: float = DEFAULT_GUARD_S,
    delivery_delay_s: float = 0.0,
    send_delay_s: Callable[[int], float] | None = None,
) -> Capture:
    """Run `scenario` to its end in lockstep and write all bus traffic to `path` (any python-can writer).

    `transport` is the in-process bus, `lockstep` or python-can's `virtual` (the same frames).
    `wake_lateness_s(k)` (0 <= it < one period) makes the ECU wake up that late at release k >= 1,
    as a real-time one does: the engine runs on to the wake-up before the ECU drains, and the ECU's
    frames carry the wake-up time. The runtime's own clock still reads the release time.
    `step_time_s(k)` makes release k's step take that long in simulated time; longer than a
    period, it overruns and the executive skips to the next aligned release (a stalled ECU).
    `latched` (the default): the ECU latches its inputs at its releases (`runtime.input_latch`, on
    the grid of simulated time, each release `guard_s` after its grid point), as `ecu-runtime run`
    on SocketCAN does, so the log replays with `replay`'s defaults; else it takes what it drains.
    `delivery_delay_s` (< one period) hands the engine's frames to the ECU that long after their
    stamps, as a loaded kernel does. `send_delay_s(k)` stalls release k's step that long before
    its frames go out (they carry the wake-up time plus it), and the step lasts at least as long:
    past the next release it overruns, its command logged after that release's grid point.
    """
    if not 0.0 <= delivery_delay_s < cal.plant.sample_time_s:
        raise ValueError(f"delivery delay {delivery_delay_s} s: needs 0 <= delay < one period")
    period = cal.plant.sample_time_s
    grid = BusClockGrid.of_period(period, guard_s=guard_s) if latched else None
    with lockstep_world(cal, scenario, seed, transport, grid, listeners=1) as world:
        tap = FrameTap(world.listeners[0], world.db)
        engine = world.engine

        def advance(t_s: float) -> None:
            tap.drain()
            k = round(t_s / period)
            woke = t_s + (0.0 if wake_lateness_s is None else wake_lateness_s(k))
            tap.ecu_stamp_s = woke + (0.0 if send_delay_s is None else send_delay_s(k))
            engine.advance_to(max(woke - delivery_delay_s, engine.now_s))

        world.clock.on_advance = advance
        runtime = world.runtime
        stalls = [f for f in (step_time_s, send_delay_s) if f is not None]
        if stalls:
            runtime.executive.tasks.append(StepTime(world.clock, lambda k: max(f(k) for f in stalls), period))
        world.run()
        tap.drain()
    path = Path(path)
    late = runtime.latch.late_frames if runtime.latch is not None else 0
    return Capture(path, write_log(path, tap.frames), world.recorder.trace(), late)


class StepTime:
    """The last task of a captured release: its step takes `step_time_s(k)` of simulated time."""

    period_steps = 1

    def __init__(self, clock: SimulatedClock, step_time_s: Callable[[int], float], period_s: float) -> None:
        self._clock, self._step_time_s, self._period = clock, step_time_s, period_s

    def on_step(self, now_s: float) -> None:
        self._clock.elapse_to(now_s + self._step_time_s(round(now_s / self._period)))
