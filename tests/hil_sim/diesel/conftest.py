"""Shared for the diesel tests: the test-side knock reference and cached 40-cycle runs.

The KnockInt reference is written here independently of the ECU's knock task: a 4th-order
Butterworth band-pass 3–18 kHz (scipy, second-order sections), rectified, integrated over the crank
angle (V·°) from TDC to TDC + 20° (4.5), and per crank degree (4.6).
"""

from __future__ import annotations

from functools import cache

import numpy as np
from scipy import signal

from hil_sim.diesel import Blend, DieselCycle, DieselEngineModel, InjectionSettings

BLENDS = (0.0, 0.5, 1.0)
MAIN_13_1500 = (1500.0, InjectionSettings(13.0, 0.5))  # Table 4-3, case #4 at 1500 rpm
PILOT_1200 = (1200.0, InjectionSettings(4.0, 0.5, 24.0, 0.2))  # Table 4-3, case #1 at 1200 rpm
MAIN_4_1200 = (1200.0, InjectionSettings(4.0, 0.5))  # the same main injection without the pilot


@cache
def _band_pass(sample_rate_hz: float) -> np.ndarray:
    return signal.butter(4, [3000.0, 18000.0], btype="bandpass", fs=sample_rate_hz, output="sos")


def rectified_knock(cycle: DieselCycle) -> np.ndarray:
    return np.abs(signal.sosfilt(_band_pass(cycle.sample_rate_hz), cycle.knock_samples_v))


def knock_int(cycle: DieselCycle, start_deg: float = 0.0, width_deg: float = 20.0) -> float:
    """(4.5): ∫ |band-passed knock| dθ over [start, start + width) (V·°)."""
    angles = cycle.knock_angles_deg
    inside = (angles >= start_deg) & (angles < start_deg + width_deg)
    return float(np.sum(rectified_knock(cycle)[inside]) * (angles[1] - angles[0]))


def knock_int_per_degree(cycle: DieselCycle, first_deg: int, last_deg: int) -> np.ndarray:
    """(4.6): KnockIntCA(i) for i = first … last − 1."""
    angles = cycle.knock_angles_deg
    rectified = rectified_knock(cycle)
    step = angles[1] - angles[0]
    index = np.floor(angles).astype(int)
    return np.array([np.sum(rectified[index == i]) * step for i in range(first_deg, last_deg)])


@cache
def run(
    speed_rpm: float, injection: InjectionSettings, blend: float, cycles: int = 40, seed: int = 0
) -> tuple:
    """``cycles`` consecutive cycles of a fresh model (cached: several tests read the same runs)."""
    model = DieselEngineModel(seed=seed)
    return tuple(model.cycle(speed_rpm, Blend(blend), injection) for _ in range(cycles))


def mean_knock_int(speed_rpm: float, injection: InjectionSettings, blend: float, cycles: int = 40) -> float:
    return float(np.mean([knock_int(c) for c in run(speed_rpm, injection, blend, cycles)]))


def mean_mfb75(speed_rpm: float, injection: InjectionSettings, blend: float, cycles: int = 40) -> float:
    return float(np.mean([c.true_mfb75_deg for c in run(speed_rpm, injection, blend, cycles)]))
