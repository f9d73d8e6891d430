"""The hostile node: a third endpoint on the ECU's bus that mixes bad frames into the engine's traffic.

It listens to the bus (the engine's intact frames are what it corrupts, repeats and replays) and,
at a few points between two releases, sends frames of every kind the contract must survive
(`frame_kinds`), and now and then a burst of 1 000 frames within one step; any of them may carry
a timestamp that goes backwards, lies ahead, or is not a number. Everything it sends is a
`HostileFrame`, which replays it exactly (`ScriptedNode`).
"""

from __future__ import annotations

import math
import random
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import replace

import can
import cantools

from campaigns.frames.frame_kinds import FrameKinds, HostileFrame
from campaigns.frames.judge import FrameJudge

BURST_FRAMES = 1000
BURST_PROBABILITY = 0.005
"""Per step: a burst about every 5 s of simulated time."""
QUIET_PROBABILITY = 0.25
"""Per step: no hostile frame at all, so the loop also runs its normal modes between attacks."""
MAX_POINTS = 4
MEAN_FRAMES_PER_POINT = 6.0
NON_FINITE = (math.nan, math.inf, -math.inf)

__all__ = ["BURST_FRAMES", "HostileFrame", "HostileNode", "ScriptedNode"]


class ScriptedNode:
    """Plays a recorded list of hostile frames again, at the same points (a saved case)."""

    def __init__(self, frames: Sequence[HostileFrame]) -> None:
        self._by_step: dict[int, dict[int, list[HostileFrame]]] = defaultdict(lambda: defaultdict(list))
        for frame in frames:
            self._by_step[frame.step][frame.at_ms].append(frame)

    def observe(self, msg: can.Message) -> None:
        """A scripted node needs nothing from the bus."""

    def points(self, step: int) -> list[int]:
        return sorted(self._by_step.get(step, {}))

    def frames(self, step: int, at_ms: int, now_s: float) -> list[HostileFrame]:
        return self._by_step[step][at_ms]


class HostileNode:
    """Frames drawn from a seeded generator; the same seed and engine give the same frames."""

    def __init__(
        self,
        rng: random.Random,
        db: cantools.database.Database,
        judge: FrameJudge,
        period_ms: int,
        spared_ids: Sequence[int] = (),
    ) -> None:
        """`spared_ids`: standard ids never sent (the engine's own input: a hostile command would
        steer the engine, not test the ECU)."""
        self.rng = rng
        self.period_ms = period_ms
        self.kinds = FrameKinds(rng, db, judge, spared_ids)
        self.kind_names = tuple(FrameKinds.WEIGHTS)

    def observe(self, msg: can.Message) -> None:
        self.kinds.observe(msg)

    def points(self, step: int) -> list[int]:
        """When, in ms after the previous release, frames go out before release `step`."""
        rng = self.rng
        if rng.random() < QUIET_PROBABILITY:
            return []
        return sorted({rng.randint(1, self.period_ms) for _ in range(rng.randint(1, MAX_POINTS))})

    def frames(self, step: int, at_ms: int, now_s: float) -> list[HostileFrame]:
        rng = self.rng
        self.kinds.now_s = now_s
        count = (
            BURST_FRAMES
            if rng.random() < BURST_PROBABILITY
            else 1 + int(rng.expovariate(1.0 / MEAN_FRAMES_PER_POINT))
        )
        out = []
        for _ in range(count):
            kind, frame = self.kinds.draw()
            timing, stamp = (frame.timing, frame.stamp_s) if frame.timing else self._timing(now_s)
            out.append(replace(frame, step=step, at_ms=at_ms, kind=kind, timing=timing, stamp_s=stamp))
        return out

    def _timing(self, now_s: float) -> tuple[str, float]:
        """Mostly the send time; else backwards, ahead (within the latch's hold span or far beyond),
        or not a number at all."""
        rng = self.rng
        roll = rng.random()
        period = self.period_ms / 1000.0
        if roll < 0.80:
            return "on_time", now_s
        if roll < 0.90:
            return "backwards", rng.choice((0.0, -rng.uniform(0.0, 1e3), now_s - rng.uniform(0.0, 1.0)))
        if roll < 0.96:
            return "ahead", now_s + rng.uniform(0.0, 3 * period)
        if roll < 0.98:
            return "far_ahead", now_s + rng.uniform(1.0, 1e6)
        return "non_finite", rng.choice(NON_FINITE)
