"""The reference MFB method (4.2)–(4.4) on traces whose answer is known."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from hil_sim.diesel import EngineGeometry, combustion_pressure_rise, crossing_angle, mass_fraction_burned
from hil_sim.diesel.mfb import fit_polytropic_index

CRANK = np.linspace(-180.0, 180.0, 3601)
VOLUME = EngineGeometry().volume_m3(CRANK)


def polytropic(n: float, start_bar: float = 1.35) -> np.ndarray:
    return start_bar * (VOLUME[0] / VOLUME) ** n


def with_known_rise(n: float, rise: np.ndarray) -> np.ndarray:
    """A trace obeying P_k = P_{k−1} (V_{k−1}/V_k)^n + rise_k exactly: ΔP_c must come back as ``rise``."""
    pressure = np.empty(CRANK.size)
    pressure[0] = 1.35
    for k in range(1, CRANK.size):
        pressure[k] = pressure[k - 1] * (VOLUME[k - 1] / VOLUME[k]) ** n + rise[k - 1]
    return pressure


def test_motoring_on_the_polytrope_gives_no_combustion_pressure_rise() -> None:
    rise = combustion_pressure_rise(polytropic(1.34), VOLUME, 1.34)
    assert np.max(np.abs(rise)) < 1e-12 * 60.0


def test_motoring_has_no_mfb_to_measure() -> None:
    with pytest.raises(ValueError, match="no combustion pressure rise"):
        mass_fraction_burned(CRANK, polytropic(1.34), VOLUME, 1.34, -20.0, 90.0)


def test_known_combustion_increments_come_back_exactly_as_the_mfb_curve() -> None:
    step_centres = 0.5 * (CRANK[:-1] + CRANK[1:])
    rise = np.where(
        (step_centres > 0.0) & (step_centres < 20.0), np.sin(np.pi * step_centres / 20.0) ** 2, 0.0
    )
    pressure = with_known_rise(1.32, rise)
    assert combustion_pressure_rise(pressure, VOLUME, 1.32) == pytest.approx(rise, abs=1e-9)
    curve = mass_fraction_burned(CRANK, pressure, VOLUME, 1.32, -20.0, 90.0)
    expected = np.concatenate(([0.0], np.cumsum(rise))) / rise.sum()
    assert curve.mfb == pytest.approx(expected, abs=1e-9)
    # a sin² burn over 0–20°: burned fraction (x/2 − (5/π) sin(πx/10)) / 10
    mfb75 = brentq(lambda x: (x / 2 - 5 / np.pi * np.sin(np.pi * x / 10)) / 10 - 0.75, 10.0, 20.0)
    assert crossing_angle(CRANK, curve.mfb, 0.5) == pytest.approx(10.0, abs=0.01)
    assert crossing_angle(CRANK, curve.mfb, 0.75) == pytest.approx(mfb75, abs=0.01)


def test_the_window_normalises_to_one_and_holds_zero_before_it() -> None:
    step_centres = 0.5 * (CRANK[:-1] + CRANK[1:])
    rise = np.where((step_centres > 5.0) & (step_centres < 15.0), 0.3, 0.0)
    curve = mass_fraction_burned(CRANK, with_known_rise(1.3, rise), VOLUME, 1.3, -10.0, 60.0)
    assert np.all(curve.mfb[CRANK <= 5.0] == pytest.approx(0.0, abs=1e-9))
    assert np.all(curve.mfb[CRANK >= 15.0] == pytest.approx(1.0, abs=1e-9))
    assert crossing_angle(CRANK, curve.mfb, 0.75) == pytest.approx(12.5, abs=1e-6)


def test_a_wrong_polytropic_index_shows_up_as_spurious_combustion() -> None:
    # compressing on n = 1.36 but analysing with 1.30 reads a pressure rise where nothing burns
    rise = combustion_pressure_rise(polytropic(1.36), VOLUME, 1.30)
    compression = CRANK[1:] < 0.0
    assert np.all(rise[compression] > 0.0)


def test_polytropic_index_is_recovered_from_a_compression_stretch() -> None:
    stretch = (CRANK > -100.0) & (CRANK < -40.0)
    assert fit_polytropic_index(polytropic(1.337)[stretch], VOLUME[stretch]) == pytest.approx(1.337, abs=1e-9)


def test_crossing_angle_interpolates_and_is_nan_when_never_reached() -> None:
    x = np.array([0.0, 1.0, 2.0])
    assert crossing_angle(x, np.array([0.0, 0.5, 1.0]), 0.75) == pytest.approx(1.5)
    assert np.isnan(crossing_angle(x, np.array([0.0, 0.5, 0.6]), 0.75))


def test_a_window_outside_the_trace_is_refused() -> None:
    with pytest.raises(ValueError, match="window"):
        mass_fraction_burned(CRANK, polytropic(1.3), VOLUME, 1.3, -200.0, 90.0)
    with pytest.raises(ValueError, match="window"):
        mass_fraction_burned(CRANK, polytropic(1.3), VOLUME, 1.3, 30.0, 10.0)
