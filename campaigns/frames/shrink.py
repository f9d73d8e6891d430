"""Shrinking a violating input: the fewest hostile frames and releases that still break the invariant.

Delta debugging (Zeller's ddmin) over the hostile frames, then over the engine's fault windows,
each candidate replayed from scratch (the run is deterministic), after cutting the run at the
release of the first violation (nothing later can have caused it). Bounded in time: a long search
stops with the smallest input found.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import TypeVar

from campaigns.frames.case import Case, replay
from campaigns.frames.checker import Violation
from campaigns.frames.hostile import HostileFrame
from campaigns.frames.rig import RunResult

T = TypeVar("T")


def ddmin(items: Sequence[T], fails: Callable[[Sequence[T]], bool], deadline_s: float) -> list[T]:
    """A 1-minimal subsequence of `items` for which `fails` holds (it holds for `items`), or the
    smallest found when `time.monotonic()` passes `deadline_s`."""
    current = list(items)
    if fails([]):
        return []
    chunks = 2
    while len(current) >= 2 and time.monotonic() < deadline_s:
        size = -(-len(current) // chunks)
        parts = [current[i : i + size] for i in range(0, len(current), size)]
        smaller = next((part for part in parts if fails(part)), None)
        if smaller is not None:
            current, chunks = smaller, 2
            continue
        if len(parts) > 2:
            rests = ([x for j, other in enumerate(parts) if j != i for x in other] for i in range(len(parts)))
            smaller = next((rest for rest in rests if fails(rest)), None)
            if smaller is not None:
                current, chunks = smaller, max(chunks - 1, 2)
                continue
        if chunks >= len(current):
            break
        chunks = min(2 * chunks, len(current))
    return current


Runner = Callable[[Case], RunResult]


def first_violation(case: Case, invariant: str, run: Runner = replay) -> Violation | None:
    """The first violation when `case` is run, if it is one of `invariant`."""
    first = run(case).violations.first
    return first if first is not None and first.invariant == invariant else None


def shrink(case: Case, budget_s: float = 120.0, run: Runner = replay) -> Case:
    """The smallest case found that still breaks the invariant `case.violation` names first, each
    candidate run by `run` (a replay against the runtime under test)."""
    assert case.violation is not None
    invariant = case.violation.invariant
    deadline = time.monotonic() + budget_s

    def first(candidate: Case) -> Violation | None:
        return first_violation(candidate, invariant, run)

    steps = case.violation.release + 1
    cut = replace(case, config=replace(case.config, steps=steps), frames=_up_to(case.frames, steps))
    if first(cut) is None:
        return case  # not reproduced when cut short: keep the whole run

    def fails(frames: Sequence[HostileFrame]) -> bool:
        return first(replace(cut, frames=tuple(frames))) is not None

    frames = ddmin(cut.frames, fails, deadline)
    smallest = replace(cut, frames=tuple(frames))

    def fails_with(faults: Sequence[tuple[str, float, float]]) -> bool:
        config = replace(smallest.config, faults=tuple(faults))
        return first(replace(smallest, config=config)) is not None

    faults = ddmin(smallest.config.faults, fails_with, deadline)
    smallest = replace(smallest, config=replace(smallest.config, faults=tuple(faults)))
    violation = first(smallest)
    assert violation is not None
    steps = violation.release + 1
    return replace(
        smallest,
        config=replace(smallest.config, steps=steps),
        frames=_up_to(smallest.frames, steps),
        violation=violation,
    )


def _up_to(frames: Sequence[HostileFrame], steps: int) -> tuple[HostileFrame, ...]:
    return tuple(frame for frame in frames if frame.step < steps)
