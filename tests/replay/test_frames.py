"""Frames sorted by role as the kernel filter would, and column decoding equal to cantools'."""

from __future__ import annotations

import can
import numpy as np
import pytest

from ecu_runtime.can.codec import TxMessage
from ecu_runtime.can.contract import load_contract
from ecu_runtime.can.e2e import protect
from ecu_runtime.replay.frame_table import FrameTable
from ecu_runtime.replay.frames import decode_columns, ecu_messages, sample_at, sort_frames

DB = load_contract()


def frame(name_or_id: str | int, data: bytes = bytes(8), t: float = 0.0, **flags: bool) -> can.Message:
    frame_id = DB.get_message_by_name(name_or_id).frame_id if isinstance(name_or_id, str) else name_or_id
    return can.Message(timestamp=t, arbitration_id=frame_id, data=data, is_extended_id=False, **flags)


def intact(name: str, counter: int, fill: int = 0, t: float = 0.0) -> can.Message:
    """A frame of `name` as its sender makes it: checksum over the payload and the counter."""
    message = DB.get_message_by_name(name)
    data = bytearray([fill] * message.length)
    protect(message.frame_id, data, counter)
    return frame(name, bytes(data), t)


def test_frames_go_where_a_socketcan_ecu_would_see_them():
    log = [
        frame("LAMBDA"),
        frame("ENGINE_SPEED", is_remote_frame=True),
        can.Message(arbitration_id=0xC2, data=bytes(8), is_extended_id=True),  # not our LAMBDA
        frame("HIL_TRUTH"),
        intact("INJECTOR_CMD", 3),
        intact("ECU_STATUS", 0),
        frame(0x123),
        can.Message(is_error_frame=True),
    ]
    for k, msg in enumerate(log):
        msg.timestamp = float(k)  # the frames told apart by their times
    sorted_frames = sort_frames(FrameTable.from_messages(log), DB)

    def times(table: FrameTable) -> list[float]:
        return table.timestamp.tolist()

    assert times(sorted_frames.sensor) == [0, 1, 7]
    assert times(sorted_frames.truth) == [3]
    assert times(sorted_frames.ecu["INJECTOR_CMD"]) == [4] and times(sorted_frames.ecu["ECU_STATUS"]) == [5]
    assert dict(sorted_frames.ignored_by_id) == {0xC2: 1, 0x123: 1}


def test_a_frame_on_an_ecu_id_that_fails_e2e_is_not_the_live_ecus():
    """Commands of a live ECU (counters 5, 6, 7, 9, 10: one send lost) among frames on its id
    from elsewhere: a bad checksum, a short frame, and one with a good checksum whose counter
    continues neither neighbour (a foreign node's by chance). Only the live ECU's are kept."""
    log = [
        intact("INJECTOR_CMD", 5, t=0.0),
        frame("INJECTOR_CMD", bytes(range(8)), t=0.01),  # checksum wrong
        intact("INJECTOR_CMD", 6, t=0.025),
        intact("INJECTOR_CMD", 13, fill=0x77, t=0.03),  # checksum right, counter from nowhere
        intact("INJECTOR_CMD", 7, t=0.05),
        frame("INJECTOR_CMD", bytes(3), t=0.06),  # too short
        intact("INJECTOR_CMD", 9, t=0.1),
        intact("INJECTOR_CMD", 10, t=0.125),
    ]
    sorted_frames = sort_frames(FrameTable.from_messages(log), DB)
    assert sorted_frames.ecu["INJECTOR_CMD"].timestamp.tolist() == [0.0, 0.025, 0.05, 0.1, 0.125]
    assert dict(sorted_frames.rejected_by_id) == {0x100: 3}
    assert not sorted_frames.ignored_by_id


def test_the_ecu_messages_are_those_the_contract_has_the_ecu_send():
    names = set(ecu_messages(DB).values())
    assert {"INJECTOR_CMD", "ECU_STATUS"} <= names
    assert not names & {"LAMBDA", "MAF", "ENGINE_SPEED", "LNT_REGEN_REQUEST", "HIL_TRUTH"}


def test_columns_equal_cantools_decoding():
    message = DB.get_message_by_name("ECU_STATUS")
    tx = TxMessage(message)
    rng = np.random.default_rng(1)
    values = []
    frames = []
    for k in range(50):
        v = {
            "Mode": int(rng.integers(0, 4)),
            "AlphaHat": float(rng.uniform(0.6, 1.1)),
            "Scheme": "DUAL_GAIN",
            "EthanolContent": float(rng.uniform(0, 100)),
            "LambdaEstimate": float(rng.uniform(0.8, 1.6)),
            "LambdaValid": 1,
            "MafValid": 0,
            "SpeedValid": 1,
            "AdaptationActive": k % 2,
            "DeadlineMisses": k,
        }
        values.append(v)
        frames.append(frame("ECU_STATUS", tx.encode(v), t=10.0 + 0.1 * k))
    columns = decode_columns(message, FrameTable.from_messages(frames), time_offset_s=10.0)
    np.testing.assert_allclose(columns.t, 0.1 * np.arange(50), atol=1e-12)
    for name in (
        "Mode",
        "AlphaHat",
        "EthanolContent",
        "LambdaEstimate",
        "AdaptationActive",
        "DeadlineMisses",
    ):
        expected = [float(message.decode(bytes(f.data), decode_choices=False)[name]) for f in frames]
        np.testing.assert_allclose(columns.values[name], expected, rtol=0, atol=1e-12)


def test_bad_checksum_and_length_are_dropped_and_sna_is_nan():
    message = DB.get_message_by_name("ECU_STATUS")
    tx = TxMessage(message)
    values = dict.fromkeys(("Mode", "LambdaValid", "MafValid", "SpeedValid", "AdaptationActive"), 0)
    values |= {"Scheme": "REGULAR", "EthanolContent": 0.0, "LambdaEstimate": 1.0, "DeadlineMisses": 0}
    good = frame("ECU_STATUS", tx.encode({**values, "AlphaHat": float("nan")}))
    corrupt = bytearray(tx.encode({**values, "AlphaHat": 1.0}))
    corrupt[0] ^= 0xFF
    short = frame("ECU_STATUS", bytes(corrupt[:6]))
    columns = decode_columns(
        message, FrameTable.from_messages([good, frame("ECU_STATUS", bytes(corrupt)), short])
    )
    assert columns.dropped == 2
    assert np.isnan(columns.values["AlphaHat"]).all() and len(columns.t) == 1


def test_a_multiplexed_message_is_read_one_page_at_a_time():
    message = DB.get_message_by_name("HIL_TRUTH")
    if not message.is_multiplexed():
        pytest.skip("HIL_TRUTH is not multiplexed in this contract")
    page0 = message.encode(
        {
            "Checksum": 0,
            "Counter": 0,
            "TruthPage": 0,
            "TrueAlpha": 0.9,
            "TrueLambda": 1.3,
            "TrueEthanol": 20.0,
            "TrueRegenActive": 1,
            "TrueSensorAged": 0,
        },
        strict=False,
    )
    page1 = bytearray(8)
    page1[1] = 0x10  # TruthPage 1, everything else 0
    frames = [
        frame("HIL_TRUTH", _protect(message.frame_id, page0), t=0.0),
        frame("HIL_TRUTH", _protect(message.frame_id, page1), t=0.01),
    ]
    columns = decode_columns(message, FrameTable.from_messages(frames))
    assert list(columns.t) == [0.0]
    assert columns.values["TrueAlpha"][0] == pytest.approx(0.9)
    assert "TrueMfb75" not in columns.values


def _protect(frame_id: int, data: bytes) -> bytes:
    out = bytearray(data)
    protect(frame_id, out, 0)
    return bytes(out)


def test_sample_at_holds_the_latest_value_and_is_nan_before_the_first():
    message = DB.get_message_by_name("INJECTOR_CMD")
    tx = TxMessage(message)
    frames = [
        frame(
            "INJECTOR_CMD",
            tx.encode({"Mode": mode, "InjectorPulse": 1.0, "FuelMass": 5.0, "PhiCommand": 0.8}),
            t,
        )
        for mode, t in ((1, 0.0), (2, 0.1))
    ]
    columns = decode_columns(message, FrameTable.from_messages(frames))
    held = sample_at(columns, "Mode", np.array([-0.01, 0.0, 0.05, 0.1, 0.2]))
    np.testing.assert_array_equal(held, [np.nan, 1.0, 1.0, 2.0, 2.0])
