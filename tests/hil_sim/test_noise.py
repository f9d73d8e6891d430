"""Noise levels, checked statistically: 3 % injector shot-to-shot, 5 % λ sensor, 1 % MAF, speed."""

from __future__ import annotations

import numpy as np
import pytest

from tests.hil_sim.conftest import Rig, steady


def test_injector_shot_to_shot_noise_is_3_percent(make_rig) -> None:
    rig: Rig = make_rig(steady(3000.0, engine={"cylinders": 4}))  # 100 injections/s
    fuel, seen = [], 0
    for k in range(1, 4001):  # 5 ms steps: at most one injection per step
        rig.run_to(k * 0.005, keep=False)
        if rig.engine.stats.injections > seen:
            seen = rig.engine.stats.injections
            fuel.append(rig.engine.truth.fuel_mg)
    fuel_mg = np.array(fuel)
    nominal = (rig.engine.truth.pulse_ms - 0.3) * 12.0
    assert len(fuel_mg) == seen > 1900
    assert fuel_mg.mean() / nominal == pytest.approx(1.0, abs=0.003)
    assert fuel_mg.std() / nominal == pytest.approx(0.03, rel=0.08)


def test_lambda_sensor_noise_is_5_percent_multiplicative(make_rig) -> None:
    rig: Rig = make_rig(steady(injector={"shot_noise": 0.0}))
    rig.run_to(20.0)
    readings = np.array([values["Lambda"] for t, values in rig.decoded("LAMBDA") if t >= 1.0])
    ratio = readings / rig.engine.truth.lambda_sensor_true
    assert len(ratio) == 1901
    assert ratio.mean() == pytest.approx(1.0, abs=0.005)
    assert ratio.std() == pytest.approx(0.05, rel=0.08)


def test_maf_reads_its_bias_with_1_percent_noise(make_rig) -> None:
    rig: Rig = make_rig(steady(maf_sensor={"bias": 0.03}))
    rig.run_to(20.0)
    ratio = (
        np.array([values["AirMassFlow"] for _, values in rig.decoded("MAF")]) / rig.engine.truth.air_g_per_s
    )
    assert ratio.mean() == pytest.approx(1.03, abs=0.002)
    assert ratio.std() == pytest.approx(0.01, rel=0.1)


def test_speed_sensor_noise_is_small_and_unbiased(make_rig) -> None:
    rig: Rig = make_rig(steady())
    rig.run_to(20.0)
    speeds = np.array([values["EngineSpeed"] for _, values in rig.decoded("ENGINE_SPEED")])
    assert speeds.mean() == pytest.approx(1500.0, abs=0.3)
    assert speeds.std() == pytest.approx(2.0, rel=0.1)
