"""Per-step record of a closed-loop run: what the ECU decided beside the engine's ground truth.

The truth comes from the caller (`lockstep_world.engine_truth` for the virtual engine, `no_truth`
for a replay), so this compiled per-step module imports no virtual engine."""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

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
    "ecu_speed_rpm",
    "ecu_air_g_per_s",
    "lambda_estimate",
    "ethanol_percent",
    "fuel_mg",
    "speed_valid",
    "maf_valid",
    "lambda_valid",
    "adaptation_active",
)


class TruthSample(NamedTuple):
    alpha: float
    lambda_exhaust: float
    speed_rpm: float
    regen_active: bool


NO_TRUTH = TruthSample(alpha=math.nan, lambda_exhaust=math.nan, speed_rpm=math.nan, regen_active=False)


def no_truth() -> TruthSample:
    """For a run without ground truth (a replay fills it in from the log afterwards)."""
    return NO_TRUTH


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
    speed_rpm: np.ndarray  # the virtual engine's true speed; a replay's logged ENGINE_SPEED
    regen_true: np.ndarray
    ecu_speed_rpm: np.ndarray  # the speed the ECU's step used (measured, else held)
    ecu_air_g_per_s: np.ndarray  # the air it used (MAF, else its speed-density estimate)
    lambda_estimate: np.ndarray  # the Kalman estimate of the sensor's λ
    ethanol_percent: np.ndarray  # the fuel's ethanol content from α̂
    fuel_mg: np.ndarray  # the commanded fuel mass per injection
    speed_valid: np.ndarray  # 1 where the step's input was valid, else 0
    maf_valid: np.ndarray
    lambda_valid: np.ndarray
    adaptation_active: np.ndarray  # 1 where α̂ adapted in the step


_ROW = struct.Struct(f"<{len(FIELDS)}d")
"""One step's record: the `FIELDS` as little-endian doubles."""


class Recorder:
    """A step task (after the AFR task) that packs one row of doubles per step into a buffer sized
    for the run at the start; `trace` reads the buffer as an array. A Python tuple of twenty
    float objects a step (about 0.8 KB) would take a 10-minute replay 10 MB, and the arrays twice
    the time to build from them (a numpy row assignment would cost ≈ 1.5 µs a step)."""

    period_steps = 1

    def __init__(self, afr: AfrTask, truth: Callable[[], TruthSample], steps: int, period_s: float) -> None:
        """`steps`: the most rows kept (the run's length), so memory stays bounded."""
        self.afr = afr
        self.truth = truth
        self.period_s = period_s
        self.steps = steps
        self._rows = bytearray(steps * _ROW.size)
        self._count = 0

    def __len__(self) -> int:
        return self._count

    def restore(self, rows: int) -> None:
        """Back to when it held `rows` rows (a replay's checkpoint, `replay.following`, keeps
        `len`): the rows since are written again as the steps run again."""
        self._count = rows

    def on_step(self, now_s: float) -> None:
        s = self.afr.status
        if s is None or self._count >= self.steps:
            return
        truth = self.truth()
        _ROW.pack_into(
            self._rows,
            self._count * _ROW.size,
            now_s,
            float(s.mode),
            s.lambda_reference,
            math.nan if s.lambda_measured is None else s.lambda_measured,
            truth.lambda_exhaust,
            s.alpha_hat,
            truth.alpha,
            s.phi_command,
            s.pulse_ms,
            truth.speed_rpm,
            float(truth.regen_active),
            s.speed_rpm,
            s.air_g_per_s,
            s.lambda_estimate,
            s.ethanol_percent,
            s.fuel_mg,
            float(s.speed_valid),
            float(s.maf_valid),
            float(s.lambda_valid),
            float(s.adaptation_active),
        )
        self._count += 1

    def trace(self) -> Trace:
        values = np.frombuffer(self._rows, dtype="<f8", count=self._count * len(FIELDS))
        rows = values.reshape(-1, len(FIELDS))
        columns = {name: rows[:, j].copy() for j, name in enumerate(FIELDS)}
        columns["mode"] = columns["mode"].astype(np.int64)
        return Trace(period_s=self.period_s, **columns)
