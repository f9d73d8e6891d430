"""The replay's feed hands frames over the way lockstep delivers them; its bus stamps what is sent."""

from __future__ import annotations

import copy

import can
import pytest

from ecu_runtime.can.validity import RxDispatcher
from ecu_runtime.replay.frame_feed import FrameFeed
from ecu_runtime.replay.frame_table import FrameTable
from ecu_runtime.replay.replay_bus import ReplayBus
from ecu_runtime.runtime.app import FrameRouter
from ecu_runtime.runtime.clock import SimulatedClock

TIMES = [-0.5, -0.01, 0.0, 0.010, 0.025, 0.0250004, 0.0251, 0.05]
OWNED_ID = 0xC0
"""The id of the frames an event task takes (as Messages); the others go in as id and payload."""


class Taken:
    """An event task that keeps the times of the frames it is given."""

    frame_ids = (OWNED_ID,)

    def __init__(self) -> None:
        self.times: list[float] = []

    def on_frame(self, msg: can.Message, now_s: float) -> None:
        self.times.append(msg.timestamp)


def feed_of(frame_ids: list[int], extended: bool = False) -> tuple[FrameFeed, SimulatedClock]:
    table = FrameTable.from_messages(
        [
            can.Message(timestamp=t, arbitration_id=i, data=bytes(8), is_extended_id=extended)
            for t, i in zip(TIMES, frame_ids, strict=True)
        ]
    )
    plain = (~table.is_extended_id).tolist()
    feed = FrameFeed(table.arbitration_id.tolist(), table.data, plain, table.message, TIMES, 0.025)
    clock = SimulatedClock(on_advance=feed.release_until)
    return feed, clock


@pytest.fixture
def owned():
    taken = Taken()
    feed, clock = feed_of([OWNED_ID] * len(TIMES))
    return feed, clock, FrameRouter(RxDispatcher({}), [taken]), taken


def test_first_release_sees_only_frames_strictly_before_it(owned):
    feed, _, router, taken = owned
    assert feed.before_start == 1  # older than one period before the start: never fed
    assert feed.hand_over(router, 0.0) == 1
    assert taken.times == [-0.01]


def test_later_releases_see_frames_up_to_and_including_them(owned):
    feed, clock, router, taken = owned
    feed.hand_over(router, 0.0)
    clock.wait_until(0.025)
    feed.hand_over(router, 0.025)
    assert taken.times[1:] == [0.0, 0.010, 0.025, 0.0250004]  # within the 1 µs log resolution
    clock.wait_until(0.05)
    feed.hand_over(router, 0.05)
    assert taken.times[5:] == [0.0251, 0.05]
    assert feed.remaining == 0


def test_standard_data_frames_reach_the_monitors_as_id_and_payload_the_rest_as_messages():
    feed, clock = feed_of([0x123] * len(TIMES))
    dispatcher = RxDispatcher({})
    clock.wait_until(0.05)
    assert feed.hand_over(FrameRouter(dispatcher), 0.05) == 7
    assert dispatcher.counters.messages == 7 and dispatcher.counters.unknown_id == 7
    feed, clock = feed_of([0x123] * len(TIMES), extended=True)
    dispatcher = RxDispatcher({})
    clock.wait_until(0.05)
    feed.hand_over(FrameRouter(dispatcher), 0.05)
    assert dispatcher.counters.extended_id == 7 and dispatcher.counters.unknown_id == 0


def test_sent_frames_are_kept_with_the_simulated_time():
    clock = SimulatedClock()
    bus = ReplayBus(clock)
    clock.wait_until(0.075)
    msg = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)
    bus.send(msg)
    assert bus.sent == [msg] and msg.timestamp == 0.075
    assert bus.recv(timeout=0.0) is None
    bus.shutdown()


def test_a_checkpoints_bus_stamps_with_the_checkpoints_clock():
    """Copied together (a replay's checkpoint), the bus follows its own clock, compiled or not."""
    clock = SimulatedClock()
    bus = ReplayBus(clock)
    clock_copy, bus_copy = copy.deepcopy((clock, bus))
    clock_copy.wait_until(0.5)
    msg = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)
    bus_copy.send(msg)
    assert msg.timestamp == 0.5 and bus.sent == [] and clock.now() == 0.0
    bus.shutdown()
    bus_copy.shutdown()
