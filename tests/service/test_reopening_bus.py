"""ReopeningBus: a deleted interface is noticed, opened again with the same configuration, and
everything that holds the bus keeps it."""

from __future__ import annotations

import uuid
from pathlib import Path
from typing import Any

import can
import pytest

from ecu_runtime.can import bus as can_bus
from ecu_runtime.can.bus import BusConfig, bus_counters, drain, send
from ecu_runtime.service.reopening_bus import ReopeningBus
from tests.service.faulty_bus import FaultyInterface

FRAME = can.Message(arbitration_id=0x0C0, data=bytes(8), is_extended_id=False)


class Collect:
    def __init__(self) -> None:
        self.frames: list[can.Message] = []

    def on_message(self, msg: can.Message, t_s: float) -> None:
        self.frames.append(msg)


@pytest.fixture
def channel() -> str:
    return f"reopen-{uuid.uuid4().hex}"


@pytest.fixture
def peer(channel: str):
    bus = can.Bus(interface="virtual", channel=channel)
    yield bus
    bus.shutdown()


def test_a_deleted_interface_is_lost_until_reopened_and_then_carries_frames_both_ways(channel, peer) -> None:
    interface = FaultyInterface()
    config = BusConfig("virtual", channel, fd=True, receive_ids=(0x0C0,))
    bus = ReopeningBus(config, opener=interface.open)
    try:
        interface.delete()
        assert not send(bus, FRAME)  # ENXIO
        assert bus.lost
        assert not bus.reopen()  # not there yet
        assert bus.lost and bus.reopens == 0
        interface.create()
        assert bus.reopen()
        assert not bus.lost and bus.reopens == 1
        assert [c for c, _ in interface.opened] == [config, config]  # same filters, same FD
        assert interface.opened[0][1].closed  # the stale socket
        assert send(bus, FRAME)
        assert peer.recv(timeout=1.0) is not None
        peer.send(FRAME)
        sink = Collect()
        assert drain(bus, sink, 0.0) == 1
        assert bus_counters(bus).send_errors == 1  # counted on the holder, across the reopen
    finally:
        bus.shutdown()


@pytest.fixture
def reopening(channel):
    interface = FaultyInterface()
    bus = ReopeningBus(BusConfig("virtual", channel), opener=interface.open)
    yield interface, bus
    bus.shutdown()


def test_the_single_enodev_of_recv_marks_the_bus_lost(reopening) -> None:
    interface, bus = reopening
    interface.delete()
    assert drain(bus, Collect(), 0.0) == 0
    assert bus.lost
    assert bus_counters(bus).receive_errors == 1
    assert "No such device" in bus_counters(bus).last_error


def test_an_interface_that_is_only_down_is_not_lost(reopening) -> None:
    interface, bus = reopening
    interface.bus.down = True
    assert not send(bus, FRAME)
    assert drain(bus, Collect(), 0.0) == 0
    assert not bus.lost  # the same socket works again once the interface is up


def test_by_default_it_opens_with_open_bus_and_reopens_an_existing_interface_with_the_same_arguments(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    calls: list[dict[str, Any]] = []

    class Recorded(can.BusABC):
        def __init__(self, **kwargs: Any) -> None:
            calls.append(kwargs)
            super().__init__(channel=kwargs["channel"])

        def send(self, msg: can.Message, timeout: float | None = None) -> None: ...

    monkeypatch.setattr(can_bus.can, "Bus", Recorded)
    monkeypatch.setattr(can_bus, "NET_DEVICES", tmp_path)
    vcan0 = tmp_path / "vcan0"
    vcan0.mkdir()  # there, and without flags not known to be down
    bus = ReopeningBus(BusConfig("socketcan", "vcan0", fd=True, receive_ids=(0x0C0, 0x7E0)))
    vcan0.rmdir()
    assert not bus.reopen() and len(calls) == 1  # no such interface: no socket tried
    vcan0.mkdir()
    assert bus.reopen()
    bus.shutdown()
    assert len(calls) == 2 and calls[0] == calls[1]
    assert calls[0]["fd"] is True
    assert [f["can_id"] for f in calls[0]["can_filters"]] == [0x0C0, 0x7E0]
