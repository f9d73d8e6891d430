"""Pydantic v2 models of an engine calibration.

Section and key names are a public contract: other tools address parameters as ``section.key``
(e.g. ``references.open_loop_lambda``). Every model is frozen and forbids unknown keys, so a typo in a
calibration file is an error rather than a silently ignored parameter, and a loaded calibration
cannot drift while the controller runs. Matrices and lists are tuples for the same reason.

Rules that involve a single field are pydantic constraints; rules that relate several fields raise
:data:`CROSS_FIELD_ERROR` with one line per problem (``field = value: rule``), which
:mod:`ecu_runtime.calibration.loading` prefixes with the section name.
"""

from __future__ import annotations

import itertools
from typing import Annotated, Any, Literal

from pydantic import Field, field_validator, model_validator

from ecu_runtime.calibration.knock_section import KnockSection
from ecu_runtime.calibration.rules import (
    CROSS_FIELD_ERROR,
    FIELD_RULE_ERROR,
    Count,
    NonNegativeReal,
    Real,
    Section,
    field_rule,
    less_than,
    raise_cross_field,
    require_less_than,
    within,
)

__all__ = [
    "CROSS_FIELD_ERROR",
    "FIELD_RULE_ERROR",
    "STATE_DIM",
    "SYMMETRY_RTOL",
    "AdaptationScheme",
    "AdaptationSection",
    "Calibration",
    "InjectorSection",
    "KnockSection",
    "LqgSection",
    "ModesSection",
    "PlantSection",
    "ReferencesSection",
]

STATE_DIM = 4
"""Order of the augmented LQ-integral state (three plant lags + tracking integrator), Table 3-2."""

SYMMETRY_RTOL = 1e-12
"""Q is symmetric if |Q - Qᵀ| <= SYMMETRY_RTOL * max(1, max|Q|) element-wise."""

MAX_SPEED_RPM = 20_000.0
"""No reciprocating engine turns faster: the bound of every engine speed of the calibration."""

MAX_WEIGHT = 1e6
"""Largest magnitude of an LQG weight: beyond it the Riccati solution loses float64 precision."""

MAX_GAIN = 10.0
"""Largest adaptation gain: a larger one moves α̂ across its whole range within one step."""

MAX_PULSE_MS = 200.0
"""A four-stroke cycle at 600 rpm lasts 200 ms: no injector pulse or delay is longer."""

MAX_TIME_S = 600.0
"""Longest timeout or time constant of mode management: ten minutes is an engine's whole warm-up."""

Weight = Annotated[Real, Field(ge=-MAX_WEIGHT, le=MAX_WEIGHT)]
Gain = Annotated[NonNegativeReal, Field(le=MAX_GAIN)]
MatrixRow = Annotated[tuple[Weight, ...], Field(min_length=STATE_DIM, max_length=STATE_DIM)]
Matrix = Annotated[tuple[MatrixRow, ...], Field(min_length=STATE_DIM, max_length=STATE_DIM)]
AdaptationScheme = Literal["regular", "semi-active", "dual-gain", "scheduled"]


class PlantSection(Section):
    """Air-fuel-ratio plant of Table 3-1 and the speed range the gains are scheduled over.

    τ1 and τ2 are given at ``reference_speed_rpm`` and scale as τ·reference_speed/N (eqs 3.60-3.61).
    """

    tau1_s: Real = Field(
        gt=0,
        le=10,
        description="Transport-delay time constant τ1 at reference_speed_rpm, s (Table 3-1: 0.08); at "
        "most 10 s, as τ2 and τ3: a longer lag is no exhaust's or sensor's.",
    )
    tau2_s: Real = Field(
        gt=0,
        le=10,
        description="Exhaust-manifold filling time constant τ2 at reference_speed_rpm, s (Table 3-1); "
        "<= 10 s.",
    )
    tau3_s: Real = Field(gt=0, le=10, description="Oxygen-sensor time constant τ3, s (Table 3-1); <= 10 s.")
    reference_speed_rpm: Real = Field(
        gt=0,
        le=MAX_SPEED_RPM,
        description="Engine speed at which tau1_s and tau2_s are given, rpm; they scale as "
        "τ·reference_speed/N (eqs 3.60-3.61). Must lie in [speed_min_rpm, speed_max_rpm]. Every speed "
        "of the calibration is at most 20000 rpm, faster than any reciprocating engine turns.",
    )
    sample_time_s: Real = Field(
        gt=0,
        le=1,
        description="Controller sample time used for discretisation, s; <= 1 s, the slowest period at "
        "which a λ loop still follows the exhaust lags.",
    )
    stoich_afr_base: Real = Field(
        gt=0,
        le=50,
        description="σ_DS: stoichiometric air-fuel ratio of the petroleum fuel (gasoline), kg/kg; <= 50, "
        "as σ_BD (hydrogen's 34.3 is the highest of any fuel).",
    )
    stoich_afr_blend: Real = Field(
        gt=0, le=50, description="σ_BD: stoichiometric air-fuel ratio of the heaviest blend (E85), kg/kg."
    )
    blend_ethanol_percent: Real = Field(
        gt=0,
        le=100,
        description="Ethanol content of the heaviest blend, % (E85: 85); anchors the ethanol-content "
        "estimate, which is linear in α between gasoline (α = 1) and this blend.",
    )
    cylinders: Count = Field(
        ge=1, le=64, description="Number of cylinders, dimensionless; <= 64, more than any engine has."
    )
    speed_min_rpm: Real = Field(
        gt=0, le=MAX_SPEED_RPM, description="Lowest engine speed of the operating range, rpm."
    )
    speed_max_rpm: Real = Field(
        gt=0,
        le=MAX_SPEED_RPM,
        description="Highest engine speed of the operating range, rpm; must be > speed_min_rpm.",
    )
    speed_table_step_rpm: Real = Field(
        gt=0,
        le=MAX_SPEED_RPM,
        description="Spacing of the gain-scheduling table over engine speed, rpm; "
        "must be <= speed_max_rpm - speed_min_rpm.",
    )

    @model_validator(mode="after")
    def _check_speed_range(self) -> PlantSection:
        """The speed range must be non-empty and contain the reference speed and one table step."""
        require_less_than(self, "speed_min_rpm", "speed_max_rpm")
        problems = [within(self, "reference_speed_rpm", "speed_min_rpm", "speed_max_rpm")]
        span = self.speed_max_rpm - self.speed_min_rpm
        if self.speed_table_step_rpm > span:
            problems.append(
                f"speed_table_step_rpm = {self.speed_table_step_rpm!r}: must be <= "
                f"speed_max_rpm - speed_min_rpm = {span!r}"
            )
        raise_cross_field([p for p in problems if p])
        return self


class LqgSection(Section):
    """LQ-integral tracker and Kalman-filter weights of Table 3-2, plus the Φ command limits."""

    Q: Matrix = Field(
        description=f"{STATE_DIM}×{STATE_DIM} state weighting matrix of the augmented LQ-integral state, "
        "dimensionless (Table 3-2). Must be symmetric; deliberately allowed to be indefinite because "
        "the paper's Q is. Entries within ±1e6, as R and W: beyond that the Riccati solution loses "
        "float64 precision."
    )
    R: Real = Field(
        gt=0, le=MAX_WEIGHT, description="Control weighting on the Φ command, dimensionless (Table 3-2)."
    )
    W: Real = Field(
        gt=0,
        le=MAX_WEIGHT,
        description="Process-noise intensity of the Kalman filter, dimensionless (Table 3-2).",
    )
    V: Real = Field(
        gt=0,
        le=1,
        description="Measurement-noise variance of the λ sensor for the Kalman filter, λ² (Table 3-2); "
        "<= 1 λ², a noise of ±1 λ, beyond which the sensor measures nothing.",
    )
    Kr: Real = Field(
        ge=-100,
        le=100,
        description="Reference feed-forward gain, dimensionless. This is the paper's printed value; it "
        "could not be reproduced from the paper's formula, so it is a calibration value, not derived. "
        "Within ±100: the tracker's other gains are of order 1.",
    )
    u_min: Real = Field(
        gt=0,
        le=5,
        description="Lower limit of the Φ (equivalence-ratio) command for saturation and anti-windup, "
        "dimensionless; must be < u_max. Both at most 5: five times the stoichiometric fuel is past any "
        "engine's rich limit.",
    )
    u_max: Real = Field(
        gt=0,
        le=5,
        description="Upper limit of the Φ (equivalence-ratio) command for saturation and anti-windup, "
        "dimensionless.",
    )

    @field_validator("Q", mode="before")
    @classmethod
    def _check_q_shape(cls, value: Any) -> Any:
        """Report the shape as a whole; pydantic's per-tuple length errors are confusing for a matrix."""
        if not isinstance(value, list | tuple):
            return value
        if len(value) != STATE_DIM:
            raise field_rule(f"must be a {STATE_DIM}×{STATE_DIM} matrix (has {len(value)} rows)")
        for index, row in enumerate(value):
            if isinstance(row, list | tuple) and len(row) != STATE_DIM:
                raise field_rule(
                    f"must be a {STATE_DIM}×{STATE_DIM} matrix (row {index} has {len(row)} entries)"
                )
        return value

    @field_validator("Q")
    @classmethod
    def _check_q_symmetric(cls, q: tuple[tuple[float, ...], ...]) -> tuple[tuple[float, ...], ...]:
        """Riccati solvers assume a symmetric Q; definiteness is not required (the paper's Q is not)."""
        tolerance = SYMMETRY_RTOL * max(1.0, *(abs(x) for row in q for x in row))
        for i in range(STATE_DIM):
            for j in range(i + 1, STATE_DIM):
                if abs(q[i][j] - q[j][i]) > tolerance:
                    raise field_rule(
                        f"must be symmetric (Q[{i}][{j}]={q[i][j]!r} but Q[{j}][{i}]={q[j][i]!r})"
                    )
        return q

    @model_validator(mode="after")
    def _check_command_limits(self) -> LqgSection:
        """Saturation needs a non-empty command interval."""
        require_less_than(self, "u_min", "u_max")
        return self


class AdaptationSection(Section):
    """Adaptive estimation of the fuel parameter α: gains of Section 3.5.3 and the schedule of Table 3-3."""

    scheme: AdaptationScheme = Field(
        description="Adaptation scheme: 'regular' (fixed gain), 'semi-active', 'dual-gain' or 'scheduled' "
        "(gain from the Table 3-3 schedule)."
    )
    gain_regular: Gain = Field(
        description="Adaptation gain Γs in regular closed-loop operation, dimensionless (Section 3.5.3). "
        "Every gain is at most 10: a larger one moves α̂ across its whole range within one step."
    )
    gain_open_loop: Gain = Field(
        description="Adaptation gain Γs during lean open-loop operation, dimensionless (Section 3.5.3)."
    )
    gain_regen: Gain = Field(
        description="Adaptation gain Γs during regeneration (stoichiometric) operation, dimensionless "
        "(Section 3.5.3)."
    )
    schedule_lambda_error: tuple[Annotated[NonNegativeReal, Field(le=3)], ...] = Field(
        min_length=1,
        description="Breakpoints of |λ error| for the scheduled gain, dimensionless, strictly increasing "
        "(Table 3-3); each <= 3, the largest λ reference, which no |λ error| of a working sensor exceeds.",
    )
    schedule_gain: tuple[Gain, ...] = Field(
        min_length=2,
        description="Scheduled adaptation gains, dimensionless (Table 3-3); one more entry than "
        "schedule_lambda_error: entry i applies between breakpoints i-1 and i (piecewise constant).",
    )
    alpha_min: Real = Field(
        gt=0, le=5, description="Lower bound of the α estimate, dimensionless; must be < alpha_max."
    )
    alpha_max: Real = Field(
        gt=0,
        le=5,
        description="Upper bound of the α estimate, dimensionless; <= 5, as every α: a fuel needing five "
        "times gasoline's fuel mass per air mass does not exist.",
    )
    alpha_initial: Real = Field(
        gt=0,
        le=5,
        description="Initial α estimate, dimensionless; 1.0 is gasoline. Must lie in [alpha_min, alpha_max].",
    )
    normalisation: NonNegativeReal = Field(
        le=100,
        description="Constant c of the adaptive-law normalisation m_s² = 1 + c·zᵀz, dimensionless (0.01); "
        "<= 100, beyond which the normalisation stops the adaptation.",
    )
    inhibit_after_transition_s: NonNegativeReal = Field(
        le=MAX_TIME_S,
        description="Time adaptation stays frozen after an operating-mode transition, s; <= 600 s.",
    )
    rate_bound: NonNegativeReal = Field(
        default=1.0,
        le=1,
        description="Rate bound b at which a calibration write must pass the robust-stability "
        "certificate (LMIs 3.55-3.56, docs/robust-stability.md), dimensionless: the largest change of "
        "the fuel-gain error δ between two samples as a fraction of its range; 1 (the default, the "
        "paper's eq 3.59 case) allows any variation, 0 proves only the frozen loops.",
    )

    @field_validator("schedule_lambda_error")
    @classmethod
    def _check_breakpoints_increasing(cls, breakpoints: tuple[float, ...]) -> tuple[float, ...]:
        """A piecewise-constant lookup is ambiguous unless breakpoints strictly increase."""
        for previous, current in itertools.pairwise(breakpoints):
            if current <= previous:
                raise field_rule(f"breakpoints must be strictly increasing ({previous!r} then {current!r})")
        return breakpoints

    @model_validator(mode="after")
    def _check_consistency(self) -> AdaptationSection:
        """Schedule lengths must match and the α interval must be non-empty and contain alpha_initial."""
        problems: list[str | None] = []
        needed = len(self.schedule_lambda_error) + 1
        if len(self.schedule_gain) != needed:
            problems.append(
                f"schedule_gain: needs {needed} entries (one more than schedule_lambda_error's "
                f"{needed - 1}), has {len(self.schedule_gain)}"
            )
        alpha_problem = less_than(self, "alpha_min", "alpha_max")
        problems.append(alpha_problem)
        if alpha_problem is None:
            problems.append(within(self, "alpha_initial", "alpha_min", "alpha_max"))
        raise_cross_field([p for p in problems if p])
        return self


class ReferencesSection(Section):
    """λ set-points of the operating modes (lean-burn open loop and stoichiometric regeneration)."""

    open_loop_lambda: Real = Field(
        gt=0.5, lt=3.0, description="λ reference during lean-burn operation, dimensionless (1.3)."
    )
    regen_lambda: Real = Field(
        gt=0.5, lt=3.0, description="λ reference during regeneration operation, dimensionless (1.0)."
    )


class InjectorSection(Section):
    """Injector characteristics (engineering values, not from the paper).

    pulse_ms = dead_time_ms + fuel_mg / static_flow_g_per_s, because mg ÷ (g/s) = ms.
    """

    static_flow_g_per_s: Real = Field(
        gt=0,
        le=1000,
        description="Static fuel flow of the fully open injector, g/s; <= 1000 g/s, beyond the largest "
        "marine diesel's.",
    )
    dead_time_ms: NonNegativeReal = Field(
        le=MAX_PULSE_MS,
        description="Opening delay added to every pulse, ms; every pulse time is at most 200 ms, the "
        "length of a four-stroke cycle at 600 rpm.",
    )
    min_pulse_ms: NonNegativeReal = Field(
        le=MAX_PULSE_MS,
        description="Shortest commanded pulse (linear-region limit), ms; must be < max_pulse_ms.",
    )
    max_pulse_ms: Real = Field(gt=0, le=MAX_PULSE_MS, description="Longest commanded pulse, ms.")

    @model_validator(mode="after")
    def _check_pulse_limits(self) -> InjectorSection:
        """Pulse clamping needs a non-empty interval."""
        require_less_than(self, "min_pulse_ms", "max_pulse_ms")
        return self


class ModesSection(Section):
    """Mode management and fallbacks of the AFR task (see ecu_runtime/runtime/modes.py)."""

    lambda_warmup_timeout_s: Real = Field(
        gt=0,
        le=MAX_TIME_S,
        description="Longest time after start the λ sensor may stay not valid (warm-up) before the "
        "task declares LIMP, s; <= 600 s, as the ratio's time constant (ten minutes is a whole warm-up).",
    )
    nominal_air_g_per_s_per_krpm: Real = Field(
        gt=0,
        le=1000,
        description="Speed-density air estimate used when MAF is invalid before any ratio was learned "
        "from valid MAF and speed, g/s per 1000 rpm; <= 1000, above any engine's breathing.",
    )
    air_ratio_time_constant_s: Real = Field(
        gt=0,
        le=MAX_TIME_S,
        description="Time constant of the learned air-per-rpm ratio (speed-density fallback), s.",
    )


class Calibration(Section):
    """A complete engine calibration: one field per TOML section; ``knock`` is optional (engines
    without a knock sensor). The loading helpers walk ``model_fields`` and unwrap ``X | None``, so
    dotted paths like ``knock.ratio`` work like the others.
    """

    plant: PlantSection = Field(description="Plant model and speed range (Table 3-1, eqs 3.60-3.61).")
    lqg: LqgSection = Field(description="LQG weights and command limits (Table 3-2).")
    adaptation: AdaptationSection = Field(
        description="Adaptive α estimation (Section 3.5.3 gains, Table 3-3 schedule)."
    )
    references: ReferencesSection = Field(description="λ references of the operating modes.")
    injector: InjectorSection = Field(description="Injector characteristics (engineering values).")
    modes: ModesSection = Field(description="Mode management and signal-failure fallbacks.")
    knock: KnockSection | None = Field(
        default=None,
        description="Knock-sensor MFB75 and blend detection (Chapter 4); absent for engines without it.",
    )
