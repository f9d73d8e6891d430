"""The robust-stability gate of calibration writes: what it reads, what it proves, how it answers."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from ecu_runtime.analysis import gate, lmi
from ecu_runtime.analysis.closed_loop import delta_range
from ecu_runtime.analysis.rate_polytope import rate_polytope
from ecu_runtime.analysis.robust import spectral_radii
from ecu_runtime.calibration import Calibration, CalibrationError, get_parameter, with_updates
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
