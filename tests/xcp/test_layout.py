"""The calibration memory image follows the schema: every key, in order, aligned, with limits and units."""

from __future__ import annotations

import itertools
import struct

import pytest

from ecu_runtime.calibration import Calibration, get_parameter, with_updates
from ecu_runtime.xcp.layout import (
    CAL_BASE,
    FLOAT64,
    SECTION_STRIDE,
    SLONG,
    UBYTE,
    CalibrationLayout,
    LayoutError,
    ValueEncodingError,
    parameter_unit,
)
from tests.knock.synthetic import POINT, TABLE


@pytest.fixture(scope="module")
def layout(calibration: Calibration) -> CalibrationLayout:
    return CalibrationLayout.from_calibration(calibration)


def test_every_schema_key_has_one_parameter_in_schema_order(layout, calibration):
    expected = [
        f"{section}.{key}"
        for section in Calibration.model_fields
        if getattr(calibration, section) is not None
        for key in type(getattr(calibration, section)).model_fields
    ]
    assert [p.path for p in layout.parameters] == expected
    assert calibration.knock is None  # the shipped calibration: an absent section has no parameters


def test_sections_sit_at_fixed_strides_and_parameters_are_8_byte_aligned(layout):
    sections = list(Calibration.model_fields)
    for p in layout.parameters:
        section_base = CAL_BASE + sections.index(p.path.split(".")[0]) * SECTION_STRIDE
        assert section_base <= p.address < section_base + SECTION_STRIDE
        assert p.address % 8 == 0
    assert layout.parameters[0].address == CAL_BASE
    ends = sorted((p.address, p.end) for p in layout.parameters)
    assert all(end <= start for (_, end), (start, _) in itertools.pairwise(ends))


def test_types_follow_the_schema(layout):
    assert layout.by_path["references.open_loop_lambda"].dtype is FLOAT64
    assert layout.by_path["plant.cylinders"].dtype is SLONG
    scheme = layout.by_path["adaptation.scheme"]
    assert scheme.dtype is UBYTE
    assert scheme.choices == ("regular", "semi-active", "dual-gain", "scheduled")
    assert layout.by_path["lqg.Q"].shape == (4, 4)
    assert layout.by_path["adaptation.schedule_gain"].shape == (6,)


def test_limits_come_from_the_pydantic_constraints(layout):
    lam = layout.by_path["references.open_loop_lambda"]
    assert (lam.lower, lam.upper) == (0.5, 3.0)
    ethanol = layout.by_path["plant.blend_ethanol_percent"]
    assert (ethanol.lower, ethanol.upper) == (0.0, 100.0)
    assert layout.by_path["plant.cylinders"].lower == 1
    assert layout.by_path["adaptation.schedule_gain"].lower == 0.0
    assert (layout.by_path["lqg.Kr"].lower, layout.by_path["lqg.Kr"].upper) == (-100.0, 100.0)


@pytest.mark.parametrize(
    ("path", "unit"),
    [
        ("plant.tau1_s", "s"),
        ("plant.reference_speed_rpm", "rpm"),
        ("plant.stoich_afr_base", "kg/kg"),
        ("plant.blend_ethanol_percent", "%"),
        ("lqg.V", "lambda^2"),
        ("lqg.R", "-"),
        ("injector.static_flow_g_per_s", "g/s"),
        ("injector.dead_time_ms", "ms"),
        ("modes.nominal_air_g_per_s_per_krpm", "g/s/krpm"),
        ("adaptation.gain_regular", "-"),
    ],
)
def test_units_come_from_names_or_descriptions(layout, path, unit):
    assert layout.by_path[path].unit == unit


def test_a_parameter_without_a_unit_is_a_schema_error():
    with pytest.raises(LayoutError, match="no unit"):
        parameter_unit("gain", "An adaptation gain.")


def test_encoding_round_trips_every_value(layout, calibration):
    image = layout.encode(calibration)
    assert len(image) == layout.size
    for p in layout.parameters:
        start = p.address - layout.base
        decoded = p.decode(image[start : start + p.size])
        expected = get_parameter(calibration, p.path)
        if len(p.shape) == 2:
            expected = [list(row) for row in expected]
        elif p.shape:
            expected = list(expected)
        assert decoded == expected


def test_reals_are_little_endian_float64_at_their_address(layout, calibration):
    image = layout.encode(calibration)
    p = layout.by_path["references.open_loop_lambda"]
    assert struct.unpack_from("<d", image, p.address - layout.base) == (1.3,)
    q = layout.by_path["lqg.Q"]
    assert struct.unpack_from("<d", image, q.address - layout.base + 8 * (1 * 4 + 3)) == (9.6,)


def test_changed_and_updates_report_only_changed_parameters(layout, calibration):
    changed = with_updates(calibration, {"references.regen_lambda": 0.98, "adaptation.scheme": "dual-gain"})
    image = layout.encode(changed)
    parameters = layout.changed(layout.encode(calibration), image)
    assert [p.path for p in parameters] == ["adaptation.scheme", "references.regen_lambda"]
    assert layout.updates(calibration, parameters, image) == {
        "adaptation.scheme": "dual-gain",
        "references.regen_lambda": 0.98,
    }


def test_unknown_choice_code_does_not_decode(layout):
    with pytest.raises(ValueEncodingError, match="code 7"):
        layout.by_path["adaptation.scheme"].decode(bytes([7]))


def test_a_calibration_with_other_list_lengths_does_not_fit(layout, calibration):
    shorter = with_updates(
        calibration,
        {"adaptation.schedule_lambda_error": [0.01, 0.02], "adaptation.schedule_gain": [1e-4, 2e-4, 3e-4]},
    )
    problems = layout.shape_problems(shorter)
    assert problems == [
        "adaptation.schedule_lambda_error: shape (2,), the layout has (5,)",
        "adaptation.schedule_gain: shape (3,), the layout has (6,)",
    ]
    assert layout.shape_problems(calibration) == []


def test_digest_changes_with_the_layout_only(layout, calibration):
    same_shape = with_updates(calibration, {"references.open_loop_lambda": 1.2})
    assert CalibrationLayout.from_calibration(same_shape).digest() == layout.digest()
    shorter = with_updates(
        calibration,
        {"adaptation.schedule_lambda_error": [0.01], "adaptation.schedule_gain": [1e-4, 2e-4]},
    )
    assert CalibrationLayout.from_calibration(shorter).digest() != layout.digest()


def test_only_parameter_bytes_are_owned(layout):
    p = layout.by_path["plant.cylinders"]
    assert layout.owned(p.address + 3)
    assert not layout.owned(p.address + 4)  # SLONG in an 8-byte slot: padding
    assert not layout.owned(layout.base + SECTION_STRIDE - 1)


# -- nested sections, number-or-table fields and lists of points (the optional [knock] section) ----

KNOCK = {
    "sample_rate_hz": 60000.0,
    "band_low_hz": 3000.0,
    "band_high_hz": 18000.0,
    "filter_order": 4,
    "window_start_deg": -10,
    "window_end_deg": 40,
    "knock_int_end_deg": 20.0,
    "threshold": TABLE,
    "ratio": 1.5,
    "offset_deg": 0.0,
    "mfb75_resolution": "degree",
    "blend_smoothing": "mean",
    "blend_smoothing_cycles": 40,
    "blend_map": {
        "classes": [0.0, 0.5, 1.0],
        "speed_scale_rpm": 300.0,
        "main_timing_scale_deg": 3.0,
        "pilot_pulse_scale_ms": 0.1,
        "points": [POINT, {**POINT, "speed_rpm": 1800.0}],
    },
    "load_imep_bar": 5.0,
    "main_timing_deg_btdc": 10.0,
    "pilot_pulse_ms": 0.0,
}


@pytest.fixture(scope="module")
def with_knock(calibration: Calibration) -> Calibration:
    return with_updates(calibration, {"knock": KNOCK})


def test_nested_tables_and_points_are_parameters_with_units(with_knock):
    layout = CalibrationLayout.from_calibration(with_knock)
    values = layout.by_path["knock.threshold.values"]
    assert values.shape == (2, 3)
    assert values.unit == "signal*deg"  # the unit of the field the table fills
    assert (values.update_path, values.location) == ("knock.threshold", ("values",))
    assert layout.by_path["knock.threshold.load_imep_bar"].unit == "bar"
    assert layout.by_path["knock.offset_deg"].shape == ()  # a number this time, not a table
    point = layout.by_path["knock.blend_map.points[1].speed_rpm"]
    assert (point.update_path, point.location) == ("knock.blend_map.points", (1, "speed_rpm"))
    assert layout.by_path["knock.blend_map.classes"].unit == "-"
    assert layout.by_path["knock.window_start_deg"].dtype is SLONG
    sections = list(Calibration.model_fields)
    assert (
        layout.by_path["knock.sample_rate_hz"].address == CAL_BASE + sections.index("knock") * SECTION_STRIDE
    )


def test_a_changed_table_entry_updates_the_whole_table(with_knock):
    layout = CalibrationLayout.from_calibration(with_knock)
    values = layout.by_path["knock.threshold.values"]
    image = bytearray(layout.encode(with_knock))
    struct.pack_into("<d", image, values.address - layout.base + 8 * 4, 0.75)  # values[1][1]
    changed = layout.changed(layout.encode(with_knock), bytes(image))
    updates = layout.updates(with_knock, changed, bytes(image))
    assert updates == {"knock.threshold": {**TABLE, "values": [[0.6, 0.7, 0.8], [0.6, 0.75, 0.8]]}}
    assert with_updates(with_knock, updates).knock.threshold.values[1][1] == 0.75


def test_a_changed_point_updates_the_list_of_points(with_knock):
    layout = CalibrationLayout.from_calibration(with_knock)
    p = layout.by_path["knock.blend_map.points[1].mfb75_spread_deg"]
    image = bytearray(layout.encode(with_knock))
    struct.pack_into("<d", image, p.address - layout.base, 0.9)
    updates = layout.updates(
        with_knock, layout.changed(layout.encode(with_knock), bytes(image)), bytes(image)
    )
    assert list(updates) == ["knock.blend_map.points"]
    assert with_updates(with_knock, updates).knock.blend_map.points[1].mfb75_spread_deg == 0.9


def test_a_table_instead_of_a_number_does_not_fit(with_knock):
    layout = CalibrationLayout.from_calibration(with_knock)
    other = with_updates(with_knock, {"knock.offset_deg": TABLE})
    assert "knock.offset_deg: not in this calibration" in layout.shape_problems(other)
