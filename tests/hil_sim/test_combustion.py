"""Air charge and partial burn past the lean limit."""

from __future__ import annotations

import numpy as np
import pytest

from hil_sim.model.combustion import air_mass_flow_g_per_s, combustion_efficiency, lean_limit_lambda
from tests.hil_sim.conftest import Rig, pulse_for_lambda, steady


def test_air_flow_at_1500_rpm_and_5_bar_imep_is_about_3_g_per_s() -> None:
    # 0.4 L, λ 1.3, η_i ≈ 0.39: 5 bar IMEP needs ≈ 12 mg fuel, ≈ 230 mg air per cycle
    assert air_mass_flow_g_per_s(1500.0, 0.58, 0.4, 1.184, 0.88) == pytest.approx(2.9, abs=0.1)


def test_combustion_is_complete_up_to_the_lean_limit_and_falls_smoothly_beyond() -> None:
    lambdas = np.linspace(0.7, 2.6, 400)
    efficiency = np.array([combustion_efficiency(lam, 1.55, 0.4) for lam in lambdas])
    assert np.all(efficiency[lambdas <= 1.55] == 1.0)
    assert np.all(np.diff(efficiency) <= 0.0)
    slope = np.diff(efficiency) / np.diff(lambdas)
    assert np.max(np.abs(slope)) <= np.sqrt(2 / np.e) / 0.4  # the Gaussian's steepest slope: no jump
    assert combustion_efficiency(1.56, 1.55, 0.4) > 0.999  # and no kink at the limit
    assert combustion_efficiency(1.95, 1.55, 0.4) == pytest.approx(np.exp(-1))


def test_ethanol_extends_the_lean_limit() -> None:
    assert lean_limit_lambda(0.0, 1.55, 1.70) == 1.55
    assert lean_limit_lambda(85.0, 1.55, 1.70) == pytest.approx(1.70)


def test_past_the_lean_limit_the_sensor_sees_leaner_exhaust_than_the_cylinder_had(make_rig) -> None:
    rig: Rig = make_rig(steady(injector={"shot_noise": 0.0}))
    rig.command(pulse_for_lambda(rig, 1.9))
    rig.run_to(2.0, keep=False)
    truth = rig.engine.truth
    assert truth.lambda_cylinder == pytest.approx(1.9, abs=0.01)
    assert truth.combustion_efficiency == pytest.approx(np.exp(-(((1.9 - 1.55) / 0.4) ** 2)), rel=0.02)
    assert truth.lambda_exhaust == pytest.approx(
        truth.lambda_cylinder / truth.combustion_efficiency, rel=1e-6
    )


def test_within_the_lean_limit_the_exhaust_lambda_is_the_cylinder_lambda(make_rig) -> None:
    rig: Rig = make_rig(steady(injector={"shot_noise": 0.0}))
    rig.command(pulse_for_lambda(rig, 1.45))
    rig.run_to(2.0, keep=False)
    assert rig.engine.truth.lambda_exhaust == pytest.approx(rig.engine.truth.lambda_cylinder, rel=1e-9)
