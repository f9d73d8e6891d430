"""python-can on the kernel's SocketCAN: delivery between sockets, kernel filters, CAN FD."""

from __future__ import annotations

import socket
import struct
import time

import can

from ecu_runtime.can.bus import STANDARD_ID_MASK, BusConfig, drain, open_bus
from tests.vcan.conftest import CHANNEL

CAN_EFF_FLAG = 0x80000000
SETTLE_S = 0.05
"""Long enough for vcan's loopback to deliver a few frames, even under qemu's TCG."""


class Collect:
    def __init__(self) -> None:
        self.frames: list[can.Message] = []

    def on_message(self, msg: can.Message, t_s: float) -> None:
        self.frames.append(msg)


def classic(arbitration_id: int, data: bytes = bytes(range(8))) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)


def kernel_filters(bus: can.BusABC, capacity: int = 16) -> list[tuple[int, int]]:
    """The CAN_RAW_FILTER list installed on the bus's socket, read back from the kernel."""
    raw = bus.socket.getsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, 8 * capacity)  # type: ignore[attr-defined]
    return [struct.unpack_from("=II", raw, offset) for offset in range(0, len(raw), 8)]


def test_frame_sent_on_one_socket_arrives_on_the_other(socketcan_pair: tuple[can.BusABC, can.BusABC]) -> None:
    tx, rx = socketcan_pair
    tx.send(classic(0x123, b"\x01\x02\x03\x04\x05\x06\x07\x08"))
    got = rx.recv(timeout=2.0)
    assert got is not None
    assert (got.arbitration_id, bytes(got.data), got.is_fd, got.channel) == (
        0x123,
        b"\x01\x02\x03\x04\x05\x06\x07\x08",
        False,
        CHANNEL,
    )
    assert tx.recv(timeout=SETTLE_S) is None, "the sender must not receive its own frame"


def test_open_bus_installs_receive_ids_as_kernel_filters() -> None:
    bus = open_bus(BusConfig("socketcan", CHANNEL, receive_ids=(0x0C0, 0x0C2)))
    try:
        filters = kernel_filters(bus)
    finally:
        bus.shutdown()
    assert sorted(can_id for can_id, _ in filters) == [0x0C0, 0x0C2]
    assert all(mask & STANDARD_ID_MASK == STANDARD_ID_MASK and mask & CAN_EFF_FLAG for _, mask in filters)


def test_kernel_filter_drops_ids_the_bus_did_not_ask_for() -> None:
    receiver = open_bus(BusConfig("socketcan", CHANNEL, receive_ids=(0x0C2,)))
    sender = can.Bus(interface="socketcan", channel=CHANNEL)
    try:
        for arbitration_id in (0x0C0, 0x0C1, 0x0C2, 0x0C3, 0x7F0, 0x0C2):
            sender.send(classic(arbitration_id))
        time.sleep(SETTLE_S)
        sink = Collect()
        drained = drain(receiver, sink, t_s=0.0)
    finally:
        receiver.shutdown()
        sender.shutdown()
    assert drained == 2
    assert [m.arbitration_id for m in sink.frames] == [0x0C2, 0x0C2]


def test_extended_id_with_the_same_low_bits_is_filtered_out() -> None:
    receiver = open_bus(BusConfig("socketcan", CHANNEL, receive_ids=(0x0C2,)))
    sender = can.Bus(interface="socketcan", channel=CHANNEL)
    try:
        sender.send(can.Message(arbitration_id=0x0C2, data=bytes(8), is_extended_id=True))
        sender.send(classic(0x0C2))
        time.sleep(SETTLE_S)
        sink = Collect()
        drain(receiver, sink, t_s=0.0)
    finally:
        receiver.shutdown()
        sender.shutdown()
    assert [(m.arbitration_id, m.is_extended_id) for m in sink.frames] == [(0x0C2, False)]


def test_can_fd_64_byte_frame_round_trip(socketcan_pair: tuple[can.BusABC, can.BusABC]) -> None:
    tx, rx = socketcan_pair
    payload = bytes((7 * i + 3) % 256 for i in range(64))
    tx.send(
        can.Message(arbitration_id=0x300, data=payload, is_fd=True, bitrate_switch=True, is_extended_id=False)
    )
    got = rx.recv(timeout=2.0)
    assert got is not None
    assert (got.arbitration_id, got.is_fd, got.bitrate_switch, got.dlc, bytes(got.data)) == (
        0x300,
        True,
        True,
        64,
        payload,
    )


def test_classic_socket_does_not_receive_fd_frames(socketcan_pair: tuple[can.BusABC, can.BusABC]) -> None:
    tx, _ = socketcan_pair
    classic_rx = can.Bus(interface="socketcan", channel=CHANNEL, fd=False)
    try:
        tx.send(can.Message(arbitration_id=0x301, data=bytes(64), is_fd=True, is_extended_id=False))
        tx.send(classic(0x302))
        first = classic_rx.recv(timeout=2.0)
        after = classic_rx.recv(timeout=SETTLE_S)
    finally:
        classic_rx.shutdown()
    assert first is not None and first.arbitration_id == 0x302
    assert after is None


def test_vcan0_mtu_allows_can_fd() -> None:
    with open(f"/sys/class/net/{CHANNEL}/mtu") as f:
        assert int(f.read()) == 72
