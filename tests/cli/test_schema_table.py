"""`ecu-runtime schema --format table` and the JSON's UTF-8: what a calibration engineer reads."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import types
import typing
from collections.abc import Iterator

import pytest
from pydantic import BaseModel

from ecu_runtime.calibration import Calibration, calibration_json_schema
from ecu_runtime.cli.main import main
from ecu_runtime.cli.schema_table import schema_rows
from tests.conftest import ROOT

DIESEL = ROOT / "calibrations" / "diesel_biodiesel.toml"


def model_keys(model: type[BaseModel], prefix: str = "") -> Iterator[str]:
    """Every key of the model, walked from its classes (not from the JSON Schema the table reads)."""
    for name, field in model.model_fields.items():
        key = f"{prefix}{name}"
        annotation = field.annotation
        if typing.get_origin(annotation) in (typing.Union, types.UnionType):
            members = [a for a in typing.get_args(annotation) if a is not type(None)]
            annotation = members[0] if len(members) == 1 else annotation  # X | None: an optional X
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            yield from model_keys(annotation, f"{key}.")
            continue
        yield key
        entry = typing.get_args(annotation)[:1] if typing.get_origin(annotation) is tuple else ()
        if entry and isinstance(entry[0], type) and issubclass(entry[0], BaseModel):
            yield from model_keys(entry[0], f"{key}[].")


def table(capsys, *argv: str) -> dict[str, list[str]]:
    assert main(["schema", "--format", "table", *argv]) == 0
    header, *lines = capsys.readouterr().out.splitlines()
    assert header.split() == ["key", "unit", "range", "default", "description"]
    starts = [header.index(column) for column in ("unit", "range", "default", "description")]
    rows = {}
    for line in lines:
        cells = [line[a:b].strip() for a, b in zip([0, *starts], [*starts, len(line)], strict=True)]
        rows[cells[0]] = cells[1:]
    assert len(rows) == len(lines)  # one line per key
    return rows


def test_every_key_of_the_model_has_one_line(capsys):
    rows = table(capsys)
    assert list(rows) == list(model_keys(Calibration))
    assert all(description for _, _, _, description in rows.values())


@pytest.mark.parametrize(
    ("key", "unit", "default"),
    [
        ("plant.tau1_s", "s", "0.08"),
        ("lqg.V", "lambda^2", "0.0005"),
        ("injector.static_flow_g_per_s", "g/s", "12"),
        ("adaptation.schedule_gain", "-", "[0.0001,0.00025,0.0005,0.0062,0…"),
        ("lqg.Q", "-", "[[1.0,0.012,0.012,0.012],[0.012…"),
        ("knock.mfb75_method", "-", "rule"),  # the model's default: the file has no knock section
    ],
)
def test_units_and_defaults_of_known_keys(capsys, key, unit, default):
    unit_shown, _, default_shown, _ = table(capsys)[key]
    assert (unit_shown, default_shown) == (unit, default)


@pytest.mark.parametrize(
    ("key", "range_"),
    [
        ("references.open_loop_lambda", "(0.5, 3)"),
        ("adaptation.scheme", "regular | semi-active | dual-gain | scheduled"),
        ("knock.mfb75_method", "rule | cumulative"),
    ],
)
def test_ranges_of_known_keys(capsys, key, range_):
    assert table(capsys)[key][1] == range_


def test_ranges_say_each_bound_and_list_size_of_the_schema():
    number = {"type": "number"}
    schema = {
        "properties": {
            "closed": {**number, "minimum": 1, "maximum": 64},
            "open": {**number, "exclusiveMinimum": 0.5, "exclusiveMaximum": 3.0},
            "tighter": {**number, "minimum": 0, "exclusiveMinimum": 0, "maximum": 1e7},
            "above": {**number, "minimum": -720},
            "free": {"type": "integer"},
            "matrix": {
                "type": "array",
                "minItems": 4,
                "maxItems": 4,
                "items": {"type": "array", "items": number},
            },
            "points": {"type": "array", "minItems": 2, "items": {"$ref": "#/$defs/Point"}},
            "either": {"oneOf": [{**number, "maximum": 0.25}, {"$ref": "#/$defs/Point"}]},
        },
        "$defs": {"Point": {"title": "Point", "properties": {"x_rpm": {**number, "default": 1500.0}}}},
    }
    rows = {row.key: (row.unit, row.range, row.default) for row in schema_rows(schema)}
    assert rows == {
        "closed": ("-", "[1, 64]", "-"),
        "open": ("-", "(0.5, 3)", "-"),
        "tighter": ("-", "(0, 1e7]", "-"),
        "above": ("-", "[-720, ∞)", "-"),
        "free": ("-", "any integer", "-"),
        "matrix": ("-", "any number each, 4×n", "-"),
        "points": ("-", "a Point each, ≥2 entries", "-"),
        "points[].x_rpm": ("rpm", "any number", "1500"),
        "either": ("-", "(-∞, 0.25] or a Point", "-"),
    }


def test_defaults_come_from_the_calibration_given(capsys):
    rows = table(capsys, "--calibration", str(DIESEL))
    assert (rows["knock.sample_rate_hz"][0], rows["knock.sample_rate_hz"][2]) == ("Hz", "60000")
    assert rows["knock.threshold"][1].endswith(" or a SpeedLoadTable")
    assert rows["knock.blend_map.points[].speed_rpm"][2] == "-"  # one value per point: none to show


def test_json_stays_the_default_with_its_greek_letters_as_utf8(capsys):
    assert main(["schema"]) == 0
    text = capsys.readouterr().out
    assert json.loads(text) == calibration_json_schema()
    assert "α" in text and "\\u03b1" not in text


def test_the_table_is_utf8_also_on_an_ascii_console():
    env = {**os.environ, "LC_ALL": "C", "PYTHONIOENCODING": "ascii", "PYTHONUTF8": "0"}
    command = [sys.executable, "-m", "ecu_runtime.cli.main", "schema", "--format", "table"]
    out = subprocess.run(command, env=env, capture_output=True, check=True).stdout.decode("utf-8")
    assert "τ1" in out and "(0.5, 3)" in out
