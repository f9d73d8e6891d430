"""Pydantic v2 model of the ``[knock]`` calibration section (Chapter 4: MFB75 and blend from a knock sensor).

Same conventions as :mod:`ecu_runtime.calibration.schema`: frozen models, unknown keys rejected, Strict
reals (a string or a bool for a number is a mistake), NaN/inf rejected, and rules relating several
fields reported as one ``field = value: rule`` line each.

``threshold`` and ``offset_deg`` are a number or a speed × load table: the paper used one threshold
(0.7) and names thresholds or an offset map over speed and load as the way to bring the error within
1° (Section 4.4, last paragraph). The blend map is a set of reference operating points rather than a
grid, because the conditions it is fitted at (Table 4-2: pilot injections only at a 4° main timing)
do not form one.

``mfb75_method`` selects how MFB75 is located: ``"rule"`` is the paper's (4.7)-(4.9) plus
``offset_deg``; ``"cumulative"`` reads the whole KnockIntCA trace (the degrees where its cumulative
sum reaches calibrated fractions of the window total) and maps them to MFB75 with the fitted
``cumulative`` map over the commanded operating point, because on an engine whose knock peaks before
MFB75, and with a pilot, the rule's sustained rise is often missing (docs/knock.md, Results).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from typing import Annotated, Any, Literal

from pydantic import Discriminator, Field, Tag, field_validator, model_validator

from ecu_runtime.calibration.rules import (
    FIELD_RULE_ERROR,
    Count,
    NonNegativeReal,
    Real,
    Section,
    field_rule,
    less_than,
    raise_cross_field,
)

__all__ = [
    "BlendMapSection",
    "BlendPoint",
    "BlendSmoothing",
    "CumulativeMapSection",
    "CumulativePoint",
    "KnockSection",
    "Mfb75Method",
    "Mfb75Resolution",
    "ScalarOrTable",
    "SpeedLoadTable",
]

Mfb75Method = Literal["rule", "cumulative"]
Mfb75Resolution = Literal["degree", "interpolated"]
BlendSmoothing = Literal["mean", "median", "ewma"]
PositiveReal = Annotated[Real, Field(gt=0)]
Share = Annotated[Real, Field(gt=0, lt=1)]

MAX_SPEED_RPM = 20_000.0
"""No reciprocating engine turns faster: the bound of every engine speed of the section."""

MAX_TIMING_DEG = 90.0
"""Injection happens within a quarter turn of TDC: the bound of every injection timing."""

MAX_PILOT_MS = 10.0
"""A pilot injection lasts well under 10 ms (Table 4-2: 0.25-0.35 ms)."""

MAX_LOAD_BAR = 100.0
"""No engine reaches 100 bar IMEP (record diesels reach 30-40)."""

MAX_CRANK_DEG = 720.0
"""One four-stroke cycle: the bound of every crank-angle result (MFB75, offsets, intercepts)."""

MAX_SIGNAL = 1e6
"""Bound of a knock-sensor integral (signal units × crank degrees): a 24-bit converter's full scale
over a whole cycle stays below it."""

EngineSpeed = Annotated[PositiveReal, Field(le=MAX_SPEED_RPM)]
InjectionTiming = Annotated[Real, Field(ge=-MAX_TIMING_DEG, le=MAX_TIMING_DEG)]
PilotPulse = Annotated[NonNegativeReal, Field(le=MAX_PILOT_MS)]
Load = Annotated[PositiveReal, Field(le=MAX_LOAD_BAR)]
CrankAngle = Annotated[Real, Field(ge=-MAX_CRANK_DEG, le=MAX_CRANK_DEG)]
SignalIntegral = Annotated[NonNegativeReal, Field(le=MAX_SIGNAL)]
TableEntry = Annotated[Real, Field(ge=-MAX_SIGNAL, le=MAX_SIGNAL)]
"""An entry of a speed × load table: a threshold (a signal integral) or an offset (crank degrees)."""


def _reference_point_problems(
    points: Sequence[Any], fields: tuple[str, ...], needed: int, per: str, key: Callable[[Any], tuple]
) -> list[str]:
    """A reference-point map's cross-field rules: each point's ``fields`` have ``needed`` entries
    (one per ``per``), and no two points sit at the same operating point ``key``."""
    problems = []
    seen: dict[tuple, int] = {}
    for index, point in enumerate(points):
        for name in fields:
            count = len(getattr(point, name))
            if count != needed:
                problems.append(
                    f"points[{index}].{name}: needs {needed} entries (one per {per}), has {count}"
                )
        at = key(point)
        if at in seen:
            problems.append(f"points[{index}]: same operating point {at!r} as points[{seen[at]}]")
        seen.setdefault(at, index)
    return problems


def _strictly_increasing(name: str, values: tuple[float, ...]) -> None:
    """Interpolation over breakpoints is ambiguous unless they strictly increase."""
    for previous, current in itertools.pairwise(values):
        if current <= previous:
            raise field_rule(f"{name} must be strictly increasing ({previous!r} then {current!r})")


class SpeedLoadTable(Section):
    """A map over engine speed and load, interpolated bilinearly and held constant beyond its edges.

    ``values[i][j]`` applies at ``speed_rpm[i]`` and ``load_imep_bar[j]``; one breakpoint on an axis
    makes the table independent of that axis.
    """

    speed_rpm: tuple[EngineSpeed, ...] = Field(
        min_length=1, description="Engine-speed breakpoints, rpm, strictly increasing; each <= 20000 rpm."
    )
    load_imep_bar: tuple[Annotated[Real, Field(ge=-MAX_LOAD_BAR, le=MAX_LOAD_BAR)], ...] = Field(
        min_length=1,
        description="Load breakpoints as indicated mean effective pressure, bar (the paper's load "
        "measure, Table 4-1: 5 bar IMEP), strictly increasing; within ±100 bar, which no engine reaches.",
    )
    values: tuple[tuple[TableEntry, ...], ...] = Field(
        min_length=1,
        description="One row per speed breakpoint, one entry per load breakpoint; each within ±1e6 "
        "(no threshold or offset comes near).",
    )

    @field_validator("speed_rpm", "load_imep_bar")
    @classmethod
    def _check_breakpoints(cls, values: tuple[float, ...]) -> tuple[float, ...]:
        _strictly_increasing("breakpoints", values)
        return values

    @model_validator(mode="after")
    def _check_shape(self) -> SpeedLoadTable:
        rows, columns = len(self.speed_rpm), len(self.load_imep_bar)
        problems = []
        if len(self.values) != rows:
            problems.append(f"values: needs {rows} rows (one per speed_rpm), has {len(self.values)}")
        problems.extend(
            f"values[{index}]: needs {columns} entries (one per load_imep_bar), has {len(row)}"
            for index, row in enumerate(self.values)
            if len(row) != columns
        )
        raise_cross_field(problems)
        return self


def _number_or_table(value: Any) -> str | None:
    """Discriminator: a TOML number is a constant, a TOML table a :class:`SpeedLoadTable`."""
    if isinstance(value, dict | SpeedLoadTable):
        return "table"
    if isinstance(value, int | float) and not isinstance(value, bool):
        return "number"
    return None


ScalarOrTable = Annotated[
    Annotated[TableEntry, Tag("number")] | Annotated[SpeedLoadTable, Tag("table")],
    Discriminator(
        _number_or_table,
        custom_error_type=FIELD_RULE_ERROR,
        custom_error_message="{detail}",
        custom_error_context={"detail": "must be a number or a table of speed_rpm, load_imep_bar, values"},
    ),
]


def _table_values(value: float | SpeedLoadTable) -> list[float]:
    return [value] if isinstance(value, float) else [entry for row in value.values for entry in row]


class BlendPoint(Section):
    """Reference features of every blend class at one operating point (fitted, see knock.blend)."""

    speed_rpm: EngineSpeed = Field(description="Engine speed of this reference point, rpm (<= 20000).")
    main_timing_deg_btdc: InjectionTiming = Field(
        description="Main injection timing, crank degrees before TDC (within ±90: a quarter turn)."
    )
    pilot_pulse_ms: PilotPulse = Field(description="Pilot injection pulse, ms (0: no pilot; <= 10).")
    knock_int: tuple[SignalIntegral, ...] = Field(
        min_length=2,
        description="Mean KnockInt (4.5) of each blend class, in the order of blend_map.classes, "
        "signal units × crank degrees (<= 1e6, a 24-bit converter's full scale over a cycle).",
    )
    mfb75_deg: tuple[CrankAngle, ...] = Field(
        min_length=2,
        description="Mean detected MFB75 of each blend class, crank degrees after TDC, in class order "
        "(within ±720, one cycle).",
    )
    knock_int_spread: Annotated[SignalIntegral, Field(gt=0)] = Field(
        description="Cycle-to-cycle spread (pooled within-class standard deviation) of KnockInt, "
        "signal units × crank degrees; normalises that feature."
    )
    mfb75_spread_deg: Annotated[PositiveReal, Field(le=MAX_CRANK_DEG)] = Field(
        description="Cycle-to-cycle spread (pooled within-class standard deviation) of the detected "
        "MFB75, crank degrees; normalises that feature."
    )


class BlendMapSection(Section):
    """Blend classes and their reference (KnockInt, MFB75) at fitted operating points.

    Between points the references are interpolated by inverse squared distance in the operating
    space scaled by the three ``*_scale`` values.
    """

    classes: tuple[Annotated[Real, Field(ge=0, le=1)], ...] = Field(
        min_length=2,
        description="Biodiesel fractions of the blend classes, 0..1, strictly increasing "
        "(B0, B50, B100: [0.0, 0.5, 1.0]).",
    )
    speed_scale_rpm: EngineSpeed = Field(description="Speed difference counted as one distance unit, rpm.")
    main_timing_scale_deg: Annotated[PositiveReal, Field(le=MAX_TIMING_DEG)] = Field(
        description="Main-timing difference counted as one distance unit, crank degrees."
    )
    pilot_pulse_scale_ms: Annotated[PositiveReal, Field(le=MAX_PILOT_MS)] = Field(
        description="Pilot-pulse difference counted as one distance unit, ms."
    )
    points: tuple[BlendPoint, ...] = Field(min_length=1, description="Reference operating points.")

    @field_validator("classes", mode="before")
    @classmethod
    def _check_classes_range(cls, classes: Any) -> Any:
        """The range in one line, before the entries' own [0, 1] bounds would name a single entry."""
        numbers = isinstance(classes, list | tuple) and classes and all(isinstance(c, float) for c in classes)
        if numbers and (classes[0] < 0 or classes[-1] > 1):
            raise field_rule(f"classes must lie within [0, 1] (has {classes[0]!r}..{classes[-1]!r})")
        return classes

    @field_validator("classes")
    @classmethod
    def _check_classes(cls, classes: tuple[float, ...]) -> tuple[float, ...]:
        _strictly_increasing("classes", classes)
        return classes

    @model_validator(mode="after")
    def _check_points(self) -> BlendMapSection:
        raise_cross_field(
            _reference_point_problems(
                self.points,
                ("knock_int", "mfb75_deg"),
                len(self.classes),
                "class",
                lambda p: (p.speed_rpm, p.main_timing_deg_btdc, p.pilot_pulse_ms),
            )
        )
        return self


class CumulativePoint(Section):
    """The fitted MFB75 estimator at one commanded operating point (see knock.cumulative).

    MFB75 = intercept_deg + Σ_k crossing_gains[k] · θ_k + log_integral_gain_deg · ln(total), with
    θ_k the crank angle where the cumulative KnockIntCA reaches fractions[k] of the window total.
    """

    speed_rpm: EngineSpeed = Field(description="Engine speed of this reference point, rpm (<= 20000).")
    load_imep_bar: Load = Field(description="Load of this reference point (IMEP), bar (<= 100).")
    main_timing_deg_btdc: InjectionTiming = Field(
        description="Main injection timing, crank degrees before TDC (within ±90: a quarter turn)."
    )
    pilot_pulse_ms: PilotPulse = Field(description="Pilot injection pulse, ms (0: no pilot; <= 10).")
    intercept_deg: CrankAngle = Field(
        description="Constant term of the estimate, crank degrees after TDC (within ±720, one cycle)."
    )
    crossing_gains: tuple[Annotated[Real, Field(ge=-100, le=100)], ...] = Field(
        min_length=1,
        description="Weight of each crossing angle in the estimate, in the order of "
        "cumulative.fractions, dimensionless (degree of MFB75 per degree of crossing); within ±100, "
        "beyond which one degree of crossing would move MFB75 past the whole window.",
    )
    log_integral_gain_deg: CrankAngle = Field(
        description="Weight of ln(window total of KnockIntCA) in the estimate, crank degrees per unit "
        "of the logarithm (stronger knock shifts the energy, hence the crossings, towards the premixed "
        "burn); within ±720, one cycle."
    )


class CumulativeMapSection(Section):
    """MFB75 from the shape of the whole KnockIntCA trace, fitted per commanded operating point.

    Between reference points the estimates are weighted by inverse squared distance in the operating
    space scaled by the four ``*_scale`` values (as the blend map); at a reference point, that
    point's estimator alone.
    """

    fractions: tuple[Share, ...] = Field(
        min_length=1,
        description="Shares of the window total of KnockIntCA whose crossing angles are the "
        "estimator's inputs, dimensionless, strictly increasing within (0, 1).",
    )
    min_window_integral: Annotated[SignalIntegral, Field(gt=0)] = Field(
        description="Smallest window total of KnockIntCA (window_start_deg .. window_end_deg - 1) for "
        "which MFB75 is located, signal units × crank degrees; a quieter window has no combustion knock "
        "whose shape could be read (a misfire), and gets no MFB75."
    )
    speed_scale_rpm: EngineSpeed = Field(description="Speed difference counted as one distance unit, rpm.")
    load_scale_bar: Load = Field(description="Load difference counted as one distance unit, bar.")
    main_timing_scale_deg: Annotated[PositiveReal, Field(le=MAX_TIMING_DEG)] = Field(
        description="Main-timing difference counted as one distance unit, crank degrees."
    )
    pilot_pulse_scale_ms: Annotated[PositiveReal, Field(le=MAX_PILOT_MS)] = Field(
        description="Pilot-pulse difference counted as one distance unit, ms."
    )
    points: tuple[CumulativePoint, ...] = Field(min_length=1, description="Reference operating points.")

    @field_validator("fractions")
    @classmethod
    def _check_fractions(cls, fractions: tuple[float, ...]) -> tuple[float, ...]:
        _strictly_increasing("fractions", fractions)
        return fractions

    @model_validator(mode="after")
    def _check_points(self) -> CumulativeMapSection:
        raise_cross_field(
            _reference_point_problems(
                self.points,
                ("crossing_gains",),
                len(self.fractions),
                "fraction",
                lambda p: (p.speed_rpm, p.load_imep_bar, p.main_timing_deg_btdc, p.pilot_pulse_ms),
            )
        )
        return self


class KnockSection(Section):
    """Knock-sensor signal processing of Chapter 4: band-pass, crank-degree integrals, MFB75, blend."""

    sample_rate_hz: Annotated[PositiveReal, Field(le=10e6)] = Field(
        description="Knock-sensor sample rate the band-pass is designed for at start-up, Hz "
        "(Section 4.2: 60000); <= 10 MHz, far above any knock sensor's resonance, as the band edges."
    )
    band_low_hz: Annotated[PositiveReal, Field(le=5e6)] = Field(
        description="Lower band-pass edge, Hz (Section 4.3: 3000)."
    )
    band_high_hz: Annotated[PositiveReal, Field(le=5e6)] = Field(
        description="Upper band-pass edge, Hz (Section 4.3: 18000); must be < sample_rate_hz / 2."
    )
    filter_order: Count = Field(
        ge=1,
        le=8,
        description="Butterworth order per band edge (the band-pass has twice this order), dimensionless; "
        "applied forward and backward (zero phase), so the attenuation in dB doubles.",
    )
    window_start_deg: Count = Field(
        ge=-int(MAX_CRANK_DEG),
        le=int(MAX_CRANK_DEG),
        description="First crank degree of the analysis window, whole degrees after firing TDC (negative: "
        "before TDC); must be <= 0 because (4.5) and (4.9) start at TDC; within ±720 (one cycle).",
    )
    window_end_deg: Count = Field(
        ge=-int(MAX_CRANK_DEG),
        le=int(MAX_CRANK_DEG),
        description="End of the analysis window (exclusive), whole degrees after firing TDC; KnockIntCA "
        "is computed for the degrees window_start_deg .. window_end_deg - 1; within ±720 (one cycle).",
    )
    knock_int_end_deg: Annotated[PositiveReal, Field(le=MAX_CRANK_DEG)] = Field(
        description="End of the KnockInt integral (4.5) after TDC, crank degrees (20); "
        "must be <= window_end_deg (and <= 720, one cycle)."
    )
    threshold: ScalarOrTable = Field(
        description="KnockIntCA_Thresh of (4.7)-(4.8), signal units × crank degrees (0.7); a number or a "
        "speed × load table; must be > 0 (and <= 1e6). Used by mfb75_method 'rule'."
    )
    ratio: Annotated[PositiveReal, Field(le=100)] = Field(
        description="The paper's α of (4.9): KnockIntCA(i) must be at least ratio × the mean of "
        "KnockIntCA(1..i), dimensionless (1.5), <= 100 (no knock rises a hundredfold in a degree). Not "
        "the fuel gain. Used by mfb75_method 'rule'."
    )
    offset_deg: ScalarOrTable = Field(
        description="Added to the detected MFB75, crank degrees (the paper's offset map over speed and "
        "load, Section 4.4); a number or a speed × load table. Used by mfb75_method 'rule'."
    )
    mfb75_resolution: Mfb75Resolution = Field(
        description="'degree': the crank degree i of (4.7)-(4.9), as the paper; 'interpolated': where "
        "KnockIntCA crosses the threshold between degrees i-1 and i (bin centres), a fraction of a degree. "
        "Used by mfb75_method 'rule'."
    )
    blend_smoothing: BlendSmoothing = Field(
        description="How per-cycle blend estimates are smoothed: 'mean' or 'median' of the last "
        "blend_smoothing_cycles valid cycles, or 'ewma' with weight 1/blend_smoothing_cycles."
    )
    blend_smoothing_cycles: Count = Field(
        ge=1, le=10_000, description="Smoothing length, cycles (the paper's statistics use 40)."
    )
    blend_map: BlendMapSection | None = Field(
        default=None, description="Blend references; without it no blend is estimated."
    )
    load_imep_bar: Load = Field(
        description="Load the engine runs at (IMEP), bar (<= 100): the load axis of the threshold and offset "
        "tables. The ECU commands it through its (external) injection map; Table 4-1: 5 bar."
    )
    main_timing_deg_btdc: InjectionTiming = Field(
        description="Main injection timing the ECU commands, crank degrees before TDC (Table 4-2: 4-13; "
        "within ±90, a quarter turn); an axis of the blend map."
    )
    pilot_pulse_ms: PilotPulse = Field(
        description="Pilot injection pulse the ECU commands, ms (0: no pilot; Table 4-2: 0.25-0.35; "
        "<= 10); an axis of the blend map."
    )
    mfb75_method: Mfb75Method = Field(
        default="rule",
        description="How MFB75 is located: 'rule', the paper's (4.7)-(4.9) with threshold, ratio, "
        "mfb75_resolution and offset_deg; 'cumulative', the crossing angles of the cumulative KnockIntCA "
        "mapped to MFB75 by the cumulative map (needs [knock.cumulative]). The blend map is fitted with "
        "the MFB75 of one method and belongs to it.",
    )
    cumulative: CumulativeMapSection | None = Field(
        default=None,
        description="The fitted estimator of mfb75_method 'cumulative' over the commanded operating "
        "point; may be present with 'rule' (kept for switching back).",
    )

    @model_validator(mode="after")
    def _check_consistency(self) -> KnockSection:
        problems: list[str | None] = [less_than(self, "band_low_hz", "band_high_hz")]
        nyquist = self.sample_rate_hz / 2
        if self.band_high_hz >= nyquist:
            problems.append(
                f"band_high_hz = {self.band_high_hz!r}: must be < sample_rate_hz / 2 = {nyquist!r} (Nyquist)"
            )
        if self.window_start_deg > 0:
            problems.append(
                f"window_start_deg = {self.window_start_deg!r}: must be <= 0 (KnockInt and the running mean "
                "of (4.9) start at TDC)"
            )
        if self.knock_int_end_deg > self.window_end_deg:
            problems.append(
                f"knock_int_end_deg = {self.knock_int_end_deg!r}, window_end_deg = {self.window_end_deg!r}: "
                "knock_int_end_deg must be <= window_end_deg"
            )
        if self.window_end_deg < 4:
            problems.append(
                f"window_end_deg = {self.window_end_deg!r}: must be >= 4 ((4.7)-(4.8) need degrees "
                "i-1 .. i+2 with i >= 1)"
            )
        problems.extend(
            f"threshold = {value!r}: must be > 0" for value in _table_values(self.threshold) if value <= 0
        )
        if self.mfb75_method == "cumulative" and self.cumulative is None:
            problems.append(
                "mfb75_method = 'cumulative': needs the [knock.cumulative] map (fractions, "
                "min_window_integral, scales, points)"
            )
        raise_cross_field([p for p in problems if p])
        return self
