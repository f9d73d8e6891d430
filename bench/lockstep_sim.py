"""Closed-loop simulation speed (`sim_speed_x`): the lockstep bus against python-can's virtual bus.

Runs the same scenario and seed alternately on both transports, several times, and prints the
simulated-seconds-per-wall-second of each run (median, worst, best) and the per-25 ms-step wall
time; the two transports give identical numbers (tested), so the ratio is the transport's cost.
Prints figures, never gates. Run: python bench/lockstep_sim.py [--scenario NAME] [--runs N]
"""

from __future__ import annotations

import argparse
import gc

import numpy as np

from ecu_runtime import limit_blas_threads
from ecu_runtime.calibration import load_calibration
from ecu_runtime.cli.sim_cmd import DEFAULT_CALIBRATION
from ecu_runtime.simulation.lockstep import run_scenario
from ecu_runtime.simulation.transports import TRANSPORTS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="fuel-switch-step")
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()
    cal = load_calibration(DEFAULT_CALIBRATION)
    speeds: dict[str, list[float]] = {t: [] for t in TRANSPORTS}
    steps = None
    for _ in range(args.runs):
        for transport in TRANSPORTS:
            gc.collect()
            result = run_scenario(cal, args.scenario, transport=transport)
            speeds[transport].append(result.metrics.sim_speed_x)
            steps = len(result.trace.t)
    assert steps is not None
    print(f"scenario {args.scenario}: {steps} steps of 25 ms per run, {args.runs} runs per transport")
    for transport, xs in speeds.items():
        x = np.asarray(xs)
        step_us = 25_000.0 / x
        print(
            f"{transport:<9} sim_speed_x median {np.median(x):6.1f}  worst {x.min():6.1f}"
            f"  best {x.max():6.1f}   per step median {np.median(step_us):6.1f} µs"
            f"  worst {step_us.max():6.1f} µs"
        )
    ratio = np.median(speeds["lockstep"]) / np.median(speeds["virtual"])
    print(f"lockstep / virtual speed ratio (medians): {ratio:.2f}")


if __name__ == "__main__":
    limit_blas_threads()  # as the commands that design gains do
    main()
