"""The model's contract: determinism under a seed, bad input, what a cycle carries."""

from __future__ import annotations

import numpy as np
import pytest

from hil_sim.diesel import Blend, DieselEngineModel, InjectionSettings

INJECTION = InjectionSettings(13.0, 0.5)


def test_the_same_seed_gives_the_same_cycles() -> None:
    a, b = DieselEngineModel(seed=7), DieselEngineModel(seed=7)
    for _ in range(3):
        ca, cb = a.cycle(1500.0, Blend(0.5), INJECTION), b.cycle(1500.0, Blend(0.5), INJECTION)
        assert np.array_equal(ca.knock_samples_v, cb.knock_samples_v)
        assert np.array_equal(ca.pressure_bar, cb.pressure_bar)
        assert ca.true_mfb75_deg == cb.true_mfb75_deg


def test_other_seeds_and_later_cycles_differ() -> None:
    first = DieselEngineModel(seed=7).cycle(1500.0, Blend(0.5), INJECTION)
    other_seed = DieselEngineModel(seed=8).cycle(1500.0, Blend(0.5), INJECTION)
    model = DieselEngineModel(seed=7)
    model.cycle(1500.0, Blend(0.5), INJECTION)
    second = model.cycle(1500.0, Blend(0.5), INJECTION)
    assert first.true_mfb75_deg != other_seed.true_mfb75_deg
    assert first.true_mfb75_deg != second.true_mfb75_deg
    assert not np.array_equal(first.knock_samples_v, other_seed.knock_samples_v)


def test_a_cycle_depends_on_its_index_not_on_what_earlier_cycles_ran() -> None:
    straight = DieselEngineModel(seed=3)
    straight.cycle(1500.0, Blend(0.5), INJECTION)
    third_a = straight.cycle_at(2, 1200.0, Blend(1.0), INJECTION)
    detour = DieselEngineModel(seed=3)
    detour.cycle(900.0, Blend(0.0), InjectionSettings(4.0, 0.5, 24.0, 0.3))
    detour.cycle(2500.0, Blend(0.2), INJECTION)
    third_b = detour.cycle(1200.0, Blend(1.0), INJECTION)
    assert third_b.cycle_index == 2
    assert np.array_equal(third_a.knock_samples_v, third_b.knock_samples_v)


def test_cycle_arrays_are_read_only() -> None:
    cycle = DieselEngineModel(seed=0).cycle(1500.0, Blend(0.0), INJECTION)
    for array in (
        cycle.knock_samples_v,
        cycle.pressure_bar,
        cycle.mfb,
        cycle.crank_deg,
        cycle.knock_angles_deg,
    ):
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 1.0


@pytest.mark.parametrize("speed", [0.0, 250.0, 6500.0, float("nan"), True, "1500"])
def test_a_speed_outside_the_range_is_refused(speed: object) -> None:
    with pytest.raises(ValueError, match="speed_rpm"):
        DieselEngineModel(seed=0).cycle(speed, Blend(0.0), INJECTION)  # type: ignore[arg-type]


def test_wrong_argument_types_are_refused_by_name() -> None:
    model = DieselEngineModel(seed=0)
    with pytest.raises(ValueError, match="blend"):
        model.cycle(1500.0, 0.5, INJECTION)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="injection"):
        model.cycle(1500.0, Blend(0.5), (13.0, 0.5))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="seed"):
        DieselEngineModel(seed=-1)
    with pytest.raises(ValueError, match="crank_step_deg"):
        DieselEngineModel(crank_step_deg=0.7)


@pytest.mark.parametrize("speed", [300.0, 800.0, 2000.0, 3500.0, 5000.0, 6000.0])
def test_every_speed_in_the_range_gives_a_finite_window(speed: float) -> None:
    cycle = DieselEngineModel(seed=1).cycle(speed, Blend(0.5), InjectionSettings(20.0, 0.6, 40.0, 0.2))
    assert np.all(np.isfinite(cycle.knock_samples_v))
    assert np.all(np.isfinite(cycle.pressure_bar))
    assert cycle.sample_count == int(
        (cycle.window_end_deg - cycle.window_start_deg) * 60_000 / (6 * speed) + 1e-9
    )
