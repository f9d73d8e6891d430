"""Every shipped scenario runs; the speed sweep drives the engine along its profile."""

from __future__ import annotations

import numpy as np
import pytest

from hil_sim import list_scenarios, load_scenario
from tests.hil_sim.conftest import Rig


@pytest.mark.parametrize("name", list_scenarios())
def test_each_shipped_scenario_runs_and_sends_its_frames(make_rig, name: str) -> None:
    rig: Rig = make_rig(load_scenario(name))
    for k in range(1, 121):
        rig.run_to(k * 0.025)
    assert sum(rig.engine.stats.frames_sent.values()) == len(rig.frames) + rig.engine.stats.frames_suppressed
    assert rig.engine.stats.injections > 0


def test_the_speed_sweep_follows_its_profile_within_one_housekeeping_step(make_rig) -> None:
    scenario = load_scenario("speed-sweep")
    rig: Rig = make_rig(scenario)
    times = np.array([p.t_s for p in scenario.profile])
    speeds = np.array([p.speed_rpm for p in scenario.profile])
    steepest_rpm_per_s = np.max(np.abs(np.diff(speeds) / np.diff(times)))
    for k in range(1, round(scenario.duration_s / 0.025) + 1):
        rig.run_to(k * 0.025, keep=False)
        truth = rig.engine.truth
        expected = np.interp(truth.t_s, times, speeds)
        assert truth.speed_rpm == pytest.approx(expected, abs=steepest_rpm_per_s * 0.010 + 1e-6)
    revolutions = np.trapezoid(np.append(speeds, speeds[-1]), np.append(times, scenario.duration_s)) / 60.0
    assert rig.engine.stats.injections == pytest.approx(revolutions / 2, abs=2)  # one per 720°
