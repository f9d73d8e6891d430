"""Scenario files: the shipped set loads; invalid ones are refused with a line naming the problem."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from hil_sim import Scenario, ScenarioError, list_scenarios, load_scenario, parse_scenario

REQUIRED = {
    "fuel-switch-step",
    "aged-sensor",
    "slow-transition-e85",
    "e85-to-gasoline",
    "maf-bias-3pct",
    "speed-sweep",
    "steady-gasoline",
    "limp-faults",
}


def base() -> dict[str, Any]:
    return {"name": "t", "duration_s": 5.0, "profile": [{"t_s": 0.0, "speed_rpm": 1500.0, "load": 0.5}]}


def problems(data: dict[str, Any]) -> tuple[str, ...]:
    with pytest.raises(ScenarioError) as error:
        parse_scenario(data)
    return error.value.problems


def test_all_required_scenarios_ship_and_load() -> None:
    assert set(list_scenarios()) >= REQUIRED
    for name in list_scenarios():
        scenario = load_scenario(name)
        assert isinstance(scenario, Scenario)
        assert scenario.name == name


def test_shipped_scenarios_have_the_documented_key_timings() -> None:
    assert load_scenario("fuel-switch-step").fuel.segments[0].start_s == 10.0
    assert load_scenario("aged-sensor").lambda_sensor.tau_s == 0.3
    assert load_scenario("maf-bias-3pct").maf_sensor.bias == 0.03
    speeds = [point.speed_rpm for point in load_scenario("speed-sweep").profile]
    assert (min(speeds), max(speeds)) == (600.0, 5500.0)
    assert {fault.kind for fault in load_scenario("limp-faults").faults} == {
        "lambda_fault",
        "maf_silent",
        "lambda_bad_checksum",
    }


def test_scenarios_are_immutable() -> None:
    scenario = load_scenario("steady-gasoline")
    with pytest.raises(ValueError, match="frozen"):
        scenario.duration_s = 1.0  # type: ignore[misc]


def test_a_scenario_file_loads_by_path(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(
        'name = "mine"\nduration_s = 2.0\n[[profile]]\nt_s = 0.0\nspeed_rpm = 2000.0\nload = 0.5\n'
    )
    assert load_scenario(path).profile[0].speed_rpm == 2000.0


def test_unknown_key_is_named_with_its_path() -> None:
    assert problems({**base(), "lnt": {"hihg_percent": 80.0}}) == ("lnt.hihg_percent: unknown key",)


def test_out_of_range_value_names_path_value_and_rule() -> None:
    data = base()
    data["profile"][0]["speed_rpm"] = 100.0
    assert problems(data) == ("profile[0].speed_rpm = 100.0: input should be greater than or equal to 300",)


def test_a_string_for_a_number_is_refused() -> None:
    (problem,) = problems({**base(), "duration_s": "5"})
    assert problem.startswith("duration_s = '5': ")


def test_profile_must_start_at_zero_and_increase() -> None:
    data = base()
    data["profile"] = [
        {"t_s": 1.0, "speed_rpm": 1500.0, "load": 0.5},
        {"t_s": 1.0, "speed_rpm": 1500.0, "load": 0.5},
    ]
    assert problems(data) == (
        "profile[0].t_s = 1.0: the profile must start at 0",
        "profile[1].t_s = 1.0: must be > profile[0].t_s = 1.0",
    )


def test_fuel_segments_may_not_overlap() -> None:
    segments = [
        {"kind": "slow-fast-slow", "start_s": 0.0, "to_ethanol_percent": 85.0, "duration_s": 100.0},
        {"kind": "step", "start_s": 50.0, "to_ethanol_percent": 0.0},
    ]
    (problem,) = problems({**base(), "fuel": {"segments": segments}})
    assert problem == "fuel.segments[1].start_s = 50.0: must be >= the end of segments[0] (100.0)"


def test_unknown_segment_kind_is_refused() -> None:
    (problem,) = problems(
        {**base(), "fuel": {"segments": [{"kind": "ramp", "start_s": 0.0, "to_ethanol_percent": 1.0}]}}
    )
    assert problem.startswith("fuel.segments[0]") and "'step', 'slow-fast-slow', 'two-phase'" in problem


def test_a_two_phase_fast_fraction_the_washout_alone_exceeds_is_refused() -> None:
    segment = {
        "kind": "two-phase",
        "start_s": 0.0,
        "to_ethanol_percent": 0.0,
        "fast_fraction": 0.05,
        "duration_s": 60.0,
    }
    (problem,) = problems({**base(), "fuel": {"initial_ethanol_percent": 85.0, "segments": [segment]}})
    assert problem.startswith("fuel.segments[0].fast_fraction = 0.05: a slow washout reaching 99 %")


def test_fault_window_must_end_after_it_starts_and_kind_must_exist() -> None:
    faults = [
        {"kind": "lambda_fault", "start_s": 2.0, "end_s": 2.0},
        {"kind": "lambda_typo", "start_s": 0.0, "end_s": 1.0},
    ]
    first, second = problems({**base(), "faults": faults})
    assert first == "faults[0].end_s = 2.0: must be > start_s = 2.0"
    assert second.startswith("faults[1].kind = 'lambda_typo': input should be 'lambda_fault'")


def test_lnt_thresholds_must_be_ordered() -> None:
    assert problems({**base(), "lnt": {"low_percent": 80.0, "high_percent": 20.0}}) == (
        "lnt.low_percent = 80.0: must be < high_percent = 20.0",
    )


def test_unknown_scenario_name_suggests_the_closest() -> None:
    with pytest.raises(ScenarioError, match="did you mean 'fuel-switch-step'"):
        load_scenario("fuel-switch-stp")


def test_toml_syntax_error_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text("name = \n")
    with pytest.raises(ScenarioError, match=r"broken\.toml: TOML syntax error"):
        load_scenario(path)
