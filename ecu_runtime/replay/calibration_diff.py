"""Two replays of one log under two calibrations, compared release by release.

A calibration change is judged on what the runtime decided at the same releases with the same
inputs, so both traces come from replays that followed the log the same way (the same releases);
each release of the new replay is paired with the baseline's at the same time. Commands count as
equal when every commanded field is equal at the resolution it goes on the bus with (the caller
gives those, from the contract), so a difference the bus cannot carry is no difference; the
|Δα̂| and |Δ pulse| figures are of the unquantised values.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ecu_runtime.replay.comparison import mode_runs, pair_nearest
from ecu_runtime.runtime.modes import Mode
from ecu_runtime.simulation.recorder import Trace

COMMAND_FIELDS = ("mode", "pulse_ms", "fuel_mg", "phi_command")
"""The trace fields a command consists of (INJECTOR_CMD's signals)."""


@dataclass(frozen=True)
class ModeDifference:
    t_s: float
    """Release time of the first release whose modes differ."""
    new: str
    baseline: str


@dataclass(frozen=True)
class CalibrationDiff:
    releases_compared: int
    commands_equal: float
    """Fraction of the paired releases whose commands are equal (to their resolutions)."""
    first_command_difference_s: float | None
    alpha_hat_max_abs_diff: float | None
    alpha_hat_mean_abs_diff: float | None
    pulse_max_abs_diff_ms: float | None
    pulse_mean_abs_diff_ms: float | None
    new_mode_runs: list[list[Any]]
    """The new replay's modes, run-length: [mode, start s, duration s] per run."""
    baseline_mode_runs: list[list[Any]]
    same_mode_sequence: bool
    first_mode_difference: ModeDifference | None
    new_limp_s: float
    baseline_limp_s: float
    modes_not_in_baseline: list[str]
    """Modes the new replay enters that the baseline's never does."""

    @property
    def limp_increase_s(self) -> float:
        return self.new_limp_s - self.baseline_limp_s


def compare_calibrations(new: Trace, baseline: Trace, resolution: Mapping[str, float]) -> CalibrationDiff:
    """`new` against `baseline`, release by release; `resolution` holds the bus resolution of the
    commanded fields that have one (`COMMAND_FIELDS`; a field without is compared exactly)."""
    i_new, i_base = pair_nearest(new.t, baseline.t, min(new.period_s, baseline.period_s) / 2)
    same = np.ones(len(i_new), dtype=bool)
    for name in COMMAND_FIELDS:
        same &= _equal(getattr(new, name)[i_new], getattr(baseline, name)[i_base], resolution.get(name))
    differing = np.flatnonzero(~same)
    modes_new, modes_base = new.mode[i_new], baseline.mode[i_base]
    mode_differs = np.flatnonzero(modes_new != modes_base)
    first_mode = None
    if len(mode_differs):
        k = mode_differs[0]
        first_mode = ModeDifference(
            float(new.t[i_new[k]]), Mode(int(modes_new[k])).name, Mode(int(modes_base[k])).name
        )
    alpha = _abs_diff(new.alpha_hat[i_new], baseline.alpha_hat[i_base])
    pulse = _abs_diff(new.pulse_ms[i_new], baseline.pulse_ms[i_base])
    new_runs, base_runs = run_lengths(new), run_lengths(baseline)
    entered = {run[0] for run in base_runs}
    return CalibrationDiff(
        releases_compared=len(i_new),
        commands_equal=float(same.mean()) if len(same) else 0.0,
        first_command_difference_s=float(new.t[i_new[differing[0]]]) if len(differing) else None,
        alpha_hat_max_abs_diff=_max(alpha),
        alpha_hat_mean_abs_diff=_mean(alpha),
        pulse_max_abs_diff_ms=_max(pulse),
        pulse_mean_abs_diff_ms=_mean(pulse),
        new_mode_runs=new_runs,
        baseline_mode_runs=base_runs,
        same_mode_sequence=[r[0] for r in new_runs] == [r[0] for r in base_runs],
        first_mode_difference=first_mode,
        new_limp_s=limp_time_s(new),
        baseline_limp_s=limp_time_s(baseline),
        modes_not_in_baseline=sorted({run[0] for run in new_runs} - entered),
    )


def run_lengths(trace: Trace) -> list[list[Any]]:
    """The trace's modes as [mode, start s, duration s] runs (to the microsecond: on the period's grid)."""
    names, starts = mode_runs(trace.t, trace.mode)
    if not names:
        return []
    ends = np.append(starts[1:], trace.t[-1] + trace.period_s)
    return [
        [name, float(start), float(end - start)] for name, start, end in zip(names, starts, ends, strict=True)
    ]


def limp_time_s(trace: Trace) -> float:
    return float(np.count_nonzero(trace.mode == int(Mode.LIMP)) * trace.period_s)


def _equal(a: np.ndarray, b: np.ndarray, resolution: float | None) -> np.ndarray:
    """Equal where both are the same on the resolution's grid (exactly without one), or both NaN."""
    if resolution is not None:
        a, b = np.round(a / resolution), np.round(b / resolution)
    return (a == b) | (np.isnan(a) & np.isnan(b))


def _abs_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    diff = np.abs(a - b)
    return diff[np.isfinite(diff)]


def _max(values: np.ndarray) -> float | None:
    return float(values.max()) if len(values) else None


def _mean(values: np.ndarray) -> float | None:
    return float(values.mean()) if len(values) else None
