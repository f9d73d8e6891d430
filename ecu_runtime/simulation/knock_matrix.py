"""The knock test matrix (Tables 4-2 and 4-3): blend × speed × injection, one closed-loop run each.

Every test is a fresh lockstep run of the scenario's diesel engine with the bench-set injection of
that test, and the ECU calibrated with the operating point it commands (the knock section's
timing and pilot). After ``settle_cycles`` the next ``cycles`` cycles are the test's window: its
MFB75 statistics (Table 4-2), its mean KnockInt (Table 4-3), and whether the ECU's smoothed blend
class at the end of the window is the blend in the rail (``blend_accuracy``). Test k uses the
scenario's seed + k, so a test does not share noise with another.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

import hil_sim
from ecu_runtime.calibration import Calibration, with_updates
from ecu_runtime.simulation.knock_record import KnockTrace, knock_stats
from ecu_runtime.simulation.lockstep import run_scenario

WINDOW_MARGIN_CYCLES = 1  # one more cycle, so the window's last result is in before the run ends


@dataclass(frozen=True)
class MatrixTest:
    speed_rpm: float
    biodiesel_percent: float
    injection: hil_sim.scenario.MatrixInjection

    @property
    def blend_name(self) -> str:
        return f"B{self.biodiesel_percent:g}"

    @property
    def injection_label(self) -> str:
        i = self.injection
        pilot = "0/0"
        if i.pilot_timing_deg_btdc is not None:
            pilot = f"{i.pilot_timing_deg_btdc:g}/{i.pilot_pulse_ms:g}"
        return f"pilot {pilot}, main {i.main_timing_deg_btdc:g}/{i.main_pulse_ms:g}"


@dataclass(frozen=True)
class MatrixRow:
    test: MatrixTest
    cycles: int
    detected_cycles: int
    mfb75_true_mean_deg: float
    mfb75_estimate_mean_deg: float
    mfb75_mad_deg: float
    knock_int_mean: float
    blend_estimate_percent: float
    blend_class: str | None
    blend_right: bool

    def as_dict(self) -> dict[str, object]:
        i = self.test.injection
        return {
            "fuel": self.test.blend_name,
            "speed_rpm": self.test.speed_rpm,
            "main_timing_deg_btdc": i.main_timing_deg_btdc,
            "main_pulse_ms": i.main_pulse_ms,
            "pilot_timing_deg_btdc": i.pilot_timing_deg_btdc,
            "pilot_pulse_ms": i.pilot_pulse_ms,
            "cycles": self.cycles,
            "detected_cycles": self.detected_cycles,
            "mfb75_true_mean_deg": self.mfb75_true_mean_deg,
            "mfb75_estimate_mean_deg": self.mfb75_estimate_mean_deg,
            "mfb75_mad_deg": self.mfb75_mad_deg,
            "knock_int_mean": self.knock_int_mean,
            "blend_estimate_percent": self.blend_estimate_percent,
            "blend_class": self.blend_class,
            "blend_right": self.blend_right,
        }


@dataclass(frozen=True)
class MatrixResult:
    scenario: str
    rows: tuple[MatrixRow, ...]
    wall_time_s: float

    @property
    def mfb75_mad_deg_max(self) -> float:
        return _nan_safe(max, [r.mfb75_mad_deg for r in self.rows])

    @property
    def mfb75_mad_deg_mean(self) -> float:
        return _nan_safe(lambda v: sum(v) / len(v), [r.mfb75_mad_deg for r in self.rows])

    @property
    def blend_accuracy(self) -> float:
        return sum(r.blend_right for r in self.rows) / len(self.rows)

    @property
    def detection_rate(self) -> float:
        return sum(r.detected_cycles for r in self.rows) / sum(r.cycles for r in self.rows)


def _nan_safe(reduce: Callable[[list[float]], float], values: list[float]) -> float:
    """NaN if any condition has no estimate at all: an undetected condition is not a good one."""
    return math.nan if any(math.isnan(v) for v in values) else float(reduce(values))


def matrix_tests(scenario: hil_sim.Scenario) -> list[MatrixTest]:
    m = scenario.matrix
    if m is None:
        raise ValueError(f"scenario {scenario.name!r} has no [matrix] section")
    return [
        MatrixTest(speed, blend, injection)
        for injection in m.injections
        for speed in m.speeds_rpm
        for blend in m.biodiesel_percent
    ]


def scenario_for(scenario: hil_sim.Scenario, test: MatrixTest, index: int) -> hil_sim.Scenario:
    """The scenario of one test: its speed, blend and bench injection, long enough for its window."""
    m, diesel = scenario.matrix, scenario.diesel
    assert m is not None and diesel is not None
    i = test.injection
    cycles = m.settle_cycles + m.cycles + WINDOW_MARGIN_CYCLES
    return scenario.model_copy(
        update={
            "name": f"{scenario.name}[{index}]",
            "seed": scenario.seed + index,
            "duration_s": cycles * 120.0 / test.speed_rpm,
            "profile": (scenario.profile[0].model_copy(update={"speed_rpm": test.speed_rpm}),),
            "diesel": diesel.model_copy(
                update={
                    "biodiesel_percent": test.biodiesel_percent,
                    "blend_steps": (),
                    "main_timing_deg_btdc": i.main_timing_deg_btdc,
                    "main_pulse_ms": i.main_pulse_ms,
                    "pilot_timing_deg_btdc": i.pilot_timing_deg_btdc,
                    "pilot_pulse_ms": i.pilot_pulse_ms,
                }
            ),
            "matrix": None,
        }
    )


def commanded(cal: Calibration, test: MatrixTest) -> Calibration:
    """The calibration with the operating point this test commands."""
    i = test.injection
    return with_updates(
        cal, {"knock.main_timing_deg_btdc": i.main_timing_deg_btdc, "knock.pilot_pulse_ms": i.pilot_pulse_ms}
    )


def run_test(cal: Calibration, scenario: hil_sim.Scenario, test: MatrixTest, index: int) -> KnockTrace:
    result = run_scenario(commanded(cal, test), scenario_for(scenario, test, index))
    if result.knock is None:
        raise ValueError("the matrix needs a calibration with a [knock] section")
    return result.knock


def window_mask(trace: KnockTrace, settle_cycles: int, cycles: int) -> np.ndarray:
    window = np.zeros(trace.cycle.size, dtype=bool)
    window[settle_cycles : settle_cycles + cycles] = True
    return window


def row_of(test: MatrixTest, trace: KnockTrace, settle_cycles: int, cycles: int) -> MatrixRow:
    window = window_mask(trace, settle_cycles, cycles)
    stats = knock_stats(trace, window)
    last = np.flatnonzero(window)[-1] if window.any() else None
    blend = math.nan if last is None else float(trace.blend_estimate[last])
    blend_class = None if last is None or math.isnan(trace.blend_class[last]) else trace.blend_class[last]
    return MatrixRow(
        test=test,
        cycles=stats.cycles,
        detected_cycles=stats.detected_cycles,
        mfb75_true_mean_deg=stats.mfb75_true_mean_deg,
        mfb75_estimate_mean_deg=stats.mfb75_estimate_mean_deg,
        mfb75_mad_deg=stats.mfb75_mad_deg,
        knock_int_mean=stats.knock_int_mean,
        blend_estimate_percent=100.0 * blend,
        blend_class=None if blend_class is None else f"B{100 * blend_class:g}",
        blend_right=blend_class is not None and math.isclose(100 * blend_class, test.biodiesel_percent),
    )


def run_matrix(cal: Calibration, scenario: hil_sim.Scenario) -> MatrixResult:
    started = time.perf_counter()
    m = scenario.matrix
    assert m is not None
    rows = tuple(
        row_of(test, run_test(cal, scenario, test, k), m.settle_cycles, m.cycles)
        for k, test in enumerate(matrix_tests(scenario))
    )
    return MatrixResult(scenario.name, rows, time.perf_counter() - started)
