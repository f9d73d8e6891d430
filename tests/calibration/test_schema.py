"""Schema rules: the shipped paper values, validation messages, immutability."""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

from ecu_runtime.calibration import Calibration, CalibrationError, load_calibration, parse_calibration

SHIPPED = Path(__file__).resolve().parents[2] / "calibrations" / "lean_burn_e85.toml"


@pytest.fixture(scope="module")
def shipped_data() -> dict[str, Any]:
    with SHIPPED.open("rb") as file:
        return tomllib.load(file)


@pytest.fixture(scope="module")
def shipped() -> Calibration:
    return load_calibration(SHIPPED)


@pytest.fixture
def error_for(shipped_data: dict[str, Any]) -> Callable[[Callable[[dict[str, Any]], None]], str]:
    """Apply ``mutate`` to a deep copy of the shipped data and return the CalibrationError message."""

    def run(mutate: Callable[[dict[str, Any]], None]) -> str:
        data = copy.deepcopy(shipped_data)
        mutate(data)
        with pytest.raises(CalibrationError) as info:
            parse_calibration(data)
        return str(info.value)

    return run


def _set(section: str, key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def mutate(data: dict[str, Any]) -> None:
        data[section][key] = value

    return mutate


# --- shipped values -------------------------------------------------------------------------------


def test_shipped_plant_matches_table_3_1(shipped: Calibration) -> None:
    plant = shipped.plant
    assert (plant.tau1_s, plant.tau2_s, plant.tau3_s) == (0.08, 0.06, 0.2)
    assert plant.reference_speed_rpm == 1500
    assert plant.sample_time_s == 0.025
    assert (plant.stoich_afr_base, plant.stoich_afr_blend) == (14.6, 9.7)
    assert (plant.speed_min_rpm, plant.speed_max_rpm, plant.speed_table_step_rpm) == (600, 5500, 100)
    assert plant.cylinders == 1


def test_shipped_q_matches_table_3_2(shipped: Calibration) -> None:
    q = shipped.lqg.Q
    assert q[1][3] == 9.6
    assert q[3][3] == 2.6
    assert q[2][2] == 250
    assert q[2][3] == 60


def test_shipped_weights_and_kr_match_paper(shipped: Calibration) -> None:
    lqg = shipped.lqg
    assert (lqg.R, lqg.W, lqg.V) == (100, 1, 0.0005)
    assert lqg.Kr == 2.2992
    assert (lqg.u_min, lqg.u_max) == (0.5, 1.4)


def test_shipped_adaptation_gains_match_section_3_5_3(shipped: Calibration) -> None:
    adaptation = shipped.adaptation
    assert adaptation.scheme == "regular"
    assert (adaptation.gain_regular, adaptation.gain_open_loop, adaptation.gain_regen) == (
        0.015,
        0.005,
        0.015,
    )
    assert (adaptation.alpha_min, adaptation.alpha_max, adaptation.alpha_initial) == (0.6, 1.1, 1.0)


def test_shipped_schedule_matches_table_3_3(shipped: Calibration) -> None:
    assert shipped.adaptation.schedule_lambda_error == (0.01, 0.02, 0.03, 0.04, 0.05)
    assert shipped.adaptation.schedule_gain == (1e-4, 2.5e-4, 5e-4, 6.2e-3, 0.0125, 0.0125)


def test_shipped_references_and_injector(shipped: Calibration) -> None:
    assert (shipped.references.open_loop_lambda, shipped.references.regen_lambda) == (1.3, 1.0)
    injector = shipped.injector
    assert (injector.static_flow_g_per_s, injector.dead_time_ms) == (12.0, 0.3)
    assert (injector.min_pulse_ms, injector.max_pulse_ms) == (0.4, 20.0)


def test_matrices_and_lists_are_stored_as_tuples(shipped: Calibration) -> None:
    assert isinstance(shipped.lqg.Q, tuple)
    assert all(isinstance(row, tuple) for row in shipped.lqg.Q)
    assert isinstance(shipped.adaptation.schedule_gain, tuple)


# --- immutability ---------------------------------------------------------------------------------


def test_section_field_assignment_raises(shipped: Calibration) -> None:
    with pytest.raises(ValidationError, match="frozen"):
        shipped.plant.tau1_s = 1.0  # type: ignore[misc]


def test_section_replacement_raises(shipped: Calibration) -> None:
    with pytest.raises(ValidationError, match="frozen"):
        shipped.lqg = shipped.lqg  # type: ignore[misc]


def test_matrix_entry_assignment_raises(shipped: Calibration) -> None:
    with pytest.raises(TypeError):
        shipped.lqg.Q[0][0] = 2.0  # type: ignore[index]


# --- Q: symmetric, possibly indefinite ------------------------------------------------------------


def test_shipped_indefinite_q_is_accepted(shipped: Calibration) -> None:
    assert np.linalg.eigvalsh(np.array(shipped.lqg.Q)).min() < 0


def test_other_indefinite_symmetric_q_is_accepted(shipped_data: dict[str, Any]) -> None:
    data = copy.deepcopy(shipped_data)
    data["lqg"]["Q"] = [[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    assert parse_calibration(data).lqg.Q[1][1] == -1


def test_q_asymmetry_within_tolerance_is_accepted(shipped_data: dict[str, Any]) -> None:
    data = copy.deepcopy(shipped_data)
    data["lqg"]["Q"][3][2] = 60.0 + 1e-11  # tolerance is 1e-12 * 250
    assert parse_calibration(data).lqg.Q[3][2] == pytest.approx(60.0)


def test_non_symmetric_q_is_rejected(error_for: Callable[..., str]) -> None:
    message = error_for(lambda data: data["lqg"]["Q"][3].__setitem__(1, 9.5))
    assert "lqg.Q: must be symmetric (Q[1][3]=9.6 but Q[3][1]=9.5)" in message


@pytest.mark.parametrize(
    ("reshape", "expected"),
    [
        (lambda q: q.pop(), "lqg.Q: must be a 4×4 matrix (has 3 rows)"),
        (lambda q: q[2].pop(), "lqg.Q: must be a 4×4 matrix (row 2 has 3 entries)"),
        (lambda q: q[0].append(0.0), "lqg.Q: must be a 4×4 matrix (row 0 has 5 entries)"),
    ],
    ids=["missing-row", "short-row", "long-row"],
)
def test_q_with_wrong_shape_is_rejected(
    error_for: Callable[..., str], reshape: Callable[[list[Any]], None], expected: str
) -> None:
    assert expected in error_for(lambda data: reshape(data["lqg"]["Q"]))


@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan])
def test_non_finite_q_entry_is_rejected(error_for: Callable[..., str], value: float) -> None:
    message = error_for(lambda data: data["lqg"]["Q"][2].__setitem__(2, value))
    assert f"lqg.Q[2][2] = {value!r}: must be a finite number" in message


# --- single-field rules ---------------------------------------------------------------------------


def test_negative_tau_is_rejected(error_for: Callable[..., str]) -> None:
    assert "plant.tau1_s = -0.08: must be > 0" in error_for(_set("plant", "tau1_s", -0.08))


def test_zero_sample_time_is_rejected(error_for: Callable[..., str]) -> None:
    assert "plant.sample_time_s = 0.0: must be > 0" in error_for(_set("plant", "sample_time_s", 0.0))


@pytest.mark.parametrize("value", [0.0, -100.0])
def test_non_positive_r_is_rejected(error_for: Callable[..., str], value: float) -> None:
    assert f"lqg.R = {value!r}: must be > 0" in error_for(_set("lqg", "R", value))


def test_negative_schedule_gain_entry_is_rejected(error_for: Callable[..., str]) -> None:
    message = error_for(lambda data: data["adaptation"]["schedule_gain"].__setitem__(2, -5e-4))
    assert "adaptation.schedule_gain[2] = -0.0005: must be >= 0" in message


def test_reference_lambda_outside_open_interval_is_rejected(error_for: Callable[..., str]) -> None:
    assert "references.open_loop_lambda = 3.0: must be < 3" in error_for(
        _set("references", "open_loop_lambda", 3.0)
    )


def test_unknown_scheme_is_rejected(error_for: Callable[..., str]) -> None:
    message = error_for(_set("adaptation", "scheme", "regulr"))
    assert "adaptation.scheme = \"regulr\": must be one of 'regular', 'semi-active'" in message


def test_string_for_number_is_rejected(error_for: Callable[..., str]) -> None:
    assert 'lqg.R = "100": must be a number' in error_for(_set("lqg", "R", "100"))


def test_float_cylinder_count_is_rejected(error_for: Callable[..., str]) -> None:
    assert "plant.cylinders = 1.0: must be an integer" in error_for(_set("plant", "cylinders", 1.0))


# --- unknown and missing keys ---------------------------------------------------------------------


def test_unknown_section_is_rejected(error_for: Callable[..., str]) -> None:
    assert "foo: unknown key" in error_for(lambda data: data.__setitem__("foo", {"bar": 1}))


def test_unknown_key_in_section_is_rejected(error_for: Callable[..., str]) -> None:
    assert "plant.foo: unknown key" in error_for(_set("plant", "foo", 1.0))


def test_misspelt_key_suggests_the_right_one(error_for: Callable[..., str]) -> None:
    message = error_for(_set("plant", "sample_time", 0.025))
    assert "plant.sample_time: unknown key (did you mean 'sample_time_s'?)" in message


def test_missing_key_is_rejected(error_for: Callable[..., str]) -> None:
    assert "lqg.Kr: missing required key" in error_for(lambda data: data["lqg"].pop("Kr"))


def test_missing_section_is_rejected(error_for: Callable[..., str]) -> None:
    assert "injector: missing required section" in error_for(lambda data: data.pop("injector"))


# --- cross-field rules ----------------------------------------------------------------------------


@pytest.mark.parametrize("alpha_min", [1.1, 1.2], ids=["equal", "greater"])
def test_alpha_min_not_below_alpha_max_is_rejected(error_for: Callable[..., str], alpha_min: float) -> None:
    message = error_for(_set("adaptation", "alpha_min", alpha_min))
    assert f"adaptation.alpha_min = {alpha_min!r}, alpha_max = 1.1: alpha_min must be < alpha_max" in message


@pytest.mark.parametrize("alpha_initial", [0.5, 1.2], ids=["below", "above"])
def test_alpha_initial_outside_bounds_is_rejected(
    error_for: Callable[..., str], alpha_initial: float
) -> None:
    message = error_for(_set("adaptation", "alpha_initial", alpha_initial))
    assert (
        f"adaptation.alpha_initial = {alpha_initial!r}: must be within [alpha_min, alpha_max] = [0.6, 1.1]"
        in message
    )


@pytest.mark.parametrize("gains", [[1e-4, 2.5e-4, 5e-4, 6.2e-3], [1e-4] * 7], ids=["too-few", "too-many"])
def test_schedule_gain_length_must_exceed_breakpoints_by_one(
    error_for: Callable[..., str], gains: list[float]
) -> None:
    message = error_for(_set("adaptation", "schedule_gain", gains))
    assert (
        "adaptation.schedule_gain: needs 6 entries (one more than schedule_lambda_error's 5), "
        f"has {len(gains)}" in message
    )


@pytest.mark.parametrize(
    ("breakpoints", "pair"),
    [([0.01, 0.02, 0.02, 0.04, 0.05], "0.02 then 0.02"), ([0.01, 0.03, 0.02, 0.04, 0.05], "0.03 then 0.02")],
    ids=["equal", "decreasing"],
)
def test_breakpoints_not_strictly_increasing_are_rejected(
    error_for: Callable[..., str], breakpoints: list[float], pair: str
) -> None:
    message = error_for(_set("adaptation", "schedule_lambda_error", breakpoints))
    assert f"adaptation.schedule_lambda_error: breakpoints must be strictly increasing ({pair})" in message


@pytest.mark.parametrize("speed_min", [5500.0, 6000.0], ids=["equal", "greater"])
def test_speed_min_not_below_speed_max_is_rejected(error_for: Callable[..., str], speed_min: float) -> None:
    message = error_for(_set("plant", "speed_min_rpm", speed_min))
    assert (
        f"plant.speed_min_rpm = {speed_min!r}, speed_max_rpm = 5500.0: speed_min_rpm must be < speed_max_rpm"
        in message
    )


def test_reference_speed_outside_range_is_rejected(error_for: Callable[..., str]) -> None:
    message = error_for(_set("plant", "reference_speed_rpm", 500.0))
    assert (
        "plant.reference_speed_rpm = 500.0: must be within [speed_min_rpm, speed_max_rpm] = [600.0, 5500.0]"
        in message
    )


def test_table_step_wider_than_speed_range_is_rejected(error_for: Callable[..., str]) -> None:
    message = error_for(_set("plant", "speed_table_step_rpm", 5000.0))
    assert "plant.speed_table_step_rpm = 5000.0: must be <= speed_max_rpm - speed_min_rpm = 4900.0" in message


@pytest.mark.parametrize("min_pulse", [20.0, 25.0], ids=["equal", "greater"])
def test_min_pulse_not_below_max_pulse_is_rejected(error_for: Callable[..., str], min_pulse: float) -> None:
    message = error_for(_set("injector", "min_pulse_ms", min_pulse))
    assert (
        f"injector.min_pulse_ms = {min_pulse!r}, max_pulse_ms = 20.0: min_pulse_ms must be < max_pulse_ms"
        in message
    )


def test_u_min_not_below_u_max_is_rejected(error_for: Callable[..., str]) -> None:
    assert "lqg.u_min = 1.5, u_max = 1.4: u_min must be < u_max" in error_for(_set("lqg", "u_min", 1.5))


# --- message format -------------------------------------------------------------------------------


def test_every_problem_gets_its_own_line(error_for: Callable[..., str]) -> None:
    def break_three(data: dict[str, Any]) -> None:
        data["plant"]["tau2_s"] = -1.0
        data["lqg"]["V"] = 0.0
        data["adaptation"]["alpha_initial"] = 2.0

    assert error_for(break_three).splitlines() == [
        "plant.tau2_s = -1.0: must be > 0",
        "lqg.V = 0.0: must be > 0",
        "adaptation.alpha_initial = 2.0: must be within [alpha_min, alpha_max] = [0.6, 1.1]",
    ]


def test_message_does_not_leak_pydantic_internals(error_for: Callable[..., str]) -> None:
    message = error_for(_set("plant", "tau1_s", "fast"))
    assert "pydantic" not in message.lower()
    assert "Input should" not in message
    assert "validation error" not in message


@pytest.mark.parametrize("value", [0.0, 120.0])
def test_blend_ethanol_percent_outside_0_to_100_is_rejected(
    error_for: Callable[..., str], value: float
) -> None:
    message = error_for(_set("plant", "blend_ethanol_percent", value))
    assert "plant.blend_ethanol_percent" in message
    assert str(value) in message
