"""The wall-mounted knock sensor (accelerometer) of Chapter 4, sampled at 60 kHz over a crank window.

Why the signal follows the *change* of the pressure-rise rate: the liner is loaded by p·A, and a
lightly damped structural mode (here four, 5.6–14.6 kHz, inside the paper's 3–18 kHz band) only
rings at its own frequency. Integrating its Duhamel integral by parts twice, a load rising at a
constant rate merely shifts the static deflection; what sets the mode ringing is d²p/dt², the
curvature of the pressure rise, strongest at the onset and end of the fast premixed burn. Diesel
autoignition is spatially random (many pockets at different instants and places), so the phase of
that forcing is random: the excitation is white noise whose RMS is |d²p_c/dt²| (p_c the combustion
part of the pressure, (γ − 1)/V · dQ/dt integrated), times the wall accelerance (g per bar/ms²)
and the sensor sensitivity (V/g); each mode is normalised to unit RMS gain. A faster burn has a
larger curvature, so more excitation: KnockInt grows with the burn rate, falls when a pilot turns
the main injection into a slow diffusion burn. A mode rings up and down with its time constant
1/(ζω) (0.2–1.1 ms), so the signal peaks towards the end of the rapid burn, near MFB75, as Fig. 4-3
shows; the cycle's coupling (where the pockets ignite relative to the sensor) varies lognormally.

Besides combustion: mechanical noise (a stationary broadband background through the same modes;
injector needle opening and closing knocks; piston slap after TDC, scaled with cylinder pressure;
intake valve seating and exhaust blowdown where the window reaches them), low-frequency vibration
(engine orders 1, 2 and 4 growing with speed², a 1.6 kHz block mode driven by the smooth pressure-rise
pulse) and electrical noise (white, and 60 Hz mains). The ADC quantises to ``adc_bits`` over
±``adc_full_scale_v`` and clips; the same full scale is the suggested one for the int16 samples of
the CAN frames (``to_int16_counts``: with 16 bits the conversion is lossless).

The 0.40 g per bar/ms² wall accelerance (with 30 mV/g) was chosen so that B0 at 1500 rpm with
0.5 ms at 13° BTDC gives a KnockInt (band-passed 3–18 kHz, rectified, TDC..TDC+20°, V·°) of the
paper's order (Table 4-3: 18.1). It scales all KnockInts alike: their ordering over blends and
injection strategies is not tuned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

__all__ = ["KnockSensor", "KnockSensorConfig", "to_int16_counts"]

_PRE_ROLL_S = 0.005  # simulated before the window so the modes carry their stationary background
_IMPULSE_RESPONSE_S = 0.05


@dataclass(frozen=True)
class KnockSensorConfig:
    """Sensor, structure, noise and ADC. Angles in ° ATDC (negative before TDC)."""

    sample_rate_hz: float = 60_000.0
    window_start_deg: float = -30.0
    window_end_deg: float = 90.0
    mode_frequencies_hz: tuple[float, ...] = (5_600.0, 8_300.0, 11_200.0, 14_600.0)
    mode_damping_ratios: tuple[float, ...] = (0.025, 0.03, 0.035, 0.04)
    mode_weights: tuple[float, ...] = (1.0, 0.8, 0.6, 0.45)
    wall_acceleration_g_per_bar_per_ms2: float = 0.40
    sensitivity_v_per_g: float = 0.030  # typical automotive knock sensor, 20–35 mV/g
    coupling_variation: float = 0.15  # relative, lognormal, per cycle
    background_v_rms: float = 0.015
    injector_knock_v: float = 0.12
    piston_slap_deg: float = 8.0
    piston_slap_jitter_deg: float = 1.0
    piston_slap_v_per_100_bar: float = 0.08
    intake_valve_closing_deg: float = -145.0
    intake_valve_seat_v: float = 0.3
    exhaust_valve_opening_deg: float = 130.0
    blowdown_v_rms: float = 0.08
    blowdown_duration_deg: float = 15.0
    engine_order_v_at_1500_rpm: tuple[float, ...] = (0.015, 0.010, 0.006)  # orders 1, 2, 4
    block_mode_hz: float = 1_600.0
    block_mode_damping_ratio: float = 0.08
    block_mode_v_per_bar_per_ms: float = 0.02
    electrical_noise_v_rms: float = 0.004
    mains_hum_v: float = 0.008
    mains_frequency_hz: float = 60.0
    adc_full_scale_v: float = 5.0
    adc_bits: int = 16

    def __post_init__(self) -> None:
        nyquist = self.sample_rate_hz / 2.0
        if not (math.isfinite(self.sample_rate_hz) and self.sample_rate_hz >= 20_000.0):
            raise ValueError(f"KnockSensorConfig.sample_rate_hz = {self.sample_rate_hz!r}: must be ≥ 20 kHz")
        if not -180.0 <= self.window_start_deg < self.window_end_deg <= 180.0:
            raise ValueError(
                f"KnockSensorConfig window [{self.window_start_deg!r}, {self.window_end_deg!r}]: "
                "must satisfy −180 ≤ start < end ≤ 180 ° ATDC"
            )
        counts = {len(self.mode_frequencies_hz), len(self.mode_damping_ratios), len(self.mode_weights)}
        if len(counts) != 1 or not self.mode_frequencies_hz:
            raise ValueError(
                "KnockSensorConfig: mode frequencies, damping ratios and weights need equal, non-zero length"
            )
        for frequency in (*self.mode_frequencies_hz, self.block_mode_hz):
            if not 0.0 < frequency < 0.9 * nyquist:
                raise ValueError(
                    f"KnockSensorConfig: mode at {frequency!r} Hz must be in (0, {0.9 * nyquist:g}) Hz"
                )
        for ratio in (*self.mode_damping_ratios, self.block_mode_damping_ratio):
            if not 0.0 < ratio < 0.5:
                raise ValueError(f"KnockSensorConfig: damping ratio {ratio!r} must be in (0, 0.5)")
        if not 8 <= self.adc_bits <= 16 or self.adc_full_scale_v <= 0.0:
            raise ValueError("KnockSensorConfig: adc_bits must be 8–16 and adc_full_scale_v > 0")

    @property
    def adc_lsb_v(self) -> float:
        return 2.0 * self.adc_full_scale_v / 2**self.adc_bits

    @property
    def volts_per_bar_per_ms2(self) -> float:
        """Combustion-signal RMS per bar/ms² of |d²p_c/dt²|: accelerance · sensitivity."""
        return self.wall_acceleration_g_per_bar_per_ms2 * self.sensitivity_v_per_g


def _unit_rms_resonator(
    frequency_hz: float, damping_ratio: float, sample_rate_hz: float
) -> tuple[np.ndarray, np.ndarray]:
    """A second-order band-pass mode scaled so unit-variance white input gives unit-RMS output."""
    b, a = signal.iirpeak(frequency_hz, 1.0 / (2.0 * damping_ratio), sample_rate_hz)
    impulse = np.zeros(round(_IMPULSE_RESPONSE_S * sample_rate_hz))
    impulse[0] = 1.0
    response = signal.lfilter(b, a, impulse)
    return b / math.sqrt(float(np.sum(response**2))), a


def to_int16_counts(samples_v: np.ndarray, full_scale_v: float) -> np.ndarray:
    """Samples as int16 counts of ``full_scale_v``/32768 V (rounded, clipped): what the frames carry."""
    counts = np.rint(np.asarray(samples_v, dtype=float) * (32768.0 / full_scale_v))
    return np.clip(counts, -32768, 32767).astype(np.int16)


class KnockSensor:
    """Turns one cycle's combustion into sensor samples; the filters are designed once per configuration."""

    __slots__ = ("_block_mode", "_impulse_scale", "_modes", "config")

    def __init__(self, config: KnockSensorConfig) -> None:
        self.config = config
        fs = config.sample_rate_hz
        weights = np.asarray(config.mode_weights, dtype=float)
        weights /= math.sqrt(float(np.sum(weights**2)))
        self._modes = tuple(
            (weight * b, a)
            for (b, a), weight in (
                (_unit_rms_resonator(f, z, fs), w)
                for f, z, w in zip(
                    config.mode_frequencies_hz, config.mode_damping_ratios, weights, strict=True
                )
            )
        )
        impulse = np.zeros(round(_IMPULSE_RESPONSE_S * fs))
        impulse[0] = 1.0
        response = sum(signal.lfilter(b, a, impulse) for b, a in self._modes)
        self._impulse_scale = 1.0 / float(np.max(np.abs(response)))  # a knock of 1 V peaks at 1 V
        self._block_mode = signal.iirpeak(
            config.block_mode_hz, 1.0 / (2.0 * config.block_mode_damping_ratio), fs
        )

    def sample_angles_deg(self, speed_rpm: float) -> np.ndarray:
        cfg = self.config
        step = 6.0 * speed_rpm / cfg.sample_rate_hz
        count = math.floor((cfg.window_end_deg - cfg.window_start_deg) / step + 1e-9)
        return cfg.window_start_deg + step * np.arange(count)

    def samples_v(
        self,
        speed_rpm: float,
        crank_deg: np.ndarray,
        pressure_pa: np.ndarray,
        combustion_rate_bar_per_ms: np.ndarray,
        injector_events_deg: list[float],
        rng: np.random.Generator,
    ) -> np.ndarray:
        """Sensor output (V) at ``sample_angles_deg``; the rate is per grid step (at the step midpoints)."""
        cfg = self.config
        fs = cfg.sample_rate_hz
        deg_per_sample = 6.0 * speed_rpm / fs
        window = self.sample_angles_deg(speed_rpm)
        pre = math.ceil(_PRE_ROLL_S * fs)
        angles = window[0] + deg_per_sample * np.arange(-pre, window.size)
        mid_deg = 0.5 * (crank_deg[:-1] + crank_deg[1:])
        rate = np.interp(angles, mid_deg, combustion_rate_bar_per_ms, left=0.0, right=0.0)
        step_ms = (crank_deg[1] - crank_deg[0]) / (6.0 * speed_rpm) * 1e3
        curvature = np.abs(np.gradient(combustion_rate_bar_per_ms, step_ms))
        jerk = np.interp(angles, mid_deg, curvature, left=0.0, right=0.0)
        combustion_rng, background_rng, mechanical_rng, electrical_rng = rng.spawn(4)

        coupling = math.exp(cfg.coupling_variation * combustion_rng.standard_normal())
        excitation = (
            (cfg.volts_per_bar_per_ms2 * coupling) * jerk * combustion_rng.standard_normal(angles.size)
        )
        excitation += cfg.background_v_rms * background_rng.standard_normal(angles.size)
        excitation += self._knocks(
            angles, deg_per_sample, crank_deg, pressure_pa, injector_events_deg, mechanical_rng
        )
        volts = np.zeros(angles.size)
        for b, a in self._modes:
            volts += signal.lfilter(b, a, excitation)
        volts += self._low_frequency(angles, speed_rpm, rate)
        volts += cfg.electrical_noise_v_rms * electrical_rng.standard_normal(angles.size)
        phase = electrical_rng.uniform(0.0, 2.0 * math.pi)
        volts += cfg.mains_hum_v * np.sin(
            2.0 * math.pi * cfg.mains_frequency_hz * angles / (6.0 * speed_rpm) + phase
        )
        lsb = cfg.adc_lsb_v
        top = 2 ** (cfg.adc_bits - 1)
        return np.clip(np.rint(volts[pre:] / lsb), -top, top - 1) * lsb

    def _knocks(
        self,
        angles: np.ndarray,
        deg_per_sample: float,
        crank_deg: np.ndarray,
        pressure_pa: np.ndarray,
        injector_events_deg: list[float],
        rng: np.random.Generator,
    ) -> np.ndarray:
        """Mechanical excitation: impulses (scaled to their peak in the output) and the blowdown burst."""
        cfg = self.config
        out = np.zeros(angles.size)

        def knock(angle: float, volts: float) -> None:
            index = round((angle - angles[0]) / deg_per_sample)
            if 0 <= index < angles.size:
                out[index] += volts * self._impulse_scale

        for angle in injector_events_deg:
            knock(angle, cfg.injector_knock_v)
        slap = cfg.piston_slap_deg + cfg.piston_slap_jitter_deg * rng.standard_normal()
        knock(slap, cfg.piston_slap_v_per_100_bar * float(np.interp(slap, crank_deg, pressure_pa)) / 1e7)
        knock(cfg.intake_valve_closing_deg, cfg.intake_valve_seat_v)
        since_opening = angles - cfg.exhaust_valve_opening_deg
        blowdown = (since_opening >= 0.0) & (since_opening < cfg.blowdown_duration_deg)
        decay = np.exp(-since_opening[blowdown] / (cfg.blowdown_duration_deg / 3.0))
        out[blowdown] += cfg.blowdown_v_rms * decay * rng.standard_normal(decay.size)
        return out

    def _low_frequency(self, angles: np.ndarray, speed_rpm: float, rate: np.ndarray) -> np.ndarray:
        """Below the band: engine orders 1, 2, 4 (inertia forces, ∝ speed²) and the block mode."""
        cfg = self.config
        theta = np.radians(angles)
        scale = (speed_rpm / 1500.0) ** 2
        out = np.zeros(angles.size)
        for order, amplitude in zip((1, 2, 4), cfg.engine_order_v_at_1500_rpm, strict=True):
            out += scale * amplitude * np.sin(order * theta + 0.7 * order)
        b, a = self._block_mode
        return out + cfg.block_mode_v_per_bar_per_ms * signal.lfilter(b, a, rate)
