"""Offline replay speed on a 10-minute log, the straightforward design against the replay bus, with
the per-stage breakdown of a replay step. Prints figures, never gates.

The log is a lockstep closed-loop run of fuel-switch-step stretched to 10 minutes (every frame of
the bus: ENGINE_SPEED, MAF, LAMBDA at 100 Hz, LNT_REGEN_REQUEST at 10 Hz, HIL_TRUTH, INJECTOR_CMD
at 40 Hz, ECU_STATUS at 10 Hz), written once as .log and .blf. Then:
- reading: `read_log` of each format (.log: our array parser; .blf: python-can's reader, then
  columns), against python-can's own .log reader (one Message per frame) in the same run;
- straightforward replay: the sensor frames sent into python-can's `virtual` bus before each
  release, the runtime of `build_runtime` on the other end (what a first design would do);
- replay feed: `replay_offline`, the runtime handed the log's frames as id and payload by its
  input stage (what `ecu-runtime replay` does), with its stages timed by proxies around the
  executive's input stage and tasks (≈ 0.1 µs of proxy per stage and step);
- writing the runtime's frames as .log; the whole command: read + `replay_offline` (schedule,
  loop, metrics, comparison) + write.
Both replays must give the same trace (checked). Run: python bench/replay_speed.py [--log FILE];
against the compiled per-step path: tools/build-compiled.sh DIR, then with PYTHONPATH=DIR (no stage
breakdown there: compiled classes take no timing proxies).
"""

from __future__ import annotations

import argparse
import gc
import tempfile
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np

import hil_sim
from ecu_runtime import limit_blas_threads
from ecu_runtime.calibration import Calibration, load_calibration
from ecu_runtime.can.bus import BusConfig, open_bus
from ecu_runtime.can.contract import load_contract
from ecu_runtime.cli.sim_cmd import DEFAULT_CALIBRATION
from ecu_runtime.compiled import COMPILED_MODULES, compiled_now
from ecu_runtime.replay.frame_feed import TIME_TOLERANCE_S
from ecu_runtime.replay.frames import sort_frames
from ecu_runtime.replay.log_reader import LogContents, read_log
from ecu_runtime.replay.log_writer import write_log
from ecu_runtime.replay.offline import LiveInputs, ReplayResult, release_schedule, replay_offline
from ecu_runtime.runtime.app import Runtime, build_runtime, receive_ids
from ecu_runtime.runtime.clock import SimulatedClock
from ecu_runtime.simulation.capture import capture_scenario
from ecu_runtime.simulation.recorder import Recorder, no_truth

MINUTES = 10.0


class Timed:
    """A stand-in for one executive stage that keeps the wall time of each of its calls."""

    def __init__(self, name: str, call: Callable[[float], None], period_steps: int = 1) -> None:
        self.name = name
        self.call = call
        self.period_steps = period_steps
        self.samples_ns: list[int] = []

    def on_step(self, now_s: float) -> None:
        start = time.perf_counter_ns()
        self.call(now_s)
        self.samples_ns.append(time.perf_counter_ns() - start)

    before_step = on_step


class TimedCalls:
    """Forwards every attribute of `target`; times calls of the method `name` into `stage`."""

    def __init__(self, target: object, name: str, stage: Timed) -> None:
        self._target, self._name, self._stage = target, name, stage

    def __getattr__(self, attribute: str) -> object:
        value = getattr(self._target, attribute)
        if attribute != self._name:
            return value
        stage = self._stage

        def timed(*args: object, **kwargs: object) -> object:
            start = time.perf_counter_ns()
            result = value(*args, **kwargs)
            stage.samples_ns.append(time.perf_counter_ns() - start)
            return result

        return timed


def instrument(runtime: Runtime, stages: list[Timed]) -> None:
    """Time the executive's input stage and tasks, and the parts of the AFR task (≈ 1 µs of proxy each)."""
    executive = runtime.executive
    inputs = Timed("input stage (feed + validity)", executive.inputs.before_step)
    executive.inputs = inputs
    stages.append(inputs)
    timed = [Timed(type(t).__name__, t.on_step, t.period_steps) for t in executive.tasks]
    executive.tasks[:] = timed
    stages.extend(timed)
    afr = runtime.afr
    for owner, name, label in (
        ("sensors", "read", "read the four RX monitors"),
        ("modes", "decide", "mode decision"),
        ("controller", "step", "controller step"),
        ("injector_cmd", "frame", "INJECTOR_CMD encode + Message"),
    ):
        stage = Timed(f"  of which {label}", lambda now_s: None)
        setattr(afr, owner, TimedCalls(getattr(afr, owner), name, stage))
        stages.append(stage)


def make_log(cal: Calibration, directory: Path) -> Path:
    scenario = hil_sim.load_scenario("fuel-switch-step").model_copy(update={"duration_s": MINUTES * 60.0})
    path = directory / "fuel-switch-10min.log"
    started = time.perf_counter()
    capture = capture_scenario(cal, scenario, path)
    print(
        f"log: {capture.frames} frames, {MINUTES:.0f} min simulated in {time.perf_counter() - started:.1f} s"
    )
    return path


def straightforward(cal: Calibration, log: LogContents) -> tuple[float, np.ndarray]:
    """Sensor frames into python-can's virtual bus before each release; the loop's wall time."""
    db = load_contract()
    period = cal.plant.sample_time_s
    frames = sort_frames(log.table, db)
    schedule = release_schedule(frames, float(log.table.timestamp[-1]), period, LiveInputs.IGNORED)
    times = schedule.times_s.tolist()
    channel = f"bench-{uuid.uuid4().hex}"
    feeder = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    ecu_bus = open_bus(BusConfig("virtual", channel, receive_ids=receive_ids(db)))
    sensor = frames.sensor.messages()
    index = 0

    def feed(t_s: float) -> None:
        nonlocal index
        while index < len(times) and times[index] <= t_s + TIME_TOLERANCE_S:
            feeder.send(sensor[index])
            index += 1
        while feeder.recv(timeout=0.0) is not None:  # the runtime's frames, not kept here
            pass

    feed(-TIME_TOLERANCE_S * 2)  # the first release: frames strictly before it
    clock = SimulatedClock(on_advance=feed)
    runtime = build_runtime(cal, ecu_bus, clock, db)
    duration = schedule.duration_s
    recorder = Recorder(runtime.afr, no_truth, int(duration / period) + 2, period)
    runtime.executive.tasks.append(recorder)
    started = time.perf_counter()
    runtime.executive.run(duration_s=duration)
    wall = time.perf_counter() - started
    feeder.shutdown()
    ecu_bus.shutdown()
    return wall, recorder.trace().alpha_hat


def time_reads(path: Path, blf: Path) -> dict[str, float]:
    read_s: dict[str, float] = {}
    for label, read in (
        (".log", lambda: len(read_log(path).table)),
        (".blf", lambda: len(read_log(blf).table)),
        (".log by python-can's reader", lambda: len(list(can.LogReader(path)))),
    ):
        gc.collect()
        started = time.perf_counter()
        frames = read()
        read_s[label] = time.perf_counter() - started
        per_frame_us = read_s[label] / frames * 1e6
        print(f"read {label:<28} {read_s[label]:6.2f} s  ({per_frame_us:.1f} µs/frame)")
    return read_s


def time_replays(
    cal: Calibration, log: LogContents, runs: int
) -> tuple[float, float, float, ReplayResult, list[Timed]]:
    """Median loop time of each design, the median whole `replay_offline`, and the median
    instrumented replay-feed run with its stages."""
    virtual_walls, alpha_virtual = [], None
    for _ in range(runs):
        gc.collect()
        wall, alpha_virtual = straightforward(cal, log)
        virtual_walls.append(wall)
    # The stage proxies cannot stand in for the typed attributes of compiled classes.
    instrument_runtime = instrument if not compiled_now() else lambda _rt, _stages: None
    instrumented = []
    for _ in range(runs):
        gc.collect()
        stages: list[Timed] = []
        instrumented.append(
            (replay_offline(cal, log, on_runtime=lambda rt, s=stages: instrument_runtime(rt, s)), stages)
        )
    instrumented.sort(key=lambda run: run[0].loop_wall_s)
    result, stages = instrumented[len(instrumented) // 2]
    plain, whole = [], []
    for _ in range(runs):
        gc.collect()
        started = time.perf_counter()
        plain.append(replay_offline(cal, log).loop_wall_s)
        whole.append(time.perf_counter() - started)
    assert np.array_equal(result.trace.alpha_hat, alpha_virtual), "the two designs must replay alike"
    return float(np.median(virtual_walls)), float(np.median(plain)), float(np.median(whole)), result, stages


def print_stages(stages: list[Timed], frames_per_step: float) -> None:
    if not stages:
        print("per-stage breakdown: pure Python only (compiled classes take no timing proxies)")
        return
    print("per call in the instrumented replay-feed run (median, then mean with the load's spikes):")
    for stage in stages:
        us = np.asarray(stage.samples_ns) / 1000.0
        median = float(np.median(us))
        extra = f"  = {median / frames_per_step:.1f} µs per frame" if stage.name.startswith("input") else ""
        print(f"  {stage.name:<44} {median:6.1f} µs {us.mean():6.1f} µs  x{len(us):6d}{extra}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--log", type=Path, help="an existing log to use instead of generating one")
    parser.add_argument("--runs", type=int, default=3, help="replays per design (the median is printed)")
    args = parser.parse_args()
    cal = load_calibration(DEFAULT_CALIBRATION)
    with tempfile.TemporaryDirectory() as tmp:
        path = args.log if args.log is not None else make_log(cal, Path(tmp))
        blf = Path(tmp) / "copy.blf"
        write_log(blf, read_log(path).frames)
        read_s = time_reads(path, blf)
        log = read_log(path)
        virtual_s, feed_s, replay_s, result, stages = time_replays(cal, log, args.runs)
        started = time.perf_counter()
        write_log(Path(tmp) / "out.log", result.output_frames.messages())
        write_s = time.perf_counter() - started
    sensor = len(sort_frames(log.table, load_contract()).sensor)
    span = float(log.table.timestamp[-1] - log.table.timestamp[0])
    steps = len(result.trace.t)
    print(f"log span {span:.0f} s: {len(log.table)} frames, {sensor} sensor frames, {steps} steps of 25 ms")
    compiled = len(compiled_now())
    print(
        f"per-step path: {compiled} of {len(COMPILED_MODULES)} modules compiled with mypyc"
        + ("" if compiled else " (pure Python; tools/build-compiled.sh DIR, then PYTHONPATH=DIR)")
    )
    for name, wall in (
        ("straightforward (virtual bus pair)", virtual_s),
        ("replay feed (ecu-runtime replay)", feed_s),
    ):
        print(
            f"{name:<35} loop {wall:6.2f} s = {span / wall:6.0f}x real time"
            f"  ({wall / steps * 1e6:5.1f} µs/step)"
        )
    print_stages(stages, sensor / steps)
    print(f"replay_offline (schedule, loop, metrics, comparison): {replay_s:.2f} s = {span / replay_s:.0f}x")
    print(f"write {len(result.output_frames)} output frames as .log: {write_s:.2f} s")
    whole = read_s[".log"] + replay_s + write_s
    print(
        f"whole command (read .log + replay_offline + write): {whole:.2f} s = {span / whole:.0f}x real time"
    )


if __name__ == "__main__":
    limit_blas_threads()  # as the commands that design gains do
    main()
