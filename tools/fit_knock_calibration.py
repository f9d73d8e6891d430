"""Fit the knock calibration's MFB75 offset and blend map on the virtual engine (calibration runs).

Runs the knock-matrix tests with other seeds than the matrix uses (the scenario seed + 1000 + k),
with the calibration's threshold and ratio and no offset, and fits:

* ``offset_deg``: the mean of (true − detected) MFB75 over all detected cycles, the offset map of
  the paper's future work reduced to one number (the conditions differ in timing, not in load);
* ``blend_map``: class means and spreads of (KnockInt, MFB75 + offset) per operating point, for
  the points where every blend had at least ``--min-detections`` detected cycles.

Prints the TOML to paste into the calibration's [knock] section, and what it left out and why.
Run: python tools/fit_knock_calibration.py [--calibration FILE] [--scenario knock-matrix]
"""

from __future__ import annotations

import argparse
import math
from collections import defaultdict

import numpy as np

import hil_sim
from ecu_runtime.calibration import load_calibration, with_updates
from ecu_runtime.cli.sim_cmd import DEFAULT_DIESEL_CALIBRATION
from ecu_runtime.knock import BlendSample, fit_blend_map
from ecu_runtime.simulation.knock_matrix import matrix_tests, run_test, window_mask

CALIBRATION_SEED_OFFSET = 1000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calibration", default=str(DEFAULT_DIESEL_CALIBRATION))
    parser.add_argument("--scenario", default="knock-matrix")
    parser.add_argument("--min-detections", type=int, default=5)
    args = parser.parse_args()
    cal = with_updates(load_calibration(args.calibration), {"knock.offset_deg": 0.0, "knock.blend_map": None})
    scenario = hil_sim.load_scenario(args.scenario)
    scenario = scenario.model_copy(update={"seed": scenario.seed + CALIBRATION_SEED_OFFSET})
    m = scenario.matrix
    assert m is not None
    errors: list[float] = []
    samples: dict[tuple[float, float, float], list[tuple[float, float, float]]] = defaultdict(list)
    for k, test in enumerate(matrix_tests(scenario)):
        trace = run_test(cal, scenario, test, k)
        window = window_mask(trace, m.settle_cycles, m.cycles)
        detected = window & np.isfinite(trace.mfb75_estimate_deg) & np.isfinite(trace.mfb75_true_deg)
        errors += list(trace.mfb75_true_deg[detected] - trace.mfb75_estimate_deg[detected])
        i = test.injection
        key = (test.speed_rpm, i.main_timing_deg_btdc, i.pilot_pulse_ms)
        samples[key] += [
            (trace.knock_int[j], trace.mfb75_estimate_deg[j], test.biodiesel_percent / 100.0)
            for j in np.flatnonzero(detected)
        ]
    offset = float(np.mean(errors)) if errors else 0.0
    usable, left_out = [], []
    for key, rows in samples.items():
        per_class = {b: sum(1 for r in rows if math.isclose(r[2], b / 100.0)) for b in m.biodiesel_percent}
        (usable if min(per_class.values()) >= args.min_detections else left_out).append((key, per_class))
    fitted = (
        fit_blend_map(
            BlendSample(key[0], key[1], key[2], ki, mfb + offset, blend)
            for key, _ in usable
            for ki, mfb, blend in samples[key]
        )
        if usable
        else None
    )
    print(f"# {len(errors)} detected cycles; mean (true - detected) MFB75 = {offset:+.2f} deg")
    for key, per_class in left_out:
        print(f"# left out of the blend map (too few detections per class): {key}: {per_class}")
    print(f"offset_deg = {offset:.2f}")
    if fitted is not None:
        print(_toml(fitted.model_dump()))


def _toml(blend_map: dict) -> str:
    lines = ["[knock.blend_map]"]
    for key in ("classes", "speed_scale_rpm", "main_timing_scale_deg", "pilot_pulse_scale_ms"):
        lines.append(f"{key} = {_value(blend_map[key])}")
    for point in blend_map["points"]:
        lines.append("[[knock.blend_map.points]]")
        lines += [f"{k} = {_value(v)}" for k, v in point.items()]
    return "\n".join(lines)


def _value(value: object) -> str:
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    return repr(round(value, 4)) if isinstance(value, float) else str(value)


if __name__ == "__main__":
    main()
