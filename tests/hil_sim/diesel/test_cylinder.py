"""The vectorised first-law pressure solver against a step-by-step ODE integration."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hil_sim.diesel import EngineGeometry
from hil_sim.diesel.cylinder import CylinderGrid, gamma_of_temperature, solve_pressure
from hil_sim.diesel.heat_release import WIEBE_EFFICIENCY, wiebe_fraction

SPEED = 1500.0
WALL_K = 420.0
GEOMETRY = EngineGeometry()
GRID = CylinderGrid.build(GEOMETRY, SPEED, 0.1)
START_PA, START_K = 1.35e5, 318.0
MASS = START_PA * GRID.volume_m3[0] / (287.0 * START_K)
HEAT_J, SOC, DURATION, SHAPE = 800.0, 0.0, 30.0, 1.5


def reference_pressure(with_heat: bool, motored_pa: np.ndarray | None) -> np.ndarray:
    """dp/dθ = [(γ−1)(dQ/dθ − dQ_w/dθ) − γ p dV/dθ] / V with γ(T) and Woschni at the current state."""
    combustion_from = GRID.crank_deg[int(np.searchsorted(GRID.crank_deg, SOC))]
    reference = GRID.displacement_m3 * START_K / (START_PA * GRID.volume_m3[0])
    speed_term = 2.28 * GEOMETRY.mean_piston_speed_m_per_s(SPEED)

    def rhs(theta: float, y: np.ndarray) -> list[float]:
        p = y[0]
        volume = float(GEOMETRY.volume_m3(np.array(theta)))
        dv = float(np.diff(GEOMETRY.volume_m3(np.array([theta - 1e-4, theta + 1e-4])))[0]) / 2e-4
        t = p * volume / (MASS * 287.0)
        gamma = float(gamma_of_temperature(np.array(t)))
        velocity = speed_term
        dq = 0.0
        if with_heat and motored_pa is not None and theta >= combustion_from:
            velocity += (
                3.24e-3 * reference * max(p - float(np.interp(theta, GRID.crank_deg, motored_pa)), 0.0)
            )
        if with_heat and theta > SOC:
            y_ = (theta - SOC) / DURATION
            dq = (
                HEAT_J
                * WIEBE_EFFICIENCY
                * (SHAPE + 1)
                * y_**SHAPE
                * np.exp(-WIEBE_EFFICIENCY * y_ ** (SHAPE + 1))
            )
            dq /= DURATION
        h = 3.26 * GEOMETRY.bore_m**-0.2 * (p / 1000.0) ** 0.8 * t**-0.55 * velocity**0.8
        wall = h * float(GEOMETRY.wall_area_m2(np.array(theta))) * (t - WALL_K) / (6.0 * SPEED)
        return [((gamma - 1.0) * (dq - wall) - gamma * p * dv) / volume]

    solution = solve_ivp(
        rhs, (-180.0, 180.0), [START_PA], t_eval=GRID.crank_deg, rtol=1e-6, atol=1.0, max_step=1.0
    )
    return solution.y[0]


@pytest.fixture(scope="module")
def motored() -> object:
    return solve_pressure(GRID, START_PA, MASS, np.zeros(GRID.crank_deg.size - 1), WALL_K)


def test_motored_trace_matches_the_ode(motored: object) -> None:
    reference = reference_pressure(False, None)
    assert motored.pressure_pa == pytest.approx(reference, rel=1e-3)


def test_fired_trace_matches_the_ode_and_its_work(motored: object) -> None:
    heat = np.diff(HEAT_J * wiebe_fraction(GRID.crank_deg, SOC, DURATION, SHAPE))
    first = int(np.searchsorted(GRID.crank_deg, SOC))
    fired = solve_pressure(GRID, START_PA, MASS, heat, WALL_K, motored, motored.pressure_pa, first)
    reference = reference_pressure(True, motored.pressure_pa)
    assert fired.pressure_pa == pytest.approx(reference, rel=3e-3)
    work = np.trapezoid(fired.pressure_pa, GRID.volume_m3)
    assert work == pytest.approx(np.trapezoid(reference, GRID.volume_m3), rel=3e-3)


def test_wall_loss_makes_motoring_lose_work_and_pressure(motored: object) -> None:
    # heat lost on compression is not returned on expansion: negative motoring work, peak below adiabatic
    assert np.trapezoid(motored.pressure_pa, GRID.volume_m3) < 0.0
    adiabatic_peak = START_PA * 17.0 ** float(gamma_of_temperature(np.array(600.0)))
    assert motored.pressure_pa.max() < adiabatic_peak


def test_a_huge_heat_release_at_low_speed_stays_physical() -> None:
    slow = CylinderGrid.build(GEOMETRY, 300.0, 0.1)
    heat = np.diff(1600.0 * wiebe_fraction(slow.crank_deg, -40.0, 30.0, 2.0))
    guess = solve_pressure(slow, START_PA, MASS, np.zeros(heat.size), WALL_K)
    trace = solve_pressure(slow, START_PA, MASS, heat, WALL_K, guess, guess.pressure_pa, 1400)
    assert np.all(np.isfinite(trace.pressure_pa))
    assert np.all(trace.pressure_pa > 0.0)
    assert trace.temperature_k.min() > 250.0
