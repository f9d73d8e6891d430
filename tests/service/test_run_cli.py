"""`ecu-runtime run` as a process: SIGTERM gives the safe last command, a summary and status 0,
and every requested real-time option is reported. Start-up problems (one error line, status 2) are
checked in this process: they end before the loop, and a process start costs seconds here.

The service process talks only to itself (python-can's virtual bus does not cross processes),
which is all the signal path needs.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import queue
import signal
import subprocess
import sys
import threading
import uuid
from pathlib import Path

import pytest

from ecu_runtime.can import bus as can_bus
from ecu_runtime.cli.main import main
from tests.conftest import SHIPPED

COMMAND = [sys.executable, "-m", "ecu_runtime.cli.main", "run", "--interface", "virtual"]


class Service:
    """The service process with its stderr lines parsed as they come."""

    def __init__(self, *args: str) -> None:
        channel = f"cli-{uuid.uuid4().hex}"
        self.proc = subprocess.Popen(
            [*COMMAND, "--channel", channel, *args], stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )
        self.lines: queue.Queue[dict] = queue.Queue()
        self.events: list[dict] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.put(json.loads(line))
        self.lines.put(None)  # end of output

    def wait_for(self, event: str, timeout_s: float = 30.0) -> dict:
        """The first `event` line, reading on as far as needed."""
        for seen in self.events:
            if seen["event"] == event:
                return seen
        while (item := self.lines.get(timeout=timeout_s)) is not None:
            self.events.append(item)
            if item["event"] == event:
                return item
        self.lines.put(None)
        raise AssertionError(f"the service ended without a {event!r} line: {self.events}")

    def finish(self, timeout_s: float = 10.0) -> int:
        """Exit status, once every line has been read."""
        code = self.proc.wait(timeout=timeout_s)
        while (item := self.lines.get(timeout=timeout_s)) is not None:
            self.events.append(item)
        self.lines.put(None)
        return code

    def named(self, event: str) -> list[dict]:
        return [e for e in self.events if e["event"] == event]


def test_sigterm_sends_the_safe_command_and_logs_the_summary():
    """Nothing else is on this bus: a second after the start the service says so."""
    service = Service(
        "--calibration", str(SHIPPED), "--rt-priority", "1", "--cpu", "0", "--mlockall", "--gc", "freeze"
    )
    try:
        service.wait_for("running")
        silent = service.wait_for("bus_silent")
        service.proc.send_signal(signal.SIGTERM)
        summary = service.wait_for("summary")
        assert service.finish() == 0
    finally:
        service.proc.kill()
    options = {e["option"]: e for e in service.named("rt_option")}
    assert set(options) == {"gc", "mlockall", "cpu", "rt_priority"}
    for report in options.values():
        assert isinstance(report["applied"], bool) and report["detail"]
    assert options["gc"]["applied"]
    start = service.named("start")[0]
    assert start["receive_ids"] == ["0x0C0", "0x0C1", "0x0C2", "0x0C3", "0x7E0"]  # sensors, LNT, XCP CMD
    assert len(start["calibration_sha256"]) == 16
    safe = service.named("safe_command")[0]
    assert safe["sent"] and safe["mode"] == "LIMP"
    assert not safe["fuel_enabled"]  # nothing on this bus ever reported a speed
    assert summary["reason"] == "SIGTERM"
    assert summary["timing"]["steps"] >= 1
    assert summary["gc"]["enabled"]
    assert silent["level"] == "warning" and "no consumed frame for 1 s" in silent["msg"]
    assert summary["bus"]["silences"] == 1


@pytest.fixture
def run_in_process(capsys: pytest.CaptureFixture[str]):
    """`main(["run", ...])` in this process for the start-up paths; returns (status, log lines).

    `run` routes the root logger to stderr; the test's own handlers come back afterwards.
    """
    root = logging.getLogger()
    saved = (list(root.handlers), root.level)

    def call(*args: str) -> tuple[int, list[dict]]:
        code = main(["run", "--interface", "virtual", "--channel", f"cli-{uuid.uuid4().hex}", *args])
        return code, [json.loads(line) for line in capsys.readouterr().err.splitlines()]

    yield call
    root.handlers[:] = saved[0]
    root.setLevel(saved[1])


def test_missing_calibration_is_one_error_line_and_status_2(run_in_process, tmp_path: Path):
    code, lines = run_in_process("--calibration", str(tmp_path / "none.toml"))
    assert code == 2
    assert [line["event"] for line in lines] == ["error"]
    assert "none.toml" in lines[0]["msg"]


def test_required_real_time_option_that_fails_stops_the_start(run_in_process):
    code, lines = run_in_process("--calibration", str(SHIPPED), "--cpu", "4096", "--require-rt")
    assert code == 2
    assert lines[-1]["event"] == "error"
    assert "cpu" in lines[-1]["msg"] and "not available" in lines[-1]["msg"]
    assert not [line for line in lines if line["event"] in ("running", "safe_command")]


def test_unusable_interface_is_one_error_line(run_in_process):
    code, lines = run_in_process("--calibration", str(SHIPPED), "--interface", "no-such-interface")
    assert code == 2
    assert [line["event"] for line in lines] == ["start", "error"]
    assert "no-such-interface" in lines[-1]["msg"]


def test_a_bus_that_cannot_open_is_one_error_line_that_says_what_to_do(run_in_process, monkeypatch):
    def no_can_in_this_kernel(**kwargs):
        raise OSError(errno.EAFNOSUPPORT, os.strerror(errno.EAFNOSUPPORT))

    monkeypatch.setattr(can_bus.can, "Bus", no_can_in_this_kernel)
    code, lines = run_in_process("--calibration", str(SHIPPED), "--interface", "socketcan")
    assert code == 2
    assert [line["event"] for line in lines] == ["start", "error"]
    assert "Address family not supported by protocol" in lines[-1]["msg"]
    assert "modprobe can_raw" in lines[-1]["msg"] and "tools/test-vcan.sh" in lines[-1]["msg"]


def test_an_input_guard_outside_half_a_period_is_one_error_line(run_in_process):
    code, lines = run_in_process("--calibration", str(SHIPPED), "--input-guard-ms", "12.5")
    assert code == 2
    assert [line["event"] for line in lines] == ["error"]
    assert "input guard 12.5 ms" in lines[0]["msg"]
