"""Band-pass of Section 4.3: gain at 1, 10 and 30 kHz, zero phase, designed once per sample rate."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from ecu_runtime.knock.bandpass import BandPass, design_bandpass, min_window_samples

FS = 60_000.0


def _gain_db(sos: np.ndarray, freqs_hz: list[float]) -> np.ndarray:
    _, response = signal.sosfreqz(sos, worN=np.asarray(freqs_hz), fs=FS)
    return 20 * np.log10(np.maximum(np.abs(response), 1e-300))


def test_design_attenuates_1_and_30_khz_and_passes_10_khz() -> None:
    gain = _gain_db(design_bandpass(FS, 3000.0, 18000.0, 4), [1000.0, 10_000.0, 29_999.0])
    assert gain[0] < -20
    assert abs(gain[1]) < 0.1
    assert gain[2] < -20


def test_band_edges_are_at_minus_3_db() -> None:
    gain = _gain_db(design_bandpass(FS, 3000.0, 18000.0, 4), [3000.0, 18000.0])
    np.testing.assert_allclose(gain, -3.01, atol=0.05)


def _amplitude_after(bandpass: BandPass, freq_hz: float) -> float:
    t = np.arange(6000) / FS
    out = bandpass.apply(np.sin(2 * np.pi * freq_hz * t), FS)
    return float(np.sqrt(2) * out[1000:-1000].std())


def test_applied_filter_squares_the_gain_and_passes_10_khz() -> None:
    bandpass = BandPass(3000.0, 18000.0, 4)
    assert _amplitude_after(bandpass, 10_000.0) == pytest.approx(1.0, abs=1e-3)
    assert 20 * np.log10(_amplitude_after(bandpass, 1000.0)) < -80  # twice the single pass' -42 dB


def test_applied_filter_has_zero_phase() -> None:
    bandpass = BandPass(3000.0, 18000.0, 4)
    t = np.arange(6000) / FS
    tone = np.sin(2 * np.pi * 7000.0 * t)
    out = bandpass.apply(tone, FS)
    np.testing.assert_allclose(out[1000:-1000], tone[1000:-1000], atol=1e-3)


@pytest.mark.parametrize("length", [28, 101, 403])
def test_applied_filter_equals_scipy_sosfiltfilt(length: int) -> None:
    bandpass = BandPass(3000.0, 18000.0, 4)
    x = np.random.default_rng(length).standard_normal(length)
    np.testing.assert_allclose(
        bandpass.apply(x, FS), signal.sosfiltfilt(bandpass.sos(FS), x), rtol=0, atol=1e-12
    )


def test_window_too_short_to_pad_is_refused() -> None:
    bandpass = BandPass(3000.0, 18000.0, 4)
    with pytest.raises(ValueError, match="more than 27 samples"):
        bandpass.apply(np.ones(bandpass.min_samples(FS) - 1), FS)


def test_design_is_cached_per_sample_rate() -> None:
    bandpass = BandPass(3000.0, 18000.0, 4)
    assert bandpass.sos(FS) is bandpass.sos(60_000)
    assert bandpass.sos(FS) is not bandpass.sos(50_000.0)


@pytest.mark.parametrize(
    ("low", "high", "fs"),
    [(18000.0, 3000.0, FS), (3000.0, 30_000.0, FS), (0.0, 18000.0, FS), (3000.0, 18000.0, 30_000.0)],
    ids=["reversed", "at-nyquist", "zero-low", "above-nyquist-of-lower-rate"],
)
def test_impossible_band_is_refused(low: float, high: float, fs: float) -> None:
    with pytest.raises(ValueError, match="band-pass needs"):
        design_bandpass(fs, low, high, 4)


def test_supports_only_rates_whose_nyquist_is_above_the_band() -> None:
    bandpass = BandPass(3000.0, 18000.0, 4)
    assert bandpass.supports(FS)
    assert not bandpass.supports(36_000.0)


def test_min_window_samples_is_what_sosfiltfilt_accepts() -> None:
    sos = design_bandpass(FS, 3000.0, 18000.0, 4)
    shortest = min_window_samples(sos)
    signal.sosfiltfilt(sos, np.ones(shortest))
    with pytest.raises(ValueError):
        signal.sosfiltfilt(sos, np.ones(shortest - 1))
