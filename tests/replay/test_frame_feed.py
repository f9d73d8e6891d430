"""The replay's feed hands frames over the way lockstep delivers them; its bus stamps what is sent."""

from __future__ import annotations

import can
import numpy as np
import pytest

from ecu_runtime.can.validity import RxDispatcher
from ecu_runtime.replay.frame_feed import FrameFeed
from ecu_runtime.replay.frame_table import FrameTable
from ecu_runtime.replay.sent_frames import SentFrames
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


RELEASES = np.arange(3) * 0.025


def feed_of(
    frame_ids: list[int], extended: bool = False, horizons: np.ndarray = RELEASES
) -> tuple[FrameFeed, SimulatedClock]:
    table = FrameTable.from_messages(
        [
            can.Message(timestamp=t, arbitration_id=i, data=bytes(8), is_extended_id=extended)
            for t, i in zip(TIMES, frame_ids, strict=True)
        ]
    )
    plain = (~table.is_extended_id).tolist()
    ids, payloads = table.arbitration_id.tolist(), table.data.tolist()
    feed = FrameFeed(ids, payloads, plain, table.message, np.array(TIMES), 0.025, horizons)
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


def test_a_release_takes_frames_up_to_its_horizon_and_one_past_the_horizons_up_to_its_time():
    taken = Taken()
    feed, clock = feed_of([OWNED_ID] * len(TIMES), horizons=np.array([0.0, 0.010]))
    router = FrameRouter(RxDispatcher({}), [taken])
    for t_s, frames in ((0.0, [-0.01]), (0.025, [0.0, 0.010]), (0.05, [0.025, 0.0250004, 0.0251, 0.05])):
        clock.wait_until(t_s)
        taken.times.clear()
        feed.hand_over(router, t_s)
        assert taken.times == frames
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
    sent = SentFrames(clock)
    clock.wait_until(0.075)
    assert sent(0x100, bytes(range(8)), False) and sent(0x101, b"\x01\x02", True)
    table = sent.table(origin_s=100.0, channel="vcan0")
    assert table.timestamp.tolist() == [100.075, 100.075] and table.arbitration_id.tolist() == [0x100, 0x101]
    assert table.data.tolist() == [bytes(range(8)), b"\x01\x02"] and table.dlc.tolist() == [8, 2]
    assert table.is_fd.tolist() == [False, True] and not table.is_rx.any()
    assert table.channel.tolist() == ["vcan0"] * 2
    msg = table.message(0)
    assert (msg.arbitration_id, bytes(msg.data), msg.is_rx) == (0x100, bytes(range(8)), False)


def test_the_record_goes_back_to_a_checkpoint_and_stamps_with_its_clock_after():
    """A replay's checkpoint keeps how many frames were sent and the clock's time: going back
    drops the frames since, and what is sent next is stamped with the restored time."""
    clock = SimulatedClock()
    sent = SentFrames(clock)
    sent(0x100, bytes(8), False)
    saved = len(sent), clock.state()
    clock.wait_until(0.5)
    sent(0x101, b"\x01", True)
    sent.restore(saved[0])
    clock.restore(saved[1])
    clock.wait_until(0.025)
    sent(0x102, b"\x02", False)
    assert sent.times == [0.0, 0.025] and sent.ids == [0x100, 0x102] and sent.fd == [False, False]
    assert sent.data == [bytes(8), b"\x02"] and clock.now() == 0.025


def test_the_feed_goes_back_to_a_checkpoint_and_hands_over_the_same_frames_again(owned):
    feed, clock, router, taken = owned
    feed.hand_over(router, 0.0)
    saved = feed.state()
    clock.wait_until(0.025)
    assert feed.hand_over(router, 0.025) == 4
    feed.restore(saved)
    assert feed.remaining == 6 and feed.hand_over(router, 0.025) == 0, "its release goes back too"
    feed.release_until(0.025)
    assert feed.hand_over(router, 0.025) == 4
    assert taken.times == [-0.01, 0.0, 0.010, 0.025, 0.0250004, 0.0, 0.010, 0.025, 0.0250004]
