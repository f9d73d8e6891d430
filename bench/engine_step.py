"""Cost of the virtual engine's ``advance_to`` over one 25 ms lockstep period.

Runs the engine in lockstep with a stand-in runtime (drains the bus, answers with one valid
INJECTOR_CMD per period) and prints µs per 25 ms advance (median, p99), split into bus drain +
command, frame build + send, and ticks + events (the rest). In the same run, as a baseline, it
times only sending the same number of ready-made frames per period on the same kind of bus: the
floor that python-can's virtual bus sets. Prints figures, never gates.
Run: python bench/engine_step.py [--scenario NAME] [--periods N]
"""

from __future__ import annotations

import argparse
import gc
import time
from collections.abc import Callable

import can
import numpy as np
from bench_timing import report

from hil_sim import VirtualEngine, load_scenario
from hil_sim.codec import SimFrame, load_dbc
from hil_sim.e2e import checksum

PERIOD_S = 0.025
WARMUP_PERIODS = 400


def command_frames(count: int) -> list[can.Message]:
    """Valid INJECTOR_CMD frames with a running counter (pulse for λ ≈ 1.3 on gasoline)."""
    message = load_dbc().get_message_by_name("INJECTOR_CMD")
    frames = []
    for k in range(count):
        values = {
            "Checksum": 0,
            "Counter": k % 16,
            "Mode": 1,
            "InjectorPulse": 1.31,
            "FuelMass": 12.2,
            "PhiCommand": 0.77,
        }
        data = bytearray(message.encode(values))
        data[0] = checksum(data, message.frame_id)
        frames.append(can.Message(arbitration_id=message.frame_id, is_extended_id=False, data=data))
    return frames


def timed(function: Callable[..., object], into: list[int]) -> Callable[..., object]:
    """``function`` that adds its wall time (ns) to ``into[0]``."""
    clock = time.perf_counter_ns

    def wrapper(*args: object) -> object:
        start = clock()
        result = function(*args)
        into[0] += clock() - start
        return result

    return wrapper


def run_engine(scenario_name: str, periods: int) -> tuple[dict[str, list[int]], list[int]]:
    """Per-period ns of the whole advance and of its parts, and frames sent per period."""
    engine_bus = can.Bus(interface="virtual", channel="bench-engine", preserve_timestamps=True)
    runtime_bus = can.Bus(interface="virtual", channel="bench-engine", preserve_timestamps=True)
    engine = VirtualEngine(engine_bus, load_scenario(scenario_name))
    drain_ns, send_ns = [0], [0]
    engine._drain = timed(engine._drain, drain_ns)  # type: ignore[method-assign]
    engine._send_frames = timed(engine._send_frames, send_ns)  # type: ignore[method-assign]
    commands = command_frames(periods + WARMUP_PERIODS)
    parts: dict[str, list[int]] = {
        "whole": [],
        "drain + command": [],
        "frames build + send": [],
        "ticks + events": [],
    }
    frames_per_period = []
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for k in range(periods + WARMUP_PERIODS):
            drain_ns[0] = send_ns[0] = 0
            start = clock()
            engine.advance_to((k + 1) * PERIOD_S)
            whole = clock() - start
            received = 0
            while runtime_bus.recv(0.0) is not None:
                received += 1
            runtime_bus.send(commands[k])
            if k >= WARMUP_PERIODS:
                parts["whole"].append(whole)
                parts["drain + command"].append(drain_ns[0])
                parts["frames build + send"].append(send_ns[0])
                parts["ticks + events"].append(whole - drain_ns[0] - send_ns[0])
                frames_per_period.append(received)
    finally:
        gc.enable()
        engine_bus.shutdown()
        runtime_bus.shutdown()
    return parts, frames_per_period


def run_send_baseline(frames_per_period: list[int]) -> list[int]:
    """Per-period ns of sending the same number of prebuilt frames, nothing else."""
    sender = can.Bus(interface="virtual", channel="bench-baseline", preserve_timestamps=True)
    receiver = can.Bus(interface="virtual", channel="bench-baseline", preserve_timestamps=True)
    frame = SimFrame.make(0.0, 0xC2, bytearray(8), False)
    samples = []
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for count in frames_per_period:
            start = clock()
            for _ in range(count):
                sender.send(frame)
            samples.append(clock() - start)
            while receiver.recv(0.0) is not None:
                pass
    finally:
        gc.enable()
        sender.shutdown()
        receiver.shutdown()
    return samples


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="fuel-switch-step")
    parser.add_argument("--periods", type=int, default=20_000)
    args = parser.parse_args()
    parts, frames = run_engine(args.scenario, args.periods)
    print(
        f"scenario {args.scenario}: {len(frames)} periods of 25 ms, {np.mean(frames):.2f} frames per period"
    )
    for name, samples in parts.items():
        report(("advance_to " if name == "whole" else "  ") + name, samples)
    report("baseline: only sending the frames", run_send_baseline(frames))
    print("target: advance_to median ≤ 45 µs per 25 ms (200× real time for engine + bus + runtime ≤ 125 µs)")


if __name__ == "__main__":
    main()
