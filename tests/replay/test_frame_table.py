"""The frame table keeps what python-can's Messages carry, and selects rows as numpy does."""

from __future__ import annotations

import can
import numpy as np
import pytest

from ecu_runtime.replay.frame_table import FrameTable


def messages() -> list[can.Message]:
    return [
        can.Message(
            timestamp=1.5, arbitration_id=0xC0, data=bytes(range(8)), is_extended_id=False, channel="vcan0"
        ),
        can.Message(
            timestamp=1.6, arbitration_id=0x1ABCDEF0, data=b"\x01\x02", is_extended_id=True, is_rx=False
        ),
        can.Message(timestamp=1.7, arbitration_id=0x123, is_remote_frame=True, dlc=4, is_extended_id=False),
        can.Message(timestamp=1.8, is_error_frame=True, channel=2),
        can.Message(
            timestamp=1.9,
            arbitration_id=0xC4,
            data=bytes(64),
            is_fd=True,
            bitrate_switch=True,
            is_extended_id=False,
        ),
    ]


def same(a: can.Message, b: can.Message) -> bool:
    return a.equals(b, timestamp_delta=None) and (a.timestamp, a.channel, a.is_rx, a.dlc) == (
        b.timestamp,
        b.channel,
        b.is_rx,
        b.dlc,
    )


def test_messages_round_trip_through_the_table():
    original = messages()
    back = FrameTable.from_messages(original).messages()
    assert all(same(a, b) for a, b in zip(back, original, strict=True))


def test_rows_are_taken_by_mask_or_position_in_the_given_order():
    table = FrameTable.from_messages(messages())
    by_mask = table.take(table.is_fd | (table.arbitration_id == 0x1ABCDEF0))
    assert by_mask.timestamp.tolist() == [1.6, 1.9] and by_mask.data[1] == bytes(64)
    by_position = table.take(np.array([4, 0]))
    assert by_position.arbitration_id.tolist() == [0xC4, 0xC0]
    assert by_position.channel.tolist() == [None, "vcan0"]
    assert len(table.take(np.array([], dtype=np.int64))) == 0
    assert table.take(np.array([3])).is_error_frame.tolist() == [True]


def test_payloads_of_one_length_as_a_matrix():
    table = FrameTable.from_messages(messages())
    rows, matrix = table.payloads_of_length(8)
    assert rows.tolist() == [0] and matrix.tolist() == [list(range(8))]
    rows, matrix = table.payloads_of_length(2)
    assert rows.tolist() == [1] and matrix.tolist() == [[1, 2]]
    rows, matrix = table.payloads_of_length(64)
    assert rows.tolist() == [4] and matrix.shape == (1, 64) and not matrix.any()
    rows, matrix = table.payloads_of_length(3)
    assert rows.tolist() == [] and matrix.shape == (0, 3)


def test_each_payloads_length_and_first_bytes_are_columns_that_follow_its_row():
    long = bytes(range(1, 13))
    table = FrameTable.of_data([0x1, 0x2, 0x3], np.zeros(3), [bytes(range(10, 18)), b"\x05", long], [0, 0, 1])
    assert table.length.tolist() == [8, 1, 12]
    assert table.head.tolist() == [list(range(10, 18)), [5, 0, 0, 0, 0, 0, 0, 0], list(long[:8])]
    both = FrameTable.concatenate([table, FrameTable.from_messages(messages())])
    picked = both.take(np.array([5, 2, 3, 7]))
    assert picked.length.tolist() == [0, 12, 8, 64] and picked.dlc[0] == 4  # a remote frame's dlc
    assert picked.head[1].tolist() == list(long[:8]) and picked.head[2].tolist() == list(range(8))
    assert not picked.head[[0, 3]].any()


def test_tables_concatenate_and_data_frames_are_built_from_payloads():
    one = FrameTable.of_data(0x100, np.array([0.0, 0.025]), [b"\x00" * 8, b"\x01" * 8])
    both = FrameTable.concatenate([one, FrameTable.from_messages(messages())])
    assert len(both) == 7 and both.arbitration_id.tolist()[:3] == [0x100, 0x100, 0xC0]
    assert not both.is_extended_id[:2].any() and both.is_rx[:2].all()


@pytest.mark.parametrize("count", [0, 1])
def test_small_tables(count: int):
    table = FrameTable.from_messages(messages()[:count])
    assert len(table) == count and len(table.messages()) == count


def test_tables_are_equal_when_every_column_is():
    table = FrameTable.from_messages(messages())
    assert table == FrameTable.from_messages(messages())
    changed = messages()
    changed[4].data[63] = 1
    assert table != FrameTable.from_messages(changed)
    assert table != table.take(np.arange(4))
