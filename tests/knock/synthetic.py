"""Synthetic knock-sensor windows (damped resonance bursts at known crank angles plus noise), and
[knock] section data: a speed × load table and a blend-map point."""

from __future__ import annotations

import numpy as np

from ecu_runtime.calibration.knock_section import KnockSection
from ecu_runtime.knock.from_calibration import knock_settings
from ecu_runtime.knock.settings import KnockSettings

FS_HZ = 60_000.0
RESONANCES_HZ = (6_800.0, 11_500.0, 15_200.0)

TABLE = {"speed_rpm": [1200.0, 1500.0], "load_imep_bar": [3.0, 5.0, 7.0], "values": [[0.6, 0.7, 0.8]] * 2}
POINT = {
    "speed_rpm": 1500.0,
    "main_timing_deg_btdc": 13.0,
    "pilot_pulse_ms": 0.0,
    "knock_int": [18.1, 48.6, 57.4],
    "mfb75_deg": [6.4, 5.1, 4.0],
    "knock_int_spread": 4.0,
    "mfb75_spread_deg": 0.8,
}


def section(**changes: object) -> KnockSection:
    """The paper's values (Sections 4.2-4.4) with a -10..+40° window, updated by ``changes``."""
    data: dict[str, object] = {
        "sample_rate_hz": FS_HZ,
        "band_low_hz": 3000.0,
        "band_high_hz": 18000.0,
        "filter_order": 4,
        "window_start_deg": -10,
        "window_end_deg": 40,
        "knock_int_end_deg": 20.0,
        "threshold": 0.7,
        "ratio": 1.5,
        "offset_deg": 0.0,
        "mfb75_resolution": "degree",
        "blend_smoothing": "mean",
        "blend_smoothing_cycles": 40,
        "load_imep_bar": 5.0,
        "main_timing_deg_btdc": 10.0,
        "pilot_pulse_ms": 0.0,
    }
    data.update(changes)
    return KnockSection.model_validate(data)


def processing(**changes: object) -> KnockSettings:
    """The knock processing's settings of ``section(**changes)``."""
    return knock_settings(section(**changes))


def sample_angles(start_deg: float, end_deg: float, speed_rpm: float, fs_hz: float = FS_HZ) -> np.ndarray:
    """Crank angle of each sample from ``start_deg`` while the angle is <= ``end_deg``."""
    step = 6.0 * speed_rpm / fs_hz
    return start_deg + step * np.arange(int(np.floor((end_deg - start_deg) / step)) + 1)


def burst(
    angles_deg: np.ndarray,
    speed_rpm: float,
    onset_deg: float,
    amplitude: float,
    decay_deg: float = 10.0,
    resonances_hz: tuple[float, ...] = RESONANCES_HZ,
) -> np.ndarray:
    """Structural resonances excited from ``onset_deg`` on, fading over ``decay_deg`` crank degrees

    (the rapid combustion after MFB75 keeps exciting them, Figs. 4-3 to 4-5)."""
    t_s = (angles_deg - onset_deg) / (6.0 * speed_rpm)
    ringing = sum(np.sin(2 * np.pi * f * t_s + k) for k, f in enumerate(resonances_hz)) / len(resonances_hz)
    envelope = amplitude * np.exp(-(angles_deg - onset_deg) / decay_deg)
    return np.where(t_s >= 0, envelope * ringing, 0.0)


def knock_window(
    speed_rpm: float,
    onset_deg: float,
    amplitude: float = 4.0,
    noise: float = 0.03,
    start_deg: float = -15.3,
    end_deg: float = 45.0,
    seed: int = 0,
) -> tuple[np.ndarray, float]:
    """Samples and start angle of one window with a burst at ``onset_deg`` and white noise."""
    angles = sample_angles(start_deg, end_deg, speed_rpm)
    rng = np.random.default_rng(seed)
    return burst(angles, speed_rpm, onset_deg, amplitude) + noise * rng.standard_normal(
        angles.size
    ), start_deg
