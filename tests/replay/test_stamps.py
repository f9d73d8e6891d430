"""A recording tells the replay which release the live latch gave each frame, down to the
microsecond around the grid points, in the formats that keep the bus clock's time (.log, .blf;
python-can's .asc keeps times relative to the first frame, so no grid can be placed on it)."""

from __future__ import annotations

import uuid
from pathlib import Path

import can
import pytest

from ecu_runtime.can.contract import load_contract
from ecu_runtime.can.e2e import protect
from ecu_runtime.can.validity import RxDispatcher
from ecu_runtime.replay.frame_feed import FrameFeed
from ecu_runtime.replay.frames import sort_frames
from ecu_runtime.replay.log_reader import read_log
from ecu_runtime.replay.log_writer import write_log
from ecu_runtime.replay.offline import LiveInputs, release_schedule
from ecu_runtime.replay.recording import open_recording_writer, record
from ecu_runtime.replay.stamps import logged_microseconds
from ecu_runtime.runtime.app import FrameRouter
from ecu_runtime.runtime.input_latch import DEFAULT_GUARD_S, BusClockGrid, InputLatch, bus_microsecond
from ecu_runtime.runtime.sensor_inputs import CONSUMED

DB = load_contract()
PERIOD_S = 0.025
GRID_US = 1_766_170_000_025_000
"""A grid point of the wall clock (a multiple of 25 ms)."""
OFFSETS_US = (-1.3, -0.6, 0.0, 0.3, 0.55, 0.7, 1.0, 1.2, 1.6, 2.5)
"""Sensor frames around it (epoch floats lie 0.24 µs apart: 0.7 is 0.81, 1.0 is 1.05): the ones
in its own microsecond belong to its release."""


def message(name: str, stamp_s: float, tag: int = 0) -> can.Message:
    frame_id = DB.get_message_by_name(name).frame_id
    return can.Message(
        timestamp=stamp_s, arbitration_id=frame_id, data=bytes([0, tag] + [0] * 6), is_extended_id=False
    )


def bus_traffic() -> tuple[list[can.Message], list[can.Message]]:
    """Sensor frames around the grid point, and the live ECU's commands of it and the one before."""
    grid_s = GRID_US / 1e6
    sensors = [message("LAMBDA", grid_s + offset * 1e-6, tag) for tag, offset in enumerate(OFFSETS_US)]
    commands = [message("INJECTOR_CMD", grid_s + k * PERIOD_S + DEFAULT_GUARD_S + 3e-4) for k in (-1, 0)]
    for counter, command in enumerate(commands):  # the live ECU's: E2E-protected
        data = bytearray(command.data)
        protect(command.arbitration_id, data, counter)
        command.data = data
    return sensors, commands


class Taken:
    def __init__(self) -> None:
        self.tags: list[int] = []

    def on_message(self, msg: can.Message, t_s: float) -> None:
        self.tags.append(msg.data[1])


class TakenTask(Taken):
    """`Taken` as an event task of every sensor frame."""

    frame_ids = tuple(DB.get_message_by_name(name).frame_id for name in CONSUMED)

    def on_frame(self, msg: can.Message, now_s: float) -> None:
        self.on_message(msg, now_s)


def live_taken(sensors: list[can.Message]) -> list[int]:
    """What the latched live ECU's release of the grid point takes (the grid on the wall clock)."""
    sink = Taken()
    latch = InputLatch(sink, BusClockGrid.of_period(PERIOD_S, guard_s=DEFAULT_GUARD_S), lambda: 0.0)
    latch.release(GRID_US / 1e6 + DEFAULT_GUARD_S)
    for msg in sensors:
        latch.on_message(msg, 0.0)
    return sink.tags


def replay_taken(path: Path) -> list[int]:
    """What the replay of the log at `path` gives the release of the grid point (its second one)."""
    log = read_log(path)
    frames = sort_frames(log.table, DB)
    schedule = release_schedule(frames, float(log.table.timestamp[-1]), PERIOD_S, LiveInputs.LATCHED)
    sensor = frames.sensor
    feed = FrameFeed(
        sensor.arbitration_id.tolist(),
        sensor.data.tolist(),
        [False] * len(sensor),  # every frame as a Message, to the event task that keeps its tag
        sensor.message,
        schedule.times_s,
        PERIOD_S,
        schedule.horizons_s,
    )
    taken = TakenTask()
    router = FrameRouter(RxDispatcher({}), [taken])
    for t_s in (0.0, PERIOD_S):
        feed.release_until(t_s)
        feed.hand_over(router, t_s)
    return taken.tags


def recorded(frames: list[can.Message], path: Path) -> Path:
    """`ecu-runtime record` of a bus that carries `frames` with their stamps (as the kernel's)."""
    channel = f"stamps-{uuid.uuid4().hex}-bus"
    bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    sender = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    for msg in frames:
        sender.send(msg)
    writer = open_recording_writer(path)
    try:
        summary = record(bus, writer, lambda: False, duration_s=0.2)
    finally:
        writer.stop()
        bus.shutdown()
        sender.shutdown()
    assert summary.frames == len(frames)
    return path


@pytest.mark.parametrize("suffix", [".log", ".blf", ".mf4"])
def test_the_replay_of_a_recording_gives_a_release_the_frames_the_live_latch_gave_it(
    tmp_path: Path, suffix: str
):
    sensors, commands = bus_traffic()
    live = live_taken(sensors)
    assert live == [0, 1, 2, 3, 4, 5], "up to 0.81 µs after the grid point: its own microsecond"
    path = recorded(sorted(sensors + commands, key=lambda m: m.timestamp), tmp_path / f"bus{suffix}")
    assert replay_taken(path) == live


def test_a_log_of_rounded_stamps_would_not_tell_them_apart(tmp_path: Path):
    """python-can's text writer rounds to the nearest microsecond: 0.57 and 0.81 µs after the grid
    point land on the next one, which is why `record` truncates (as candump does)."""
    sensors, commands = bus_traffic()
    path = tmp_path / "rounded.log"
    write_log(path, sorted(sensors + commands, key=lambda m: m.timestamp))
    assert replay_taken(path) != live_taken(sensors)


def test_stamps_of_finer_resolution_are_truncated_like_the_latch_truncates():
    stamps = [GRID_US / 1e6 + offset * 1e-6 for offset in OFFSETS_US]
    assert logged_microseconds(stamps).tolist() == [bus_microsecond(s) for s in stamps]


def test_stamps_written_in_microseconds_are_read_back_on_them():
    written_us = [GRID_US + d for d in (-1, 0, 1, 2, 7, 999_999)]
    assert logged_microseconds([float(f"{u / 1e6:.6f}") for u in written_us]).tolist() == written_us
