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
    """A step task (after the AFR task) that fills preallocated arrays; no allocation per step."""

    period_steps = 1

    def __init__(self, afr: AfrTask, truth: Callable[[], TruthSample], steps: int, period_s: float) -> None:
        self.afr = afr
        self.truth = truth
        self.period_s = period_s
        self._data = {name: np.full(steps, np.nan) for name in FIELDS}
        self.count = 0

    def on_step(self, now_s: float) -> None:
        s = self.afr.status
        i = self.count
        if s is None or i >= len(self._data["t"]):
            return
        truth = self.truth()
        row = self._data
        row["t"][i] = now_s
        row["mode"][i] = int(s.mode)
        row["lambda_reference"][i] = s.lambda_reference
        row["lambda_measured"][i] = np.nan if s.lambda_measured is None else s.lambda_measured
        row["lambda_true"][i] = truth.lambda_exhaust
        row["alpha_hat"][i] = s.alpha_hat
        row["alpha_true"][i] = truth.alpha
        row["phi_command"][i] = s.phi_command
        row["pulse_ms"][i] = s.pulse_ms
        row["speed_rpm"][i] = truth.speed_rpm
        row["regen_true"][i] = float(truth.regen_active)
        self.count = i + 1

    def trace(self) -> Trace:
        n = self.count
        columns = {name: self._data[name][:n].copy() for name in FIELDS}
        columns["mode"] = columns["mode"].astype(np.int64)
        return Trace(period_s=self.period_s, **columns)
