"""Following the live ECU's releases through its overruns, and reading its ambiguous stalls.

Where the live ECU ran no release for a while (it overran and skipped to the next aligned one, so
no command is logged), `LiveSkips` (`live_skips`) lets simulated time pass within the replayed
step to just before its next release; the executive's own overrun rule then skips the same ones.

A latched live ECU's command is dated to the last grid point a guard or more before it. After
skipped releases a command dated k has more than one reading: they were skipped (the release
before them overran, or the ECU woke a period late) and the command is release k's; or one of
them ran, stalled past release k before it sent its command, and the rest up to k were skipped.
The log cannot tell them apart, but the command can: `follow_latched` replays each reading from
a checkpoint of the replay and keeps the first whose command equals the live one (the first
reading, if none does). A checkpoint is the state of the few objects that change as a replay runs
(`ReplayWorld.save`), not a copy of them: the replay goes back to one by restoring it, so that a
class of the per-step path need not be copyable. What was sent and recorded only grows, so going
back drops what came since; a reading that is not kept is run again from its checkpoint.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ecu_runtime.can.validity import DispatcherState
from ecu_runtime.replay.frame_feed import FrameFeed
from ecu_runtime.replay.live_skips import LiveSkips
from ecu_runtime.replay.sent_frames import SentFrames
from ecu_runtime.runtime.app import Runtime, RuntimeState
from ecu_runtime.runtime.clock import SimulatedClock
from ecu_runtime.simulation.recorder import Recorder


class WorldState(NamedTuple):
    """A replay's checkpoint: where each of its stateful objects stood."""

    clock: float
    feed: tuple[int, int]
    sent: int
    runtime: RuntimeState
    rx: DispatcherState
    recorder: int
    skips: tuple[np.ndarray, frozenset[int]] | None


@dataclass
class ReplayWorld:
    """Everything one replay changes as it runs, so that it can go back to a checkpoint."""

    clock: SimulatedClock
    feed: FrameFeed
    sent: SentFrames
    runtime: Runtime
    recorder: Recorder
    skips: LiveSkips | None
    """The live ECU's skips, when the replay follows one."""

    def save(self) -> WorldState:
        """A checkpoint to `restore`. The runtime's extra tasks (`replay_offline`'s `on_runtime`)
        keep their own state: a task with state of its own sees the releases run again."""
        skips = self.skips
        return WorldState(
            self.clock.state(),
            self.feed.state(),
            len(self.sent),
            self.runtime.state(),
            self.runtime.dispatcher.state(),
            len(self.recorder),
            None if skips is None else skips.state(),
        )

    def restore(self, state: WorldState) -> None:
        """Back to a checkpoint this world has run on from (not one of a reading it has since gone
        back from): what was sent and recorded since is dropped. One can be restored again."""
        self.clock.restore(state.clock)
        self.feed.restore(state.feed)
        self.sent.restore(state.sent)
        self.runtime.restore(state.runtime)
        self.runtime.dispatcher.restore(state.rx)
        self.recorder.restore(state.recorder)
        if self.skips is not None and state.skips is not None:
            self.skips.restore(state.skips)

    def run_before(self, release: int) -> None:
        """Run the releases before `release` (none if the executive is already there)."""
        executive = self.runtime.executive
        if executive.release_index < release:
            executive.advance(duration_s=(release - 0.5 - executive.release_index) * executive.period_s)

    def command_of(self, release: int, frame_id: int) -> bytes | None:
        """The payload of the frame `frame_id` the replay sent at `release`, if it sent one."""
        period = self.runtime.executive.period_s
        sent = self.sent
        for i in range(len(sent) - 1, -1, -1):
            k = round(sent.times[i] / period)
            if k < release:
                return None
            if k == release and sent.ids[i] == frame_id:
                return sent.data[i]
        return None


def same_command(replayed: bytes | None, live: bytes) -> bool:
    """Equal in every signal but the E2E ones (checksum byte 0, counter the low nibble of byte 1),
    which count frames, not what was commanded."""
    if replayed is None or len(replayed) != len(live) or len(live) < 2:
        return False
    return replayed[1] >> 4 == live[1] >> 4 and replayed[2:] == live[2:]


def follow_latched(
    world: ReplayWorld,
    live: dict[int, int],
    payloads: Sequence[bytes],
    frame_id: int,
) -> None:
    """Run `world` to its end, reading each ambiguous stall as its command says; `live` maps each
    release the live ECU ran to its command (`frame_id`), an index into `payloads`, and is updated
    where a command is read as an earlier release's. The world ends having run the kept readings."""
    skips = _skips(world)
    j = _next_gap(skips, 0)
    while j is not None:
        world.run_before(j)
        following = skips.next_ran(j)
        if following is None:
            break
        j = _read_gap(world, j, following, live, payloads, frame_id)
    world.run_before(len(skips.ran))


def _skips(world: ReplayWorld) -> LiveSkips:
    if world.skips is None:
        raise ValueError("following a live ECU needs its skips")
    return world.skips


def _next_gap(skips: LiveSkips, start: int) -> int | None:
    """The first release from `start` that the live ECU ran and whose next one it did not."""
    ran = skips.ran
    gaps = np.flatnonzero(ran[start:-1] & ~ran[start + 1 :])
    return int(gaps[0]) + start if len(gaps) else None


def _read_gap(
    world: ReplayWorld,
    j: int,
    m: int,
    live: dict[int, int],
    payloads: Sequence[bytes],
    frame_id: int,
) -> int | None:
    """`world` stands before release j, the last the live ECU ran before a gap; m is the next it
    ran. Leaves the world on the kept reading and returns the next gap's start: the world stands
    before it if it is the last release that world has run up to, else anywhere before it."""
    command = payloads[live[m]]
    skips = _skips(world)
    saved = world.save()
    world.run_before(j + 1)  # as logged: j's step ends past m - 1, so the executive skips to m
    gap_after_m = m + 1 < len(skips.ran) and not skips.ran[m + 1]
    before_m = world.save() if gap_after_m else None
    world.run_before(m + 1)
    if not same_command(world.command_of(m, frame_id), command):
        candidates = [r for r in range(m - 1, j, -1) if r not in skips.stalled_past]
        for stalled in candidates:
            world.restore(saved)
            skips.take_for(stalled, m)  # read as `stalled`'s, which stalled past m
            world.run_before(j + 1)
            before_stall = world.save()
            world.run_before(stalled + 1)
            if same_command(world.command_of(stalled, frame_id), command):
                world.restore(before_stall)
                live[stalled] = live.pop(m)
                return stalled
        if candidates:  # none reads alike: the first reading is kept, run again
            world.restore(saved)
            world.run_before(j + 1)
            before_m = None
            if not gap_after_m:
                world.run_before(m + 1)
    if gap_after_m:
        if before_m is not None:
            world.restore(before_m)
        return m
    return _next_gap(skips, m + 1)
