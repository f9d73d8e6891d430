"""The [knock] calibration section: paper values accepted, bad values refused with one line each."""

from __future__ import annotations

from typing import Any

import pytest
from pydantic import BaseModel, ValidationError

from ecu_runtime.calibration.knock_section import KnockSection, SpeedLoadTable
from ecu_runtime.calibration.loading import _describe_all
from ecu_runtime.knock import settings
from ecu_runtime.knock.maps import SpeedLoadLookup

from .synthetic import POINT, TABLE, section

BLEND_MAP = {
    "classes": [0.0, 0.5, 1.0],
    "speed_scale_rpm": 300.0,
    "main_timing_scale_deg": 3.0,
    "pilot_pulse_scale_ms": 0.1,
    "points": [POINT],
}


class _Calibration(BaseModel):
    """Stands in for Calibration with a knock field, to see the messages as loading renders them."""

    knock: KnockSection


def _problems(**changes: Any) -> list[str]:
    data = section().model_dump(mode="json")
    data.update(changes)
    with pytest.raises(ValidationError) as info:
        _Calibration.model_validate({"knock": data})
    return _describe_all(info.value.errors())


def test_paper_values_are_accepted() -> None:
    knock = section()
    assert (knock.sample_rate_hz, knock.band_low_hz, knock.band_high_hz) == (60_000, 3000, 18000)
    assert (knock.threshold, knock.ratio, knock.knock_int_end_deg) == (0.7, 1.5, 20)
    assert knock.blend_map is None


def test_tables_and_blend_map_are_accepted_and_round_trip() -> None:
    knock = section(threshold=TABLE, offset_deg=TABLE, blend_map=BLEND_MAP)
    assert isinstance(knock.threshold, SpeedLoadTable)
    assert KnockSection.model_validate(knock.model_dump(mode="json")) == knock


def test_section_is_frozen() -> None:
    with pytest.raises(ValidationError, match="frozen"):
        section().ratio = 2.0  # type: ignore[misc]


def test_json_schema_is_exported() -> None:
    schema = KnockSection.model_json_schema()
    assert "ratio" in schema["properties"]
    assert "(4.9)" in schema["properties"]["ratio"]["description"]


def test_band_in_wrong_order_is_refused() -> None:
    assert _problems(band_low_hz=18000.0, band_high_hz=3000.0) == [
        "knock.band_low_hz = 18000.0, band_high_hz = 3000.0: band_low_hz must be < band_high_hz"
    ]


def test_band_at_or_above_nyquist_is_refused() -> None:
    assert _problems(band_high_hz=30_000.0) == [
        "knock.band_high_hz = 30000.0: must be < sample_rate_hz / 2 = 30000.0 (Nyquist)"
    ]


def test_lower_sample_rate_puts_the_band_above_nyquist() -> None:
    assert _problems(sample_rate_hz=32_000.0) == [
        "knock.band_high_hz = 18000.0: must be < sample_rate_hz / 2 = 16000.0 (Nyquist)"
    ]


def test_window_starting_after_tdc_is_refused() -> None:
    (problem,) = _problems(window_start_deg=2)
    assert problem.startswith("knock.window_start_deg = 2: must be <= 0")


def test_knock_int_beyond_window_is_refused() -> None:
    assert _problems(knock_int_end_deg=45.0) == [
        "knock.knock_int_end_deg = 45.0, window_end_deg = 40: knock_int_end_deg must be <= window_end_deg"
    ]


def test_window_too_short_for_the_rule_is_refused() -> None:
    problems = _problems(window_end_deg=3, knock_int_end_deg=2.0)
    assert problems[0].startswith("knock.window_end_deg = 3: must be >= 4")


def test_all_cross_field_problems_are_reported_together() -> None:
    assert len(_problems(band_low_hz=32_000.0, band_high_hz=31_000.0, window_start_deg=1)) == 3


@pytest.mark.parametrize("value", [0.0, -0.7])
def test_non_positive_threshold_is_refused(value: float) -> None:
    assert _problems(threshold=value) == [f"knock.threshold = {value!r}: must be > 0"]


def test_non_positive_threshold_in_a_table_is_refused() -> None:
    table = {**TABLE, "values": [[0.6, 0.0, 0.8], [0.6, 0.7, 0.8]]}
    assert _problems(threshold=table) == ["knock.threshold = 0.0: must be > 0"]


def test_threshold_that_is_neither_number_nor_table_is_refused() -> None:
    for value in ("0.7", True, [0.7]):
        assert _problems(threshold=value) == [
            "knock.threshold: must be a number or a table of speed_rpm, load_imep_bar, values"
        ]


def test_table_with_wrong_shape_is_refused() -> None:
    table = {**TABLE, "values": [[0.6, 0.7], [0.6, 0.7, 0.8]]}
    assert _problems(offset_deg=table) == [
        "knock.offset_deg.table.values[0]: needs 3 entries (one per load_imep_bar), has 2"
    ]


def test_table_with_unsorted_breakpoints_is_refused() -> None:
    table = {**TABLE, "speed_rpm": [1500.0, 1200.0]}
    assert _problems(threshold=table) == [
        "knock.threshold.table.speed_rpm: breakpoints must be strictly increasing (1500.0 then 1200.0)"
    ]


@pytest.mark.parametrize(
    ("key", "value", "expected"),
    [
        ("ratio", True, "knock.ratio = True: must be a number"),
        ("ratio", "1.5", 'knock.ratio = "1.5": must be a number'),
        ("ratio", 0.0, "knock.ratio = 0.0: must be > 0"),
        ("filter_order", 4.0, "knock.filter_order = 4.0: must be an integer"),
        ("filter_order", 0, "knock.filter_order = 0: must be >= 1"),
        ("window_start_deg", -10.5, "knock.window_start_deg = -10.5: must be an integer"),
        (
            "blend_smoothing",
            "kalman",
            "knock.blend_smoothing = \"kalman\": must be one of 'mean', 'median' or 'ewma'",
        ),
    ],
)
def test_single_field_rules(key: str, value: Any, expected: str) -> None:
    assert _problems(**{key: value}) == [expected]


def test_unknown_key_is_refused() -> None:
    assert _problems(alpha=1.5) == ["knock.alpha: unknown key"]


def test_blend_map_with_unsorted_or_out_of_range_classes_is_refused() -> None:
    assert _problems(blend_map={**BLEND_MAP, "classes": [0.0, 1.0, 0.5]}) == [
        "knock.blend_map.classes: classes must be strictly increasing (1.0 then 0.5)"
    ]
    assert _problems(blend_map={**BLEND_MAP, "classes": [0.0, 0.5, 1.2]}) == [
        "knock.blend_map.classes: classes must lie within [0, 1] (has 0.0..1.2)"
    ]


def test_blend_point_with_wrong_class_count_is_refused() -> None:
    point = {**POINT, "mfb75_deg": [6.4, 5.1]}
    assert _problems(blend_map={**BLEND_MAP, "points": [point]}) == [
        "knock.blend_map.points[0].mfb75_deg: needs 3 entries (one per class), has 2"
    ]


def test_duplicate_blend_points_are_refused() -> None:
    (problem,) = _problems(blend_map={**BLEND_MAP, "points": [POINT, POINT]})
    assert problem.startswith("knock.blend_map.points[1]: same operating point")


def test_lookup_of_a_number_is_constant() -> None:
    assert SpeedLoadLookup(0.7)(6000.0, 12.0) == 0.7


def test_lookup_interpolates_bilinearly_and_holds_beyond_the_edges() -> None:
    table = settings.SpeedLoadTable(
        speed_rpm=(1000.0, 2000.0), load_imep_bar=(2.0, 6.0), values=((1.0, 3.0), (5.0, 7.0))
    )
    lookup = SpeedLoadLookup(table)
    assert lookup(1500.0, 4.0) == pytest.approx(4.0)
    assert lookup(1000.0, 6.0) == pytest.approx(3.0)
    assert lookup(500.0, 0.0) == pytest.approx(1.0)
    assert lookup(9000.0, 9.0) == pytest.approx(7.0)
    assert lookup(1750.0, 9.0) == pytest.approx(6.0)


def test_lookup_with_one_breakpoint_ignores_that_axis() -> None:
    table = settings.SpeedLoadTable(speed_rpm=(1000.0, 2000.0), load_imep_bar=(5.0,), values=((1.0,), (2.0,)))
    assert SpeedLoadLookup(table)(1500.0, 99.0) == pytest.approx(1.5)


CUMULATIVE_POINT = {
    "speed_rpm": 1500.0,
    "load_imep_bar": 5.0,
    "main_timing_deg_btdc": 13.0,
    "pilot_pulse_ms": 0.0,
    "intercept_deg": 9.1,
    "crossing_gains": [1.0, -0.4, 0.6, -0.3],
    "log_integral_gain_deg": -1.8,
}
CUMULATIVE = {
    "fractions": [0.2, 0.4, 0.6, 0.8],
    "min_window_integral": 2.0,
    "speed_scale_rpm": 300.0,
    "load_scale_bar": 1.0,
    "main_timing_scale_deg": 3.0,
    "pilot_pulse_scale_ms": 0.1,
    "points": [CUMULATIVE_POINT],
}


def test_method_defaults_to_the_papers_rule_so_existing_sections_keep_working() -> None:
    knock = section()
    assert (knock.mfb75_method, knock.cumulative) == ("rule", None)


def test_cumulative_method_with_its_map_is_accepted_and_round_trips() -> None:
    knock = section(mfb75_method="cumulative", cumulative=CUMULATIVE)
    assert knock.cumulative is not None and knock.cumulative.fractions == (0.2, 0.4, 0.6, 0.8)
    assert KnockSection.model_validate(knock.model_dump(mode="json")) == knock


def test_cumulative_map_may_stay_beside_the_rule() -> None:
    assert section(mfb75_method="rule", cumulative=CUMULATIVE).mfb75_method == "rule"


def test_cumulative_method_without_its_map_is_refused() -> None:
    assert _problems(mfb75_method="cumulative") == [
        "knock.mfb75_method = 'cumulative': needs the [knock.cumulative] map (fractions, "
        "min_window_integral, scales, points)"
    ]


def test_unknown_method_is_refused() -> None:
    assert _problems(mfb75_method="centroid") == [
        "knock.mfb75_method = \"centroid\": must be one of 'rule' or 'cumulative'"
    ]


def test_fractions_out_of_order_or_outside_0_1_are_refused() -> None:
    assert _problems(cumulative={**CUMULATIVE, "fractions": [0.2, 0.6, 0.4, 0.8]}) == [
        "knock.cumulative.fractions: fractions must be strictly increasing (0.6 then 0.4)"
    ]
    assert _problems(cumulative={**CUMULATIVE, "fractions": [0.0, 0.4, 0.6, 1.0]}) == [
        "knock.cumulative.fractions[0] = 0.0: must be > 0",
        "knock.cumulative.fractions[3] = 1.0: must be < 1",
    ]


def test_non_positive_minimum_window_integral_is_refused() -> None:
    assert _problems(cumulative={**CUMULATIVE, "min_window_integral": 0.0}) == [
        "knock.cumulative.min_window_integral = 0.0: must be > 0"
    ]


def test_cumulative_point_with_wrong_gain_count_is_refused() -> None:
    point = {**CUMULATIVE_POINT, "crossing_gains": [1.0, 0.5]}
    assert _problems(cumulative={**CUMULATIVE, "points": [point]}) == [
        "knock.cumulative.points[0].crossing_gains: needs 4 entries (one per fraction), has 2"
    ]


def test_duplicate_cumulative_points_are_refused() -> None:
    (problem,) = _problems(cumulative={**CUMULATIVE, "points": [CUMULATIVE_POINT, CUMULATIVE_POINT]})
    assert problem.startswith("knock.cumulative.points[1]: same operating point")
