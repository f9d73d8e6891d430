"""Bus: receive filters, non-blocking drain stamped by the caller, failures that never raise,
error frames counted by class, and a failed open that says what to do."""

from __future__ import annotations

import errno
import itertools
import logging
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import cantools
import pytest

from ecu_runtime.can import bus as can_bus
from ecu_runtime.can.bus import (
    BusConfig,
    BusOpenError,
    bus_counters,
    drain,
    error_classes,
    open_bus,
    receive,
    send,
)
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


def test_unknown_interface_is_a_bus_open_error_naming_the_known_ones() -> None:
    with pytest.raises(BusOpenError, match=r"no-such-interface.*interfaces are .*socketcan, .*virtual"):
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


def refusing(code: int) -> Callable[..., can.BusABC]:
    """`can.Bus` failing as python-can's socketcan does: an OSError of the socket or its bind,
    after an error line of its own."""

    def refuse(**kwargs: Any) -> can.BusABC:
        logging.getLogger("can.interfaces.socketcan.socketcan").error("Could not access SocketCAN device")
        raise OSError(code, os.strerror(code))

    return refuse


@pytest.mark.parametrize(
    ("code", "config", "hint"),
    [
        (
            errno.EAFNOSUPPORT,
            BusConfig("socketcan", "vcan0"),
            "modprobe can_raw.*modprobe vcan.*tools/test-vcan.sh",
        ),
        (errno.EPROTONOSUPPORT, BusConfig("socketcan", "can0"), "modprobe can_raw"),
        (
            errno.ENODEV,
            BusConfig("socketcan", "vcan0"),
            r"`sudo ip link add dev vcan0 type vcan && sudo ip link set vcan0 up`",
        ),
        (errno.ENODEV, BusConfig("socketcan", "vcan1", fd=True), "ip link set vcan1 mtu 72 up"),
        (
            errno.ENODEV,
            BusConfig("socketcan", "can9"),
            "no network interface can9: `ip -details link show type can`",
        ),
        (errno.EACCES, BusConfig("socketcan", "can0"), "not permitted"),
    ],
)
def test_a_socketcan_open_failure_says_why_and_what_to_do(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, code: int, config: BusConfig, hint: str
) -> None:
    caplog.set_level(logging.DEBUG)
    monkeypatch.setattr(can_bus.can, "Bus", refusing(code))
    with pytest.raises(BusOpenError, match=rf"{config.channel}.*{os.strerror(code)}.*{hint}") as raised:
        open_bus(config)
    assert "\n" not in str(raised.value)
    assert caplog.records == []  # python-can's own error line: the BusOpenError says it better


class Opened(can.BusABC):
    """`can.Bus` that opens, after a warning of python-can's own."""

    def __init__(self, **kwargs: Any) -> None:
        logging.getLogger("can.interfaces.socketcan.socketcan").warning("Could not enable CAN-FD frames")
        super().__init__(channel=kwargs["channel"])
        self.closed = False

    def send(self, msg: can.Message, timeout: float | None = None) -> None: ...

    def shutdown(self) -> None:
        self.closed = True
        super().shutdown()


def test_python_can_warnings_of_a_successful_open_are_passed_on(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, tmp_path: Path
) -> None:
    caplog.set_level(logging.DEBUG)
    monkeypatch.setattr(can_bus.can, "Bus", Opened)
    monkeypatch.setattr(can_bus, "NET_DEVICES", tmp_path)
    open_bus(BusConfig("socketcan", "vcan0", fd=True)).shutdown()
    assert [r.getMessage() for r in caplog.records] == ["Could not enable CAN-FD frames"]
    assert logging.getLogger("can").propagate and not logging.getLogger("can").handlers


@pytest.mark.parametrize(("channel", "hint"), [("vcan0", "`sudo ip link set vcan0 up`"), ("can0", "bitrate")])
def test_a_socketcan_interface_that_is_down_is_refused(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, channel: str, hint: str
) -> None:
    opened: list[Opened] = []

    def open_recorded(**kwargs: Any) -> Opened:
        opened.append(Opened(**kwargs))
        return opened[-1]

    monkeypatch.setattr(can_bus.can, "Bus", open_recorded)
    monkeypatch.setattr(can_bus, "NET_DEVICES", tmp_path)
    (tmp_path / channel).mkdir()
    (tmp_path / channel / "flags").write_text("0x80\n")  # IFF_NOARP, not IFF_UP
    with pytest.raises(BusOpenError, match=f"{channel}.*is down; .*{hint}"):
        open_bus(BusConfig("socketcan", channel))
    assert opened[-1].closed
    (tmp_path / channel / "flags").write_text("0xc1\n")  # IFF_UP | IFF_RUNNING | IFF_NOARP
    bus = open_bus(BusConfig("socketcan", channel))
    assert not bus.closed
    bus.shutdown()


def error_frame(classes: int) -> can.Message:
    return can.Message(arbitration_id=classes, is_error_frame=True, data=bytes(8))


def test_error_classes_name_the_bits_of_linux_can_error_h() -> None:
    assert error_classes(error_frame(0x040 | 0x100)) == ["bus-off", "restarted"]
    assert error_classes(error_frame(0x004 | 0x400)) == ["controller", "0x400"]


def test_receive_counts_error_frames_by_class_and_returns_them(pair: tuple[can.BusABC, can.BusABC]) -> None:
    ecu, controller = pair
    controller.send(error_frame(0x020))  # no ACK
    controller.send(error_frame(0x020 | 0x004))
    controller.send(foreign(0x0C0))
    received = [receive(ecu, 0.0) for _ in range(4)]
    assert [m.is_error_frame for m in received[:3]] == [True, True, False] and received[3] is None
    counters = bus_counters(ecu)
    assert counters.error_frames == 2
    assert counters.error_classes == {"no-ack": 2, "controller": 1}


def test_receive_on_a_failed_bus_waits_out_its_timeout_and_keeps_the_error() -> None:
    bus = FailingBus()
    start = time.monotonic()
    assert receive(bus, 0.05) is None
    assert time.monotonic() - start >= 0.05  # a caller waiting for input does not spin
    assert bus_counters(bus).receive_errors == 1
    assert "Network is down" in bus_counters(bus).last_error
