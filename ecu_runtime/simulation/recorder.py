"""Per-step record of a closed-loop run: what the ECU decided beside the engine's ground truth."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ecu_runtime.runtime.afr_task import AfrTask

FIELDS = (
    "t",
    "mode",
    "lambda_reference",
    "lambda_measured",
    "lambda_true",
    "alpha_hat",
    "alpha_true",
    "phi_command",
    "pulse_ms",
    "speed_rpm",
    "regen_true",
)


@dataclass(frozen=True)
class TruthSample:
    alpha: float
    lambda_exhaust: float
    speed_rpm: float
    regen_active: bool


@dataclass
class Trace:
    period_s: float
    t: np.ndarray
    mode: np.ndarray
    lambda_reference: np.ndarray
    lambda_measured: np.ndarray  # NaN where the ECU had no valid λ
    lambda_true: np.ndarray
    alpha_hat: np.ndarray
    alpha_true: np.ndarray
    phi_command: np.ndarray
    pulse_ms: np.ndarray
    speed_rpm: np.ndarray
    regen_true: np.ndarray


class Recorder:
    """A step task (after the AFR task) that fills one preallocated row per step (no allocation
    beyond the row's tuple, one numpy call: ≈ 1 µs of the lockstep budget instead of ≈ 8)."""

    period_steps = 1

    def __init__(self, afr: AfrTask, truth: Callable[[], TruthSample], steps: int, period_s: float) -> None:
        self.afr = afr
        self.truth = truth
        self.period_s = period_s
        self._rows = np.full((steps, len(FIELDS)), np.nan)
        self.count = 0

    def on_step(self, now_s: float) -> None:
        s = self.afr.status
        i = self.count
        if s is None or i >= len(self._rows):
            return
        truth = self.truth()
        self._rows[i] = (
            now_s,
            int(s.mode),
            s.lambda_reference,
            np.nan if s.lambda_measured is None else s.lambda_measured,
            truth.lambda_exhaust,
            s.alpha_hat,
            truth.alpha,
            s.phi_command,
            s.pulse_ms,
            truth.speed_rpm,
            float(truth.regen_active),
        )
        self.count = i + 1

    def trace(self) -> Trace:
        rows = self._rows[: self.count]
        columns = {name: rows[:, j].copy() for j, name in enumerate(FIELDS)}
        columns["mode"] = columns["mode"].astype(np.int64)
        return Trace(period_s=self.period_s, **columns)
