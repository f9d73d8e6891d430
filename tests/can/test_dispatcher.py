"""RX dispatch by 11-bit id; foreign, extended, error and remote frames are counted, not routed."""

from __future__ import annotations

import can
import cantools
import pytest

from ecu_runtime.can.codec import TxMessage
from ecu_runtime.can.validity import RxDispatcher, RxMessageMonitor, ValidityConfig


@pytest.fixture
def dispatcher(db: cantools.database.Database) -> RxDispatcher:
    config = ValidityConfig()
    messages = [db.get_message_by_name(n) for n in ("ENGINE_SPEED", "MAF")]
    return RxDispatcher({m.frame_id: RxMessageMonitor(m, config) for m in messages})


def speed_frame(db: cantools.database.Database, **kwargs: object) -> can.Message:
    msg = TxMessage(db.get_message_by_name("ENGINE_SPEED")).frame({"EngineSpeed": 900.0})
    for key, value in kwargs.items():
        setattr(msg, key, value)
    return msg


def test_routes_by_arbitration_id(db: cantools.database.Database, dispatcher: RxDispatcher) -> None:
    dispatcher.on_message(speed_frame(db), 0.0)
    assert dispatcher.monitors[0x0C0].counters.accepted == 1
    assert dispatcher.monitors[0x0C1].counters.frames == 0


def test_unknown_id_is_counted_and_ignored(db: cantools.database.Database, dispatcher: RxDispatcher) -> None:
    dispatcher.on_message(speed_frame(db, arbitration_id=0x123), 0.0)
    assert dispatcher.counters.unknown_id == 1
    assert all(m.counters.frames == 0 for m in dispatcher.monitors.values())


@pytest.mark.parametrize(
    ("flag", "counter"),
    [
        ("is_extended_id", "extended_id"),
        ("is_error_frame", "error_frames"),
        ("is_remote_frame", "remote_frames"),
    ],
)
def test_non_data_or_extended_frames_are_counted_and_ignored(
    db: cantools.database.Database, dispatcher: RxDispatcher, flag: str, counter: str
) -> None:
    dispatcher.on_message(speed_frame(db, **{flag: True}), 0.0)
    assert getattr(dispatcher.counters, counter) == 1
    assert dispatcher.monitors[0x0C0].counters.frames == 0


def test_poll_ages_every_monitor(db: cantools.database.Database, dispatcher: RxDispatcher) -> None:
    tx = TxMessage(db.get_message_by_name("ENGINE_SPEED"))
    for _ in range(3):
        dispatcher.on_message(tx.frame({"EngineSpeed": 900.0}), 0.0)
    assert dispatcher.monitors[0x0C0].signal("EngineSpeed").valid
    dispatcher.poll(1.0)
    assert not dispatcher.monitors[0x0C0].signal("EngineSpeed").valid
    assert dispatcher.monitors[0x0C0].counters.timeouts == 1
