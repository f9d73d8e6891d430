"""Cost of the 25 ms AFR step and of designing the speed table.

Prints µs per step (median, p99, max over many steps) for the whole step (gain lookup + estimator
+ tracker/feed-forward + adaptation + fuel), its parts, and, in the same run for comparison, an
exact redesign at the current speed (two DAREs), which is what the gain table saves every step.
Also the time to design the whole table (must be under 1 s). Run: python bench/control_step.py
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
from bench_timing import report, time_calls

from ecu_runtime import limit_blas_threads
from ecu_runtime.calibration import load_calibration
from ecu_runtime.control.from_calibration import build_controller, speed_design_parameters
from ecu_runtime.control.gain_table import GainTable, design_row

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calibration", default=str(ROOT / "calibrations" / "lean_burn_e85.toml"))
    parser.add_argument("--steps", type=int, default=50_000)
    args = parser.parse_args()
    cal = load_calibration(args.calibration)
    params = speed_design_parameters(cal)

    table_times = []
    for _ in range(5):
        start = time.perf_counter()
        table = GainTable(params)
        table_times.append(time.perf_counter() - start)
    print(
        f"speed table: {len(table.speeds_rpm)} designs; design time median "
        f"{statistics.median(table_times) * 1000:.1f} ms, max {max(table_times) * 1000:.1f} ms"
        " (limit 1000 ms)"
    )

    rng = np.random.default_rng(0)
    # Python floats and bools, as the runtime passes decoded CAN values (numpy scalars are slower)
    lambdas = (1.3 * (1.0 + 0.05 * rng.standard_normal(args.steps))).tolist()
    speeds = (600.0 + 4900.0 * rng.random(args.steps)).tolist()
    regen = ((np.arange(args.steps) // 160) % 10 == 9).tolist()  # 4 s of regeneration every 40 s

    controller = build_controller(cal, table)

    def whole_step(k: int) -> object:
        return controller.step(speeds[k], 5.0, lambdas[k], 1.0 if regen[k] else 1.3, bool(regen[k]))

    time_calls(whole_step, 2000)  # warm-up
    report("whole AFR step", time_calls(whole_step, args.steps))

    gains = table.lookup(1500.0)
    report("  gain lookup (interpolation)", time_calls(lambda k: table.lookup(speeds[k]), args.steps))
    estimator, adapter = controller.estimator, controller.adapter
    report(
        "  estimator predict/update",
        time_calls(lambda k: estimator.step(1 / lambdas[k], 0.77, gains.A, gains.B, gains.Kf), args.steps),
    )
    report(
        "  adaptation step",
        time_calls(lambda k: adapter.step(1 / lambdas[k], 0.05, 0.015, gains.A, gains.B), args.steps),
    )
    report(
        "comparison: exact redesign per step",
        time_calls(lambda k: design_row(params, speeds[k]), max(args.steps // 50, 200)),
    )
    print("budget: one 25 ms period = 25000 µs; requirement: whole step median ≤ 30 µs")


if __name__ == "__main__":
    limit_blas_threads()  # as the commands that design gains do
    main()
