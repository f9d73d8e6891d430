"""Building blocks shared by the calibration section models: strict number types, the section
base (frozen, unknown keys rejected, no NaN/inf), and the error types and helpers that let the
loader report every rule as ``field = value: rule``.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, Strict
from pydantic_core import PydanticCustomError

__all__ = [
    "CROSS_FIELD_ERROR",
    "FIELD_RULE_ERROR",
    "Count",
    "NonNegativeReal",
    "Real",
    "Section",
    "field_rule",
    "less_than",
    "raise_cross_field",
    "require_less_than",
    "within",
]

CROSS_FIELD_ERROR = "calibration_cross_field"
"""Pydantic error type of a rule relating several fields; its message lines start with a field name."""

FIELD_RULE_ERROR = "calibration_field_rule"
"""Pydantic error type of a custom single-field rule; its message is the rule alone."""

# Strict: TOML is typed, so "0.08" (a string) or true (a bool) for a number is a mistake, not a value.
Real = Annotated[float, Strict()]
NonNegativeReal = Annotated[Real, Field(ge=0)]
Count = Annotated[int, Strict()]


def field_rule(detail: str) -> PydanticCustomError:
    """Error for a single-field rule; ``detail`` is passed as context so braces in it are not a template."""
    return PydanticCustomError(FIELD_RULE_ERROR, "{detail}", {"detail": detail})


def raise_cross_field(problems: list[str]) -> None:
    """Raise all cross-field problems of one section at once (one line each), if there are any."""
    if problems:
        raise PydanticCustomError(CROSS_FIELD_ERROR, "{detail}", {"detail": "\n".join(problems)})


def less_than(model: BaseModel, low: str, high: str) -> str | None:
    """Problem line if ``model.low < model.high`` does not hold."""
    low_value, high_value = getattr(model, low), getattr(model, high)
    if low_value < high_value:
        return None
    return f"{low} = {low_value!r}, {high} = {high_value!r}: {low} must be < {high}"


def require_less_than(model: BaseModel, low: str, high: str) -> None:
    """Raise the cross-field error at once if ``model.low < model.high`` does not hold."""
    problem = less_than(model, low, high)
    if problem:
        raise_cross_field([problem])


def within(model: BaseModel, name: str, low: str, high: str) -> str | None:
    """Problem line if ``model.name`` lies outside the closed interval [model.low, model.high]."""
    value, low_value, high_value = getattr(model, name), getattr(model, low), getattr(model, high)
    if low_value <= value <= high_value:
        return None
    return f"{name} = {value!r}: must be within [{low}, {high}] = [{low_value!r}, {high_value!r}]"


class Section(BaseModel):
    """Common configuration: immutable, unknown keys rejected, NaN/inf rejected everywhere."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)
