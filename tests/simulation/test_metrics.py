"""Metric definitions on hand-built traces."""

from __future__ import annotations

import numpy as np
import pytest

from ecu_runtime.runtime.modes import Mode
from ecu_runtime.simulation.metrics import compute_metrics, fuel_switch_index, transition_mask
from ecu_runtime.simulation.recorder import Trace

T = 0.025


def trace(n: int, **columns: np.ndarray) -> Trace:
    t = np.arange(n) * T
    base = {
        "t": t,
        "mode": np.full(n, int(Mode.OPEN_LOOP)),
        "lambda_reference": np.full(n, 1.3),
        "lambda_measured": np.full(n, 1.3),
        "lambda_true": np.full(n, 1.3),
        "alpha_hat": np.ones(n),
        "alpha_true": np.ones(n),
        "phi_command": np.full(n, 1 / 1.3),
        "pulse_ms": np.ones(n),
        "speed_rpm": np.full(n, 1500.0),
        "regen_true": np.zeros(n),
        "ecu_speed_rpm": np.full(n, 1500.0),
        "ecu_air_g_per_s": np.full(n, 5.0),
        "lambda_estimate": np.full(n, 1.3),
        "ethanol_percent": np.zeros(n),
        "fuel_mg": np.full(n, 10.0),
        "speed_valid": np.ones(n),
        "maf_valid": np.ones(n),
        "lambda_valid": np.ones(n),
        "adaptation_active": np.zeros(n),
    }
    base.update(columns)
    return Trace(period_s=T, **base)


def test_settle_time_runs_from_switch_until_error_stays_within_two_percent():
    n = 1000
    alpha_true = np.where(np.arange(n) >= 100, 0.664, 1.0)
    alpha_hat = np.ones(n)
    alpha_hat[100:] = 0.664 * (1 + 0.5 * np.exp(-(np.arange(n - 100)) / 40.0))
    alpha_hat[300] = 0.664 * 1.03  # a late excursion outside the band resets "for good"
    m = compute_metrics(trace(n, alpha_true=alpha_true, alpha_hat=alpha_hat), 0.6, 0, None)
    assert m.alpha_settle_time_s == pytest.approx((301 - 100) * T)
    first = 100 + int(np.ceil(40.0 * np.log(0.5 / 0.02)))  # 0.5·e^(−k/40) ≤ 0.02
    assert m.alpha_reach_time_s == pytest.approx((first - 100) * T)


def test_never_settled_is_none():
    n = 200
    alpha_true = np.where(np.arange(n) >= 50, 0.664, 1.0)
    m = compute_metrics(trace(n, alpha_true=alpha_true), 0.6, 0, None)
    assert m.alpha_settle_time_s is None


def test_switch_detected_at_first_half_percent_departure():
    alpha = np.array([1.0, 1.0, 0.996, 0.994, 0.9])
    assert fuel_switch_index(alpha) == 3
    assert fuel_switch_index(np.ones(5)) is None


def test_lambda_mad_excludes_inhibit_window_and_init():
    n = 400
    mode = np.full(n, int(Mode.OPEN_LOOP))
    mode[:40] = int(Mode.INIT)
    mode[200:] = int(Mode.REGEN)
    reference = np.where(mode == int(Mode.REGEN), 1.0, 1.3)
    true = reference + 0.01
    true[:40] = 5.0  # INIT: ignored
    true[200:224] = 1.5  # inside the 0.6 s inhibit window after the transition: ignored
    m = compute_metrics(trace(n, mode=mode, lambda_reference=reference, lambda_true=true), 0.6, 0, None)
    assert m.lambda_mad == pytest.approx(0.01)
    assert m.lambda_mad_regen == pytest.approx(0.01)
    assert m.regenerations == 1


def test_transition_mask_covers_window_after_each_edge():
    n = 200
    mode = np.full(n, int(Mode.OPEN_LOOP))
    mode[100:150] = int(Mode.REGEN)
    mask = transition_mask(trace(n, mode=mode), 0.1)
    assert np.flatnonzero(mask).tolist() == [100, 101, 102, 103, 150, 151, 152, 153]


def test_alpha_bias_over_last_fifth():
    n = 500
    alpha_hat = np.ones(n)
    alpha_hat[400:] = 1.03
    m = compute_metrics(trace(n, alpha_hat=alpha_hat), 0.6, 0, None)
    assert m.alpha_bias_pct == pytest.approx(3.0)


def test_a_run_that_never_leaves_init_has_no_mads_rather_than_nan():
    m = compute_metrics(trace(30, mode=np.full(30, int(Mode.INIT))), 0.6, 0, None)
    assert m.alpha_error_mad is None and m.lambda_mad is None and m.lambda_mad_regen is None
