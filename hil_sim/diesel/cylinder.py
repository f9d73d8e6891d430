"""Single-zone first-law cylinder pressure on a fine crank grid.

dp = [(γ − 1) δQ − γ p dV] / V (Heywood 1988, eq. 9.25, with δQ the combustion heat minus the wall
loss). Over one grid step with γ frozen at the step's start this is the linear recurrence
p_{k+1} = p_k (V_k/V_{k+1})^γ_k + (γ_k − 1) δQ_k / V_{k+½}, solved for the whole trace at once with
cumulative products (p_n = P_n (p_0 + Σ b_k / P_{k+1})), so a cycle costs a few numpy passes
instead of a Python loop. γ(T) = 1.392 − 8.13·10⁻⁵ T (Gatowski et al. 1984, SAE 841359) and the
Woschni (1967) wall heat transfer depend on the temperature, so the trace is iterated a few times
from a first guess (fixed-point; the tests check it against a step-by-step integration).

Woschni: h = 3.26 B^−0.2 p^0.8 T^−0.55 w^0.8 (p in kPa), w = 2.28 S̄_p + 3.24·10⁻³ (V_d T_r/(p_r V_r))
(p − p_mot) after the start of combustion, T_r, p_r, V_r at the start of the trace (BDC, valves
treated as closing there).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil_sim.diesel.geometry import EngineGeometry

__all__ = ["CylinderGrid", "CylinderTrace", "gamma_of_temperature", "solve_pressure"]

GAS_CONSTANT_J_PER_KG_K = 287.0
_GAMMA_LIMITS = (1.22, 1.40)
_MIN_GAIN = 1e-3


def gamma_of_temperature(temperature_k: np.ndarray) -> np.ndarray:
    """γ(T), linear after Gatowski et al. (1984), kept within [1.22, 1.40]."""
    return np.clip(1.392 - 8.13e-5 * temperature_k, *_GAMMA_LIMITS)


@dataclass(frozen=True)
class CylinderGrid:
    """The crank grid of one closed cycle (BDC to BDC) and what depends only on geometry and speed."""

    crank_deg: np.ndarray
    volume_m3: np.ndarray
    log_volume_ratio: np.ndarray  # ln(V_k / V_{k+1}), per step
    mid_volume_m3: np.ndarray  # per step
    wall_area_m2: np.ndarray  # per step
    step_s: float
    mean_piston_speed_m_per_s: float
    bore_m: float
    displacement_m3: float

    @classmethod
    def build(cls, geometry: EngineGeometry, speed_rpm: float, step_deg: float) -> CylinderGrid:
        """The grid of one speed; its arrays are read-only, since cycles share them."""
        count = round(360.0 / step_deg)
        crank = np.linspace(-180.0, 180.0, count + 1)
        volume = geometry.volume_m3(crank)
        mid_crank = 0.5 * (crank[:-1] + crank[1:])
        arrays = (
            crank,
            volume,
            np.log(volume[:-1] / volume[1:]),
            0.5 * (volume[:-1] + volume[1:]),
            geometry.wall_area_m2(mid_crank),
        )
        for array in arrays:
            array.setflags(write=False)
        return cls(
            *arrays,
            step_s=step_deg / (6.0 * speed_rpm),
            mean_piston_speed_m_per_s=geometry.mean_piston_speed_m_per_s(speed_rpm),
            bore_m=geometry.bore_m,
            displacement_m3=geometry.displacement_m3,
        )


@dataclass(frozen=True)
class CylinderTrace:
    """Pressure (Pa) and temperature (K) on the grid, and γ per step."""

    pressure_pa: np.ndarray
    temperature_k: np.ndarray
    gamma: np.ndarray


def _recurrence(grid: CylinderGrid, start_pa: float, gain: np.ndarray, forcing: np.ndarray) -> np.ndarray:
    """p_{k+1} = gain_k p_k + forcing_k for the whole trace: p_n = P_n (p_0 + Σ_{k<n} forcing_k / P_{k+1})."""
    product = np.exp(np.concatenate(([0.0], np.cumsum(np.log(gain)))))
    return product * (start_pa + np.concatenate(([0.0], np.cumsum(forcing / product[1:]))))


def _woschni_conductance_j_per_k(
    grid: CylinderGrid,
    pressure_pa: np.ndarray,
    temperature_k: np.ndarray,
    motored_pa: np.ndarray,
    combustion_from: int,
) -> np.ndarray:
    """h·A·Δt per step (J/K), Woschni's h from the state at the start of each step."""
    p = pressure_pa[:-1]
    velocity = np.full(p.size, 2.28 * grid.mean_piston_speed_m_per_s)
    if combustion_from < p.size:
        reference = grid.displacement_m3 * temperature_k[0] / (pressure_pa[0] * grid.volume_m3[0])
        rise = np.clip(p[combustion_from:] - motored_pa[combustion_from:-1], 0.0, None)
        velocity[combustion_from:] += 3.24e-3 * reference * rise
    h = 3.26 * grid.bore_m**-0.2 * (p / 1000.0) ** 0.8 * temperature_k[:-1] ** -0.55 * velocity**0.8
    return h * grid.wall_area_m2 * grid.step_s


def solve_pressure(
    grid: CylinderGrid,
    start_pa: float,
    mass_kg: float,
    combustion_heat_j: np.ndarray,
    wall_temperature_k: float,
    guess: CylinderTrace | None = None,
    motored_pa: np.ndarray | None = None,
    combustion_from: int | None = None,
    iterations: int = 3,
) -> CylinderTrace:
    """Pressure from the per-step combustion heat (J), with γ(T) and the Woschni wall loss iterated.

    The wall loss of a step, hAΔt (T_k − T_w) with T_k = p_k V_k/(m R), enters the recurrence
    implicitly in p_k (only h and γ come from the previous pass), so the loss can never drive the
    gas below the wall temperature however long the step. ``guess`` seeds γ and h (the motored
    trace for a fired cycle); without it the first pass is adiabatic at γ(T_start).
    ``motored_pa`` and ``combustion_from`` (step index) switch on Woschni's combustion term;
    without them the trace is treated as motored.
    """
    mass_r = mass_kg * GAS_CONSTANT_J_PER_KG_K
    if guess is None:
        start_k = start_pa * grid.volume_m3[0] / mass_r
        gamma = np.full(combustion_heat_j.size, float(gamma_of_temperature(np.array(start_k))))
        pressure = _recurrence(
            grid,
            start_pa,
            np.exp(gamma * grid.log_volume_ratio),
            (gamma - 1.0) * combustion_heat_j / grid.mid_volume_m3,
        )
        temperature = pressure * grid.volume_m3 / mass_r
    else:
        pressure, temperature = guess.pressure_pa, guess.temperature_k
    first = combustion_heat_j.size if combustion_from is None else combustion_from
    for _ in range(iterations):
        reference_pa = pressure if motored_pa is None else motored_pa
        conductance = _woschni_conductance_j_per_k(grid, pressure, temperature, reference_pa, first)
        gamma = gamma_of_temperature(temperature[:-1])
        heating = (gamma - 1.0) / grid.mid_volume_m3
        gain = np.exp(gamma * grid.log_volume_ratio) - heating * conductance * grid.volume_m3[:-1] / mass_r
        forcing = heating * (combustion_heat_j + conductance * wall_temperature_k)
        pressure = _recurrence(grid, start_pa, np.maximum(gain, _MIN_GAIN), forcing)
        temperature = pressure * grid.volume_m3 / mass_r
    return CylinderTrace(pressure, temperature, gamma_of_temperature(temperature[:-1]))
