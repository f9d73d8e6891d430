"""Ignition delay (4.1) and the start of combustion."""

from __future__ import annotations

import numpy as np
import pytest

from hil_sim.diesel.ignition import activation_temperature_k, ignition_delay_ms, livengood_wu_crossing

from .conftest import BLENDS, MAIN_13_1500, PILOT_1200, run


def test_ignition_delay_falls_with_cetane_number() -> None:
    cetane = np.linspace(40.0, 60.0, 21)
    delays = np.array([float(ignition_delay_ms(60.0, 850.0, cn, 0.25, 6.0)) for cn in cetane])
    assert np.all(np.diff(delays) < 0.0)
    assert np.all(np.diff([activation_temperature_k(cn) for cn in cetane]) < 0.0)


def test_ignition_delay_falls_with_pressure_and_temperature() -> None:
    assert ignition_delay_ms(70.0, 850.0, 46.0, 0.25, 6.0) < ignition_delay_ms(50.0, 850.0, 46.0, 0.25, 6.0)
    assert ignition_delay_ms(60.0, 950.0, 46.0, 0.25, 6.0) < ignition_delay_ms(60.0, 800.0, 46.0, 0.25, 6.0)


def test_ignition_delay_has_the_arrhenius_form_of_4_1() -> None:
    # τ p^n exp(−E/T) is constant: (4.1) with n = 1.02 and E/R_u = 2100 K at CN 46
    p = np.array([40.0, 60.0, 80.0])
    t = np.array([800.0, 850.0, 900.0])
    tau = ignition_delay_ms(p, t, 46.0, 0.25, 6.0)
    assert tau * p**1.02 * np.exp(-2100.0 / t) == pytest.approx(np.full(3, 6.0 * 0.25**-0.2))


def test_livengood_wu_under_a_constant_delay_ignites_one_delay_later() -> None:
    crank = np.linspace(-180.0, 180.0, 3601)
    step_ms = 0.1 / (6.0 * 1500.0) * 1e3
    delay = np.full(crank.size, 1.0)  # 1 ms = 9° at 1500 rpm
    assert livengood_wu_crossing(crank, delay, step_ms, -13.05) == pytest.approx(-13.05 + 9.0, abs=1e-6)


def test_livengood_wu_never_igniting_returns_none() -> None:
    crank = np.linspace(-180.0, 180.0, 3601)
    assert livengood_wu_crossing(crank, np.full(crank.size, 1e6), 0.01, -10.0) is None


@pytest.mark.parametrize(("speed", "injection"), [MAIN_13_1500, PILOT_1200])
def test_higher_cetane_blends_ignite_earlier(speed: float, injection: object) -> None:
    first = [np.mean([c.start_of_combustion_deg for c in run(speed, injection, b)]) for b in BLENDS]
    assert first[0] > first[1] > first[2]
