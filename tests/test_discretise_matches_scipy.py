"""The ZOH of `control.plant.discretise` is scipy.signal.cont2discrete's, bit for bit: it builds
and exponentiates the same augmented matrix itself so that `ecu-runtime run` does not import
scipy.signal (0.3-0.5 s of its start); no gain the controller computes may move."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.signal import cont2discrete

from ecu_runtime.calibration import load_calibration
from ecu_runtime.control.plant import continuous_model, discretise, scale_with_speed

CALIBRATIONS = sorted((Path(__file__).resolve().parents[1] / "calibrations").glob("*.toml"))


@pytest.mark.parametrize("path", CALIBRATIONS, ids=lambda p: p.stem)
def test_every_speed_of_the_table_discretises_to_scipys_bits(path: Path):
    p = load_calibration(path).plant
    speeds = np.arange(p.speed_min_rpm, p.speed_max_rpm + p.speed_table_step_rpm, p.speed_table_step_rpm / 7)
    for speed in speeds:
        taus = scale_with_speed(p.tau1_s, p.tau2_s, p.tau3_s, float(speed), p.reference_speed_rpm)
        Ac, Bc, Cc = continuous_model(taus)
        A, B, C, _, _ = cont2discrete((Ac, Bc, Cc, np.zeros((1, 1))), p.sample_time_s, method="zoh")
        plant = discretise(taus, p.sample_time_s)
        for mine, scipys in ((plant.A, A), (plant.B, B), (plant.C, C)):
            assert mine.shape == scipys.shape
            assert mine.dtype == scipys.dtype
            assert mine.tobytes() == scipys.tobytes()
