"""Power loss of real `ecu-runtime run` processes taking XCP writes: SIGKILL mid-write, restart, judge.

The same judge as `campaigns.power_loss.writes`, but the victim is the deployable service itself on a
SocketCAN bus (the VM suite's vcan0, or any vcan box), with a key file and a state directory,
and the writes come over XCP from a master on the bus (`CanMaster`: CONNECT, seed & key, one
DOWNLOAD block of `references.open_loop_lambda` and `regen_lambda` together). What a restart
runs is read back over XCP from its working page before any write; what it said is the
`calibration_refused` lines of its log, and its `calibration_recovered` lines must be the audit
entries by which its start resolved a write the kill interrupted.

A Python start costs 15-35 s in the emulated guest, so the victims are forked from this process
once it has imported everything (it must have no other threads): each runs
``ecu_runtime.cli.main.main(["run", ...])`` in a process group of its own, and the kill is a
SIGKILL of that group (the service and the gain-design process it spawns: the whole ECU loses
power). Each victim takes a few acknowledged writes, then one more that is killed at a random
moment within the time a write takes to be answered; once kills have landed both before the
service began to persist a write and after it had finished, most kills are drawn between those
two delays, so they fall into the persistence itself (a few milliseconds of a round trip of tens).
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import signal
import statistics
import struct
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from campaigns.power_loss.writes import (
    PATHS,
    History,
    Injection,
    PowerLossReport,
    judge_audit,
    judge_restart,
    note_kill,
    sha256_of,
    values_of,
)
from campaigns.xcp.can_master import CanMaster
from campaigns.xcp.packets import is_positive, packet, unlock
from ecu_runtime.calibration import load_calibration
from ecu_runtime.can.bus import BusConfig, open_bus
from ecu_runtime.cli.main import main as ecu_runtime
from ecu_runtime.xcp.can_transport import DEFAULT_IDS
from ecu_runtime.xcp.constants import Cmd, Resource
from ecu_runtime.xcp.runtime_hook import XcpState

SECRET = bytes(range(16, 48))
START_TIMEOUT_S = 240.0
"""Until a victim answers CONNECT (seconds in the emulated guest)."""
ANSWER_TIMEOUT_S = 30.0
"""Until a write is answered."""
QUIET_AFTER_START_S = 0.3
"""After the first answered CONNECT, until no late answer comes: the CONNECTs sent while the ECU was
starting wait in its socket and are all answered once its loop runs; one taken as the answer to a
later request made the first UPLOAD of a slow start fail."""
FIRST_WINDOW_S = 0.5
"""The kill window before a write was timed."""
ACKNOWLEDGED_WRITES = (0, 1, 2)
"""How many writes a victim gets answered before the one it is killed in (drawn)."""
AIMED = 0.7
"""Share of the kills drawn between the latest delay that landed before the persistence and the
earliest that landed after it."""
BEFORE, AFTER = "before the pending line", "outcome line written, not answered"


@dataclass(frozen=True)
class Victim:
    """One `ecu-runtime run` process group, its log, and the master talking to it."""

    pid: int
    log: Path
    master: CanMaster

    def lines(self, event: str) -> list[dict]:
        text = self.log.read_text(errors="replace") if self.log.exists() else ""
        return [
            e
            for line in text.splitlines()
            if line.startswith("{") and (e := json.loads(line))["event"] == event
        ]

    def kill(self) -> bool:
        """SIGKILL the group; whether the answer to the last write had reached the bus before."""
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.pid, signal.SIGKILL)
        with contextlib.suppress(ChildProcessError):  # already reaped, if it exited by itself
            os.waitpid(self.pid, 0)
        answer = self.master.answer(0.0)
        self.master.bus.shutdown()
        return answer is not None and is_positive(answer)


def run_args(
    calibration_file: Path, key_file: Path, state_dir: Path, interface: str, channel: str
) -> list[str]:
    return ["run", "--interface", interface, "--channel", channel, "--calibration", str(calibration_file),
            "--xcp-key-file", str(key_file), "--xcp-state-dir", str(state_dir)]  # fmt: skip


def start_victim(args: list[str], log: Path, interface: str, channel: str) -> Victim:
    """`ecu-runtime run` forked into a process group of its own, logging to ``log``."""
    pid = os.fork()
    if pid == 0:
        status = 1
        try:
            os.setpgid(0, 0)
            fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(fd, 1)
            os.dup2(fd, 2)
            status = ecu_runtime(args)
        finally:
            os._exit(status)
    with contextlib.suppress(PermissionError, ProcessLookupError):  # the child may have done it first
        os.setpgid(pid, pid)
    bus = open_bus(BusConfig(interface, channel, receive_ids=(DEFAULT_IDS.response,)))
    return Victim(pid, log, CanMaster(bus, timeout_s=1.0))


def wait_until_answering(victim: Victim) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if victim.master.ok(packet(Cmd.CONNECT, 0)):
            while victim.master.answer(QUIET_AFTER_START_S) is not None:
                pass
            return
        if os.waitpid(victim.pid, os.WNOHANG) != (0, 0):
            raise RuntimeError(f"ecu-runtime run exited before it answered XCP: {tail(victim.log)}")
    raise RuntimeError(f"ecu-runtime run did not answer XCP within {START_TIMEOUT_S} s: {tail(victim.log)}")


def tail(log: Path, lines: int = 15) -> str:
    return "\n".join(log.read_text(errors="replace").splitlines()[-lines:]) if log.exists() else "(no log)"


def process_campaign(
    calibration_file: Path,
    kills: int,
    seed: int,
    directory: Path,
    interface: str = "socketcan",
    channel: str = "vcan0",
    injection: Injection | None = None,
) -> PowerLossReport:
    """``kills`` `ecu-runtime run` processes killed during an XCP write, each restart judged."""
    campaign = ProcessCampaign(calibration_file, seed, directory, interface, channel)
    return campaign.run(kills, injection if injection is not None else Injection())


class ProcessCampaign:
    """The victims' shared state directory and what the master knows of the writes."""

    def __init__(
        self, calibration_file: Path, seed: int, directory: Path, interface: str, channel: str
    ) -> None:
        self.rng = random.Random(seed)
        self.directory = directory
        self.interface, self.channel = interface, channel
        reference = load_calibration(calibration_file)
        key_file = directory / "xcp.key"
        key_file.write_text(SECRET.hex())
        self.state = XcpState.open(reference, calibration_file, directory / "state")
        self.address = self.state.layout.by_path[PATHS[0]].address
        assert self.state.layout.by_path[PATHS[1]].address == self.address + 8, "the two must be neighbours"
        shipped = (reference.references.open_loop_lambda, reference.references.regen_lambda)
        self.history, self.report = History(shipped, shipped), PowerLossReport()
        self.args = run_args(calibration_file, key_file, directory / "state", interface, channel)
        self.landed: list[tuple[float, str]] = []
        """(kill delay, where it landed) of every kill."""
        self.next_write = 0

    def run(self, kills: int, injection: Injection) -> PowerLossReport:
        started, report, state = time.monotonic(), self.report, self.state
        for number in range(kills + 1):
            found = {path: sha256_of(path) for path in (state.store.path, state.store.previous)}
            lines_before = len(state.audit.read().entries)
            victim = start_victim(
                self.args, self.directory / f"ecu-{number}.log", self.interface, self.channel
            )
            try:
                self.judge_start(victim, found, restart=number > 0)
                self.judge_recovery_logged(victim, lines_before)
                if number == kills:
                    break
                delay = self.write_until_killed(victim)
            finally:
                answered = victim.kill()
            report.kills += 1
            self.killed_in_flight(answered)
            self.landed.append((delay, note_kill(state, self.history, victim.pid, report)))
            report.kill_points[self.landed[-1][1]] += 1
            injection.apply(self.rng, state, self.history, report)
            judge_audit(state.audit, self.history, report)
            print(f"kill {report.kills}: {dict(report.outcomes)}", file=sys.stderr, flush=True)
        judge_audit(state.audit, self.history, report)  # the last restart's
        report.leftover_temporaries = len(list(state.store.path.parent.glob(".*.tmp")))
        report.seconds = time.monotonic() - started
        return report

    def judge_start(self, victim: Victim, found: dict[Path, str | None], restart: bool) -> None:
        """What the started service runs (read over XCP before any write) and what it said."""
        wait_until_answering(victim)
        data = victim.master.read(self.address, 16)
        if data is None:
            raise RuntimeError(f"the started ECU did not answer an UPLOAD: {tail(victim.log)}")
        if restart:
            messages = [e["msg"] for e in victim.lines("calibration_refused")]
            judge_restart(struct.unpack("<dd", data), messages, found, self.history, self.report)

    def judge_recovery_logged(self, victim: Victim, lines_before: int) -> None:
        """The start logs every audit entry by which it resolved an interrupted write."""
        started = self.state.audit.read().entries[lines_before:]
        resolved = [(e["request"], e["outcome"]) for e in started if e.get("resolved_at_start")]
        logged = [(e.get("request"), e.get("outcome")) for e in victim.lines("calibration_recovered")]
        if resolved != logged:
            self.report.violations.add("start log", f"resolved {resolved}, logged {logged}")

    def write_until_killed(self, victim: Victim) -> float:
        """Unlock, a few answered writes, one more sent; the delay after which it is killed (slept)."""
        if unlock(victim.master.request, Resource.CAL_PAG, SECRET) is None:
            raise RuntimeError(f"the ECU refused the key: {tail(victim.log)}")
        for _ in range(self.rng.choice(ACKNOWLEDGED_WRITES)):
            sent = time.monotonic()
            self.send_write(victim.master)
            answer = victim.master.answer(ANSWER_TIMEOUT_S)
            if answer is None or not is_positive(answer):
                raise RuntimeError(f"a valid write was answered {answer!r}: {tail(victim.log)}")
            self.report.write_times_s.append(time.monotonic() - sent)
            self.killed_in_flight(answered=True)
        delay = kill_delay(self.rng, self.report.write_times_s, self.landed)
        self.send_write(victim.master)
        time.sleep(delay)
        return delay

    def send_write(self, master: CanMaster) -> None:
        history = self.history
        history.in_flight = values_of(self.next_write)
        history.written.add(history.in_flight)
        if not master.start_write(self.address, struct.pack("<dd", *history.in_flight)):
            raise RuntimeError("SET_MTA was not answered")

    def killed_in_flight(self, answered: bool) -> None:
        """The write in flight is over: acknowledged (its values are the old ones now) or not."""
        history = self.history
        if answered:
            history.current, history.in_flight = values_of(self.next_write), None
            history.acknowledged.append(history.current)
        self.next_write += 1


def kill_delay(rng: random.Random, round_trips: list[float], landed: list[tuple[float, str]]) -> float:
    """How long after sending a write to kill (see the module doc)."""
    before = [delay for delay, point in landed if point == BEFORE]
    after = [delay for delay, point in landed if point == AFTER]
    if before and after and rng.random() < AIMED:
        return rng.uniform(*sorted((max(before), min(after))))
    window = 1.5 * statistics.median(round_trips[-20:]) if round_trips else FIRST_WINDOW_S
    return rng.uniform(0.0, window)
