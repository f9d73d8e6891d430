"""The knock sensor: Table 4-3 ordering from the physics, spectrum, timing, ADC."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from hil_sim.diesel import Blend, DieselEngineModel, InjectionSettings, KnockSensorConfig, to_int16_counts

from .conftest import (
    BLENDS,
    MAIN_4_1200,
    MAIN_13_1500,
    PILOT_1200,
    knock_int,
    knock_int_per_degree,
    mean_knock_int,
    run,
)

# three 40-cycle tests: over 40 cycles alone the B0–B50 gap at 1500 rpm is ≈ 3 standard errors, so
# a 40-cycle mean orders the blends for most seeds but not all; over 120 it is ≈ 4–5
ORDERING_CYCLES = 120


@pytest.mark.parametrize(("speed", "injection"), [MAIN_13_1500, PILOT_1200])
def test_knock_intensity_orders_b0_below_b50_below_b100(speed: float, injection: InjectionSettings) -> None:
    b0, b50, b100 = (mean_knock_int(speed, injection, b, ORDERING_CYCLES) for b in BLENDS)
    assert b0 < b50 <= b100


def test_a_pilot_injection_lowers_knock_intensity() -> None:
    for blend in BLENDS:
        with_pilot = mean_knock_int(*PILOT_1200, blend)
        assert with_pilot < mean_knock_int(*MAIN_4_1200, blend)  # the same main injection alone
        assert with_pilot < 0.6 * mean_knock_int(*MAIN_13_1500, blend)  # Table 4-3: 4.4 against 18.1 (B0)


def test_advancing_the_main_injection_raises_knock_intensity() -> None:
    # Fig. 4-7 and Table 4-2: 13° BTDC knocks hardest, 7° least
    early, late = (mean_knock_int(1500.0, InjectionSettings(t, 0.5), 0.5) for t in (13.0, 7.0))
    assert early > 1.3 * late


def test_b0_knock_intensity_is_of_the_papers_order() -> None:
    # the one figure the wall accelerance was set to (Table 4-3: 18.1 V·° at 1500 rpm, 13°/0.5 ms)
    assert mean_knock_int(*MAIN_13_1500, 0.0) == pytest.approx(18.1, rel=0.25)


def test_knock_per_degree_peaks_near_mfb75() -> None:
    # Fig. 4-3/4-4: the KnockIntCA peak sits at the MFB75 location
    offsets = []
    for cycle in run(*MAIN_13_1500, 0.5):
        per_degree = knock_int_per_degree(cycle, 0, 40)
        offsets.append(np.argmax(per_degree) + 0.5 - cycle.true_mfb75_deg)
    assert abs(np.median(offsets)) < 1.5


def test_knock_is_weak_before_the_rapid_burn_and_strong_after_it() -> None:
    ratios = []
    for cycle in run(*MAIN_13_1500, 0.0):
        before = knock_int(cycle, cycle.true_mfb10_deg - 10.0, 10.0)
        after = knock_int(cycle, cycle.true_mfb75_deg, 10.0)
        ratios.append(after / before)
    assert np.median(ratios) > 5.0


def test_during_combustion_the_energy_is_in_the_3_to_18_khz_band() -> None:
    fractions, gains = [], []
    for cycle in run(*MAIN_13_1500, 0.5)[:10]:
        angles = cycle.knock_angles_deg
        burning = (angles >= 0.0) & (angles < 25.0)
        quiet = (angles >= -30.0) & (angles < -5.0)
        frequency, power = signal.periodogram(
            cycle.knock_samples_v[burning], cycle.sample_rate_hz, window="hann"
        )
        in_band = (frequency >= 3000.0) & (frequency <= 18000.0)
        fractions.append(power[in_band].sum() / power.sum())
        _, quiet_power = signal.periodogram(cycle.knock_samples_v[quiet], cycle.sample_rate_hz, window="hann")
        gains.append(power[in_band].sum() / quiet_power[in_band].sum())
    assert np.median(fractions) > 0.8
    assert np.median(gains) > 30.0  # combustion, not the background, fills the band


def test_samples_span_the_window_at_60_khz() -> None:
    cycle = run(*MAIN_13_1500, 0.0)[0]
    # 120° at 1500 rpm is 13.33 ms: 800 samples, 0.15° apart
    assert cycle.sample_count == 800
    assert cycle.knock_angles_deg[0] == cycle.window_start_deg == -30.0
    assert np.diff(cycle.knock_angles_deg) == pytest.approx(np.full(799, 0.15))


def test_the_window_is_a_parameter() -> None:
    config = KnockSensorConfig(window_start_deg=-10.0, window_end_deg=50.0)
    cycle = DieselEngineModel(seed=0, sensor_config=config).cycle(
        1200.0, Blend(0.0), InjectionSettings(13.0, 0.5)
    )
    assert cycle.window_start_deg == -10.0
    assert cycle.sample_count == 500  # 60° at 7200 °/s


def test_samples_are_adc_codes_and_pack_losslessly_into_int16() -> None:
    cycle = run(*MAIN_13_1500, 1.0)[0]
    lsb = 2 * cycle.knock_full_scale_v / 65536
    codes = cycle.knock_samples_v / lsb
    assert codes == pytest.approx(np.rint(codes), abs=1e-9)
    counts = cycle.knock_counts()
    assert counts.dtype == np.int16
    assert counts * (cycle.knock_full_scale_v / 32768) == pytest.approx(cycle.knock_samples_v, abs=1e-12)


def test_int16_conversion_clips_beyond_full_scale() -> None:
    assert to_int16_counts(np.array([-9.0, 0.0, 9.0]), 5.0).tolist() == [-32768, 0, 32767]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sample_rate_hz": 8000.0}, "sample_rate_hz"),
        ({"window_start_deg": 10.0, "window_end_deg": 5.0}, "window"),
        ({"window_end_deg": 200.0}, "window"),
        ({"mode_frequencies_hz": (5000.0, 8000.0)}, "equal"),
        ({"mode_frequencies_hz": (5000.0, 8000.0, 11000.0, 40000.0)}, "mode at"),
        ({"mode_damping_ratios": (0.0, 0.03, 0.035, 0.04)}, "damping"),
    ],
)
def test_an_impossible_sensor_configuration_is_refused(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        KnockSensorConfig(**kwargs)
