"""Fit the knock calibration's MFB75 estimator and blend map on the virtual engine (calibration runs).

Runs the knock-matrix tests with other seeds than the matrix uses (the scenario seed + 1000 + k),
with the paper's rule and no offset (the KnockIntCA traces do not depend on the method), and fits
for the chosen ``mfb75_method``:

* ``cumulative`` (default: the calibration's method): the ``[knock.cumulative]`` map, a least-squares
  estimator of the true MFB75 from the crossing angles of the cumulative KnockIntCA at ``--fractions``
  and ln(window total), per commanded operating point, over every fired cycle of the test windows;
* ``rule``: ``offset_deg``, the mean of (true - detected) MFB75 over all detected cycles;

then ``blend_map``: class means and spreads of (KnockInt, MFB75 estimate) per operating point, for
the points where every blend had at least ``--min-detections`` cycles with an estimate.

Last, it runs the whole matrix with the fitted calibration on a third set of seeds (seed + 2000 + k),
used by no fit, and prints those figures as a held-out check. Prints the TOML to paste into the
calibration's [knock] section, what it left out and why.
Run: python tools/fit_knock_calibration.py [--calibration FILE] [--scenario knock-matrix]
     [--method rule|cumulative] [--fractions 0.2 0.4 0.6 0.8] [--min-detections 5]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections import defaultdict
from typing import Any

import numpy as np

import hil_sim
from ecu_runtime.calibration import Calibration, load_calibration, with_updates
from ecu_runtime.calibration.knock_section import BlendMapSection, CumulativeMapSection
from ecu_runtime.cli.sim_cmd import DEFAULT_DIESEL_CALIBRATION
from ecu_runtime.knock import BlendSample, fit_blend_map
from ecu_runtime.knock.cumulative import CumulativeMap, CumulativeSample, fit_cumulative_map
from ecu_runtime.knock.from_calibration import cumulative_map_settings
from ecu_runtime.knock.settings import BlendMapSettings, CumulativeMapSettings
from ecu_runtime.simulation.knock_matrix import MatrixTest, matrix_tests, run_matrix, run_test, window_mask
from ecu_runtime.simulation.knock_record import KnockTrace

CALIBRATION_SEED_OFFSET = 1000
VALIDATION_SEED_OFFSET = 2000
DEFAULT_FRACTIONS = (0.2, 0.4, 0.6, 0.8)

OperatingKey = tuple[float, float, float]
"""(speed, main timing, pilot pulse): the blend map's reference point."""


Run = tuple[MatrixTest, KnockTrace, np.ndarray]
"""One calibration test: its settings, the ECU's record, and its fired cycles in the test window."""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calibration", default=str(DEFAULT_DIESEL_CALIBRATION))
    parser.add_argument("--scenario", default="knock-matrix")
    parser.add_argument("--method", choices=("rule", "cumulative"), default=None)
    parser.add_argument("--fractions", type=float, nargs="+", default=list(DEFAULT_FRACTIONS))
    parser.add_argument("--min-detections", type=int, default=5)
    args = parser.parse_args()
    shipped = load_calibration(args.calibration)
    assert shipped.knock is not None, "the calibration needs a [knock] section"
    method = args.method or shipped.knock.mfb75_method
    plain = with_updates(
        shipped, {"knock.mfb75_method": "rule", "knock.offset_deg": 0.0, "knock.blend_map": None}
    )
    scenario = hil_sim.load_scenario(args.scenario)
    m = scenario.matrix
    assert m is not None, f"scenario {args.scenario!r} has no [matrix] section"
    calibration = scenario.model_copy(update={"seed": scenario.seed + CALIBRATION_SEED_OFFSET})
    runs: list[Run] = []
    for k, test in enumerate(matrix_tests(calibration)):
        trace = run_test(plain, calibration, test, k)
        fired = (
            window_mask(trace, m.settle_cycles, m.cycles) & trace.valid & np.isfinite(trace.mfb75_true_deg)
        )
        runs.append((test, trace, fired))

    updates: dict[str, Any] = {"knock.mfb75_method": method}
    if method == "cumulative":
        knock = plain.knock
        assert knock is not None
        fitted = fit_cumulative_map(
            _cumulative_samples(runs, knock.load_imep_bar), knock.window_start_deg, tuple(args.fractions)
        )
        cumulative = CumulativeMapSection.model_validate(_section_data(fitted))
        estimator = CumulativeMap(
            cumulative_map_settings(cumulative), knock.window_start_deg, knock.window_end_deg
        )
        estimates = [_estimates(estimator, test, trace, knock.load_imep_bar) for test, trace, _ in runs]
        updates["knock.cumulative"] = cumulative.model_dump()
        cycles = sum(int(fired.sum()) for _, _, fired in runs)
        header = f"# {cycles} fired cycles at {len(cumulative.points)} operating points"
    else:
        errors = np.concatenate([tr.mfb75_true_deg[f] - tr.mfb75_estimate_deg[f] for _, tr, f in runs])
        errors = errors[np.isfinite(errors)]
        offset = round(float(errors.mean()), 2) if errors.size else 0.0
        estimates = [trace.mfb75_estimate_deg + offset for _, trace, _ in runs]
        updates["knock.offset_deg"] = offset
        header = f"# {errors.size} detected cycles; mean (true - detected) MFB75 = {offset:+.2f} deg"

    blend_map, left_out = _fit_blend(runs, estimates, m.biodiesel_percent, args.min_detections)
    updates["knock.blend_map"] = None if blend_map is None else blend_map.model_dump()

    print(
        "# fitted by python tools/fit_knock_calibration.py on calibration runs "
        f"(matrix seeds + {CALIBRATION_SEED_OFFSET}):"
    )
    print(header)
    for key, per_class in left_out:
        print(f"# left out of the blend map (too few estimates per class): {key}: {per_class}")
    print(_held_out(with_updates(shipped, updates), scenario))
    print(f'mfb75_method = "{method}"')
    if method == "rule":
        print(f"offset_deg = {updates['knock.offset_deg']:.2f}")
    else:
        print(_toml("knock.cumulative", updates["knock.cumulative"]))
    if blend_map is not None:
        print(_toml("knock.blend_map", updates["knock.blend_map"]))


def _cumulative_samples(runs: list[Run], load_imep_bar: float) -> list[CumulativeSample]:
    """Every fired cycle of the test windows, labelled with its true MFB75."""
    out = []
    for test, trace, fired in runs:
        i = test.injection
        out += [
            CumulativeSample(
                test.speed_rpm,
                load_imep_bar,
                i.main_timing_deg_btdc,
                i.pilot_pulse_ms,
                trace.knock_int_ca[j],
                float(trace.mfb75_true_deg[j]),
            )
            for j in np.flatnonzero(fired)
        ]
    return out


def _fit_blend(
    runs: list[Run], estimates: list[np.ndarray], blends: tuple[float, ...], min_detections: int
) -> tuple[BlendMapSection | None, list[tuple[OperatingKey, dict[float, int]]]]:
    """Blend map from (KnockInt, MFB75 estimate) at the points with enough estimates per class."""
    samples: dict[OperatingKey, list[tuple[float, float, float]]] = defaultdict(list)
    for (test, trace, fired), estimate in zip(runs, estimates, strict=True):
        use = fired & np.isfinite(estimate) & np.isfinite(trace.knock_int)
        i = test.injection
        samples[(test.speed_rpm, i.main_timing_deg_btdc, i.pilot_pulse_ms)] += [
            (float(trace.knock_int[j]), float(estimate[j]), test.biodiesel_percent / 100.0)
            for j in np.flatnonzero(use)
        ]
    usable, left_out = [], []
    for key, rows in samples.items():
        per_class = {b: sum(1 for r in rows if math.isclose(r[2], b / 100.0)) for b in blends}
        (usable if min(per_class.values()) >= min_detections else left_out).append((key, per_class))
    if not usable:
        return None, left_out
    fitted = fit_blend_map(
        BlendSample(key[0], key[1], key[2], ki, mfb, blend)
        for key, _ in usable
        for ki, mfb, blend in samples[key]
    )
    return BlendMapSection.model_validate(_section_data(fitted)), left_out


def _estimates(
    estimator: CumulativeMap, test: MatrixTest, trace: KnockTrace, load_imep_bar: float
) -> np.ndarray:
    """The fitted estimator's MFB75 for every cycle of one run, as the ECU computes it (NaN: none)."""
    i = test.injection
    out = np.full(trace.cycle.size, math.nan)
    for j in np.flatnonzero(trace.valid):
        value = estimator.mfb75(
            trace.knock_int_ca[j],
            float(trace.speed_rpm[j]),
            load_imep_bar,
            i.main_timing_deg_btdc,
            i.pilot_pulse_ms,
        )
        out[j] = math.nan if value is None else value
    return out


def _held_out(cal: Calibration, scenario: hil_sim.Scenario) -> str:
    """The matrix with the fitted calibration on seeds no fit has seen."""
    seeds = scenario.model_copy(update={"seed": scenario.seed + VALIDATION_SEED_OFFSET})
    result = run_matrix(cal, seeds)
    worst = sorted(result.rows, key=lambda r: -r.mfb75_mad_deg if not math.isnan(r.mfb75_mad_deg) else -1e9)
    lines = [
        f"# held out (seeds + {VALIDATION_SEED_OFFSET}, fitted on none of them): MFB75 MAD worst "
        f"{result.mfb75_mad_deg_max:.2f} deg,",
        f"#   mean {result.mfb75_mad_deg_mean:.2f} deg; estimates in {100 * result.detection_rate:.0f} % "
        f"of cycles; blend accuracy {result.blend_accuracy:.2f}; worst:",
    ]
    lines += [
        f"#   {r.test.blend_name} {r.test.speed_rpm:g} rpm {r.test.injection_label}: "
        f"MAD {r.mfb75_mad_deg:.2f} deg"
        for r in worst[:3]
    ]
    return "\n".join(lines)


def _toml(table: str, content: dict) -> str:
    lines = [f"[{table}]"]
    lines += [f"{k} = {_value(v)}" for k, v in content.items() if k != "points"]
    for point in content["points"]:
        lines.append(f"[[{table}.points]]")
        lines += [f"{k} = {_value(v)}" for k, v in point.items()]
    return "\n".join(lines)


def _section_data(fitted: BlendMapSettings | CumulativeMapSettings) -> dict[str, Any]:
    """A fitted map as the data of its calibration section, rounded as printed."""
    return _rounded(dataclasses.asdict(fitted))


def _rounded(value: Any) -> Any:
    """Floats to 4 decimals, as printed: the held-out check runs on exactly the printed numbers."""
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_rounded(v) for v in value]
    return round(value, 4) if isinstance(value, float) else value


def _value(value: object) -> str:
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    return repr(value) if isinstance(value, float) else str(value)


if __name__ == "__main__":
    main()
