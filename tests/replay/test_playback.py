"""Real-time playback: recorded spacing kept, the ECU's own frames left out, answers captured."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Iterator

import can
import numpy as np
import pytest

from ecu_runtime.can.contract import load_contract
from ecu_runtime.replay.playback import play, playable
from ecu_runtime.service.signals import StopRequest

DB = load_contract()


def frame(frame_id: int, t: float, **flags: bool) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=frame_id, data=bytes(8), is_extended_id=False, **flags)


@pytest.fixture
def buses() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    channel = f"play-{uuid.uuid4().hex}"
    player = can.Bus(interface="virtual", channel=channel)  # stamps send time on the copies
    ecu = can.Bus(interface="virtual", channel=channel)
    yield player, ecu
    player.shutdown()
    ecu.shutdown()


def test_the_ecus_own_frames_and_error_frames_are_not_played():
    log = [
        frame(0xC2, 0.0),
        frame(0x100, 0.0),
        frame(0x200, 0.0),
        frame(0x7F0, 0.0),
        can.Message(is_error_frame=True),
    ]
    assert [m.arbitration_id for m in playable(log, DB)] == [0xC2, 0x7F0]


def test_frames_go_out_with_their_recorded_spacing(buses):
    player, ecu = buses
    log = [frame(0xC0 + i % 3, 5000.0 + 0.01 * i) for i in range(40)]
    summary = play(log, player, StopRequest())
    arrivals = []
    while (msg := ecu.recv(timeout=0.0)) is not None:
        arrivals.append(msg.timestamp)
    spacing = np.diff(arrivals)
    assert summary.frames_played == 40 and not summary.interrupted
    assert len(arrivals) == 40
    assert np.median(spacing) == pytest.approx(0.01, abs=0.001)
    assert arrivals[-1] - arrivals[0] == pytest.approx(0.39, abs=0.01)
    assert summary.played_s == pytest.approx(0.39)
    assert summary.lateness_p50_ms < 2.0


def test_answers_on_the_bus_are_captured(buses):
    player, ecu = buses
    ecu.send(frame(0x100, 0.0))
    captured: list[can.Message] = []
    summary = play([frame(0xC0, 0.0), frame(0xC0, 0.02)], player, StopRequest(), captured.append)
    assert [m.arbitration_id for m in captured] == [0x100]
    assert summary.received_by_id == {0x100: 1}


def test_a_stop_request_ends_a_long_gap_promptly(buses):
    player, _ = buses
    stop = StopRequest()
    threading.Timer(0.2, stop.request, args=("SIGINT",)).start()
    started = time.monotonic()
    summary = play([frame(0xC0, 0.0), frame(0xC0, 30.0)], player, stop)
    assert time.monotonic() - started < 1.0
    assert summary.interrupted and summary.frames_played == 1
