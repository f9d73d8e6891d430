"""The limits `ecu-runtime batch replay` holds each log's row to, with their reasons (docs/batch.md).

Two kinds. Against the logged live ECU, the replay standing for the rig (the baseline's when there
is one, else the new calibration's) must reproduce it, with `ecu-runtime replay`'s own thresholds:
a replay that does not is no ground to judge a calibration on. Against the baseline, a calibration
change is expected to change the commands; the limits say how much it may, on the same inputs.
Each can be set per run (`--tolerance NAME=VALUE`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from ecu_runtime.replay.comparison import REPRODUCED_ALPHA_HAT_DIFF, REPRODUCED_COMMAND_AGREEMENT


@dataclass(frozen=True)
class Tolerance:
    name: str
    columns: tuple[str, ...]
    """The row column it judges: the first of these the row has (None in it: not judged)."""
    limit: float
    bound: Literal["min", "max"]
    """"min": the value must be at least the limit; "max": at most."""
    reason: str

    def exceeded_by(self, value: float) -> bool:
        return value < self.limit if self.bound == "min" else value > self.limit


TOLERANCES = (
    Tolerance(
        "live_commands_equal_pct",
        ("baseline_live_commands_equal_pct", "new_live_commands_equal_pct"),
        100 * REPRODUCED_COMMAND_AGREEMENT,
        "min",
        "what `ecu-runtime replay` requires to call the live ECU reproduced; in the VM suite a log"
        " of `run` on SocketCAN replays at 100 % on a quiet host, 99.9 % on a starved one",
    ),
    Tolerance(
        "live_alpha_hat_max_abs_diff",
        ("baseline_live_alpha_hat_max_abs_diff", "new_live_alpha_hat_max_abs_diff"),
        REPRODUCED_ALPHA_HAT_DIFF,
        "max",
        "ten of AlphaHat's 1e-4 steps on the bus, `replay`'s own limit; a replay taking each release's"
        " inputs as the live ECU did gives the live α̂ to the step",
    ),
    Tolerance(
        "alpha_hat_max_abs_diff",
        ("diff_alpha_hat_max_abs_diff",),
        0.02,
        "max",
        "2 % of the fuel gain: the commanded fuel moves by as much, λ by about 0.026 at the lean"
        " reference 1.3",
    ),
    Tolerance(
        "pulse_max_abs_diff_ms",
        ("diff_pulse_max_abs_diff_ms",),
        0.05,
        "max",
        "50 µs, about 5 % of the fuel at the shipped calibration's 1500 rpm part load (a 1.3 ms"
        " pulse, 0.3 ms of it dead time)",
    ),
    Tolerance(
        "limp_increase_s",
        ("diff_limp_increase_s",),
        0.0,
        "max",
        "on the same inputs a calibration that keeps the ECU in LIMP longer declared faults the"
        " baseline did not",
    ),
    Tolerance(
        "new_modes",
        ("diff_new_mode_count",),
        0,
        "max",
        "a mode the baseline never entered on this log (a regeneration, LIMP) is a change of"
        " behaviour, not of degree",
    ),
)
NAMES = tuple(t.name for t in TOLERANCES)


@dataclass(frozen=True)
class Exceedance:
    log: str
    tolerance: str
    value: Any
    """The row's value, or the row's error for a log that could not be replayed."""
    limit: float | None
    bound: Literal["min", "max"] | None = None

    def describe(self) -> str:
        if self.limit is None:
            return f"{self.log}: error: {self.value}"
        sign = ">=" if self.bound == "min" else "<="
        return f"{self.log}: {self.tolerance} = {self.value:.6g} (limit {sign} {self.limit:g})"


def with_overrides(assignments: Sequence[str]) -> tuple[Tolerance, ...]:
    """TOLERANCES with `NAME=VALUE` assignments applied; ValueError in one line for an unknown name
    or a value that is not a finite number."""
    limits: dict[str, float] = {}
    for text in assignments:
        name, sep, value = text.partition("=")
        name = name.strip()
        if not sep or name not in NAMES:
            raise ValueError(f"--tolerance {text}: expected NAME=VALUE with NAME one of {', '.join(NAMES)}")
        try:
            limits[name] = float(value)
        except ValueError:
            raise ValueError(f"--tolerance {text}: {value.strip()!r} is not a number") from None
        if not math.isfinite(limits[name]):
            raise ValueError(f"--tolerance {text}: the limit must be finite")
    return tuple(dataclasses.replace(t, limit=limits.get(t.name, t.limit)) for t in TOLERANCES)


def exceedances(row: Mapping[str, Any], tolerances: Iterable[Tolerance] = TOLERANCES) -> list[Exceedance]:
    """What a row breaks: an error row breaks the gate by itself (an unreadable log is no passed
    regression); else each tolerance whose value is beyond its limit."""
    log = str(row.get("log", row.get("key")))
    if row.get("error") is not None:
        return [Exceedance(log, "error", row["error"], None)]
    found = []
    for tolerance in tolerances:
        column = next((c for c in tolerance.columns if c in row), None)
        value = None if column is None else row[column]
        if value is not None and tolerance.exceeded_by(value):
            found.append(Exceedance(log, tolerance.name, value, tolerance.limit, tolerance.bound))
    return found
