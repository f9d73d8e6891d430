"""Shared fixtures: the shipped calibration and an independent simulation of the true plant."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from ecu_runtime import limit_blas_threads
from ecu_runtime.calibration import Calibration, load_calibration

# The suite designs gain tables in this process, as the commands do after limiting the BLAS pools
# (importing the package no longer does it): with OpenBLAS's worker threads each table took
# 0.2-2 s on the loaded 2-core machine instead of 65-110 ms.
limit_blas_threads()

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "calibrations" / "lean_burn_e85.toml"

PAPER_Q = np.array(
    [[1, 0.012, 0.012, 0.012], [0.012, 1, 0.012, 9.6], [0.012, 0.012, 250, 60], [0.012, 9.6, 60, 2.6]]
)


@pytest.fixture(scope="session")
def calibration() -> Calibration:
    return load_calibration(SHIPPED)


def zoh_by_expm(tau1: float, tau2: float, tau3: float, T: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH of the three-lag chain from the exponential of the augmented matrix (Van Loan),
    written out here independently of `ecu_runtime.control.plant`."""
    Ac = np.array([[-1 / tau1, 0, 0], [1 / tau2, -1 / tau2, 0], [0, 1 / tau3, -1 / tau3]])
    Bc = np.array([[1 / tau1], [0], [0]])
    M = np.zeros((4, 4))
    M[:3, :3] = Ac
    M[:3, 3:] = Bc
    E = expm(M * T)
    return E[:3, :3], E[:3, 3]


class TruePlant:
    """Φ through the three lags, with the fuel gain α applied to the delivered fuel."""

    def __init__(self, tau1: float, tau2: float, tau3: float, T: float, phi0: float) -> None:
        self.A, self.B = zoh_by_expm(tau1, tau2, tau3, T)
        self.x = np.full(3, phi0)

    @property
    def phi_sensor(self) -> float:
        return float(self.x[2])

    def advance(self, phi_delivered: float) -> None:
        self.x = self.A @ self.x + self.B * phi_delivered
