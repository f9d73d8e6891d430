"""File loading, dotted-path access, atomic updates and the JSON Schema."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest

from ecu_runtime.calibration import (
    Calibration,
    CalibrationError,
    LqgSection,
    calibration_json_schema,
    get_parameter,
    load_calibration,
    parse_assignment,
    parse_calibration,
    to_toml_dict,
    with_updates,
)

SHIPPED = Path(__file__).resolve().parents[2] / "calibrations" / "lean_burn_e85.toml"


@pytest.fixture
def shipped_data() -> dict[str, Any]:
    with SHIPPED.open("rb") as file:
        return tomllib.load(file)


@pytest.fixture(scope="module")
def shipped() -> Calibration:
    return load_calibration(SHIPPED)


# --- loading --------------------------------------------------------------------------------------


def test_load_accepts_str_path(shipped: Calibration) -> None:
    assert load_calibration(str(SHIPPED)) == shipped


def test_missing_file_names_file_and_problem(tmp_path: Path) -> None:
    missing = tmp_path / "nope.toml"
    with pytest.raises(CalibrationError) as info:
        load_calibration(missing)
    assert str(info.value) == f"{missing}: cannot read calibration file: No such file or directory"


def test_directory_is_reported_as_unreadable(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="cannot read calibration file"):
        load_calibration(tmp_path)


def test_broken_toml_names_file_and_line(tmp_path: Path) -> None:
    broken = tmp_path / "broken.toml"
    broken.write_text("[plant]\ntau1_s = 0.08\ntau2_s = = 0.06\n", encoding="utf-8")
    with pytest.raises(CalibrationError) as info:
        load_calibration(broken)
    message = str(info.value)
    assert message.startswith(f"{broken}: TOML syntax error:")
    assert "line 3" in message


def test_non_utf8_file_is_reported(tmp_path: Path) -> None:
    latin1 = tmp_path / "latin1.toml"
    latin1.write_bytes(b"# caf\xe9\n[plant]\n")
    with pytest.raises(CalibrationError, match=f"{latin1}: not UTF-8 text"):
        load_calibration(latin1)


def test_invalid_value_in_file_names_file_and_field(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(SHIPPED.read_text(encoding="utf-8").replace("tau3_s = 0.2", "tau3_s = -0.2"), "utf-8")
    with pytest.raises(CalibrationError) as info:
        load_calibration(bad)
    assert str(info.value) == f"{bad}: plant.tau3_s = -0.2: must be > 0"
    assert info.value.problems == ("plant.tau3_s = -0.2: must be > 0",)


def test_parse_rejects_non_mapping() -> None:
    with pytest.raises(CalibrationError, match="must be a table of sections, got list"):
        parse_calibration([1, 2])  # type: ignore[arg-type]


def test_section_that_is_not_a_table_is_rejected(shipped_data: dict[str, Any]) -> None:
    shipped_data["references"] = 1.3
    with pytest.raises(CalibrationError, match=r"references = 1\.3: must be a table"):
        parse_calibration(shipped_data)


def test_calibration_error_is_a_value_error() -> None:
    assert issubclass(CalibrationError, ValueError)


def test_toml_dict_round_trips(shipped: Calibration) -> None:
    assert parse_calibration(to_toml_dict(shipped)) == shipped


def test_toml_dict_uses_plain_lists(shipped: Calibration) -> None:
    assert to_toml_dict(shipped)["lqg"]["Q"][1] == [0.012, 1.0, 0.012, 9.6]


# --- get_parameter --------------------------------------------------------------------------------


def test_get_parameter_reads_dotted_path(shipped: Calibration) -> None:
    assert get_parameter(shipped, "references.open_loop_lambda") == 1.3


def test_get_parameter_reads_whole_section(shipped: Calibration) -> None:
    assert get_parameter(shipped, "lqg") is shipped.lqg


@pytest.mark.parametrize(
    ("path", "expected"),
    [
        (
            "references.open_loop",
            "references.open_loop: unknown parameter (references has no key 'open_loop')",
        ),
        ("turbo.boost", "turbo.boost: unknown parameter (calibration has no key 'turbo')"),
        ("knock.threshold", "knock: section not present in this calibration"),
        ("plant.tau1_s.x", "plant.tau1_s.x: unknown parameter (plant.tau1_s is not a section)"),
        ("", "'': parameter path must be a non-empty string"),
    ],
    ids=["unknown-key", "unknown-section", "absent-optional-section", "through-a-value", "empty"],
)
def test_get_parameter_rejects_unknown_path(shipped: Calibration, path: str, expected: str) -> None:
    with pytest.raises(CalibrationError) as info:
        get_parameter(shipped, path)
    assert expected in str(info.value)


# --- with_updates ---------------------------------------------------------------------------------


def test_with_updates_applies_values(shipped: Calibration) -> None:
    updated = with_updates(shipped, {"references.open_loop_lambda": 1.4, "lqg.R": 50.0})
    assert (updated.references.open_loop_lambda, updated.lqg.R) == (1.4, 50.0)


def test_with_updates_keeps_other_values(shipped: Calibration) -> None:
    updated = with_updates(shipped, {"lqg.R": 50.0})
    assert updated.lqg.Q == shipped.lqg.Q
    assert updated.adaptation == shipped.adaptation


def test_with_updates_leaves_original_unchanged(shipped: Calibration) -> None:
    before = shipped.model_dump()
    with_updates(shipped, {"plant.tau1_s": 0.1})
    assert shipped.model_dump() == before
    assert shipped.plant.tau1_s == 0.08


def test_with_updates_checks_cross_field_rules_on_result(shipped: Calibration) -> None:
    with pytest.raises(CalibrationError) as info:
        with_updates(shipped, {"adaptation.alpha_min": 1.2})
    assert "adaptation.alpha_min = 1.2, alpha_max = 1.1: alpha_min must be < alpha_max" in str(info.value)


def test_with_updates_validates_joint_updates_together(shipped: Calibration) -> None:
    # alpha_initial = 1.2 is only valid because alpha_max is raised in the same update.
    updated = with_updates(shipped, {"adaptation.alpha_initial": 1.2, "adaptation.alpha_max": 1.3})
    assert (updated.adaptation.alpha_initial, updated.adaptation.alpha_max) == (1.2, 1.3)


def test_with_updates_rejects_unknown_path(shipped: Calibration) -> None:
    with pytest.raises(CalibrationError, match=r"plant\.tau9_s: unknown parameter"):
        with_updates(shipped, {"plant.tau9_s": 0.1})


def test_with_updates_is_atomic(shipped: Calibration) -> None:
    before = shipped.model_dump()
    with pytest.raises(CalibrationError) as info:
        with_updates(shipped, {"lqg.R": 50.0, "lqg.V": -1.0})
    assert info.value.problems == ("lqg.V = -1.0: must be > 0",)
    assert shipped.model_dump() == before


def test_with_updates_accepts_numpy_matrix(shipped: Calibration) -> None:
    updated = with_updates(shipped, {"lqg.Q": np.eye(4)})
    assert updated.lqg.Q == (
        (1.0, 0.0, 0.0, 0.0),
        (0.0, 1.0, 0.0, 0.0),
        (0.0, 0.0, 1.0, 0.0),
        (0.0, 0.0, 0.0, 1.0),
    )


def test_with_updates_replaces_whole_section(shipped: Calibration) -> None:
    lqg = LqgSection.model_validate({**to_toml_dict(shipped)["lqg"], "Kr": 1.0})
    assert with_updates(shipped, {"lqg": lqg}).lqg.Kr == 1.0


# --- JSON Schema ----------------------------------------------------------------------------------


def test_json_schema_accepts_shipped_data(shipped_data: dict[str, Any]) -> None:
    jsonschema.Draft202012Validator(calibration_json_schema()).validate(shipped_data)


def test_json_schema_rejects_string_for_number(shipped_data: dict[str, Any]) -> None:
    bad = copy.deepcopy(shipped_data)
    bad["lqg"]["R"] = "100"
    with pytest.raises(jsonschema.ValidationError, match="is not of type 'number'"):
        jsonschema.Draft202012Validator(calibration_json_schema()).validate(bad)


def test_json_schema_rejects_unknown_key(shipped_data: dict[str, Any]) -> None:
    shipped_data["plant"]["foo"] = 1.0
    with pytest.raises(jsonschema.ValidationError, match="Additional properties"):
        jsonschema.Draft202012Validator(calibration_json_schema()).validate(shipped_data)


def test_json_schema_describes_every_field() -> None:
    schema = calibration_json_schema()
    sections = [schema, *schema["$defs"].values()]
    undocumented = [
        f"{section['title']}.{name}"
        for section in sections
        for name, prop in section.get("properties", {}).items()
        if not prop.get("description")
    ]
    assert undocumented == []


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("adaptation.gain_regular=0.0025", ("adaptation.gain_regular", 0.0025)),
        ("adaptation.scheme = dual-gain", ("adaptation.scheme", "dual-gain")),
        ('adaptation.scheme="scheduled"', ("adaptation.scheme", "scheduled")),
        ("adaptation.schedule_lambda_error=[0.01, 0.02]", ("adaptation.schedule_lambda_error", [0.01, 0.02])),
        ("plant.cylinders=4", ("plant.cylinders", 4)),
    ],
)
def test_assignment_values_are_toml_values(text: str, expected: tuple[str, Any]) -> None:
    assert parse_assignment(text) == expected


@pytest.mark.parametrize("text", ["adaptation.gain_regular", "=1", "adaptation.gain_regular=", "a.b=1.2.3"])
def test_malformed_assignment_is_rejected(text: str) -> None:
    with pytest.raises(CalibrationError, match=r"section\.key=VALUE|not a TOML value"):
        parse_assignment(text)


def test_assigned_values_apply_through_with_updates(shipped: Calibration) -> None:
    updated = with_updates(shipped, dict([parse_assignment("lqg.V=0.01")]))
    assert updated.lqg.V == 0.01
