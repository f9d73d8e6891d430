"""The robust-stability gate of calibration writes: what it reads, what it proves, how it answers."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecu_runtime.analysis import gate, lmi
from ecu_runtime.analysis.closed_loop import delta_range
from ecu_runtime.analysis.rate_polytope import rate_polytope
from ecu_runtime.analysis.robust import spectral_radii
from ecu_runtime.calibration import Calibration, CalibrationError, get_parameter, with_updates
from ecu_runtime.control.adaptation import FuelGainAdapter
from ecu_runtime.control.gain_table import GainTable

from .test_lmi import SWITCHING_UNSTABLE

WIDE_ALPHA = {"adaptation.alpha_min": 0.23}  # δ_max = 3.35: every frozen loop stable, b = 1 not provable


def nudged(value: object) -> list[object]:
    """Small changes of a calibration value, the first element of a list or matrix for those."""
    if isinstance(value, bool):
        return []
    if isinstance(value, int):
        return [value + 1]
    if isinstance(value, float):
        return [value * 1.01, value * 0.99] if value else [0.01]
    if isinstance(value, str):
        return ["scheduled", "regular"]
    if isinstance(value, tuple) and value:
        return [(first, *value[1:]) for first in nudged(value[0])]
    return []


def leaf_paths(cal: Calibration) -> list[str]:
    return [
        f"{section}.{name}"
        for section in type(cal).model_fields
        if getattr(cal, section) is not None
        for name in type(getattr(cal, section)).model_fields
    ]


@pytest.fixture(scope="module")
def shipped_table(calibration) -> GainTable:
    return GainTable(gate.gate_parameters(calibration).design)


def test_the_gate_reads_exactly_the_paths_it_lists(calibration):
    key = gate.gate_parameters(calibration).key
    changing, untested = set(), []
    for path in leaf_paths(calibration):
        valid = []
        for value in nudged(get_parameter(calibration, path)):
            try:
                valid.append(with_updates(calibration, {path: value}))
            except CalibrationError:
                continue
        if not valid:
            untested.append(path)
        elif any(gate.gate_parameters(cal).key != key for cal in valid):
            changing.add(path)
    assert changing == set(gate.GATE_PATHS)
    assert not set(untested) & set(gate.GATE_PATHS)


def test_the_rate_check_reads_exactly_the_paths_it_lists(calibration):
    """Under every scheme (each reads its own gains) and where each value is the one that counts
    (the largest gain, the richest Φ), together: exactly RATE_PATHS."""
    changing, untested = set(), set()
    bases = [
        {"adaptation.scheme": "regular"},
        {"adaptation.scheme": "semi-active"},
        {"adaptation.scheme": "dual-gain", "adaptation.gain_open_loop": 0.02},  # the larger gain
        {"adaptation.scheme": "scheduled"},
        {"references.open_loop_lambda": 0.7},  # a richer Φ than the tracker's limit
    ]
    for updates in bases:
        base = with_updates(calibration, updates)
        rate = gate.adaptation_rate(base)
        for path in leaf_paths(base):
            valid = []
            current = get_parameter(base, path)
            flat = isinstance(current, tuple) and all(isinstance(v, float) for v in current)
            scaled = [tuple(v * f for v in current) for f in (1.01, 0.99)] if flat else []  # every entry
            for value in scaled or nudged(current):
                try:
                    valid.append(with_updates(base, {path: value}))
                except CalibrationError:
                    continue
            if not valid:
                untested.add(path)
            elif any(gate.adaptation_rate(cal) != rate or cal.adaptation.rate_bound != 1.0 for cal in valid):
                changing.add(path)
    assert changing == set(gate.RATE_PATHS)
    assert not untested & set(gate.RATE_PATHS)


@settings(max_examples=300, deadline=None)
@given(
    alpha_hat=st.floats(0.0, 1.0),
    alpha=st.floats(0.0, 1.0),
    command=st.floats(0.0, 1.0),
    scheme=st.sampled_from(["regular", "dual-gain", "scheduled"]),
)
def test_no_step_of_the_adaptive_law_moves_delta_faster_than_the_rate_says(
    calibration, alpha_hat, alpha, command, scheme
):
    """One step of the runtime's own FuelGainAdapter, the regressor z = Φ/α̂ as the fuel command
    makes it (lags of unit gain, here settled), x3 = α z: |Δδ| within the bound."""
    cal = with_updates(calibration, {"adaptation.scheme": scheme})
    p, a = cal.plant, cal.adaptation
    ratio = p.stoich_afr_blend / p.stoich_afr_base
    alpha_true = min(ratio, 1.0) + alpha * abs(1.0 - ratio)
    start = a.alpha_min + alpha_hat * (a.alpha_max - a.alpha_min)
    phi = cal.lqg.u_min + command * (max(cal.lqg.u_max, 1 / cal.references.open_loop_lambda) - cal.lqg.u_min)
    adapter = FuelGainAdapter(start, a.alpha_min, a.alpha_max, a.normalisation, p.stoich_afr_base, 0.0, 0.025)
    fuel_air = phi / (start * p.stoich_afr_base)
    adapter.reset_regressor(fuel_air)  # settled: z = σ_DS × fuel/air = Φ/α̂
    gain = gate.adaptation_rate(cal).gain
    identity, zero = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), (0.0, 0.0, 0.0)
    after = adapter.step(alpha_true * adapter.z, fuel_air, gain, identity, zero)
    delta_min, delta_max = gate.alpha_delta_range(
        p.stoich_afr_base, p.stoich_afr_blend, a.alpha_min, a.alpha_max
    )
    moved = abs(alpha_true / after - alpha_true / start) / (delta_max - delta_min)
    bound = gate.adaptation_rate(cal)
    assert abs(after - start) <= bound.alpha_step * (1 + 1e-12)
    assert moved <= bound.rate * (1 + 1e-12)


def test_gains_faster_than_the_rate_bound_are_refused_with_a_reason(calibration):
    rate = gate.adaptation_rate(calibration)
    assert rate.gain == calibration.adaptation.gain_regular
    assert 0.05 < rate.rate < 0.1  # the shipped Γ moves δ by at most 8.8 % of its range a sample
    assert rate.refusal(1.0) is None and rate.refusal(0.5) is None
    reason = rate.refusal(0.05)
    assert reason == (
        f"adaptation too fast for the robust-stability certificate: Γ = 0.015 moves δ by up to "
        f"{rate.rate:.3g} of its range per sample, more than adaptation.rate_bound = 0.05"
    )
    slower = gate.adaptation_rate(with_updates(calibration, {"adaptation.gain_regular": 0.0075}))
    assert slower.rate == pytest.approx(rate.rate / 2)


def test_the_delta_range_is_the_papers_when_the_alpha_limits_are_the_fuels(calibration):
    p = calibration.plant
    ratio = p.stoich_afr_blend / p.stoich_afr_base
    assert gate.alpha_delta_range(p.stoich_afr_base, p.stoich_afr_blend, ratio, 1.0) == pytest.approx(
        delta_range(p.stoich_afr_base, p.stoich_afr_blend)
    )
    params = gate.gate_parameters(calibration)  # α̂ in [0.6, 1.1]: wider than the fuels' [0.664, 1]
    assert (params.delta_min, params.delta_max) == pytest.approx((ratio / 1.1 - 1.0, 1.0 / 0.6 - 1.0))
    with pytest.raises(ValueError, match="alpha_min"):
        gate.alpha_delta_range(14.6, 9.7, 0.0, 1.1)


def test_the_shipped_calibration_passes_at_its_rate_bound(calibration, shipped_table):
    verdict = gate.certify(gate.gate_parameters(calibration), shipped_table)
    assert calibration.adaptation.rate_bound == 1.0
    assert verdict.passed
    assert verdict.breakpoints == len(shipped_table.speeds_rpm) == 50
    assert verdict.margin > lmi.DEFAULT_MIN_MARGIN
    assert verdict.reason.startswith("robust-stability certificate feasible at b = 1: LMI (3.5")


def test_every_breakpoint_is_proven_on_its_own_vertices(calibration, shipped_table, monkeypatch):
    proven: list[list[np.ndarray]] = []
    verify, check = lmi.verify, lmi.check

    def recording_verify(vertices, *args, **kwargs):
        verdict = verify(vertices, *args, **kwargs)
        if verdict.feasible:
            proven.append(vertices)
        return verdict

    def recording_check(vertices, *args, **kwargs):
        result = check(vertices, *args, **kwargs)
        if result.feasible:
            proven.append(vertices)
        return result

    monkeypatch.setattr(lmi, "verify", recording_verify)
    monkeypatch.setattr(lmi, "check", recording_check)
    params = gate.gate_parameters(calibration)
    assert gate.certify(params, shipped_table).passed
    cover = gate.BreakpointVertices(params, shipped_table)
    for index in range(len(shipped_table.speeds_rpm)):
        own = cover.at(index)
        assert any(all(np.array_equal(a, b) for a, b in zip(own, v, strict=True)) for v in proven), index


def test_a_wide_alpha_interval_fails_at_b_one_where_every_frozen_loop_is_stable(calibration, shipped_table):
    params = gate.gate_parameters(with_updates(calibration, WIDE_ALPHA))
    verdict = gate.certify(params, shipped_table)
    assert not verdict.passed
    assert verdict.margin < lmi.DEFAULT_MIN_MARGIN
    assert verdict.reason.startswith("robust-stability certificate infeasible at b = 1: LMI (3.5")
    assert f"(speed {verdict.speed_rpm:.0f} rpm) margin " in verdict.reason
    index = int(np.flatnonzero(shipped_table.speeds_rpm == verdict.speed_rpm)[0])
    vertices = gate.BreakpointVertices(params, shipped_table).at(index)
    assert max(spectral_radii(vertices)) < 1.0
    assert not lmi.check(vertices, 1.0).feasible  # the failed breakpoint's own test, from scratch
    assert lmi.check(vertices, 0.0).feasible


def test_a_wide_alpha_interval_passes_at_a_lower_rate_bound(calibration, shipped_table):
    params = gate.gate_parameters(with_updates(calibration, {**WIDE_ALPHA, "adaptation.rate_bound": 0.5}))
    verdict = gate.certify(params, shipped_table)
    assert verdict.passed and verdict.rate_bound == 0.5
    assert verdict.solves >= 1  # no common quadratic Lyapunov function: that would prove b = 1


def test_a_common_quadratic_lyapunov_function_satisfies_the_lmis_at_every_rate_bound(calibration):
    params = gate.gate_parameters(calibration)
    vertices = gate.BreakpointVertices(params, GainTable(params.design, eager=False)).at(9)
    certificate = lmi.common_certificate(vertices)
    assert certificate is not None
    for b in (0.0, 0.3, 1.0):
        assert lmi.verify(vertices, rate_polytope(2, b), *certificate).feasible, b
    assert lmi.common_certificate(SWITCHING_UNSTABLE) is None  # stable frozen, not under switching


def test_blocks_are_named_as_the_equations_number_them():
    polytope = rate_polytope(2, 1.0)  # 4 vertices: 4 blocks (3.55), 6 blocks (3.56), then P_1, P_2
    names = [lmi.block_name(polytope, index) for index in (0, 3, 4, 9, 10, 11)]
    assert names == [
        "LMI (3.55) of vertex 1",
        "LMI (3.55) of vertex 4",
        "LMI (3.56) of vertices 1,2",
        "LMI (3.56) of vertices 3,4",
        "P_1 > 0",
        "P_2 > 0",
    ]


def test_a_missing_solver_is_named_with_the_extra_that_installs_it(monkeypatch):
    assert gate.missing_analysis_extra() is None
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name: None if name == "cvxpy" else find_spec(name)
    )
    assert gate.missing_analysis_extra() == "needs cvxpy: pip install 'ecu-runtime[analysis]'"
