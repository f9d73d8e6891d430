"""CAN faults on the kernel's SocketCAN under a running `ecu-runtime run` (one process, one run).

The ECU runs alone on vcan0 (no engine: the faults are the bus's, not the inputs'), watched by
an observer that keeps the kernel's timestamp of every INJECTOR_CMD. In turn:

1. nothing to consume: the ECU warns after a second (`bus_silent`); error frames (controller
   problem + bus-off, sent as a controller would, with CAN_ERR_FLAG) are counted by class and
   reported, and do not end the silence; a LAMBDA frame does (`bus_frames_back`);
2. a transmit queue with no room: a pfifo qdisc of limit 0 on vcan0 refuses every frame with
   the kernel's ENOBUFS, the error a full queue gives (vcan itself hands every frame on at once,
   so no flood fills a queue of any length there); the ECU counts the refused sends and keeps
   its rhythm, and its next release after the qdisc is removed sends again;
3. `ip link del vcan0` and a new vcan0 under the running ECU: its socket is bound to the old
   interface index, so it must notice and open the new one (`bus_lost`, `bus_reopened`), with
   its kernel receive filter (a foreign id sent afterwards never reaches it);
4. SIGTERM: the summary's counters show each of the above.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import pytest

from tests.vcan.conftest import CHANNEL, is_frame_of
from tests.vcan.test_hil_two_processes import DBC, SHIPPED_CALIBRATION, start, wait_or_explain

INJECTOR_CMD = DBC.get_message_by_name("INJECTOR_CMD").frame_id
LAMBDA = DBC.get_message_by_name("LAMBDA").frame_id
PERIOD_S = 0.025
REOPEN_STEPS = 4
"""The ECU's attempts to open a lost interface are this many releases apart (bus_health)."""
GUEST_SLACK_S = 0.030
"""A release's lateness in the emulated guest (p99 1.5-5 ms, 10-20 ms when the host is loaded)
plus the observer's own wake-up: the ECU's measured lateness is printed with the figures."""
ERROR_FRAMES = 10
CONTROLLER, BUS_OFF = 0x004, 0x040
TX_PASSIVE = 0x20
"""Controller status byte (data[1]) of a CAN_ERR_CRTL error frame: TX error-passive."""


@dataclass
class Observer:
    """A raw socket on vcan0 taking INJECTOR_CMD frames in a thread: their kernel timestamps."""

    stamps: list[float] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self) -> None:
        flt = [{"can_id": INJECTOR_CMD, "can_mask": 0x7FF, "extended": False}]
        self.bus = can.Bus(interface="socketcan", channel=CHANNEL, can_filters=flt)
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(timeout=0.05)
            except can.CanError:  # the interface went away under it
                return
            if is_frame_of(msg, INJECTOR_CMD):
                self.stamps.append(msg.timestamp)

    def close(self) -> None:
        self._stop.set()
        self.thread.join()
        self.bus.shutdown()

    def between(self, since: float, until: float = float("inf")) -> list[float]:
        return [t for t in self.stamps if since <= t < until]


@dataclass
class Faults:
    marks: dict[str, float] = field(default_factory=dict)
    stamps: list[float] = field(default_factory=list)
    ecu_log: list[dict] = field(default_factory=list)
    returncode: int | None = None
    tc_error: str = ""

    def events(self, name: str) -> list[dict]:
        return [line for line in self.ecu_log if line.get("event") == name]

    @property
    def summary(self) -> dict:
        return self.events("summary")[0]


def ip(*args: str) -> None:
    subprocess.run(["ip", "link", *args], check=True)


def tc(operation: str, *qdisc: str) -> subprocess.CompletedProcess:
    """`tc qdisc OPERATION dev vcan0 root QDISC...`; the caller looks at the result (`del` of none fails)."""
    return subprocess.run(
        ["tc", "qdisc", operation, "dev", CHANNEL, "root", *qdisc],
        check=False,
        capture_output=True,
        text=True,
    )


def send_frames(frames: list[can.Message], gap_s: float = 0.005) -> None:
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        for frame in frames:
            bus.send(frame)
            time.sleep(gap_s)


def error_frame() -> can.Message:
    return can.Message(
        arbitration_id=CONTROLLER | BUS_OFF, is_error_frame=True, data=[0, TX_PASSIVE, 0, 0, 0, 0, 0, 0]
    )


def frame(frame_id: int) -> can.Message:
    return can.Message(arbitration_id=frame_id, data=bytes(8), is_extended_id=False)


def recreate_vcan0() -> None:
    ip("add", "dev", CHANNEL, "type", "vcan")
    ip("set", CHANNEL, "mtu", "72", "up")


@pytest.fixture(scope="module")
def faults(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Faults]:
    work = tmp_path_factory.mktemp("faults")
    log = work / "ecu.log"
    result = Faults()
    command = [sys.executable, "-m", "ecu_runtime.cli.main", "run", "--interface", "socketcan"]
    ecu = start([*command, "--channel", CHANNEL, "--calibration", str(SHIPPED_CALIBRATION)], log)
    observer = None
    try:
        observer = Observer()
        result.marks["ecu_up"] = wait_or_explain(INJECTOR_CMD, log)
        time.sleep(1.5)  # silent: the warning comes after a second
        send_frames([error_frame() for _ in range(ERROR_FRAMES)])
        time.sleep(0.5)
        send_frames([frame(LAMBDA)])  # consumed (its checksum is wrong: counted, not taken)
        time.sleep(0.5)

        added = tc("add", "pfifo", "limit", "0")
        result.tc_error = added.stderr
        result.marks["queue_full"] = time.time()
        time.sleep(1.0)
        result.marks["draining"] = time.time()
        tc("del")
        result.marks["drained"] = time.time()
        time.sleep(1.0)

        observer.close()
        result.stamps.extend(observer.stamps)
        result.marks["deleting"] = time.time()
        ip("del", "dev", CHANNEL)
        time.sleep(1.0)
        recreate_vcan0()
        result.marks["recreated"] = time.time()
        observer = Observer()
        time.sleep(1.0)
        send_frames([frame(0x123), frame(LAMBDA)])  # 0x123 is not in the ECU's receive filter
        time.sleep(0.5)
        result.marks["sigterm"] = time.time()
        ecu.send_signal(signal.SIGTERM)
        result.returncode = ecu.wait(60)
    finally:
        if ecu.poll() is None:
            ecu.kill()
        if not Path("/sys/class/net", CHANNEL).exists():  # the suite after this one needs it
            recreate_vcan0()
        tc("del")
        if observer is not None:
            observer.close()
            result.stamps.extend(observer.stamps)
    result.ecu_log = [json.loads(line) for line in log.read_text().splitlines() if line.startswith("{")]
    yield result


def test_the_service_ends_cleanly_with_every_fault_in_its_summary(faults: Faults, report_figure) -> None:
    assert faults.returncode == 0
    watched = ("bus_silent", "bus_frames_back", "bus_error_frames", "bus_error", "bus_recovered", "bus_lost")
    for line in faults.ecu_log:
        if line["event"] in (*watched, "bus_reopened"):
            fields = {k: v for k, v in line.items() if k not in ("ts", "level", "logger", "msg")}
            report_figure(f"CAN faults: {line['ts']} {fields}")
    lines = [json.dumps(line, sort_keys=True) for line in faults.ecu_log]
    assert len(set(lines)) == len(lines), [
        line for line in lines if lines.count(line) > 1
    ]  # one event, one line
    timing = faults.summary["timing"]
    report_figure(
        f"CAN faults: ECU lateness p50 {timing['lateness_p50_ms']:.2f} ms, "
        f"p99 {timing['lateness_p99_ms']:.2f} ms, max {timing['lateness_max_ms']:.2f} ms, "
        f"overruns {timing['overruns']}; bus {faults.summary['bus']}"
    )
    assert faults.summary["task_faults"]["count"] == 0


def test_a_silent_bus_is_reported_and_error_frames_do_not_end_the_silence(faults: Faults) -> None:
    names = [
        line["event"]
        for line in faults.ecu_log
        if line["event"] in ("bus_silent", "bus_error_frames", "bus_frames_back")
    ]
    assert names[:3] == ["bus_silent", "bus_error_frames", "bus_frames_back"]
    assert faults.events("bus_silent")[0]["level"] == "warning"


def test_error_frames_are_counted_by_class_and_reported(faults: Faults) -> None:
    bus = faults.summary["bus"]
    assert bus["error_frames"] == ERROR_FRAMES
    assert bus["error_classes"] == {"controller": ERROR_FRAMES, "bus-off": ERROR_FRAMES}
    assert faults.summary["dispatch"]["error_frames"] == ERROR_FRAMES
    reported = faults.events("bus_error_frames")
    assert reported[0]["new"] >= 1 and sum(r["new"] for r in reported) <= ERROR_FRAMES


def test_a_full_transmit_queue_is_counted_and_the_next_release_sends_again(
    faults: Faults, report_figure
) -> None:
    assert not faults.tc_error, f"tc could not add the qdisc: {faults.tc_error}"
    full, draining, drained = (faults.marks[k] for k in ("queue_full", "draining", "drained"))
    stamps = sorted(faults.stamps)
    assert [t for t in stamps if full + GUEST_SLACK_S < t < draining] == []  # nothing got through
    first = next(t for t in stamps if t >= draining)
    report_figure(
        f"CAN faults: first INJECTOR_CMD {1e3 * (first - drained):.1f} ms after `tc qdisc del` returned "
        f"({1e3 * (drained - draining):.1f} ms after it started)"
    )
    assert first <= drained + PERIOD_S + GUEST_SLACK_S
    outages = [e["event"] for e in faults.ecu_log if e["event"] in ("bus_error", "bus_recovered")]
    assert outages[:2] == ["bus_error", "bus_recovered"]  # the first outage is the full queue's
    assert "No buffer space available" in faults.events("bus_error")[0]["error"]
    refused = faults.events("bus_recovered")[0]["send_errors"]
    assert refused >= 0.8 * (draining - full) / PERIOD_S * 1.25  # INJECTOR_CMD, and ECU_STATUS every 4th
    released = (faults.marks["sigterm"] - faults.marks["ecu_up"]) / PERIOD_S
    timing = faults.summary["timing"]
    assert timing["steps"] + timing["skipped_releases"] >= 0.95 * released  # the loop went on


def test_an_interface_deleted_and_recreated_is_reopened_with_its_filter(
    faults: Faults, report_figure
) -> None:
    recreated = faults.marks["recreated"]
    resumed = next(t for t in sorted(faults.stamps) if t >= recreated)
    report_figure(
        f"CAN faults: first INJECTOR_CMD {1e3 * (resumed - recreated):.1f} ms after vcan0 was re-created"
    )
    assert resumed <= recreated + (REOPEN_STEPS + 1) * PERIOD_S + GUEST_SLACK_S
    assert [e["event"] for e in faults.ecu_log if e["event"] in ("bus_lost", "bus_reopened")] == [
        "bus_lost",
        "bus_reopened",
    ]
    summary = faults.summary
    assert summary["bus"]["reopens"] == 1
    assert summary["dispatch"]["unknown_id"] == 0  # the kernel filter is back on the new socket
    assert summary["rx"]["LAMBDA"]["frames"] == 2  # one before the deletion, one after
