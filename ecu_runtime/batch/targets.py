"""The targets of docs/simulation.md as data, each with where it comes from, so that a batch
says how many of its runs met each (docs/simulation.md, Targets)."""

from __future__ import annotations

import operator
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

RELATIONS: dict[str, Callable[[float, float], bool]] = {
    "<=": operator.le,
    ">=": operator.ge,
    "==": operator.eq,
}


@dataclass(frozen=True)
class Target:
    metric: str
    relation: str
    bound: float
    source: str
    applies_if: str | None = None
    """A metric the run must report (not None) for the target to apply: no fuel switch, no
    identification time to meet."""

    def text(self) -> str:
        return f"{self.metric} {self.relation} {self.bound:g}"

    def met(self, row: Mapping[str, Any]) -> bool | None:
        """Whether a run met it; None where it does not apply. A run with an error, or without
        the value (α̂ never came within the band), did not meet it."""
        if row.get("error") is None and self.applies_if is not None and row.get(self.applies_if) is None:
            return None
        value = row.get(self.metric)
        return row.get("error") is None and value is not None and RELATIONS[self.relation](value, self.bound)


TARGETS = (
    Target(
        "alpha_reach_time_s",
        "<=",
        7.0,
        "the paper: the fuel is identified within 7 s of the switch",
        applies_if="fuel_switch_s",
    ),
    Target("deadline_misses", "==", 0, "no overrun of the 25 ms task"),
    Target("task_faults", "==", 0, "no task fault"),
    Target("sim_speed_x", ">=", 200.0, "the lockstep loop runs at least 200 times real time"),
)
