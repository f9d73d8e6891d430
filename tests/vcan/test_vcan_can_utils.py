"""can-utils interoperate with python-can on vcan0, and a candump log decodes with our DBC."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import can

from ecu_runtime.can.codec import TxMessage
from ecu_runtime.can.contract import DEFAULT_DBC, load_contract
from tests.vcan.conftest import CHANNEL

READY_TIMEOUT_S = 20.0


def receivers_on_vcan0() -> int:
    """How many CAN receivers the kernel has registered on vcan0 (sockets bound to it)."""
    count = 0
    for table in Path("/proc/net/can").glob("rcvlist_*"):
        count += sum(1 for line in table.read_text().splitlines() if line.split()[:1] == [CHANNEL])
    return count


class CandumpLog:
    """`candump -l vcan0` in a directory: started and ready (its socket is registered in the kernel)
    on construction; `stop()` ends it with SIGINT, which flushes the log, and returns the log."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        before = receivers_on_vcan0()
        self.proc = subprocess.Popen(
            ["candump", "-l", CHANNEL], cwd=directory, stdout=subprocess.PIPE, stderr=subprocess.PIPE
        )
        deadline = time.monotonic() + READY_TIMEOUT_S
        while receivers_on_vcan0() <= before:
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.proc.kill()
                raise AssertionError(f"candump did not start: {self.proc.communicate()}")
            time.sleep(0.01)

    def stop(self) -> str:
        self.proc.send_signal(signal.SIGINT)
        self.proc.wait(timeout=10)
        logs = list(self.directory.glob("candump-*.log"))
        assert len(logs) == 1, logs
        return logs[0].read_text()


def test_cansend_frame_reaches_python_can() -> None:
    rx = can.Bus(interface="socketcan", channel=CHANNEL, fd=True)
    try:
        subprocess.run(["cansend", CHANNEL, "0C2#1122334455667788"], check=True)
        subprocess.run(["cansend", CHANNEL, "345##1" + "AB" * 64], check=True)
        classic_frame = rx.recv(timeout=5.0)
        fd_frame = rx.recv(timeout=5.0)
    finally:
        rx.shutdown()
    assert classic_frame is not None and fd_frame is not None
    assert (classic_frame.arbitration_id, bytes(classic_frame.data)) == (
        0x0C2,
        bytes.fromhex("1122334455667788"),
    )
    assert (fd_frame.arbitration_id, fd_frame.is_fd, fd_frame.bitrate_switch, bytes(fd_frame.data)) == (
        0x345,
        True,
        True,
        b"\xab" * 64,
    )


def test_candump_log_of_contract_frames_decodes_with_cantools(tmp_path: Path) -> None:
    db = load_contract()
    speed = TxMessage(db.get_message_by_name("ENGINE_SPEED"))
    lam = TxMessage(db.get_message_by_name("LAMBDA"))
    candump = CandumpLog(tmp_path)
    tx = can.Bus(interface="socketcan", channel=CHANNEL)
    try:
        tx.send(speed.frame({"EngineSpeed": 2000.0}))
        tx.send(lam.frame({"Lambda": 1.25, "SensorState": "WARMUP"}))
        subprocess.run(["cansend", CHANNEL, "555#DEADBEEF"], check=True)
        time.sleep(0.1)
    finally:
        tx.shutdown()
        log_text = candump.stop()
    lines = log_text.splitlines()
    assert [line.split()[2].split("#")[0] for line in lines] == ["0C0", "0C2", "555"]
    decoded = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(DEFAULT_DBC)],
        input=log_text,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert re.search(
        r"0C0#\S+ :: ENGINE_SPEED\(Checksum: \d+, Counter: 0, EngineSpeed: 2000\.0 rpm\)", decoded
    )
    assert re.search(r"0C2#\S+ :: LAMBDA\(.*SensorState: WARMUP, Lambda: 1\.25 -\)", decoded)
    assert re.search(r"555#DEADBEEF :: Unknown frame id 1365", decoded), decoded
