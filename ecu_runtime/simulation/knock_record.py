"""Per-cycle record of the knock task beside the engine's combustion truth, and its statistics.

The ECU's results (ECU_KNOCK's content) arrive in cycle order; the engine's truth is one entry per
injection with the same 12-bit cycle counter. Both are unwrapped to a running cycle number and
joined on it, so a lost or invalid cycle stays in the record as invalid.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ecu_runtime.knock import KnockResult

CYCLE_MODULUS = 4096


class KnockRecorder:
    """`on_result` for the knock task: keeps what the plots and statistics need of each cycle."""

    def __init__(self, keep_traces: int = 4) -> None:
        self.results: list[KnockResult] = []
        self.received_s: list[float] = []
        self.keep_traces = keep_traces

    def on_result(self, result: KnockResult, now_s: float) -> None:
        self.results.append(result)
        self.received_s.append(now_s)


@dataclass(frozen=True)
class KnockTrace:
    """Cycle by cycle, joined on the cycle number (NaN where the ECU or the engine has nothing)."""

    cycle: np.ndarray
    t_s: np.ndarray
    valid: np.ndarray
    mfb75_estimate_deg: np.ndarray
    mfb75_true_deg: np.ndarray
    knock_int: np.ndarray
    blend_estimate: np.ndarray  # smoothed biodiesel fraction after the cycle
    blend_class: np.ndarray  # smoothed class as a fraction (0, 0.5, 1), NaN before any
    blend_true: np.ndarray
    speed_rpm: np.ndarray
    knock_int_ca: np.ndarray
    """KnockIntCA per cycle (rows) and degree from ``first_deg`` (columns); NaN rows where invalid.
    What the calibration fit reads, so it fits on exactly what the ECU computed."""
    first_deg: int


def _unwrap(counters: Sequence[int]) -> list[int]:
    out, base, last = [], 0, None
    for c in counters:
        if last is not None and c < last:
            base += CYCLE_MODULUS
        out.append(base + c)
        last = c
    return out


def join(results: Sequence[KnockResult], truths: Sequence) -> KnockTrace:
    """`truths`: the engine's per-cycle truth (cycle, t_s, speed_rpm, biodiesel_fraction, ...,
    true_mfb75_deg), as ``hil_sim.model.diesel_cylinder.CycleTruth``."""
    by_cycle = dict(zip(_unwrap([r.cycle for r in results]), results, strict=True))
    numbers = _unwrap([t.cycle for t in truths])
    nan = math.nan
    rows = []
    for number, truth in zip(numbers, truths, strict=True):
        r = by_cycle.get(number)
        rows.append(
            (
                number,
                truth.t_s,
                r is not None and r.valid,
                nan if r is None or r.mfb75_deg is None else r.mfb75_deg,
                truth.true_mfb75_deg,
                nan if r is None or r.knock_int is None else r.knock_int,
                nan if r is None or r.blend_fraction is None else r.blend_fraction,
                nan if r is None or r.blend_class is None else float(r.blend_class[1:]) / 100.0,
                truth.biodiesel_fraction,
                truth.speed_rpm,
            )
        )
    columns = list(zip(*rows, strict=True)) if rows else [()] * 10
    arrays = [np.asarray(c, dtype=float) for c in columns]
    arrays[2] = arrays[2].astype(bool)
    valid = [r for r in results if r.valid]
    first_deg = valid[0].first_deg if valid else 0
    bins = max((r.knock_int_ca.size for r in valid), default=0)
    per_degree = np.full((len(numbers), bins), math.nan)
    for row, number in enumerate(numbers):
        r = by_cycle.get(number)
        if r is not None and r.valid:
            per_degree[row, : r.knock_int_ca.size] = r.knock_int_ca
    return KnockTrace(*arrays, knock_int_ca=per_degree, first_deg=first_deg)


@dataclass(frozen=True)
class KnockStats:
    cycles: int
    valid_cycles: int
    detected_cycles: int
    mfb75_true_mean_deg: float
    mfb75_estimate_mean_deg: float
    mfb75_mad_deg: float
    """Mean |estimate − truth| over the cycles where both exist."""
    knock_int_mean: float

    def as_dict(self) -> dict[str, float | int]:
        return dict(vars(self))


def knock_stats(trace: KnockTrace, select: np.ndarray | None = None) -> KnockStats:
    """Statistics of the cycles in `select` (all by default), as Tables 4-2 and 4-3 report them."""
    sel = np.ones(trace.cycle.size, dtype=bool) if select is None else select
    est, true = trace.mfb75_estimate_deg[sel], trace.mfb75_true_deg[sel]
    both = np.isfinite(est) & np.isfinite(true)
    knock = trace.knock_int[sel]
    return KnockStats(
        cycles=int(sel.sum()),
        valid_cycles=int(trace.valid[sel].sum()),
        detected_cycles=int(np.isfinite(est).sum()),
        mfb75_true_mean_deg=_mean(true[np.isfinite(true)]),
        mfb75_estimate_mean_deg=_mean(est[np.isfinite(est)]),
        mfb75_mad_deg=_mean(np.abs(est[both] - true[both])),
        knock_int_mean=_mean(knock[np.isfinite(knock)]),
    )


def _mean(values: np.ndarray) -> float:
    return float(values.mean()) if values.size else math.nan
