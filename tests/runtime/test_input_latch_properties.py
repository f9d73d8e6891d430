"""The input latch for any timestamps: each frame is held or passed by its own stamp alone.

A frame stamped ahead (held for a later release), behind, far off the grid's clock or not a number
at all must neither raise nor delay another frame: dropping any frames from the input leaves the
release at which every other frame reaches the monitors unchanged. That is what makes a corrupted
frame with a future stamp harmless, and a replay by stamps give the live steps their inputs.
"""

from __future__ import annotations

import math

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from ecu_runtime.runtime.input_latch import BusClockGrid, InputLatch

PERIOD_S = 0.025
GUARD_S = 0.002
RELEASES = 12


class Sink:
    def __init__(self, release: list[int]) -> None:
        self.release = release
        self.passed: dict[int, int] = {}
        """Frame number → release index at which it was passed on."""

    def on_message(self, msg: can.Message, t_s: float) -> None:
        assert msg.arbitration_id not in self.passed, "passed on twice"
        self.passed[msg.arbitration_id] = self.release[0]


def stamps() -> st.SearchStrategy[float]:
    """Mostly near the releases (ahead, behind, in the guard), and some anything at all."""
    near = st.floats(-2 * PERIOD_S, (RELEASES + 3) * PERIOD_S)
    return st.one_of(near, near, near, st.floats(allow_nan=True, allow_infinity=True))


def run(frames: list[tuple[int, int, float]]) -> dict[int, int]:
    """Frames (number, release index it arrives in, stamp): when each reached the sink."""
    release = [0]
    sink = Sink(release)
    latch = InputLatch(sink, BusClockGrid.of_period(PERIOD_S, guard_s=GUARD_S), lambda: 0.0)
    for k in range(RELEASES):
        release[0] = k
        now = k * PERIOD_S + GUARD_S
        latch.release(now)
        for number, arrives, stamp in frames:
            if arrives == k:
                latch.on_message(can.Message(timestamp=stamp, arbitration_id=number, check=False), now)
        latch.drained()
    return sink.passed


@settings(max_examples=200, deadline=None)
@given(
    frames=st.lists(st.tuples(st.integers(0, RELEASES - 1), stamps()), max_size=30),
    keep=st.lists(st.booleans(), min_size=30, max_size=30),
)
def test_a_frame_reaches_the_monitors_at_the_same_release_whatever_other_frames_came(
    frames: list[tuple[int, float]], keep: list[bool]
) -> None:
    numbered = [(n, arrives, stamp) for n, (arrives, stamp) in enumerate(frames)]
    everything = run(numbered)
    some = run([frame for frame, kept in zip(numbered, keep, strict=False) if kept])
    assert some == {n: k for n, k in everything.items() if keep[n]}
    for n, arrives, stamp in numbered:
        due = math.isfinite(stamp) and stamp <= (RELEASES - 1) * PERIOD_S
        if due or not math.isfinite(stamp):
            assert n in everything and everything[n] >= arrives
