"""The slave driven by a real XCP master, pyxcp, over python-can's virtual bus (in-process).

pyxcp is configured in code (no config file), does seed & key with a Python function, and runs with
``disable_error_handling`` so a refusal surfaces as ``XcpResponseError`` carrying the XCP code.
"""

from __future__ import annotations

import itertools
import logging
import struct
import time
import zlib

import pytest
from pya2l import model
from pyxcp.daq_stim import DaqList, DaqOnlinePolicy
from pyxcp.types import XcpResponseError

from ecu_runtime.xcp.constants import Cmd, Err
from ecu_runtime.xcp.protocol import EVENT_STEP
from ecu_runtime.xcp.runtime_hook import load_working_calibration

from .helpers import afr_status, make_stack, master, served, unique_channel

LAMBDA = "references.open_loop_lambda"


def xcp_error(info: pytest.ExceptionInfo[XcpResponseError]) -> Err:
    return Err(int(info.value.get_error_code()))


def read_real(x, address: int) -> float:
    x.setMta(address)
    return struct.unpack("<d", x.upload(8))[0]


@pytest.fixture
def session(stack):
    channel = unique_channel()
    with served(stack.slave, channel) as transport, master(channel) as x:
        x.connect()
        x.getCommModeInfo()
        yield stack, x, transport


@pytest.fixture
def unlocked(session):
    stack, x, transport = session
    x.cond_unlock()
    return stack, x, transport


@pytest.fixture(scope="module")
def a2l_addresses(parsed_a2l):
    """Addresses as an independent A2L parser reads them from the generated file, and its name."""
    session = parsed_a2l.session
    addresses = {c.name: c.address for c in session.query(model.Characteristic).all()}
    addresses.update({m.name: m.ecu_address.address for m in session.query(model.Measurement).all()})
    return addresses, parsed_a2l.path.stem


def test_get_id_1_returns_the_a2l_name(session, a2l_addresses):
    _, x, _ = session
    assert x.identifier(1) == a2l_addresses[1]


def test_calibration_and_daq_are_locked_until_unlocked(session):
    stack, x, _ = session
    status = x.getStatus().resourceProtectionStatus
    assert (status.calpag, status.daq) == (True, True)
    x.setMta(stack.layout.by_path[LAMBDA].address)
    with pytest.raises(XcpResponseError) as info:
        x.download(struct.pack("<d", 1.25)[:6])
    assert xcp_error(info) is Err.ACCESS_LOCKED
    x.cond_unlock()
    status = x.getStatus().resourceProtectionStatus
    assert (status.calpag, status.daq) == (False, False)


def test_a_parameter_reads_at_its_a2l_address(unlocked, a2l_addresses):
    _, x, _ = unlocked
    addresses, _ = a2l_addresses
    assert read_real(x, addresses[LAMBDA]) == 1.3
    assert read_real(x, addresses["plant.tau1_s"]) == 0.08


def test_a_write_is_accepted_persisted_and_posted_for_the_next_step(unlocked, a2l_addresses):
    stack, x, _ = unlocked
    address = a2l_addresses[0][LAMBDA]
    x.push(address, 0, struct.pack("<d", 1.25))
    assert read_real(x, address) == 1.25
    assert stack.mailbox.take_pending().calibration.references.open_loop_lambda == 1.25
    assert stack.store.load().calibration.references.open_loop_lambda == 1.25
    assert stack.audit.entries()[-1]["changes"] == [{"path": LAMBDA, "old": 1.3, "new": 1.25}]


def test_an_out_of_range_write_is_refused_and_the_value_unchanged(unlocked):
    stack, x, _ = unlocked
    address = stack.layout.by_path[LAMBDA].address
    with pytest.raises(XcpResponseError) as info:
        x.push(address, 0, struct.pack("<d", 3.5))
    assert xcp_error(info) is Err.OUT_OF_RANGE
    assert read_real(x, address) == 1.3
    assert stack.mailbox.take_pending() is None


def test_a_write_that_redesigns_the_gains_is_answered_after_the_design(unlocked):
    stack, x, _ = unlocked
    address = stack.layout.by_path["lqg.R"].address
    x.push(address, 0, struct.pack("<d", 80.0))
    assert stack.mailbox.take_pending().calibration.lqg.R == 80.0
    assert read_real(x, address) == 80.0


def test_persisted_value_is_read_back_after_a_restart(calibration, tmp_path):
    first = make_stack(calibration, tmp_path)
    channel = unique_channel()
    try:
        with served(first.slave, channel), master(channel) as x:
            x.connect()
            x.getCommModeInfo()
            x.cond_unlock()
            x.push(first.layout.by_path[LAMBDA].address, 0, struct.pack("<d", 1.25))
    finally:
        first.service.close()
    working, messages = load_working_calibration(calibration, first.store, first.layout)
    assert messages == []
    second = make_stack(calibration, tmp_path, working=working)
    try:
        with served(second.slave, channel), master(channel) as x:
            x.connect()
            assert read_real(x, second.layout.by_path[LAMBDA].address) == 1.25
    finally:
        second.service.close()


def test_a_corrupt_persisted_file_is_refused_at_start(calibration, tmp_path):
    stack = make_stack(calibration, tmp_path)
    stack.service.submit_updates({LAMBDA: 1.25}, "test").result()
    stack.service.close()
    data = bytearray(stack.store.path.read_bytes())
    data[-3] ^= 0x20
    stack.store.path.write_bytes(bytes(data))
    working, messages = load_working_calibration(calibration, stack.store, stack.layout)
    assert working == calibration
    assert messages == [
        f"{stack.store.path}: refused: integrity check failed: "
        "SHA-256 of the content does not match its header",
        f"using the shipped calibration instead of {stack.store.path}",
    ]


def test_build_checksum_matches_the_uploaded_bytes(unlocked):
    stack, x, _ = unlocked
    x.setMta(stack.layout.base)
    checksum = x.buildChecksum(stack.layout.size)
    assert checksum.checksumType == "XCP_CRC_32"
    x.setMta(stack.layout.base)
    image = x.fetch(stack.layout.size)
    assert image == stack.layout.encode(stack.service.working)
    assert checksum.checksum == zlib.crc32(image)
    assert x.verify(stack.layout.base, stack.layout.size)


class Collect(DaqOnlinePolicy):
    def __init__(self, daq_lists) -> None:
        super().__init__(daq_lists, logger=logging.getLogger("pyxcp.daq"))  # no pyxcp application
        self.rows: list[tuple[int, int, list]] = []

    def on_daq_list(self, daq_list: int, timestamp0: int, timestamp1: int, payload: list) -> None:
        self.rows.append((daq_list, timestamp1, payload))


def test_a_daq_list_streams_alpha_at_the_25_ms_event(stack):
    alpha, mode = stack.registry.measurements[0], stack.registry.measurements[8]
    assert (alpha.name, mode.name) == ("afr.alpha_hat", "afr.mode")
    daq = DaqList(
        name="afr",
        event_num=EVENT_STEP,
        stim=False,
        enable_timestamps=True,
        measurements=[("alpha_hat", alpha.address, 0, "F32"), ("mode", mode.address, 0, "U8")],
        priority=0,
        prescaler=1,
    )
    policy = Collect([daq])
    channel = unique_channel()
    alphas = [1.0 - 0.01 * k for k in range(8)]
    with served(stack.slave, channel) as transport, master(channel, policy=policy) as x:
        x.connect()
        x.getCommModeInfo()
        x.cond_unlock("DAQ")
        policy.setup()
        policy.start()
        for k, value in enumerate(alphas):
            stack.afr.status = afr_status(alpha_hat=value)
            transport.on_event(EVENT_STEP, 50.0 + 0.025 * k)
        deadline = time.monotonic() + 2.0
        while len(policy.rows) < len(alphas) and time.monotonic() < deadline:
            time.sleep(0.005)
        policy.stop()
    columns = [name for name, *_ in policy.daq_lists[0].headers]  # pyxcp packs the ODTs in its own order
    rows = [dict(zip(columns, row[2], strict=True)) for row in policy.rows]
    assert [row["alpha_hat"] for row in rows] == pytest.approx(alphas, abs=1e-6)
    assert {row["mode"] for row in rows} == {1}  # OPEN_LOOP
    stamps = [row[1] for row in policy.rows]
    assert [b - a for a, b in itertools.pairwise(stamps)] == [25_000_000] * (len(alphas) - 1)


def test_a_wrong_key_disconnects_and_backs_off(stack):
    channel = unique_channel()
    with served(stack.slave, channel):
        with master(channel, secret=bytes(32)) as x:
            x.connect()
            with pytest.raises(XcpResponseError) as info:
                x.cond_unlock("CALPAG")
            assert xcp_error(info) is Err.ACCESS_LOCKED
            assert not stack.slave.connected
        with master(channel) as x:
            x.connect()
            with pytest.raises(XcpResponseError) as info:
                x.cond_unlock("CALPAG")
            assert xcp_error(info) is Err.RESOURCE_TEMPORARY_NOT_ACCESSIBLE
            assert x.getStatus().resourceProtectionStatus.calpag


def test_without_a_key_file_calibration_cannot_be_unlocked(calibration, tmp_path):
    stack = make_stack(calibration, tmp_path, secret=None)
    channel = unique_channel()
    try:
        with served(stack.slave, channel), master(channel) as x:
            x.connect()
            with pytest.raises(XcpResponseError) as info:
                x.cond_unlock("CALPAG")
            assert xcp_error(info) is Err.ACCESS_DENIED
    finally:
        stack.service.close()


def test_frames_longer_than_8_bytes_are_rejected(unlocked):
    stack, x, _ = unlocked
    with pytest.raises(XcpResponseError) as info:
        x.transport.request(Cmd.GET_STATUS, *bytes(8))  # 9 bytes
    assert xcp_error(info) is Err.CMD_SYNTAX
    with pytest.raises(XcpResponseError) as info:
        x.shortDownload(stack.layout.by_path[LAMBDA].address, 0, struct.pack("<d", 1.2))  # 12 bytes
    assert xcp_error(info) is Err.CMD_SYNTAX
    assert stack.service.working.references.open_loop_lambda == 1.3


def test_pages_switch_and_copy(unlocked, calibration):
    stack, x, _ = unlocked
    address = stack.layout.by_path[LAMBDA].address
    x.push(address, 0, struct.pack("<d", 1.25))
    x.setCalPage(0x02, 0, 1)
    assert x.getCalPage(0x02, 0) == 1
    assert read_real(x, address) == 1.3
    x.setCalPage(0x02, 0, 0)
    assert read_real(x, address) == 1.25
    x.copyCalPage(0, 1, 0, 0)
    assert read_real(x, address) == 1.3
    assert stack.service.working == calibration
