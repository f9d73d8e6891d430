"""Closed-loop figures of merit from a recorded run (the paper's Section 3.5.3 and Table 3-4).

Definitions (docs/simulation.md has the reasoning):
- `fuel_switch_s`: the first sample where the true α leaves its initial value by more than 0.5 %.
- `alpha_reach_time_s`: from the fuel switch until |α̂ − α|/α first comes within 2 %.
- `alpha_settle_time_s`: from the fuel switch until |α̂ − α|/α ≤ 2 % for good (None if never).
- `alpha_error_mad`: mean |α̂ − α| while the task runs (INIT excluded); None, like the λ MADs,
  for a run without such samples.
- `lambda_mad`: mean |λ_true − λ_reference| in OPEN_LOOP and REGEN, excluding the inhibit window
  after each open/closed-loop transition; `lambda_mad_regen` the same over REGEN only.
- `alpha_bias_pct`: mean (α̂ − α)/α over the last 20 % of the run, in %.
- `alpha_deviation_after_settle_pct`: the largest |α̂ − α|/α after settling, in %.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ecu_runtime.runtime.modes import Mode
from ecu_runtime.simulation.recorder import Trace

SWITCH_THRESHOLD = 0.005
SETTLE_BAND = 0.02


@dataclass(frozen=True)
class Metrics:
    fuel_switch_s: float | None
    alpha_reach_time_s: float | None
    alpha_settle_time_s: float | None
    alpha_error_mad: float | None
    alpha_bias_pct: float
    alpha_deviation_after_settle_pct: float | None
    lambda_mad: float | None
    lambda_mad_regen: float | None
    regenerations: int
    limp_time_s: float
    deadline_misses: int
    sim_speed_x: float | None

    def as_dict(self) -> dict:
        return asdict(self)


def fuel_switch_index(alpha_true: np.ndarray) -> int | None:
    moved = np.flatnonzero(np.abs(alpha_true - alpha_true[0]) > SWITCH_THRESHOLD * alpha_true[0])
    return int(moved[0]) if moved.size else None


def relative_alpha_error(trace: Trace) -> np.ndarray:
    return np.abs(trace.alpha_hat - trace.alpha_true) / trace.alpha_true


def reach_index(trace: Trace, switch: int) -> int | None:
    """First sample at or after the switch with the relative α error within the 2 % band."""
    inside = np.flatnonzero(relative_alpha_error(trace)[switch:] <= SETTLE_BAND)
    return switch + int(inside[0]) if inside.size else None


def settle_index(trace: Trace, switch: int) -> int | None:
    """First sample after which the relative α error stays within the 2 % band."""
    error = relative_alpha_error(trace)
    outside = np.flatnonzero(error[switch:] > SETTLE_BAND)
    if outside.size == 0:
        return switch
    last = switch + int(outside[-1])
    return last + 1 if last + 1 < len(error) else None


def transition_mask(trace: Trace, window_s: float) -> np.ndarray:
    """True on samples inside the window after an open/closed-loop transition."""
    closed = trace.mode == int(Mode.REGEN)
    edges = np.flatnonzero(closed[1:] != closed[:-1]) + 1
    mask = np.zeros(len(trace.t), dtype=bool)
    for edge in edges:
        mask |= (trace.t >= trace.t[edge]) & (trace.t < trace.t[edge] + window_s)
    return mask


def compute_metrics(
    trace: Trace, inhibit_window_s: float, deadline_misses: int, sim_speed_x: float | None
) -> Metrics:
    running = trace.mode != int(Mode.INIT)
    controlled = np.isin(trace.mode, (int(Mode.OPEN_LOOP), int(Mode.REGEN))) & ~transition_mask(
        trace, inhibit_window_s
    )
    regen = controlled & (trace.mode == int(Mode.REGEN))
    lambda_error = np.abs(trace.lambda_true - trace.lambda_reference)
    relative = (trace.alpha_hat - trace.alpha_true) / trace.alpha_true
    tail = slice(int(0.8 * len(trace.t)), None)
    switch = fuel_switch_index(trace.alpha_true)
    settled = settle_index(trace, switch) if switch is not None else None
    reached = reach_index(trace, switch) if switch is not None else None
    closed = trace.mode == int(Mode.REGEN)
    return Metrics(
        fuel_switch_s=None if switch is None else float(trace.t[switch]),
        alpha_reach_time_s=None if reached is None else float(trace.t[reached] - trace.t[switch]),
        alpha_settle_time_s=None if settled is None else float(trace.t[settled] - trace.t[switch]),
        alpha_error_mad=_mean(np.abs(trace.alpha_hat - trace.alpha_true)[running]),
        alpha_bias_pct=float(100.0 * np.mean(relative[tail])),
        alpha_deviation_after_settle_pct=(
            None if settled is None else float(100.0 * np.max(np.abs(relative[settled:]), initial=0.0))
        ),
        lambda_mad=_mean(lambda_error[controlled]),
        lambda_mad_regen=_mean(lambda_error[regen]),
        regenerations=int(np.count_nonzero(closed[1:] & ~closed[:-1])),
        limp_time_s=float(np.count_nonzero(trace.mode == int(Mode.LIMP)) * trace.period_s),
        deadline_misses=deadline_misses,
        sim_speed_x=sim_speed_x,
    )


def _mean(values: np.ndarray) -> float | None:
    """None for a run with no such samples (a knock run that ends in INIT, a run without REGEN)."""
    return float(np.mean(values)) if values.size else None
