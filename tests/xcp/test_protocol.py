"""The protocol engine byte by byte (no master library): packets as ASAM XCP 1.x lays them out."""

from __future__ import annotations

import struct
import zlib

import pytest

from ecu_runtime.xcp.constants import PID_ERR, PID_RES, Cmd, Err, Resource
from ecu_runtime.xcp.protocol import EVENT_KNOCK, EVENT_STEP, MAX_REFUSAL_BYTES, USER_CMD, USER_LAST_REFUSAL

from .helpers import Stack, afr_status, key_for, make_stack


def u32(value: int) -> bytes:
    return value.to_bytes(4, "little")


def err(code: Err, *extra: int) -> list[bytes]:
    return [bytes((PID_ERR, code, *extra))]


OK = [bytes((PID_RES,))]


def connect(stack: Stack) -> bytes:
    (answer,) = stack.slave.handle(bytes((Cmd.CONNECT, 0)))
    return answer


def unlock(stack: Stack, resource: Resource) -> bytes:
    first = stack.slave.handle(bytes((Cmd.GET_SEED, 0, resource)))[0]
    rest = stack.slave.handle(bytes((Cmd.GET_SEED, 1, 0)))[0]
    assert first[:2] == bytes((PID_RES, 8)) and len(first) == 8
    assert rest[:2] == bytes((PID_RES, 2)) and len(rest) == 4
    key = key_for(first[2:] + rest[2:])
    partial = stack.slave.handle(bytes((Cmd.UNLOCK, 8, *key[:6])))[0]
    assert partial[0] == PID_RES and partial[1] & resource  # still locked after the first part
    return stack.slave.handle(bytes((Cmd.UNLOCK, 2, *key[6:])))[0]


def set_mta(stack: Stack, address: int) -> None:
    assert stack.slave.handle(bytes((Cmd.SET_MTA, 0, 0, 0)) + u32(address)) == OK


def download(stack: Stack, address: int, data: bytes) -> list[bytes]:
    """DOWNLOAD in master block mode (6 bytes per frame), as one block."""
    set_mta(stack, address)
    answers = stack.slave.handle(bytes((Cmd.DOWNLOAD, len(data))) + data[:6])
    remaining = len(data) - 6
    offset = 6
    while remaining > 0 and not answers:
        answers = stack.slave.handle(bytes((Cmd.DOWNLOAD_NEXT, remaining)) + data[offset : offset + 6])
        offset += 6
        remaining -= 6
    return answers


def upload(stack: Stack, address: int, count: int) -> bytes:
    set_mta(stack, address)
    frames = stack.slave.handle(bytes((Cmd.UPLOAD, count)))
    assert all(frame[0] == PID_RES for frame in frames)
    return b"".join(frame[1:] for frame in frames)


@pytest.fixture
def unlocked(stack: Stack) -> Stack:
    connect(stack)
    assert unlock(stack, Resource.CAL_PAG) == bytes((PID_RES, Resource.DAQ))
    assert unlock(stack, Resource.DAQ) == bytes((PID_RES, 0))
    return stack


def address(stack: Stack, path: str) -> int:
    return stack.layout.by_path[path].address


# -- session ------------------------------------------------------------------------------------


def test_connect_answers_resources_comm_mode_and_sizes(stack):
    # CAL/PAG + DAQ; optional + slave block mode, Intel, bytes; MAX_CTO 8, MAX_DTO 8; versions 1, 1.
    assert connect(stack) == bytes((0xFF, 0x05, 0xC0, 8, 8, 0, 1, 1))


def test_a_disconnected_slave_answers_connect_only(stack):
    assert stack.slave.handle(bytes((Cmd.GET_STATUS,))) == []
    connect(stack)
    assert stack.slave.handle(bytes((Cmd.DISCONNECT,))) == OK
    assert stack.slave.handle(bytes((Cmd.GET_STATUS,))) == []


def test_status_reports_both_resources_locked_after_connect(stack):
    connect(stack)
    assert stack.slave.handle(bytes((Cmd.GET_STATUS,))) == [bytes((0xFF, 0x00, 0x05, 0, 0, 0))]


def test_synch_answers_err_cmd_synch(stack):
    connect(stack)
    assert stack.slave.handle(bytes((Cmd.SYNCH,))) == err(Err.CMD_SYNCH)


def test_comm_mode_info_advertises_master_block_mode(stack):
    connect(stack)
    assert stack.slave.handle(bytes((Cmd.GET_COMM_MODE_INFO,))) == [bytes((0xFF, 0, 0x01, 0, 43, 0, 0, 0x10))]


def test_frames_longer_than_max_cto_are_rejected(stack):
    connect(stack)
    assert stack.slave.handle(bytes((Cmd.GET_STATUS,)) + bytes(8)) == err(Err.CMD_SYNTAX)
    assert stack.slave.oversize_frames == 1


def test_unknown_command_is_err_cmd_unknown(stack):
    connect(stack)
    assert stack.slave.handle(bytes((0xC9,))) == err(Err.CMD_UNKNOWN)


def test_truncated_command_is_err_cmd_syntax(stack):
    connect(stack)
    assert stack.slave.handle(bytes((Cmd.SET_MTA, 0, 0))) == err(Err.CMD_SYNTAX)


def test_get_id_1_points_the_mta_at_the_mc2_name(stack):
    connect(stack)
    (answer,) = stack.slave.handle(bytes((Cmd.GET_ID, 1)))
    length = int.from_bytes(answer[4:8], "little")
    assert answer[:4] == bytes((0xFF, 0, 0, 0))
    frames = stack.slave.handle(bytes((Cmd.UPLOAD, length)))
    assert b"".join(f[1:] for f in frames).decode() == stack.slave.identity.mc2_name
    assert stack.slave.identity.mc2_name.startswith("ecu_runtime_")


def test_unavailable_identification_has_length_zero(stack):
    connect(stack)
    assert stack.slave.handle(bytes((Cmd.GET_ID, 3))) == [bytes((0xFF, 0, 0, 0, 0, 0, 0, 0))]


# -- security -----------------------------------------------------------------------------------


def test_calibration_and_daq_commands_are_locked_after_connect(stack):
    connect(stack)
    assert stack.slave.handle(bytes((Cmd.DOWNLOAD, 1, 0))) == err(Err.ACCESS_LOCKED)
    assert stack.slave.handle(bytes((Cmd.GET_CAL_PAGE, 1, 0))) == err(Err.ACCESS_LOCKED)
    assert stack.slave.handle(bytes((Cmd.FREE_DAQ,))) == err(Err.ACCESS_LOCKED)


def test_unlock_with_the_right_key_opens_one_resource(stack):
    connect(stack)
    assert unlock(stack, Resource.CAL_PAG) == bytes((PID_RES, Resource.DAQ))
    assert stack.slave.handle(bytes((Cmd.GET_CAL_PAGE, 1, 0))) == [bytes((0xFF, 0, 0, 0))]
    assert stack.slave.handle(bytes((Cmd.FREE_DAQ,))) == err(Err.ACCESS_LOCKED)


def test_seed_of_an_unlocked_resource_is_empty(unlocked):
    assert unlocked.slave.handle(bytes((Cmd.GET_SEED, 0, Resource.CAL_PAG))) == [bytes((0xFF, 0))]


def test_seed_for_several_resources_at_once_is_out_of_range(stack):
    connect(stack)
    assert stack.slave.handle(bytes((Cmd.GET_SEED, 0, 0x05))) == err(Err.OUT_OF_RANGE)


def test_unlock_without_seed_is_a_sequence_error(stack):
    connect(stack)
    assert stack.slave.handle(bytes((Cmd.UNLOCK, 8, 1, 2, 3, 4, 5, 6))) == err(Err.SEQUENCE)


def test_wrong_key_answers_access_locked_and_disconnects(stack):
    connect(stack)
    stack.slave.handle(bytes((Cmd.GET_SEED, 0, Resource.CAL_PAG)))
    stack.slave.handle(bytes((Cmd.GET_SEED, 1, 0)))
    stack.slave.handle(bytes((Cmd.UNLOCK, 8, 0, 0, 0, 0, 0, 0)))
    assert stack.slave.handle(bytes((Cmd.UNLOCK, 2, 0, 0))) == err(Err.ACCESS_LOCKED)
    assert not stack.slave.connected
    assert stack.slave.handle(bytes((Cmd.GET_STATUS,))) == []


def test_after_a_wrong_key_seeds_are_refused_for_a_while(stack):
    connect(stack)
    stack.slave.handle(bytes((Cmd.GET_SEED, 0, Resource.CAL_PAG)))
    stack.slave.handle(bytes((Cmd.GET_SEED, 1, 0)))
    stack.slave.handle(bytes((Cmd.UNLOCK, 8, *bytes(6))))
    stack.slave.handle(bytes((Cmd.UNLOCK, 2, 0, 0)))
    connect(stack)
    answer = stack.slave.handle(bytes((Cmd.GET_SEED, 0, Resource.CAL_PAG)))
    assert answer == err(Err.RESOURCE_TEMPORARY_NOT_ACCESSIBLE)


def test_without_a_key_file_seeds_are_denied(calibration, tmp_path):
    stack = make_stack(calibration, tmp_path, secret=None)
    try:
        connect(stack)
        assert stack.slave.handle(bytes((Cmd.GET_SEED, 0, Resource.CAL_PAG))) == err(Err.ACCESS_DENIED)
    finally:
        stack.service.close()


def test_reconnecting_locks_again(unlocked):
    connect(unlocked)
    assert unlocked.slave.handle(bytes((Cmd.GET_STATUS,)))[0][2] == 0x05


# -- reading ------------------------------------------------------------------------------------


def test_upload_in_slave_block_mode_sends_7_bytes_per_frame(stack):
    connect(stack)
    p = stack.layout.by_path["lqg.Q"]
    set_mta(stack, p.address)
    frames = stack.slave.handle(bytes((Cmd.UPLOAD, 128)))
    assert [len(f) for f in frames] == [8] * 18 + [1 + 128 - 18 * 7]
    data = b"".join(f[1:] for f in frames)
    assert struct.unpack("<16d", data)[7] == 9.6


def test_short_upload_reads_at_most_7_bytes_unpadded(stack):
    connect(stack)
    cylinders = address(stack, "plant.cylinders")
    assert stack.slave.handle(bytes((Cmd.SHORT_UPLOAD, 4, 0, 0)) + u32(cylinders)) == [
        bytes((0xFF, 1, 0, 0, 0))
    ]
    assert stack.slave.handle(bytes((Cmd.SHORT_UPLOAD, 8, 0, 0)) + u32(cylinders)) == err(Err.OUT_OF_RANGE)


def test_reading_outside_the_memory_map_is_denied(stack):
    connect(stack)
    assert stack.slave.handle(bytes((Cmd.SHORT_UPLOAD, 4, 0, 0)) + u32(0x5000_0000)) == err(Err.ACCESS_DENIED)


def test_measurements_read_the_published_status(stack):
    connect(stack)
    stack.afr.status = afr_status(alpha_hat=0.8125)
    alpha = stack.registry.measurements[0]
    data = upload(stack, alpha.address, 4)
    assert struct.unpack("<f", data) == (0.8125,)


def test_build_checksum_is_crc32_of_the_bytes(stack):
    connect(stack)
    image = upload(stack, stack.layout.base, 255)
    set_mta(stack, stack.layout.base)
    (answer,) = stack.slave.handle(bytes((Cmd.BUILD_CHECKSUM, 0, 0, 0)) + u32(255))
    assert answer[:4] == bytes((0xFF, 0x09, 0, 0))
    assert int.from_bytes(answer[4:], "little") == zlib.crc32(image)


def test_checksum_block_over_the_maximum_returns_the_maximum(stack):
    connect(stack)
    set_mta(stack, stack.layout.base)
    answer = stack.slave.handle(bytes((Cmd.BUILD_CHECKSUM, 0, 0, 0)) + u32(0x20000))
    assert answer == [bytes((0xFE, 0x22, 0, 0)) + u32(0x10000)]


# -- writing ------------------------------------------------------------------------------------


def test_a_complete_write_is_answered_after_validation(unlocked):
    answers = download(unlocked, address(unlocked, "references.open_loop_lambda"), struct.pack("<d", 1.25))
    assert answers == []
    assert unlocked.slave.busy
    assert unlocked.slave.handle(bytes((Cmd.GET_STATUS,))) == err(Err.CMD_BUSY)
    assert unlocked.wait_idle() == OK
    assert unlocked.service.working.references.open_loop_lambda == 1.25
    assert unlocked.mailbox.take_pending().calibration.references.open_loop_lambda == 1.25


def test_an_out_of_range_write_is_refused_and_the_value_unchanged(unlocked):
    where = address(unlocked, "references.open_loop_lambda")
    download(unlocked, where, struct.pack("<d", 3.5))
    assert unlocked.wait_idle() == err(Err.OUT_OF_RANGE)
    assert struct.unpack("<d", upload(unlocked, where, 8)) == (1.3,)


def last_refusal(stack: Stack) -> tuple[int, bytes]:
    """USER_CMD last refusal, frame by frame as docs/xcp.md lays it out: (length, the text read)."""
    text = b""
    while True:
        (answer,) = stack.slave.handle(bytes((USER_CMD, USER_LAST_REFUSAL)) + len(text).to_bytes(2, "little"))
        assert answer[0] == PID_RES and len(answer) <= 8
        length = int.from_bytes(answer[1:3], "little")
        text += answer[3:]
        if len(text) >= length:
            return length, text


def test_the_reason_of_a_refused_write_is_read_back_with_the_user_command(unlocked):
    assert last_refusal(unlocked) == (0, b"")
    download(unlocked, address(unlocked, "references.open_loop_lambda"), struct.pack("<d", 3.5))
    assert unlocked.wait_idle() == err(Err.OUT_OF_RANGE)
    expected = b"references.open_loop_lambda = 3.5: must be < 3"
    assert last_refusal(unlocked) == (len(expected), expected)
    assert unlocked.slave.handle(bytes((USER_CMD, 0x7F, 0, 0))) == err(Err.OUT_OF_RANGE)
    assert last_refusal(unlocked)[1] == expected  # a refused user command is not a write's reason
    download(unlocked, address(unlocked, "plant.sample_time_s"), struct.pack("<d", 0.02))  # refused at once
    assert last_refusal(unlocked)[1].decode().startswith("plant.sample_time_s is read-only: ")
    connect(unlocked)  # a new session starts with no reason
    assert unlocked.slave.handle(bytes((USER_CMD, USER_LAST_REFUSAL, 0, 0))) == err(Err.ACCESS_LOCKED)
    assert unlock(unlocked, Resource.CAL_PAG)[0] == PID_RES
    assert last_refusal(unlocked) == (0, b"")


def test_a_long_reason_is_cut_on_a_character_boundary(unlocked):
    unlocked.slave._keep_refusal("λ" * MAX_REFUSAL_BYTES)  # two bytes each: the cut falls after a whole one
    length, text = last_refusal(unlocked)
    assert (length, text.decode()) == (MAX_REFUSAL_BYTES, "λ" * (MAX_REFUSAL_BYTES // 2))


def test_a_write_split_6_plus_2_takes_effect_when_complete(unlocked):
    where = address(unlocked, "references.regen_lambda")
    data = struct.pack("<d", 0.98)
    set_mta(unlocked, where)
    assert unlocked.slave.handle(bytes((Cmd.DOWNLOAD, 6)) + data[:6]) == OK
    assert unlocked.service.working.references.regen_lambda == 1.0
    assert unlocked.slave.handle(bytes((Cmd.DOWNLOAD, 2)) + data[6:]) == []
    assert unlocked.wait_idle() == OK
    assert unlocked.service.working.references.regen_lambda == 0.98


def test_pyxcp_style_block_of_8_as_download_6_then_download_2(unlocked):
    where = address(unlocked, "references.regen_lambda")
    data = struct.pack("<d", 0.97)
    set_mta(unlocked, where)
    assert unlocked.slave.handle(bytes((Cmd.DOWNLOAD, 8)) + data[:6]) == []
    assert unlocked.slave.handle(bytes((Cmd.DOWNLOAD, 2)) + data[6:]) == []
    assert unlocked.wait_idle() == OK
    assert unlocked.service.working.references.regen_lambda == 0.97


def test_an_interrupted_partial_write_is_discarded(unlocked):
    where = address(unlocked, "references.regen_lambda")
    data = struct.pack("<d", 0.98)
    set_mta(unlocked, where)
    unlocked.slave.handle(bytes((Cmd.DOWNLOAD, 6)) + data[:6])
    set_mta(unlocked, where + 6)
    assert unlocked.slave.handle(bytes((Cmd.DOWNLOAD, 2)) + data[6:]) == err(Err.OUT_OF_RANGE)
    assert unlocked.service.working.references.regen_lambda == 1.0


def test_one_block_changes_several_parameters_atomically(unlocked):
    # alpha_min, alpha_max, alpha_initial are contiguous: moving the interval needs all three at once.
    start = address(unlocked, "adaptation.alpha_min")
    download(unlocked, start, struct.pack("<3d", 1.05, 1.6, 1.2))
    assert unlocked.wait_idle() == OK
    a = unlocked.service.working.adaptation
    assert (a.alpha_min, a.alpha_max, a.alpha_initial) == (1.05, 1.6, 1.2)


def test_a_block_violating_a_cross_field_rule_changes_nothing(unlocked):
    start = address(unlocked, "adaptation.alpha_min")
    download(unlocked, start, struct.pack("<3d", 1.05, 1.6, 0.9))
    assert unlocked.wait_idle() == err(Err.OUT_OF_RANGE)
    a = unlocked.service.working.adaptation
    assert (a.alpha_min, a.alpha_max, a.alpha_initial) == (0.6, 1.1, 1.0)


def test_matrix_elements_are_written_in_place(unlocked):
    q = unlocked.layout.by_path["lqg.Q"]
    # Q[0][1] and Q[1][0] (offsets 1 and 4) in one block, the elements between unchanged.
    values = struct.unpack("<16d", upload(unlocked, q.address, 128))
    block = struct.pack("<4d", 0.02, values[2], values[3], 0.02)
    download(unlocked, q.address + 8, block)
    assert unlocked.wait_idle() == OK
    assert unlocked.service.working.lqg.Q[0][1] == unlocked.service.working.lqg.Q[1][0] == 0.02


def test_an_asymmetric_q_is_refused(unlocked):
    q = unlocked.layout.by_path["lqg.Q"]
    download(unlocked, q.address + 8, struct.pack("<d", 0.02))
    assert unlocked.wait_idle() == err(Err.OUT_OF_RANGE)


def test_a_write_starting_inside_a_parameter_is_refused(unlocked):
    set_mta(unlocked, address(unlocked, "references.open_loop_lambda") + 2)
    assert unlocked.slave.handle(bytes((Cmd.DOWNLOAD, 6)) + bytes(6)) == err(Err.OUT_OF_RANGE)


def test_padding_can_only_be_written_with_zeros(unlocked):
    padding = address(unlocked, "plant.cylinders") + 4
    assert download(unlocked, padding, bytes(4)) == OK  # nothing changes: answered at once
    assert not unlocked.slave.busy
    set_mta(unlocked, padding)
    assert unlocked.slave.handle(bytes((Cmd.DOWNLOAD, 4, 1, 0, 0, 0))) == err(Err.ACCESS_DENIED)


def test_the_executive_period_is_write_protected(unlocked):
    answers = download(unlocked, address(unlocked, "plant.sample_time_s"), struct.pack("<d", 0.01))
    assert answers == err(Err.WRITE_PROTECTED)


def test_measurements_are_write_protected(unlocked):
    set_mta(unlocked, unlocked.registry.base)
    assert unlocked.slave.handle(bytes((Cmd.DOWNLOAD, 4, 0, 0, 0, 0))) == err(Err.WRITE_PROTECTED)


def test_download_next_with_a_wrong_count_is_a_sequence_error_with_the_expected_count(unlocked):
    set_mta(unlocked, address(unlocked, "references.open_loop_lambda"))
    assert unlocked.slave.handle(bytes((Cmd.DOWNLOAD, 16)) + bytes(6)) == []
    assert unlocked.slave.handle(bytes((Cmd.DOWNLOAD_NEXT, 9)) + bytes(6)) == err(Err.SEQUENCE, 10)


def test_short_download_cannot_carry_data_on_classic_can(unlocked):
    where = address(unlocked, "references.open_loop_lambda")
    frame = bytes((Cmd.SHORT_DOWNLOAD, 8, 0, 0)) + u32(where) + struct.pack("<d", 1.2)
    assert unlocked.slave.handle(frame) == err(Err.CMD_SYNTAX)


# -- pages --------------------------------------------------------------------------------------


def test_the_reference_page_is_readable_and_write_protected(unlocked):
    where = address(unlocked, "references.open_loop_lambda")
    download(unlocked, where, struct.pack("<d", 1.25))
    unlocked.wait_idle()
    assert unlocked.slave.handle(bytes((Cmd.SET_CAL_PAGE, 0x02, 0, 1))) == OK
    assert struct.unpack("<d", upload(unlocked, where, 8)) == (1.3,)
    assert unlocked.slave.handle(bytes((Cmd.GET_CAL_PAGE, 0x02, 0))) == [bytes((0xFF, 0, 0, 1))]
    assert unlocked.slave.handle(bytes((Cmd.GET_CAL_PAGE, 0x01, 0))) == [bytes((0xFF, 0, 0, 0))]
    assert download(unlocked, where, struct.pack("<d", 1.2)) == err(Err.WRITE_PROTECTED)


def test_copy_reference_to_working_restores_the_shipped_values(unlocked, calibration):
    download(unlocked, address(unlocked, "references.open_loop_lambda"), struct.pack("<d", 1.25))
    unlocked.wait_idle()
    assert unlocked.slave.handle(bytes((Cmd.COPY_CAL_PAGE, 0, 1, 0, 0))) == []
    assert unlocked.wait_idle() == OK
    assert unlocked.service.working == calibration


def test_copy_into_the_reference_page_is_refused(unlocked):
    assert unlocked.slave.handle(bytes((Cmd.COPY_CAL_PAGE, 0, 0, 0, 1))) == err(Err.WRITE_PROTECTED)


@pytest.mark.parametrize(
    ("command", "error"),
    [
        (bytes((Cmd.SET_CAL_PAGE, 0x02, 1, 0)), Err.SEGMENT_NOT_VALID),
        (bytes((Cmd.SET_CAL_PAGE, 0x02, 0, 2)), Err.PAGE_NOT_VALID),
        (bytes((Cmd.SET_CAL_PAGE, 0x00, 0, 0)), Err.MODE_NOT_VALID),
        (bytes((Cmd.COPY_CAL_PAGE, 0, 3, 0, 0)), Err.PAGE_NOT_VALID),
    ],
)
def test_invalid_pages_and_segments(unlocked, command, error):
    assert unlocked.slave.handle(command) == err(error)


# -- DAQ ----------------------------------------------------------------------------------------


def configure_alpha_daq(stack: Stack, event: int = EVENT_STEP, mode: int = 0, prescaler: int = 1) -> int:
    alpha, mode_signal = stack.registry.measurements[0], stack.registry.measurements[8]
    handle = stack.slave.handle
    assert handle(bytes((Cmd.FREE_DAQ,))) == OK
    assert handle(bytes((Cmd.ALLOC_DAQ, 0, 1, 0))) == OK
    assert handle(bytes((Cmd.ALLOC_ODT, 0, 0, 0, 1))) == OK
    assert handle(bytes((Cmd.ALLOC_ODT_ENTRY, 0, 0, 0, 0, 2))) == OK
    assert handle(bytes((Cmd.SET_DAQ_PTR, 0, 0, 0, 0, 0))) == OK
    assert handle(bytes((Cmd.WRITE_DAQ, 0xFF, 1, 0)) + u32(mode_signal.address)) == OK
    assert handle(bytes((Cmd.WRITE_DAQ, 0xFF, 4, 0)) + u32(alpha.address)) == OK
    assert handle(bytes((Cmd.SET_DAQ_LIST_MODE, mode, 0, 0, event, 0, prescaler, 0))) == OK
    (answer,) = handle(bytes((Cmd.START_STOP_DAQ_LIST, 2, 0, 0)))
    assert handle(bytes((Cmd.START_STOP_SYNCH, 1))) == OK
    return answer[1]


def test_daq_processor_and_resolution_info(unlocked):
    # dynamic, prescaler, timestamps; 8 lists, 2 event channels, MIN_DAQ 0, absolute ODT numbers.
    assert unlocked.slave.handle(bytes((Cmd.GET_DAQ_PROCESSOR_INFO,))) == [
        bytes((0xFF, 0x13, 8, 0, 2, 0, 0, 0))
    ]
    # entry granularity 1, max entry 7, no STIM, 4-byte timestamps of 1 µs.
    assert unlocked.slave.handle(bytes((Cmd.GET_DAQ_RESOLUTION_INFO,))) == [
        bytes((0xFF, 1, 7, 1, 0, 0x34, 1, 0))
    ]


def test_event_info_names_the_25_ms_channel(unlocked):
    (answer,) = unlocked.slave.handle(bytes((Cmd.GET_DAQ_EVENT_INFO, 0, 0, 0)))
    assert answer == bytes((0xFF, 0x44, 0xFF, 9, 25, 6, 0))
    assert b"".join(f[1:] for f in unlocked.slave.handle(bytes((Cmd.UPLOAD, 9)))) == b"task_25ms"


def test_a_running_list_sends_one_dto_per_event(unlocked):
    first_pid = configure_alpha_daq(unlocked)
    unlocked.afr.status = afr_status(alpha_hat=0.875)
    (dto,) = unlocked.slave.on_event(EVENT_STEP, 10.0)
    assert dto == bytes((first_pid, 1)) + struct.pack("<f", 0.875)
    assert unlocked.slave.on_event(EVENT_KNOCK, 10.0) == []
    assert unlocked.slave.handle(bytes((Cmd.GET_STATUS,)))[0][1] == 0x40


def test_timestamps_come_first_in_the_first_odt(unlocked):
    alpha = unlocked.registry.measurements[0]
    handle = unlocked.slave.handle
    handle(bytes((Cmd.FREE_DAQ,)))
    handle(bytes((Cmd.ALLOC_DAQ, 0, 1, 0)))
    handle(bytes((Cmd.ALLOC_ODT, 0, 0, 0, 2)))
    handle(bytes((Cmd.ALLOC_ODT_ENTRY, 0, 0, 0, 0, 0)))
    handle(bytes((Cmd.ALLOC_ODT_ENTRY, 0, 0, 0, 1, 1)))
    handle(bytes((Cmd.SET_DAQ_PTR, 0, 0, 0, 1, 0)))
    handle(bytes((Cmd.WRITE_DAQ, 0xFF, 4, 0)) + u32(alpha.address))
    handle(bytes((Cmd.SET_DAQ_LIST_MODE, 0x10, 0, 0, 0, 0, 1, 0)))
    handle(bytes((Cmd.START_STOP_DAQ_LIST, 1, 0, 0)))
    frames = unlocked.slave.on_event(EVENT_STEP, 12.345678)
    assert frames == [bytes((0,)) + u32(12_345_678), bytes((1,)) + struct.pack("<f", 1.0)]


def test_prescaler_sends_every_nth_event(unlocked):
    configure_alpha_daq(unlocked, prescaler=3)
    sent = [len(unlocked.slave.on_event(EVENT_STEP, k * 0.025)) for k in range(7)]
    assert sent == [1, 0, 0, 1, 0, 0, 1]


def test_stop_synch_stops_all_lists(unlocked):
    configure_alpha_daq(unlocked)
    assert unlocked.slave.handle(bytes((Cmd.START_STOP_SYNCH, 0))) == OK
    assert unlocked.slave.on_event(EVENT_STEP, 0.0) == []


def test_allocation_out_of_order_is_a_sequence_error(unlocked):
    handle = unlocked.slave.handle
    handle(bytes((Cmd.FREE_DAQ,)))
    assert handle(bytes((Cmd.ALLOC_ODT, 0, 0, 0, 1))) == err(Err.SEQUENCE)
    handle(bytes((Cmd.ALLOC_DAQ, 0, 1, 0)))
    handle(bytes((Cmd.ALLOC_ODT, 0, 0, 0, 1)))
    handle(bytes((Cmd.ALLOC_ODT_ENTRY, 0, 0, 0, 0, 1)))
    assert handle(bytes((Cmd.ALLOC_DAQ, 0, 1, 0))) == err(Err.SEQUENCE)


def test_allocation_beyond_the_limits_overflows(unlocked):
    handle = unlocked.slave.handle
    handle(bytes((Cmd.FREE_DAQ,)))
    assert handle(bytes((Cmd.ALLOC_DAQ, 0, 9, 0))) == err(Err.MEMORY_OVERFLOW)


def test_odt_entries_must_fit_a_dto(unlocked):
    alpha = unlocked.registry.measurements[0]
    handle = unlocked.slave.handle
    handle(bytes((Cmd.FREE_DAQ,)))
    handle(bytes((Cmd.ALLOC_DAQ, 0, 1, 0)))
    handle(bytes((Cmd.ALLOC_ODT, 0, 0, 0, 1)))
    handle(bytes((Cmd.ALLOC_ODT_ENTRY, 0, 0, 0, 0, 2)))
    handle(bytes((Cmd.SET_DAQ_PTR, 0, 0, 0, 0, 0)))
    assert handle(bytes((Cmd.WRITE_DAQ, 0xFF, 8, 0)) + u32(alpha.address)) == err(Err.OUT_OF_RANGE)
    assert handle(bytes((Cmd.WRITE_DAQ, 0xFF, 4, 0)) + u32(0x5000_0000)) == err(Err.ACCESS_DENIED)
    handle(bytes((Cmd.WRITE_DAQ, 0xFF, 4, 0)) + u32(alpha.address))
    handle(bytes((Cmd.WRITE_DAQ, 0xFF, 4, 0)) + u32(alpha.address))
    handle(bytes((Cmd.SET_DAQ_LIST_MODE, 0, 0, 0, 0, 0, 1, 0)))
    assert handle(bytes((Cmd.START_STOP_DAQ_LIST, 1, 0, 0))) == err(Err.DAQ_CONFIG)


def test_a_running_list_cannot_be_reconfigured(unlocked):
    configure_alpha_daq(unlocked)
    assert unlocked.slave.handle(bytes((Cmd.SET_DAQ_PTR, 0, 0, 0, 0, 0))) == err(Err.DAQ_ACTIVE)


def test_disconnect_stops_daq(unlocked):
    configure_alpha_daq(unlocked)
    unlocked.slave.handle(bytes((Cmd.DISCONNECT,)))
    assert unlocked.slave.on_event(EVENT_STEP, 0.0) == []


@pytest.mark.parametrize(
    "cto",
    [
        bytes((Cmd.SET_MTA, 0, 0, 0, 0x00, 0x04)),  # the address cut to two of its four bytes
        bytes((Cmd.SHORT_UPLOAD, 4, 0, 0, 0x00)),
        bytes((Cmd.BUILD_CHECKSUM, 0, 0, 0, 0x10)),
        bytes((Cmd.GET_DAQ_EVENT_INFO, 0)),
        bytes((Cmd.ALLOC_DAQ,)),
        bytes((Cmd.SET_DAQ_LIST_MODE, 0, 0, 0, 0, 0, 1)),  # without the priority byte
    ],
    ids=bytes.hex,
)
def test_a_packet_shorter_than_its_command_is_err_cmd_syntax(unlocked, cto):
    mta = unlocked.slave.mta
    assert unlocked.slave.handle(cto) == err(Err.CMD_SYNTAX)
    assert unlocked.slave.mta == mta


def list_of_alpha(stack: Stack, entries: int) -> bytes:
    """One DAQ list on the 25 ms event with one ODT of ``entries`` entries, the first α̂ (4 bytes);
    the next WRITE_DAQ fills the second. Returns WRITE_DAQ of α̂ (to send again)."""
    write_alpha = bytes((Cmd.WRITE_DAQ, 0xFF, 4, 0)) + u32(stack.registry.measurements[0].address)
    for cto in (
        bytes((Cmd.FREE_DAQ,)),
        bytes((Cmd.ALLOC_DAQ, 0, 1, 0)),
        bytes((Cmd.ALLOC_ODT, 0, 0, 0, 1)),
        bytes((Cmd.ALLOC_ODT_ENTRY, 0, 0, 0, 0, entries)),
        bytes((Cmd.SET_DAQ_PTR, 0, 0, 0, 0, 0)),
        write_alpha,
        bytes((Cmd.SET_DAQ_LIST_MODE, 0, 0, 0, EVENT_STEP, 0, 1, 0)),
    ):
        assert stack.slave.handle(cto) == OK
    return write_alpha


def test_a_running_list_takes_no_more_entries(unlocked):
    write_alpha = list_of_alpha(unlocked, entries=7)
    handle = unlocked.slave.handle
    assert handle(bytes((Cmd.START_STOP_DAQ_LIST, 1, 0, 0)))[0][0] == PID_RES
    assert handle(write_alpha) == err(Err.DAQ_ACTIVE)
    assert [len(dto) for dto in unlocked.slave.on_event(EVENT_STEP, 0.0)] == [5]


def test_a_synchronous_start_checks_lists_changed_after_their_selection(unlocked):
    write_alpha = list_of_alpha(unlocked, entries=2)
    handle = unlocked.slave.handle
    assert handle(bytes((Cmd.START_STOP_DAQ_LIST, 2, 0, 0)))[0][0] == PID_RES  # selected: 4 bytes fit
    assert handle(write_alpha) == OK  # 8 bytes do not
    assert handle(bytes((Cmd.START_STOP_SYNCH, 1))) == err(Err.DAQ_CONFIG)
    assert unlocked.slave.on_event(EVENT_STEP, 0.0) == []
