"""Recording a bus to python-can logs; a failing interface is counted and the recording goes on."""

from __future__ import annotations

import threading
import time
import uuid
from pathlib import Path

import can
import pytest

from ecu_runtime.replay.log_reader import read_log
from ecu_runtime.replay.recording import record
from ecu_runtime.service.signals import StopRequest
from tests.service.faulty_bus import FaultyBus


def send_later(
    channel: str, count: int, done: StopRequest, delay_s: float = 0.1, spacing_s: float = 0.005
) -> threading.Thread:
    """Send `count` frames after `delay_s`, then stop the recording."""

    def body() -> None:
        bus = can.Bus(interface="virtual", channel=channel)
        time.sleep(delay_s)
        for i in range(count):
            bus.send(
                can.Message(arbitration_id=0xC0 + i % 4, data=bytes([i % 256] * 8), is_extended_id=False)
            )
            time.sleep(spacing_s)
        bus.shutdown()
        done.request("sent")

    thread = threading.Thread(target=body, daemon=True)
    thread.start()
    return thread


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_recorded_frames_read_back(tmp_path: Path, suffix: str):
    channel = f"rec-{uuid.uuid4().hex}-bus"  # no trailing digits: .blf/.asc take them as the channel number
    bus = can.Bus(interface="virtual", channel=channel)
    done = StopRequest()
    sender = send_later(channel, 40, done)
    path = tmp_path / f"bus{suffix}"
    with can.Logger(path) as writer:
        summary = record(bus, writer, done, duration_s=30.0, stamp_arrival=True)
    sender.join()
    bus.shutdown()
    assert summary.interrupted  # stopped by the sender, not by the duration
    assert summary.frames == 40 and summary.by_id == {0xC0: 10, 0xC1: 10, 0xC2: 10, 0xC3: 10}
    frames = read_log(path).frames
    assert [bytes(m.data)[0] for m in frames] == list(range(40))
    span = frames[-1].timestamp - frames[0].timestamp
    assert span > 0.19  # arrival times: 40 frames at least 5 ms apart


def test_an_interface_outage_is_counted_and_recording_resumes(tmp_path: Path):
    channel = f"rec-{uuid.uuid4().hex}-bus"  # no trailing digits: .blf/.asc take them as the channel number
    bus = FaultyBus(can.Bus(interface="virtual", channel=channel))
    bus.down = True
    threading.Timer(0.2, lambda: setattr(bus, "down", False)).start()
    done = StopRequest()
    sender = send_later(channel, 20, done, delay_s=0.3)
    with can.Logger(tmp_path / "bus.log") as writer:
        summary = record(bus, writer, done, duration_s=30.0)
    sender.join()
    bus.shutdown()
    assert summary.receive_errors >= 2  # retried every 50 ms while down
    assert summary.frames == 20
