"""Cost of the knock task's signal processing per crank-angle window, and what the band-pass choice costs.

Prints µs per window (median, p99, max) of the whole KnockDetector.process (zero-phase band-pass,
KnockIntCA/KnockInt, MFB75 by the shipped method, blend map and smoothing) at 1500 and 6000 rpm,
the same with the other MFB75 method, the parts (both MFB75 methods: the (4.7)-(4.9) rule and the
cumulative-crossing estimator) and the assembly of the window from its frames; in the same run, as
the comparison, a causal single-pass ``sosfilt`` in place of ``sosfiltfilt``. Then how the cost
scales with speed (samples per window) and with cylinder count (windows per second, as a share of
one core), the one-off design cost for a sample rate met for the first time, and the MFB75 bias of
the two filter choices on synthetic bursts (rule method). Prints figures, never gates.
Run: python bench/knock_window.py [--windows N]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
from bench_timing import report, time_calls
from scipy import signal

from ecu_runtime import limit_blas_threads
from ecu_runtime.calibration import load_calibration
from ecu_runtime.knock import BlendSample, KnockDetector, KnockWindow, OperatingPoint, WindowAssembler
from ecu_runtime.knock.bandpass import design_bandpass
from ecu_runtime.knock.blend import fit_blend_map
from ecu_runtime.knock.cumulative import CumulativeMap
from ecu_runtime.knock.from_calibration import knock_settings
from ecu_runtime.knock.integrals import CrankIntegrator
from ecu_runtime.knock.mfb75 import detect_mfb75_degree
from ecu_runtime.knock.settings import KnockSettings

FS_HZ = 60_000.0
DELIVERED_START_DEG = -15.3  # the sensor side's window: calibrated -10..+40° plus filter margin
DELIVERED_END_DEG = 45.0
SAMPLES_PER_FRAME = 28  # int16 samples in a 64-byte CAN FD frame after counter, index, scale and E2E
POINT = OperatingPoint(load_imep_bar=5.0, main_timing_deg_btdc=10.0)

DIESEL_CALIBRATION = Path(__file__).resolve().parents[1] / "calibrations" / "diesel_biodiesel.toml"


def shipped_settings() -> KnockSettings:
    """The shipped [knock] section's settings (its MFB75 method and cumulative map), without its
    fitted offset and blend map (fitted here on synthetic data)."""
    section = load_calibration(DIESEL_CALIBRATION).knock
    assert section is not None, f"{DIESEL_CALIBRATION} has a [knock] section"
    return dataclasses.replace(knock_settings(section), offset_deg=0.0, blend_map=None)


def angles(speed_rpm: float) -> np.ndarray:
    step = 6.0 * speed_rpm / FS_HZ
    count = int((DELIVERED_END_DEG - DELIVERED_START_DEG) / step) + 1
    return DELIVERED_START_DEG + step * np.arange(count)


def burst_window(
    speed_rpm: float, onset_deg: float, amplitude: float, resonance_hz: float, seed: int
) -> np.ndarray:
    """A resonance excited from onset_deg on, fading over 10 crank degrees, plus white noise."""
    theta = angles(speed_rpm)
    t_s = (theta - onset_deg) / (6.0 * speed_rpm)
    ringing = amplitude * np.exp(-(theta - onset_deg) / 10.0) * np.sin(2 * np.pi * resonance_hz * t_s)
    noise = 0.03 * np.random.default_rng(seed).standard_normal(theta.size)
    return np.where(t_s >= 0, ringing, 0.0) + noise


def settings_with_blend_map(shipped: KnockSettings) -> KnockSettings:
    """The shipped settings plus a blend map fitted on synthetic B0/B50/B100 cycles at 1500 and 6000 rpm."""
    plain = KnockDetector(shipped)
    rng = np.random.default_rng(1)
    samples = []
    for speed in (1500.0, 6000.0):
        for fraction, amplitude, onset in ((0.0, 2.0, 10.0), (0.5, 4.0, 8.5), (1.0, 4.5, 7.5)):
            for k in range(30):
                x = burst_window(speed, onset + 0.5 * rng.standard_normal(), amplitude, 7000.0, k)
                result = plain.process(KnockWindow(k, DELIVERED_START_DEG, speed, FS_HZ, x), POINT)
                if result.mfb75_deg is not None and result.knock_int is not None:
                    samples.append(
                        BlendSample(speed, 10.0, 0.0, result.knock_int, result.mfb75_deg, fraction)
                    )
    return dataclasses.replace(shipped, blend_map=fit_blend_map(samples))


def windows_at(speed_rpm: float, count: int) -> list[KnockWindow]:
    rng = np.random.default_rng(int(speed_rpm))
    return [
        KnockWindow(
            k % 256,
            DELIVERED_START_DEG,
            speed_rpm,
            FS_HZ,
            burst_window(speed_rpm, 6.0 + 6.0 * rng.random(), 2.0 + 3.0 * rng.random(), 7000.0, k),
        )
        for k in range(count)
    ]


def assemble_cost(speed_rpm: float, count: int) -> list[int]:
    """ns to feed one window's header and frames (int16 arrays, as decoded) into the assembler."""
    raw = np.round(burst_window(speed_rpm, 8.0, 4.0, 7000.0, 0) / 0.001).astype(np.int16)
    frames = [raw[i : i + SAMPLES_PER_FRAME] for i in range(0, raw.size, SAMPLES_PER_FRAME)]
    assembler = WindowAssembler(SAMPLES_PER_FRAME, max_samples=4096)

    def one(k: int) -> object:
        cycle = k % 256
        assembler.on_sync(cycle, DELIVERED_START_DEG, speed_rpm, FS_HZ, raw.size)
        for index, frame in enumerate(frames):
            window = assembler.on_samples(cycle, index, frame, 0.001)
        return window

    time_calls(one, 200)
    return time_calls(one, count)


def median_us(samples_ns: list[int]) -> float:
    return float(np.median(samples_ns)) / 1000.0


def filter_bias(shipped: KnockSettings, causal: bool) -> dict[tuple[float, float], float]:
    """Mean detected - true onset (°) over onsets 3-15° ATDC, per (resonance, speed), by the rule: the
    bursts' onset is what (4.7)-(4.9) locates (the cumulative map is fitted to the engine, not to them)."""
    detector = KnockDetector(
        dataclasses.replace(shipped, mfb75_method="rule", mfb75_resolution="interpolated")
    )
    if causal:
        detector.bandpass.apply = lambda x, fs: signal.sosfilt(detector.bandpass.sos(fs), x)  # type: ignore[method-assign]
    out = {}
    for resonance in (4000.0, 7000.0, 15000.0):
        for speed in (1500.0, 6000.0):
            errors = []
            for k, onset in enumerate(np.linspace(3.0, 15.0, 49)):
                window = KnockWindow(
                    k, DELIVERED_START_DEG, speed, FS_HZ, burst_window(speed, onset, 4.0, resonance, k)
                )
                result = detector.process(window, POINT)
                if result.mfb75_deg is not None:
                    errors.append(result.mfb75_deg - onset)
            out[(resonance, speed)] = float(np.mean(errors))
    return out


def bench_speed(settings: KnockSettings, speed: float, count: int) -> None:
    """Whole window and its parts at one speed, and the causal filter as the comparison."""
    windows = windows_at(speed, 400)
    n = windows[0].samples.size
    span = DELIVERED_END_DEG - DELIVERED_START_DEG
    print(f"--- {speed:.0f} rpm: {n} samples per window ({n / span:.2f} per degree), fs = {FS_HZ:.0f} Hz")
    other = "rule" if settings.mfb75_method == "cumulative" else "cumulative"
    for method in (settings.mfb75_method, other):
        detector = KnockDetector(dataclasses.replace(settings, mfb75_method=method))

        def process(k: int, detector: KnockDetector = detector) -> object:
            return detector.process(windows[k % len(windows)], POINT)

        time_calls(process, 500)
        report(f"whole window, MFB75 by {method:<10}", time_calls(process, count))
    sos = detector.bandpass.sos(FS_HZ)
    x = windows[0].samples
    report("  band-pass, zero phase", time_calls(lambda k: detector.bandpass.apply(x, FS_HZ), count))
    filtered = detector.bandpass.apply(x, FS_HZ)
    spd = windows[0].samples_per_deg

    def integrals(k: int) -> object:
        integrator = CrankIntegrator(filtered, DELIVERED_START_DEG, spd)
        return integrator.per_degree(-10, 50), integrator.between(0.0, 20.0)

    report("  rectify + KnockIntCA + KnockInt", time_calls(integrals, count))
    per_degree = CrankIntegrator(filtered, DELIVERED_START_DEG, spd).per_degree(-10, 50)
    report(
        "  MFB75 rule (4.7)-(4.9)",
        time_calls(lambda k: detect_mfb75_degree(per_degree, -10, 0.7, 1.5), count),
    )
    if settings.cumulative is not None:
        estimator = CumulativeMap(settings.cumulative, -10, 40)
        report(
            "  MFB75 cumulative crossings + map",
            time_calls(lambda k: estimator.mfb75(per_degree, speed, 5.0, 10.0, 0.0), count),
        )
    blend = detector.blend_map
    assert blend is not None
    report(
        "  blend fraction (map + projection)",
        time_calls(lambda k: blend.fraction(speed, 10.0, 0.0, 40.0, 8.0), count),
    )
    report("window assembly (header + frames)", assemble_cost(speed, count))
    report("comparison: scipy sosfiltfilt as is", time_calls(lambda k: signal.sosfiltfilt(sos, x), count))
    report("comparison: causal band-pass (sosfilt)", time_calls(lambda k: signal.sosfilt(sos, x), count))


def bench_scaling(settings: KnockSettings, count: int) -> None:
    """Median cost per window over speed, and the share of one core per cylinder count."""
    print("--- scaling (median µs per window; windows/s = cylinders × rpm / 120; share of one core)")
    print(f"{'rpm':>6} {'samples':>8} {'µs/window':>10}   " + "  ".join(f"{c} cyl" for c in (1, 4, 6, 8)))
    detector = KnockDetector(settings)
    for speed in (600.0, 1000.0, 1500.0, 3000.0, 4500.0, 6000.0, 7500.0):
        windows = windows_at(speed, 200)

        def process(k: int, windows: list[KnockWindow] = windows) -> object:
            return detector.process(windows[k % len(windows)], POINT)

        time_calls(process, 200)
        cost_us = median_us(time_calls(process, count))
        shares = "  ".join(f"{100 * c * speed / 120 * cost_us * 1e-6:4.1f}%" for c in (1, 4, 6, 8))
        print(f"{speed:6.0f} {windows[0].samples.size:8d} {cost_us:10.1f}   {shares}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--windows", type=int, default=5000)
    args = parser.parse_args()
    shipped = shipped_settings()
    settings = settings_with_blend_map(shipped)
    for speed in (1500.0, 6000.0):
        bench_speed(settings, speed, args.windows)
    bench_scaling(settings, max(args.windows // 5, 500))

    start = time.perf_counter()
    for _ in range(20):
        design_bandpass.__wrapped__(48_000.0, 3000.0, 18000.0, 4)
        signal.sosfilt_zi(design_bandpass(60_000.0, 3000.0, 18000.0, 4))
    design_us = (time.perf_counter() - start) / 20 * 1e6
    print(f"first window at a new sample rate: band-pass design + initial state {design_us:.0f} µs, once")

    print("--- MFB75 bias, mean (detected - burst onset) in °, onsets 3-15° ATDC, interpolated resolution")
    zero_phase, causal = filter_bias(shipped, False), filter_bias(shipped, True)
    for (resonance, speed), bias in zero_phase.items():
        print(
            f"  resonance {resonance / 1000:4.0f} kHz, {speed:5.0f} rpm: zero phase {bias:+5.2f}°"
            f"   causal {causal[resonance, speed]:+5.2f}°"
        )
    print("budget: answer within 2 ms of the window's last frame")


if __name__ == "__main__":
    limit_blas_threads()  # as the commands that design gains do
    main()
