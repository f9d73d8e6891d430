"""The design at the reference speed and over the speed table, as plain data for the CLI and docs."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ecu_runtime.calibration import Calibration
from ecu_runtime.control.design import (
    augment,
    closed_loop_eigenvalues,
    control_riccati_residual,
    filter_riccati_residual,
    kalman_gain,
    kr_printed_formula,
    lq_integral_gain,
)
from ecu_runtime.control.from_calibration import plant_at, speed_design_parameters
from ecu_runtime.control.gain_table import GainTable
from ecu_runtime.control.plant import DiscretePlant


@dataclass(frozen=True)
class DesignReport:
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Kf: np.ndarray
    Kx: np.ndarray
    Ke: float
    Kr: float
    Kr_printed_formula: float
    closed_loop_eig_abs: np.ndarray
    estimator_eig_abs: np.ndarray
    filter_riccati_residual: float
    control_riccati_residual: float
    table: GainTable
    table_design_time_s: float


def estimator_eigenvalues(A: np.ndarray, C: np.ndarray, Kf: np.ndarray) -> np.ndarray:
    """Error dynamics of the predict/update estimator: x̃(k+1) = (I − Kf C) A x̃(k)."""
    eig = np.linalg.eigvals((np.eye(3) - np.outer(Kf, C.ravel())) @ A)
    return eig[np.argsort(np.abs(eig))]


def design_report(cal: Calibration) -> DesignReport:
    """Design at the reference speed, with its checks, and the whole speed table (timed)."""
    plant = plant_at(cal, cal.plant.reference_speed_rpm)
    Q = np.array(cal.lqg.Q, dtype=float)
    kalman = kalman_gain(plant, cal.lqg.W, cal.lqg.V)
    tracker = lq_integral_gain(plant, Q, cal.lqg.R)
    started = time.perf_counter()
    table = GainTable(speed_design_parameters(cal))
    table_time = time.perf_counter() - started
    return DesignReport(
        A=plant.A,
        B=plant.B,
        C=plant.C,
        Kf=kalman.Kf,
        Kx=tracker.Kx,
        Ke=tracker.Ke,
        Kr=cal.lqg.Kr,
        Kr_printed_formula=kr_printed_formula(tracker, cal.lqg.R),
        closed_loop_eig_abs=np.abs(closed_loop_eigenvalues(tracker)),
        estimator_eig_abs=np.abs(estimator_eigenvalues(plant.A, plant.C, kalman.Kf)),
        filter_riccati_residual=filter_riccati_residual(plant, kalman, cal.lqg.W, cal.lqg.V),
        control_riccati_residual=control_riccati_residual(tracker, Q, cal.lqg.R),
        table=table,
        table_design_time_s=table_time,
    )


@dataclass(frozen=True)
class TableRow:
    speed_rpm: float
    Kf: np.ndarray
    Kx: np.ndarray
    Ke: float
    closed_loop_radius: float
    estimator_radius: float


def table_rows(table: GainTable) -> list[TableRow]:
    """Each breakpoint's gains and the spectral radii of its tracker loop and estimator."""
    rows = []
    C = np.array([[0.0, 0.0, 1.0]])
    for speed in table.speeds_rpm:
        g = table.lookup(float(speed))
        A, Kf = np.array(g.A), np.array(g.Kf)
        A_aug, B_aug = augment(
            DiscretePlant(A=A, B=np.array(g.B)[:, np.newaxis], C=C, sample_time_s=table.sample_time_s)
        )
        K = np.concatenate([g.Kx, [g.Ke]])[np.newaxis, :]
        rows.append(
            TableRow(
                speed_rpm=float(speed),
                Kf=Kf,
                Kx=np.array(g.Kx),
                Ke=g.Ke,
                closed_loop_radius=float(max(abs(np.linalg.eigvals(A_aug - B_aug @ K)))),
                estimator_radius=float(max(abs(estimator_eigenvalues(A, C, Kf)))),
            )
        )
    return rows
