"""Crank-angle integrals of the rectified knock signal: KnockIntCA (4.6) and KnockInt (4.5).

The band-passed signal is rectified so that the integrals measure intensity (the filtered signal
itself integrates to about zero). Samples are uniform in time; at speed N [rpm] and sample rate
fs [Hz] there are fs / (6 N) samples per crank degree, in general not a whole number, so degree
boundaries fall between samples. The integral is that of the piecewise-linear interpolant of the
rectified samples (the trapezoid rule), evaluated exactly at fractional sample positions; summing
KnockIntCA over whole degrees therefore reproduces the trapezoid integral over the same span.
Units: signal units × crank degrees.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CrankIntegrator", "samples_per_degree"]


def samples_per_degree(fs_hz: float, speed_rpm: float) -> float:
    """fs / (6 N): one crank degree lasts 1 / (6 N) s at N rpm."""
    return fs_hz / (6.0 * speed_rpm)


class CrankIntegrator:
    """Cumulative crank-angle integral of one window of rectified samples, queried at any angles.

    ``start_deg`` is the crank angle of the first sample (0 = firing TDC).
    """

    def __init__(self, filtered: np.ndarray, start_deg: float, samples_per_deg: float) -> None:
        if filtered.ndim != 1 or filtered.size < 2:
            raise ValueError(f"need a 1-D window of at least 2 samples, got shape {filtered.shape}")
        self.start_deg = start_deg
        self.samples_per_deg = samples_per_deg
        self._deg_per_sample = 1.0 / samples_per_deg
        self._rectified = np.abs(filtered)
        self._cumulative = np.empty_like(self._rectified)
        self._cumulative[0] = 0.0
        np.cumsum(self._rectified[:-1] + self._rectified[1:], out=self._cumulative[1:])
        self._cumulative[1:] *= 0.5 * self._deg_per_sample

    @property
    def end_deg(self) -> float:
        """Crank angle of the last sample."""
        return self.start_deg + (self._rectified.size - 1) * self._deg_per_sample

    def covers(self, low_deg: float, high_deg: float) -> bool:
        """Whether [low_deg, high_deg] lies within the sampled span."""
        return self.start_deg <= low_deg and high_deg <= self.end_deg

    def cumulative_at(self, angles_deg: np.ndarray) -> np.ndarray:
        """∫ from the first sample to each angle of |knock| dθ (exact for the piecewise-linear signal)."""
        position = (np.asarray(angles_deg, dtype=float) - self.start_deg) * self.samples_per_deg
        last = self._rectified.size - 1
        if position.size and (position.min() < 0 or position.max() > last * (1 + 1e-12)):
            raise ValueError(
                f"angles {np.min(angles_deg)!r}..{np.max(angles_deg)!r}° outside the window "
                f"{self.start_deg!r}..{self.end_deg!r}°"
            )
        position = np.minimum(position, last)
        index = np.minimum(position.astype(np.intp), last - 1)
        fraction = position - index
        left = self._rectified[index]
        slope = self._rectified[index + 1] - left
        return self._cumulative[index] + self._deg_per_sample * fraction * (left + 0.5 * slope * fraction)

    def per_degree(self, first_deg: int, count: int) -> np.ndarray:
        """KnockIntCA(i) = ∫_i^{i+1} |knock| dθ for i = first_deg .. first_deg + count - 1 (4.6)."""
        boundaries = first_deg + np.arange(count + 1, dtype=float)
        return np.diff(self.cumulative_at(boundaries))

    def between(self, low_deg: float, high_deg: float) -> float:
        """∫_low^high |knock| dθ; KnockInt (4.5) is ``between(0, 20)``."""
        low, high = self.cumulative_at(np.array([low_deg, high_deg]))
        return float(high - low)
