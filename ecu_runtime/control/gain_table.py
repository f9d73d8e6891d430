"""Gains scheduled over engine speed: designed once, interpolated every step.

τ1 and τ2 shrink as the engine speeds up (eqs 3.60–3.61), so A, B and both gains depend on speed.
The table holds, at evenly spaced speeds, the discretised A and B and the gains Kf, Kx, Ke that
the DAREs give there. A step looks them up by **linear interpolation** between the two nearest
breakpoints: the entries vary smoothly with speed, so with the default 100 rpm spacing every
interpolated entry is within 1 % (0.6 % measured, worst at 650 rpm where τ1, τ2 change fastest)
of an exact design at the cell midpoints (tested), and unlike a nearest-breakpoint lookup, u does
not jump when the speed crosses a cell boundary. Speeds outside the table are clamped to its ends.

A calibration write designs its table in a child process (`xcp.calibration_service`), which
pickles the parameters there and the table back: compiled, these classes are mypyc-serializable
for that (`mypyc_attr(serializable=True)`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from mypy_extensions import mypyc_attr

from ecu_runtime.control.design import kalman_gain, lq_integral_gain
from ecu_runtime.control.plant import Matrix3, Vector3, discretise, matrix3, scale_with_speed, vector3

# Layout of one packed row: A (3×3, row-major), B (3), Kf (3), Kx (3), Ke (1).
_A, _B, _KF, _KX, _KE = slice(0, 9), slice(9, 12), slice(12, 15), slice(15, 18), 18
ROW_LENGTH = 19


@mypyc_attr(serializable=True)
@dataclass(frozen=True)
class SpeedDesignParameters:
    """What a gain table needs: the plant at the reference speed, the speed grid and the LQG weights."""

    tau1_s: float
    tau2_s: float
    tau3_s: float
    reference_speed_rpm: float
    sample_time_s: float
    speed_min_rpm: float
    speed_max_rpm: float
    speed_step_rpm: float
    Q: np.ndarray
    R: float
    W: float
    V: float


@mypyc_attr(serializable=True)
class ScheduledGains:
    """Plant matrices and gains at one speed, as fixed-length tuples of floats (unboxed when
    compiled: the interpolation in `GainTable.lookup` then allocates nothing but this object)."""

    __slots__ = ("A", "B", "Ke", "Kf", "Kx")

    def __init__(self, A: Matrix3, B: Vector3, Kf: Vector3, Kx: Vector3, Ke: float) -> None:
        self.A = A  # row-major 3×3, rows as the estimator takes them
        self.B = B
        self.Kf = Kf
        self.Kx = Kx
        self.Ke = Ke

    @classmethod
    def of_row(cls, row: Sequence[float]) -> ScheduledGains:
        """From one packed table row (see `ROW_LENGTH`)."""
        return cls(
            matrix3((row[0:3], row[3:6], row[6:9])),
            vector3(row[_B]),
            vector3(row[_KF]),
            vector3(row[_KX]),
            row[_KE],
        )

    @property
    def row(self) -> tuple[float, ...]:
        """The packed table row these came from."""
        return (*self.A[0], *self.A[1], *self.A[2], *self.B, *self.Kf, *self.Kx, self.Ke)


def _along(low: Vector3, step: Vector3, weight: float) -> Vector3:
    return (low[0] + weight * step[0], low[1] + weight * step[1], low[2] + weight * step[2])


def _interpolated(low: ScheduledGains, step: ScheduledGains, weight: float) -> ScheduledGains:
    """low + weight · step, entry by entry."""
    a, d = low.A, step.A
    return ScheduledGains(
        (_along(a[0], d[0], weight), _along(a[1], d[1], weight), _along(a[2], d[2], weight)),
        _along(low.B, step.B, weight),
        _along(low.Kf, step.Kf, weight),
        _along(low.Kx, step.Kx, weight),
        low.Ke + weight * step.Ke,
    )


def design_row(params: SpeedDesignParameters, speed_rpm: float) -> np.ndarray:
    """The exact design at one speed, packed as one table row."""
    taus = scale_with_speed(
        params.tau1_s, params.tau2_s, params.tau3_s, speed_rpm, params.reference_speed_rpm
    )
    plant = discretise(taus, params.sample_time_s)
    kalman = kalman_gain(plant, params.W, params.V)
    tracker = lq_integral_gain(plant, params.Q, params.R)
    row = np.empty(ROW_LENGTH)
    row[_A] = plant.A.ravel()
    row[_B] = plant.B.ravel()
    row[_KF] = kalman.Kf
    row[_KX] = tracker.Kx
    row[_KE] = tracker.Ke
    return row


@mypyc_attr(serializable=True)
class GainTable:
    """Designs at evenly spaced speeds from speed_min_rpm to speed_max_rpm (both included).

    Eager (the default), every speed is designed at construction, so no step ever waits for a
    design (the real-time service). Not eager, a cell is designed when a step first looks a speed
    up in it, with the same numbers: for a replay, which visits a few of the cells (designing all
    fifty takes about as long as the compiled loop of a 10-minute log)."""

    def __init__(self, params: SpeedDesignParameters, eager: bool = True) -> None:
        span = params.speed_max_rpm - params.speed_min_rpm
        count = int(np.ceil(span / params.speed_step_rpm - 1e-9)) + 1
        self.sample_time_s = params.sample_time_s
        self.speeds_rpm = np.linspace(params.speed_min_rpm, params.speed_max_rpm, count)
        self._params = params
        self._speed_min = float(self.speeds_rpm[0])
        self._spacing = float(self.speeds_rpm[1] - self.speeds_rpm[0])
        self._last_cell = count - 2
        self._rows: list[np.ndarray | None] = [None] * count
        # Per cell: the low row and the step to the high one, as floats (19 numpy element
        # operations cost more than 19 float multiply-adds on the 25 ms path).
        self._cells: list[tuple[ScheduledGains, ScheduledGains] | None] = [None] * (count - 1)
        if eager:
            for cell in range(count - 1):
                self._design_cell(cell)

    @property
    def rows(self) -> np.ndarray:
        """Every speed's design, one packed row each (designing those not designed yet)."""
        return np.array([self._row(i) for i in range(len(self.speeds_rpm))])

    @property
    def designed_speeds_rpm(self) -> list[float]:
        """The speeds designed so far (all of them, eager)."""
        return [
            float(speed) for speed, row in zip(self.speeds_rpm, self._rows, strict=True) if row is not None
        ]

    def _row(self, i: int) -> np.ndarray:
        row = self._rows[i]
        if row is None:
            row = self._rows[i] = design_row(self._params, self.speeds_rpm[i])
        return row

    def _design_cell(self, cell: int) -> tuple[ScheduledGains, ScheduledGains]:
        low, high = self._row(cell), self._row(cell + 1)
        pair = self._cells[cell] = (
            ScheduledGains.of_row(low.tolist()),
            ScheduledGains.of_row((high - low).tolist()),
        )
        return pair

    def lookup(self, speed_rpm: float) -> ScheduledGains:
        """Gains at `speed_rpm`, interpolated linearly in its cell (clamped to the table's ends)."""
        position = (speed_rpm - self._speed_min) / self._spacing
        cell = min(max(int(position), 0), self._last_cell)
        weight = min(max(position - cell, 0.0), 1.0)
        pair = self._cells[cell]
        if pair is None:
            pair = self._design_cell(cell)
        return _interpolated(pair[0], pair[1], weight)
