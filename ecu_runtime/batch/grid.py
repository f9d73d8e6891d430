"""The grid of a batch: `--seeds 1-200,250` and repeatable `--set PATH=V1,V2,...`, every
combination of the swept values, each checked against the calibration's schema before a single
run is sent (a typo found after 200 runs on a cluster costs the whole batch)."""

from __future__ import annotations

import itertools
import json
import tomllib
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ecu_runtime.calibration import Calibration


@dataclass(frozen=True)
class Sweep:
    """One swept calibration parameter and its values, in the order given."""

    path: str
    values: tuple[Any, ...]


def parse_seeds(text: str) -> list[int]:
    """`1-200,250` → [1, ..., 200, 250]; ranges are inclusive, a seed listed twice is an error."""
    seeds: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        first, dash, last = part.partition("-")
        try:
            low, high = int(first), int(last if dash else first)
        except ValueError:
            raise ValueError(f"--seeds {text}: {part!r} is not a seed or a range FIRST-LAST") from None
        if low < 0 or high < low:
            raise ValueError(f"--seeds {text}: {part!r} is not a range of seeds >= 0, first <= last")
        seeds += range(low, high + 1)
    twice = [seed for seed, n in Counter(seeds).items() if n > 1]
    if twice:
        raise ValueError(f"--seeds {text}: seed {twice[0]} is listed twice")
    return seeds


def parse_sweep(text: str) -> Sweep:
    """`PATH=V1,V2,...`: the values as one TOML array (so `[1, 2],[3, 4]` is two lists), or else
    split at the commas, each value read as `sim --set PATH=VALUE` reads its value."""
    from ecu_runtime.calibration import parse_assignment  # noqa: PLC0415 - pydantic, when a batch runs

    path, sep, literal = text.partition("=")
    path, literal = path.strip(), literal.strip()
    try:
        values = tomllib.loads(f"v = [{literal}]")["v"] if sep and path and literal else None
    except tomllib.TOMLDecodeError:
        values = [parse_assignment(f"{path}={piece}")[1] for piece in literal.split(",")]
    if not values:
        values = [parse_assignment(text)[1]]  # no value: parse_assignment's error
    shown = [json.dumps(v) for v in values]
    twice = next((s for s in shown if shown.count(s) > 1), None)
    if twice is not None:
        raise ValueError(f"--set {text}: the value {twice} is listed twice")
    return Sweep(path, tuple(values))


def combinations(sweeps: Sequence[Sweep]) -> list[dict[str, Any]]:
    """Every combination of the swept values ({path: value}), the first sweep varying slowest."""
    paths = [sweep.path for sweep in sweeps]
    twice = next((p for p in paths if paths.count(p) > 1), None)
    if twice is not None:
        raise ValueError(f"--set {twice}: swept twice; give all its values in one --set")
    return [
        dict(zip(paths, values, strict=True)) for values in itertools.product(*(s.values for s in sweeps))
    ]


def describe(updates: dict[str, Any]) -> str:
    """`adaptation.gain_regular=0.0025 adaptation.scheme="regular"`: a combination, as keys and
    messages name it."""
    return " ".join(f"{path}={json.dumps(value)}" for path, value in updates.items()) or "(calibration as is)"


def validate(cal: Calibration, sweeps: Sequence[Sweep], source: str) -> None:
    """Each value alone, then each combination (the cross-field rules see them together):
    CalibrationError naming the first invalid one."""
    from ecu_runtime.calibration import CalibrationError, with_updates  # noqa: PLC0415

    singles = [{sweep.path: value} for sweep in sweeps for value in sweep.values]
    together = combinations(sweeps) if len(sweeps) > 1 else []
    for updates in singles + together:
        try:
            with_updates(cal, updates)
        except CalibrationError as exc:
            raise CalibrationError(exc.problems, f"{source} with --set {describe(updates)}") from None
