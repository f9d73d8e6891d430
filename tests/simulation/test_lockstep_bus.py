"""The single-threaded lockstep bus: delivery, filters, echo, shutdown; same numbers as `virtual`."""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import can
import pytest

from ecu_runtime.calibration import Calibration
from ecu_runtime.simulation.lockstep import run_scenario


@pytest.fixture
def channel() -> str:
    return f"test-{uuid.uuid4().hex}"


@pytest.fixture
def pair(channel: str) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    a = can.Bus(interface="lockstep", channel=channel)
    b = can.Bus(interface="lockstep", channel=channel)
    yield a, b
    a.shutdown()
    b.shutdown()


def frame(frame_id: int, payload: bytes = b"\x01\x02") -> can.Message:
    return can.Message(arbitration_id=frame_id, data=payload, is_extended_id=False)


def test_frames_arrive_in_order_at_the_other_end_only(pair: tuple[can.BusABC, can.BusABC]) -> None:
    a, b = pair
    for i in range(5):
        a.send(frame(0x100 + i))
    assert [b.recv(0.0).arbitration_id for _ in range(5)] == [0x100 + i for i in range(5)]
    assert b.recv(0.0) is None
    assert a.recv(0.0) is None  # no echo without receive_own_messages


def test_receive_own_messages_echoes_to_the_sender(channel: str) -> None:
    bus = can.Bus(interface="lockstep", channel=channel, receive_own_messages=True)
    try:
        bus.send(frame(0x7))
        assert bus.recv(0.0).arbitration_id == 0x7
    finally:
        bus.shutdown()


def test_filters_drop_other_ids_without_ending_a_drain(channel: str) -> None:
    sender = can.Bus(interface="lockstep", channel=channel)
    receiver = can.Bus(
        interface="lockstep", channel=channel, can_filters=[{"can_id": 0xC2, "can_mask": 0x7FF}]
    )
    try:
        for frame_id in (0x7F0, 0xC2, 0x7F0, 0x7F0, 0xC2):
            sender.send(frame(frame_id))
        received = []
        while (msg := receiver.recv(0.0)) is not None:
            received.append(msg.arbitration_id)
        assert received == [0xC2, 0xC2]
    finally:
        sender.shutdown()
        receiver.shutdown()


def test_new_filters_apply_to_the_next_frames_and_ids_keep_their_kind(pair) -> None:
    sender, receiver = pair
    receiver.set_filters([{"can_id": 0xC2, "can_mask": 0x7FF, "extended": False}])
    sender.send(can.Message(arbitration_id=0xC2, data=b"\x01", is_extended_id=True))  # same number
    sender.send(frame(0xC2))
    sender.send(frame(0x7F0))
    assert [(m.arbitration_id, m.is_extended_id) for m in iter(lambda: receiver.recv(0.0), None)] == [
        (0xC2, False)
    ]
    receiver.set_filters(None)  # accept everything from now on
    sender.send(frame(0x7F0))
    assert receiver.recv(0.0).arbitration_id == 0x7F0


def test_channels_are_separate(channel: str) -> None:
    a = can.Bus(interface="lockstep", channel=channel)
    other = can.Bus(interface="lockstep", channel=channel + "-other")
    try:
        a.send(frame(0x1))
        assert other.recv(0.0) is None
    finally:
        a.shutdown()
        other.shutdown()


def test_blocking_receive_on_an_empty_bus_raises_instead_of_hanging(
    pair: tuple[can.BusABC, can.BusABC],
) -> None:
    with pytest.raises(can.CanOperationError, match="never return"):
        pair[1].recv()


def test_a_shut_down_bus_refuses_to_send(channel: str) -> None:
    bus = can.Bus(interface="lockstep", channel=channel)
    bus.shutdown()
    with pytest.raises(can.CanOperationError):
        bus.send(frame(0x1))


def test_lockstep_and_virtual_transports_give_identical_runs(calibration: Calibration) -> None:
    fast = run_scenario(calibration, "steady-gasoline", seed=5, transport="lockstep")
    reference = run_scenario(calibration, "steady-gasoline", seed=5, transport="virtual")
    assert fast.metrics.lambda_mad == reference.metrics.lambda_mad
    assert (fast.trace.alpha_hat == reference.trace.alpha_hat).all()
    assert (fast.trace.mode == reference.trace.mode).all()
    assert fast.rx_counters == reference.rx_counters


def test_unknown_transport_is_a_clear_error(calibration: Calibration) -> None:
    with pytest.raises(ValueError, match="transport 'udp' is not one of lockstep, virtual"):
        run_scenario(calibration, "steady-gasoline", transport="udp")
