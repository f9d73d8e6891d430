"""Inputs latched at releases on the bus clock's grid: what a live step uses follows from the log."""

from __future__ import annotations

import time
import uuid

import can
import pytest

from ecu_runtime.calibration import Calibration
from ecu_runtime.can.codec import TxMessage
from ecu_runtime.can.contract import load_contract
from ecu_runtime.runtime.app import build_runtime
from ecu_runtime.runtime.clock import RealTimeClock, SimulatedClock
from ecu_runtime.runtime.input_latch import DEFAULT_GUARD_S, BusClockGrid, InputLatch, bus_microsecond

PERIOD_NS = 25_000_000
DB = load_contract()


class Sink:
    def __init__(self) -> None:
        self.got: list[tuple[float, float]] = []
        """(frame stamp, time passed on)"""

    def on_message(self, msg: can.Message, t_s: float) -> None:
        self.got.append((msg.timestamp, t_s))


def frame(stamp_s: float) -> can.Message:
    return can.Message(timestamp=stamp_s, arbitration_id=0x100, data=bytes(8), is_extended_id=False)


def test_the_grid_lies_on_multiples_of_the_period_of_the_bus_clock():
    grid = BusClockGrid(PERIOD_NS, offset_ns=1_700_000_000_012_345_678)
    first = grid.first_release(1234.5)
    assert first >= 1234.5 and first - 1234.5 < 0.025
    assert (round(first * 1e9) + grid.offset_ns) % PERIOD_NS == 0
    cut = grid.cut_us(first)
    assert cut == (round(first * 1e9) + grid.offset_ns) // 1000
    assert grid.cut_us(first - 1e-9) == cut, "a clock read a hair below the release still takes it"
    assert grid.cut_us(first + 0.0249) == cut
    assert grid.cut_us(first + 0.0251) == cut + 25_000


def test_with_a_guard_the_releases_come_after_their_grid_points_and_take_inputs_up_to_them():
    grid = BusClockGrid(PERIOD_NS, offset_ns=1_700_000_000_012_345_678, guard_ns=2_000_000)
    first = grid.first_release(1234.5)
    bus_ns = round(first * 1e9) + grid.offset_ns
    assert first >= 1234.5 and first - 1234.5 < 0.025
    assert bus_ns % PERIOD_NS == 2_000_000, "2 ms after a grid point"
    cut = grid.cut_us(first)
    assert cut == (bus_ns - 2_000_000) // 1000, "inputs up to the grid point"
    assert grid.cut_us(first - 1e-9) == cut
    assert grid.cut_us(first - 0.0021) == cut - 25_000
    assert grid.first_release(first - 1e-3) == first


@pytest.mark.parametrize("guard_s", [-0.001, 0.0125, 0.03])
def test_a_guard_outside_zero_to_half_a_period_is_refused(guard_s):
    with pytest.raises(ValueError, match="input guard"):
        BusClockGrid.of_period(0.025, guard_s=guard_s)


@pytest.mark.parametrize(("period_ns", "guard_ns"), [(25_000_500, 0), (25_000_000, 2_000_100), (0, 0)])
def test_a_grid_off_whole_microseconds_is_refused(period_ns, guard_ns):
    with pytest.raises(ValueError, match="whole microseconds"):
        BusClockGrid(period_ns, 0, guard_ns)


@pytest.mark.parametrize(
    ("stamp_s", "expected_us"),
    [
        (1_766_170_000.1234567, 1_766_170_000_123_456),  # an epoch float: truncated, like candump
        (1_766_170_000.9999995, 1_766_170_000_999_999),
        (0.0103, 10_300),  # simulated time: the float just below 10300 µs is that microsecond
        (0.0250009, 25_000),
        (-0.0000015, -2),
    ],
)
def test_a_stamp_is_taken_in_the_microsecond_it_lies_in(stamp_s, expected_us):
    assert bus_microsecond(stamp_s) == expected_us


def test_a_release_takes_the_frames_of_the_microseconds_up_to_its_grid_point():
    """Frames stamped in the grid point's own microsecond go to its release; from the next
    microsecond on they wait for the next release (a candump log shows which was which)."""
    sink = Sink()
    grid_s = 1_766_170_000.025  # a grid point of the wall clock
    latch = InputLatch(sink, BusClockGrid(PERIOD_NS, 0), lambda: 0.0)
    latch.release(grid_s + 1e-4)
    stamps = [grid_s + offset_us * 1e-6 for offset_us in (-0.5, 0.0, 0.4, 0.8, 1.1, 1.9)]
    for stamp in stamps:  # epoch floats: 0.24 µs apart, so these are 0.5, 0.7, 1.2 µs and so on
        latch.on_message(frame(stamp), grid_s + 1e-4)
    assert [stamp for stamp, _ in sink.got] == stamps[:4]
    assert latch.held == 2


def test_a_frame_that_comes_after_its_release_drained_is_counted_late_and_used_next():
    sink = Sink()
    now = [0.027]
    latch = InputLatch(sink, BusClockGrid(PERIOD_NS, 0, guard_ns=2_000_000), lambda: now[0])
    latch.release(0.027)  # the release of the grid point at 25 ms
    latch.on_message(frame(0.0248), 0.027)  # in time for it
    latch.drained()
    now[0] = 0.0275
    latch.on_message(frame(0.0249), 0.0275)  # stamped before 25 ms, handed over after the drain
    latch.on_message(frame(0.0251), 0.0275)  # belongs to the next release: held, not late
    assert [s for s, _ in sink.got] == [0.0248, 0.0249]
    assert latch.late_frames == 1
    assert latch.first_late_stamp_s == 0.0249
    assert latch.late_age_max_s == pytest.approx(0.0026)
    now[0] = 0.052
    latch.release(0.052)
    latch.on_message(frame(0.0247), 0.052)  # in the next drain, still late for 25 ms
    latch.on_message(frame(0.0499), 0.052)  # in time for 50 ms
    latch.drained()
    assert [s for s, _ in sink.got][2:] == [0.0251, 0.0247, 0.0499]
    assert latch.late_frames == 2
    assert latch.first_late_stamp_s == 0.0249, "the first one's"
    assert latch.late_age_max_s == pytest.approx(0.0273)


def test_the_system_grid_offset_is_wall_minus_monotonic_time():
    grid = BusClockGrid.of_system_clock(0.025)
    assert grid.period_ns == PERIOD_NS
    assert grid.offset_ns / 1e9 == pytest.approx(time.time() - time.monotonic(), abs=1e-3)


def test_frames_stamped_after_the_release_wait_for_the_next_one_in_order():
    sink = Sink()
    latch = InputLatch(sink, BusClockGrid(PERIOD_NS, 0), lambda: 0.0)
    latch.release(0.0251)  # release 1 at 25 ms, woken 0.1 ms late
    for stamp in (0.0249, 0.025, 0.0252, 0.031, 0.05):
        latch.on_message(frame(stamp), 0.0252)
    assert [s for s, _ in sink.got] == [0.0249, 0.025]
    assert latch.held == 3
    latch.release(0.0503)
    assert [s for s, _ in sink.got] == [0.0249, 0.025, 0.0252, 0.031, 0.05]
    assert sink.got[2][1] == 0.0503, "a held frame is stamped with the step that takes it"
    assert latch.held == 0


def test_a_stamp_off_the_grids_clock_is_passed_on_at_once_never_held_for_good():
    sink = Sink()
    latch = InputLatch(sink, BusClockGrid(PERIOD_NS, 0), lambda: 0.0)
    latch.release(1000.0)
    latch.on_message(frame(5.0), 1000.0)  # another clock (a sender's own): far in the past
    latch.on_message(frame(2e9), 1000.0)  # or far in the future
    assert len(sink.got) == 2 and latch.held == 0
    latch.on_message(frame(1000.01), 1000.001)  # held: it belongs to the next release
    latch.on_message(frame(3e9), 1000.002)  # passed on at once, not kept behind the held frame
    latch.release(1000.025)
    assert [s for s, _ in sink.got][2:] == [3e9, 1000.01]


def test_a_frame_arriving_after_the_release_is_used_at_the_next_step(calibration: Calibration):
    """On a bus whose stamps are the grid's clock: the monitor sees a frame stamped 1 ms after a
    release only at the next release, however soon it is drained."""
    channel = f"latch-{uuid.uuid4().hex}"
    ecu_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    tool = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    lam = TxMessage(DB.get_message_by_name("LAMBDA"))
    clock = SimulatedClock()
    try:
        runtime = build_runtime(calibration, ecu_bus, clock, DB, grid=BusClockGrid(PERIOD_NS, 0))
        monitor = runtime.monitors["LAMBDA"]
        runtime.executive.run(duration_s=0.025)  # release 0
        msg = lam.frame({"Lambda": 1.2, "SensorState": 1})
        msg.timestamp = 0.026
        tool.send(msg)
        runtime.executive.inputs.before_step(0.0265)  # a late drain of release 1 (at 25 ms)
        assert monitor.counters.frames == 0
        runtime.executive.run(duration_s=0.025)  # release 1
        runtime.executive.run(duration_s=0.025)  # release 2 takes it
        assert monitor.counters.frames == 1
    finally:
        ecu_bus.shutdown()
        tool.shutdown()


def test_in_real_time_the_releases_lie_on_the_wall_clock_grid(calibration: Calibration):
    """python-can's virtual bus stamps frames with time.time(), as SocketCAN does with the
    kernel's CLOCK_REALTIME: the executive's releases fall on that clock's 25 ms grid, plus the guard."""
    channel = f"latch-rt-{uuid.uuid4().hex}"
    ecu_bus = can.Bus(interface="virtual", channel=channel)
    try:
        grid = BusClockGrid.of_system_clock(calibration.plant.sample_time_s)
        runtime = build_runtime(calibration, ecu_bus, RealTimeClock(), DB, grid=grid)
        runtime.executive.run(duration_s=0.1)
        start_ns = round(runtime.executive.start_s * 1e9) + grid.offset_ns
        assert abs(start_ns % PERIOD_NS - grid.guard_ns) < 1_000, "the guard after a grid point"
        assert grid.guard_ns == round(DEFAULT_GUARD_S * 1e9)
        assert runtime.executive.release_index >= 3
    finally:
        ecu_bus.shutdown()
