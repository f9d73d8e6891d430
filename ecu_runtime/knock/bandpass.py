"""Band-pass of the knock signal (Section 4.3: 3-18 kHz), designed once per sample rate.

The filter is applied forward and backward (``sosfiltfilt``, zero phase) to each complete window.
A window is only analysed after its last sample has arrived, so the non-causal pass costs no
latency, and it removes the filter's group delay, which is a time: for the 4th-order-per-edge
Butterworth at 60 kHz it is 40-140 µs across the band (most at the low edge), i.e. 0.4-1.3° at
1500 rpm but 1.4-5.1° at 6000 rpm. A causal ``sosfilt`` therefore shifts the detected MFB75 later
by an amount that depends on speed and on the resonance frequency, which no constant offset
removes: on synthetic single-resonance bursts (bench/knock_window.py) the mean error was
+0.1..+0.5° at 1500 rpm and +1.1..+4.3° at 6000 rpm for 4-15 kHz resonances, against
-0.3..-0.7° at both speeds with zero phase (the symmetric smear of the onset). The price is twice
the filtering work and transients at both window ends, so the window the sensor side delivers
should start and end a few degrees beyond ``window_start_deg`` / ``window_end_deg``.
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["BandPass", "design_bandpass", "min_window_samples"]

_DESIGN_CACHE_SIZE = 8
"""Distinct sample rates kept designed; in service there is one (the ADC's)."""


@functools.lru_cache(maxsize=_DESIGN_CACHE_SIZE)
def design_bandpass(fs_hz: float, low_hz: float, high_hz: float, order: int) -> np.ndarray:
    """Butterworth band-pass as second-order sections (numerically safe at high order).

    The array is shared by every caller (cached): do not modify it. (It cannot be flagged read-only:
    scipy's ``sosfilt`` rejects read-only coefficient buffers.)

    Raises ValueError for an empty band or a band edge at or above Nyquist.
    """
    if not 0 < low_hz < high_hz < fs_hz / 2:
        raise ValueError(
            f"band-pass needs 0 < low < high < fs/2, got low={low_hz!r} Hz, high={high_hz!r} Hz, "
            f"fs={fs_hz!r} Hz"
        )
    if order < 1:
        raise ValueError(f"band-pass order must be >= 1, got {order!r}")
    from scipy import signal  # noqa: PLC0415 - 0.3-0.5 s: only a knock calibration pays for it

    return signal.butter(order, (low_hz, high_hz), btype="bandpass", fs=fs_hz, output="sos")


def min_window_samples(sos: np.ndarray) -> int:
    """Shortest window ``sosfiltfilt`` accepts with its default odd-extension padding."""
    return _pad_length(sos) + 1


def _pad_length(sos: np.ndarray) -> int:
    """``sosfiltfilt``'s default padding: three times the filter's effective number of taps."""
    trailing_zeros = min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    return 3 * (2 * len(sos) + 1 - trailing_zeros)


@functools.lru_cache(maxsize=_DESIGN_CACHE_SIZE)
def _zero_phase_design(
    fs_hz: float, low_hz: float, high_hz: float, order: int
) -> tuple[np.ndarray, np.ndarray, int]:
    """Sections, their unit-step initial state and the padding length, computed once per rate.

    ``sosfilt_zi`` solves a linear system per section and costs more than filtering a whole window
    (≈ 330 µs against ≈ 30 µs measured), so it is not left to ``sosfiltfilt`` to redo per window.
    """
    from scipy import signal  # noqa: PLC0415

    sos = design_bandpass(fs_hz, low_hz, high_hz, order)
    return sos, signal.sosfilt_zi(sos), _pad_length(sos)


class BandPass:
    """The calibrated band-pass, designed for each sample rate it meets and then reused."""

    def __init__(self, low_hz: float, high_hz: float, order: int) -> None:
        self.low_hz, self.high_hz, self.order = low_hz, high_hz, order

    def sos(self, fs_hz: float) -> np.ndarray:
        """Second-order sections for ``fs_hz`` (designed on first use, then cached)."""
        return design_bandpass(float(fs_hz), self.low_hz, self.high_hz, self.order)

    def supports(self, fs_hz: float) -> bool:
        """Whether the band lies below the Nyquist frequency of ``fs_hz``."""
        return self.high_hz < fs_hz / 2

    def min_samples(self, fs_hz: float) -> int:
        """Shortest window that can be filtered at ``fs_hz``."""
        return _zero_phase_design(float(fs_hz), self.low_hz, self.high_hz, self.order)[2] + 1

    def apply(self, samples: np.ndarray, fs_hz: float) -> np.ndarray:
        """Zero-phase band-passed copy of one window: what ``sosfiltfilt`` computes, with its
        defaults (odd extension, initial states scaled to the end values), minus the per-call
        design of the initial state."""
        sos, zi, edge = _zero_phase_design(float(fs_hz), self.low_hz, self.high_hz, self.order)
        x = np.asarray(samples, dtype=float)
        if x.ndim != 1 or x.size <= edge:
            raise ValueError(f"zero-phase band-pass needs a 1-D window of more than {edge} samples")
        extended = np.concatenate((2 * x[0] - x[edge:0:-1], x, 2 * x[-1] - x[-2 : -(edge + 2) : -1]))
        from scipy import signal  # noqa: PLC0415 - loaded by the design: a lookup in sys.modules

        forward, _ = signal.sosfilt(sos, extended, zi=zi * extended[0])
        backward, _ = signal.sosfilt(sos, forward[::-1], zi=zi * forward[-1])
        return backward[::-1][edge:-edge]
