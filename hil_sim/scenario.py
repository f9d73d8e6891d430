"""Scenarios of the virtual engine as data: TOML files validated by immutable pydantic models.

A scenario names an operating profile (speed and load over time), a fuel schedule, sensor and
after-treatment parameters and fault windows. Every section has defaults that describe the
dissertation's engine (Chen 2012, Table 3-1) so a file only states what its test is about.
Errors are :class:`ScenarioError` with one line per problem, ``dotted.path = value: rule``.
"""

from __future__ import annotations

import difflib
import os
import tomllib
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict, ValidationError, model_validator
from pydantic_core import ErrorDetails, PydanticCustomError

from hil_sim.model.transitions import two_phase_fit

__all__ = [
    "Ageing",
    "BlendStep",
    "CombustionSection",
    "DieselSection",
    "EngineSection",
    "ExhaustSection",
    "Fault",
    "FuelSection",
    "InjectorSection",
    "LambdaSensorSection",
    "LntSection",
    "MafSensorSection",
    "MatrixInjection",
    "MatrixSection",
    "ProfilePoint",
    "Scenario",
    "ScenarioError",
    "SlowFastSlowSegment",
    "SpeedSensorSection",
    "StepSegment",
    "TwoPhaseSegment",
    "list_scenarios",
    "load_scenario",
    "parse_scenario",
]

_CROSS_FIELD = "scenario_cross_field"

# Strict: TOML is typed, so a string or a bool where a number belongs is a mistake, not a value.
Real = Annotated[float, Strict()]
NonNegative = Annotated[Real, Field(ge=0)]
Seconds = NonNegative
Positive = Annotated[Real, Field(gt=0)]
Fraction = Annotated[Real, Field(ge=0, le=1)]
EthanolPercent = Annotated[Real, Field(ge=0, le=100)]

FaultKind = Literal[
    "lambda_fault",
    "lambda_silent",
    "maf_silent",
    "speed_silent",
    "lambda_bad_checksum",
    "lambda_frozen_counter",
    "lambda_out_of_range",
    "maf_sna",
]


class ScenarioError(ValueError):
    """Invalid or unreadable scenario; ``problems`` holds one line per problem."""

    def __init__(self, problems: str | Sequence[str], source: str | None = None) -> None:
        self.problems: tuple[str, ...] = (problems,) if isinstance(problems, str) else tuple(problems)
        prefix = f"{source}: " if source else ""
        super().__init__("\n".join(prefix + problem for problem in self.problems))


def _cross_field(*problems: str) -> None:
    """Raise the problems of one section at once; each line starts with a field name."""
    if problems:
        raise PydanticCustomError(_CROSS_FIELD, "{detail}", {"detail": "\n".join(problems)})


class _Model(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class ProfilePoint(_Model):
    """Operating point at ``t_s``; speed and load are interpolated linearly between points."""

    t_s: Seconds
    speed_rpm: Real = Field(ge=300, le=8000)
    load: Real = Field(gt=0, le=1, description="Relative air charge: fraction of the full-load charge.")


class EngineSection(_Model):
    """Air path of the 0.4 L single-cylinder engine (Table 3-1); see docs/virtual-engine.md."""

    displacement_l: Positive = 0.4
    cylinders: int = Field(default=1, ge=1, le=12, strict=True)
    air_density_kg_per_m3: Positive = 1.184  # 25 °C, 1.013 bar
    volumetric_efficiency_full_load: Real = Field(default=0.88, gt=0, le=1.2)
    intake_tau_s: Positive = 0.04  # manifold filling at 1500 rpm, scales with 1500/N


class InjectorSection(_Model):
    """Injector that turns INJECTOR_CMD.InjectorPulse into fuel mass (mg = ms · g/s)."""

    static_flow_g_per_s: Positive = 12.0
    dead_time_ms: NonNegative = 0.3
    shot_noise: Fraction = 0.03  # 1σ, multiplicative, per injection (Section 3.5.3)
    initial_lambda: Positive = 1.3  # default pulse before any command arrives


class CombustionSection(_Model):
    """Partial burn past the lean limit: efficiency falls as exp(-((λ - λ_limit)/width)²)."""

    lean_limit_lambda: Real = Field(default=1.55, gt=1)
    lean_limit_lambda_e85: Real = Field(default=1.70, gt=1)
    burn_falloff_lambda: Positive = 0.4


class ExhaustSection(_Model):
    """Pure delay from injection to the sensor location, then exhaust mixing; both scale with 1/N."""

    injection_to_exhaust_deg: Real = Field(default=540.0, gt=0, le=720)
    transport_delay_s: Seconds = 0.02  # exhaust valve to sensor at 1500 rpm
    mixing_tau_s: Positive = 0.06  # τ2 of Table 3-1 at 1500 rpm


class Ageing(_Model):
    """Sensor time constant rising linearly from ``tau_s`` to ``to_tau_s`` over [start_s, end_s]."""

    to_tau_s: Positive
    start_s: Seconds
    end_s: Seconds

    @model_validator(mode="after")
    def _ordered(self) -> Ageing:
        if self.end_s < self.start_s:
            _cross_field(f"end_s = {self.end_s!r}: must be >= start_s = {self.start_s!r}")
        return self


class LambdaSensorSection(_Model):
    """Wide-band λ sensor: lag τ3 (Table 3-1: 0.2 s new, 0.3 s aged), noise, range, warm-up."""

    tau_s: Positive = 0.2
    ageing: Ageing | None = None
    noise: Fraction = 0.05  # 1σ, multiplicative on the output λ (Section 3.5.3)
    min_lambda: Positive = 0.65
    max_lambda: Positive = 4.0
    warmup_s: Seconds = 1.0

    @model_validator(mode="after")
    def _range(self) -> LambdaSensorSection:
        if self.min_lambda >= self.max_lambda:
            _cross_field(f"min_lambda = {self.min_lambda!r}: must be < max_lambda = {self.max_lambda!r}")
        return self


class MafSensorSection(_Model):
    """Hot-film air-mass meter upstream of the intake manifold."""

    tau_s: Positive = 0.01
    bias: Real = Field(default=0.0, gt=-0.5, lt=0.5)  # relative, e.g. 0.03 = +3 % (Fig. 3-9)
    noise: Fraction = 0.01


class SpeedSensorSection(_Model):
    noise_rpm: NonNegative = 2.0  # 1σ


class LntSection(_Model):
    """Lean-NOx-trap storage and its regeneration request; defaults give ~4 s every ~60 s at λ 1.3."""

    initial_storage_percent: Annotated[Real, Field(ge=0, le=100)] = 10.0
    high_percent: Annotated[Real, Field(gt=0, lt=100)] = 80.0
    low_percent: Annotated[Real, Field(gt=0, lt=100)] = 10.0
    target_lambda: Real = Field(default=1.0, ge=0.8, le=1.2)
    max_regen_s: Positive = 8.0
    retry_after_s: Seconds = 5.0
    store_rate_per_s: Positive = 0.027  # at λ 1.3 and reference air flow
    regen_rate_per_s: Positive = 1.0  # at λ <= 0.99 and reference air flow
    reference_air_g_per_s: Positive = 2.9  # 1500 rpm, 5 bar IMEP
    requests: bool = Field(
        default=True,
        strict=True,
        description="False: the trap never asks for regeneration (the diesel scenarios: a diesel "
        "trap is regenerated by throttling and post-injection, which this engine model does not have).",
    )

    @model_validator(mode="after")
    def _thresholds(self) -> LntSection:
        if self.low_percent >= self.high_percent:
            _cross_field(
                f"low_percent = {self.low_percent!r}: must be < high_percent = {self.high_percent!r}"
            )
        return self


class StepSegment(_Model):
    """The fuel in the rail changes at once (the paper's simulations, Fig. 3-6)."""

    kind: Literal["step"]
    start_s: Seconds
    to_ethanol_percent: EthanolPercent

    @property
    def end_s(self) -> float:
        return self.start_s


class SlowFastSlowSegment(_Model):
    """S-shaped transition, ``stages`` mixing volumes in series (dyno gasoline→E85, Fig. 3-10)."""

    kind: Literal["slow-fast-slow"]
    start_s: Seconds
    to_ethanol_percent: EthanolPercent
    duration_s: Positive = 700.0  # to 99 % of the change
    stages: int = Field(default=10, ge=1, le=50, strict=True)

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


class TwoPhaseSegment(_Model):
    """Fast then slow transition (dyno E85→gasoline, Fig. 3-14: 0.67→0.83 in 25 s, then ~600 s)."""

    kind: Literal["two-phase"]
    start_s: Seconds
    to_ethanol_percent: EthanolPercent
    fast_fraction: Real = Field(default=0.49, gt=0, lt=1)  # of the change, done at fast_duration_s
    fast_duration_s: Positive = 25.0
    duration_s: Positive = 625.0  # to 99 % of the change

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    @model_validator(mode="after")
    def _fits(self) -> TwoPhaseSegment:
        if self.fast_duration_s >= self.duration_s:
            _cross_field(
                f"fast_duration_s = {self.fast_duration_s!r}: must be < duration_s = {self.duration_s!r}"
            )
        try:
            two_phase_fit(self.fast_fraction, self.fast_duration_s, self.duration_s)
        except ValueError as exc:
            _cross_field(f"fast_fraction = {self.fast_fraction!r}: {exc}")
        return self


FuelSegment = Annotated[StepSegment | SlowFastSlowSegment | TwoPhaseSegment, Field(discriminator="kind")]


class FuelSection(_Model):
    """Ethanol content of the fuel reaching the injector: the truth the ECU has to identify."""

    initial_ethanol_percent: EthanolPercent = 0.0
    segments: tuple[FuelSegment, ...] = ()

    @model_validator(mode="after")
    def _sequential(self) -> FuelSection:
        problems = [
            f"segments[{i}].start_s = {later.start_s!r}: must be >= the end of segments[{i - 1}] "
            f"({earlier.end_s!r})"
            for i, (earlier, later) in enumerate(zip(self.segments, self.segments[1:], strict=False), 1)
            if later.start_s < earlier.end_s
        ]
        _cross_field(*problems)
        return self


class BlendStep(_Model):
    """From ``t_s`` on, the diesel in the rail has ``biodiesel_percent`` (by volume)."""

    t_s: Seconds
    biodiesel_percent: Annotated[Real, Field(ge=0, le=100)]


class DieselSection(_Model):
    """The engine is the Chapter 4 DI diesel with a knock sensor (``hil_sim.diesel``).

    The air path, exhaust, λ sensor and LNT stay those of the other sections; the cylinder burns
    the blend with the injection below and the knock sensor's window is sent as CRANK_SYNC +
    KNOCK_SAMPLES after every cycle. ``main_pulse_ms`` unset: the main pulse is INJECTOR_CMD's
    InjectorPulse (the ECU fuels the engine); set: the bench fixes it and the engine ignores the
    ECU's pulse, as in the dynamometer tests of Tables 4-2 and 4-3.
    """

    biodiesel_percent: Annotated[Real, Field(ge=0, le=100)] = 0.0
    blend_steps: tuple[BlendStep, ...] = ()
    main_timing_deg_btdc: Real = Field(default=13.0, ge=-10, le=40)
    main_pulse_ms: Annotated[Real, Field(gt=0, le=3)] | None = None
    pilot_timing_deg_btdc: Annotated[Real, Field(ge=-10, le=60)] | None = None
    pilot_pulse_ms: Annotated[Real, Field(ge=0, le=3)] = 0.0
    knock_window_start_deg: Real = Field(default=-30.0, ge=-128, le=0)
    knock_window_end_deg: Real = Field(default=90.0, gt=0, le=180)

    @model_validator(mode="after")
    def _consistent(self) -> DieselSection:
        problems = [
            f"blend_steps[{i}].t_s = {later.t_s!r}: must be > blend_steps[{i - 1}].t_s = {earlier.t_s!r}"
            for i, (earlier, later) in enumerate(zip(self.blend_steps, self.blend_steps[1:], strict=False), 1)
            if later.t_s <= earlier.t_s
        ]
        if (self.pilot_timing_deg_btdc is None) != (self.pilot_pulse_ms == 0.0):
            problems.append(
                f"pilot_pulse_ms = {self.pilot_pulse_ms!r}: a pilot needs both pilot_timing_deg_btdc and a "
                "pulse > 0, no pilot neither"
            )
        _cross_field(*problems)
        return self

    def biodiesel_percent_at(self, t_s: float) -> float:
        percent = self.biodiesel_percent
        for step in self.blend_steps:
            if t_s < step.t_s:
                break
            percent = step.biodiesel_percent
        return percent


class MatrixInjection(_Model):
    """One injection setting of a test matrix: main, and a pilot when ``pilot_pulse_ms`` > 0."""

    main_timing_deg_btdc: Real = Field(ge=-10, le=40)
    main_pulse_ms: Annotated[Real, Field(gt=0, le=3)] = 0.5
    pilot_timing_deg_btdc: Annotated[Real, Field(ge=-10, le=60)] | None = None
    pilot_pulse_ms: Annotated[Real, Field(ge=0, le=3)] = 0.0


class MatrixSection(_Model):
    """A test matrix (Tables 4-2, 4-3): every blend × speed × injection for ``cycles`` cycles,
    each test a fresh run of the ``[diesel]`` engine with the bench-set injection."""

    speeds_rpm: tuple[Annotated[Real, Field(ge=600, le=6000)], ...] = Field(min_length=1)
    biodiesel_percent: tuple[Annotated[Real, Field(ge=0, le=100)], ...] = Field(min_length=1)
    injections: tuple[MatrixInjection, ...] = Field(min_length=1)
    cycles: int = Field(default=40, ge=1, le=2000, strict=True)
    settle_cycles: int = Field(default=3, ge=0, le=100, strict=True)


class Fault(_Model):
    """A fault of one kind active over [start_s, end_s)."""

    kind: FaultKind
    start_s: Seconds
    end_s: Seconds

    @model_validator(mode="after")
    def _ordered(self) -> Fault:
        if self.end_s <= self.start_s:
            _cross_field(f"end_s = {self.end_s!r}: must be > start_s = {self.start_s!r}")
        return self


class Scenario(_Model):
    """One run of the virtual engine."""

    name: str = Field(min_length=1)
    description: str = ""
    duration_s: Positive
    seed: int = Field(default=0, ge=0, strict=True)
    profile: tuple[ProfilePoint, ...]
    engine: EngineSection = EngineSection()
    injector: InjectorSection = InjectorSection()
    combustion: CombustionSection = CombustionSection()
    exhaust: ExhaustSection = ExhaustSection()
    lambda_sensor: LambdaSensorSection = LambdaSensorSection()
    maf_sensor: MafSensorSection = MafSensorSection()
    speed_sensor: SpeedSensorSection = SpeedSensorSection()
    lnt: LntSection = LntSection()
    fuel: FuelSection = FuelSection()
    diesel: DieselSection | None = None
    matrix: MatrixSection | None = None
    faults: tuple[Fault, ...] = ()

    @model_validator(mode="after")
    def _profile_in_order(self) -> Scenario:
        if not self.profile:
            _cross_field("profile: needs at least one point")
        problems = []
        if self.profile[0].t_s != 0:
            problems.append(f"profile[0].t_s = {self.profile[0].t_s!r}: the profile must start at 0")
        problems += [
            f"profile[{i}].t_s = {later.t_s!r}: must be > profile[{i - 1}].t_s = {earlier.t_s!r}"
            for i, (earlier, later) in enumerate(zip(self.profile, self.profile[1:], strict=False), 1)
            if later.t_s <= earlier.t_s
        ]
        if self.matrix is not None and self.diesel is None:
            problems.append("matrix: needs a [diesel] section (the engine the tests run on)")
        _cross_field(*problems)
        return self


_SCENARIO_DIR = "scenarios"


def _bundled() -> dict[str, Path]:
    folder = resources.files("hil_sim") / _SCENARIO_DIR
    return {
        Path(entry.name).stem: Path(str(entry)) for entry in folder.iterdir() if entry.name.endswith(".toml")
    }


def list_scenarios() -> list[str]:
    """Names of the scenarios shipped in ``hil_sim/scenarios``."""
    return sorted(_bundled())


def load_scenario(name_or_path: str | os.PathLike[str]) -> Scenario:
    """A shipped scenario by name (``"fuel-switch-step"``) or any scenario file by path."""
    bundled = _bundled()
    key = os.fspath(name_or_path)
    if key in bundled:
        path = bundled[key]
    else:
        path = Path(key)
        if path.suffix != ".toml" and not path.exists():
            close = difflib.get_close_matches(key, bundled, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else f"; shipped: {', '.join(sorted(bundled))}"
            raise ScenarioError(f"no scenario named '{key}'{hint}")
    try:
        with open(path, "rb") as file:
            data = tomllib.load(file)
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario file: {exc.strerror or exc}", str(path)) from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"TOML syntax error: {exc}", str(path)) from None
    return parse_scenario(data, source=str(path))


def parse_scenario(data: Mapping[str, Any], source: str | None = None) -> Scenario:
    """Validate an already-parsed scenario (a TOML dict) with the same rules and messages as files."""
    try:
        return Scenario.model_validate(dict(data))
    except ValidationError as exc:
        raise ScenarioError([line for error in exc.errors() for line in _describe(error)], source) from None


def _describe(error: ErrorDetails) -> list[str]:
    """``dotted.path = value: rule`` lines for one pydantic error."""
    path = ""
    for part in error["loc"]:
        if isinstance(part, int):
            path += f"[{part}]"
        elif part not in ("step", "slow-fast-slow", "two-phase"):  # discriminator tags add no meaning
            path += f".{part}" if path else str(part)
    kind = error["type"]
    if kind == _CROSS_FIELD:
        prefix = f"{path}." if path else ""
        return [prefix + line for line in str(error["ctx"]["detail"]).splitlines()]
    if kind == "missing":
        return [f"{path}: missing required key"]
    if kind == "extra_forbidden":
        return [f"{path}: unknown key"]
    message = error["msg"]
    if kind == "value_error" and "error" in error.get("ctx", {}):
        message = str(error["ctx"]["error"])
    return [f"{path} = {error['input']!r}: {message[:1].lower() + message[1:]}"]
