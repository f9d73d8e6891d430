"""Bus: receive filters, non-blocking drain stamped by the caller, and failures that never raise."""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterator
from typing import Any

import can
import cantools
import pytest

from ecu_runtime.can import bus as can_bus
from ecu_runtime.can.bus import BusConfig, BusOpenError, bus_counters, drain, open_bus, send
from ecu_runtime.can.codec import TxMessage
from ecu_runtime.can.validity import RxDispatcher, RxMessageMonitor, ValidityConfig

_channels = itertools.count()
RECEIVED = ("ENGINE_SPEED", "MAF")


@pytest.fixture
def channel() -> str:
    return f"test-bus-{next(_channels)}"


@pytest.fixture
def dispatcher(db: cantools.database.Database) -> RxDispatcher:
    messages = [db.get_message_by_name(n) for n in RECEIVED]
    return RxDispatcher({m.frame_id: RxMessageMonitor(m, ValidityConfig()) for m in messages})


@pytest.fixture
def pair(channel: str) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """(ECU side asking for ENGINE_SPEED and MAF, sender side) on one virtual channel; virtual buses
    get no software filters (see open_bus), so the dispatcher is what ignores the other ids."""
    ecu = open_bus(BusConfig("virtual", channel, receive_ids=(0x0C0, 0x0C1)))
    engine = open_bus(BusConfig("virtual", channel))
    yield ecu, engine
    ecu.shutdown()
    engine.shutdown()


def foreign(arbitration_id: int) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=bytes(8), is_extended_id=False)


class FailingBus(can.BusABC):
    """An interface that went down: every send and receive raises like python-can does."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(channel="down", **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("Network is down")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        raise can.CanOperationError("Network is down")


def test_drain_delivers_every_queued_frame_in_one_call_and_ignores_foreign_ids(
    db: cantools.database.Database, pair: tuple[can.BusABC, can.BusABC], dispatcher: RxDispatcher
) -> None:
    ecu, engine = pair
    speed = TxMessage(db.get_message_by_name("ENGINE_SPEED"))
    maf = TxMessage(db.get_message_by_name("MAF"))
    for _ in range(3):
        assert send(engine, speed.frame({"EngineSpeed": 800.0}))
        assert send(engine, foreign(0x123))
        assert send(engine, foreign(0x7F0))
        assert send(engine, maf.frame({"AirMassFlow": 12.0}))
    assert drain(ecu, dispatcher, 1.5) == 12
    assert dispatcher.counters.unknown_id == 6
    for name, frame_id in zip(RECEIVED, (0x0C0, 0x0C1), strict=True):
        monitor = dispatcher.monitors[frame_id]
        assert monitor.counters.accepted == 3, name
        assert monitor.signal(monitor.message.signals[2].name).last_good_s == 1.5
    assert drain(ecu, dispatcher, 1.6) == 0


def test_without_filters_every_frame_reaches_the_dispatcher(channel: str, dispatcher: RxDispatcher) -> None:
    ecu = open_bus(BusConfig("virtual", channel))
    engine = open_bus(BusConfig("virtual", channel))
    try:
        send(engine, foreign(0x123))
        assert drain(ecu, dispatcher, 0.0) == 1
        assert dispatcher.counters.unknown_id == 1
    finally:
        ecu.shutdown()
        engine.shutdown()


def test_drain_of_an_empty_bus_does_not_block(
    pair: tuple[can.BusABC, can.BusABC], dispatcher: RxDispatcher
) -> None:
    ecu, _ = pair
    start = time.perf_counter()
    for _ in range(100):
        assert drain(ecu, dispatcher, 0.0) == 0
    assert time.perf_counter() - start < 0.05


def test_virtual_bus_preserves_sender_timestamps(pair: tuple[can.BusABC, can.BusABC]) -> None:
    ecu, engine = pair
    msg = foreign(0x0C0)
    msg.timestamp = 12.25
    send(engine, msg)
    assert ecu.recv(timeout=0).timestamp == 12.25


def test_drain_survives_a_failed_bus(dispatcher: RxDispatcher) -> None:
    bus = FailingBus()
    assert drain(bus, dispatcher, 0.0) == 0
    assert drain(bus, dispatcher, 0.0) == 0
    assert bus_counters(bus).receive_errors == 2


def test_send_on_a_failed_bus_is_false_and_counted() -> None:
    bus = FailingBus()
    assert not send(bus, foreign(0x100))
    assert bus_counters(bus).send_errors == 1


def test_drain_and_send_survive_a_shut_down_bus(
    pair: tuple[can.BusABC, can.BusABC], dispatcher: RxDispatcher
) -> None:
    ecu, engine = pair
    ecu.shutdown()
    engine.shutdown()
    assert drain(ecu, dispatcher, 0.0) == 0
    assert not send(engine, foreign(0x100))
    assert bus_counters(ecu).receive_errors == 1 and bus_counters(engine).send_errors == 1


def test_unknown_interface_is_a_bus_open_error() -> None:
    with pytest.raises(BusOpenError, match="no-such-interface"):
        open_bus(BusConfig("no-such-interface", "can0"))


def test_virtual_bus_gets_no_software_filters(monkeypatch: pytest.MonkeyPatch) -> None:
    seen: dict[str, Any] = {}
    monkeypatch.setattr(can_bus.can, "Bus", lambda **kwargs: seen.update(kwargs))
    open_bus(BusConfig("virtual", "x", receive_ids=(0x0C0,)))
    assert "can_filters" not in seen
    assert seen["preserve_timestamps"] is True


def test_open_bus_passes_filters_fd_and_bitrate(monkeypatch: pytest.MonkeyPatch) -> None:
    seen: dict[str, Any] = {}
    monkeypatch.setattr(can_bus.can, "Bus", lambda **kwargs: seen.update(kwargs))
    open_bus(BusConfig("socketcan", "can0", fd=True, bitrate=500_000, receive_ids=(0x0C0, 0x0C2)))
    assert seen == {
        "interface": "socketcan",
        "channel": "can0",
        "fd": True,
        "bitrate": 500_000,
        "can_filters": [
            {"can_id": 0x0C0, "can_mask": 0x7FF, "extended": False},
            {"can_id": 0x0C2, "can_mask": 0x7FF, "extended": False},
        ],
    }


def test_socketcan_failure_is_a_bus_open_error(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(**kwargs: Any) -> can.BusABC:
        raise OSError(19, "No such device")

    monkeypatch.setattr(can_bus.can, "Bus", refuse)
    with pytest.raises(BusOpenError, match=r"socketcan.*can9.*No such device"):
        open_bus(BusConfig("socketcan", "can9"))
