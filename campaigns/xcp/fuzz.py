"""XCP fuzzing of the slave in process: hostile command packets, every answer and every change judged.

The slave (`ecu_runtime.xcp.protocol.XcpSlave`) runs over a real calibration service (validation,
gain design, persistence with fsync, the audit log) in a directory of its own; its seed/key
back-off runs on a simulated clock that only the master's waits move, so a run is the same for
the same seed. The episodes of `campaigns.xcp.episodes` are its traffic. After every action the
judge (`campaigns.xcp.judge`) checks, as a master on the bus would see it:

* no exception escapes ``handle``, ``completions`` or ``on_event``;
* every packet is answered as XCP prescribes: silence only where the standard wants it (nothing
  while disconnected but CONNECT, the frames inside a block, a write answered once validated),
  otherwise positive or one ERR packet with a code of the standard; ERR_CMD_BUSY to everything
  but CONNECT while a write is validated; a locked resource or a packet cut short never answered
  positively;
* the calibration (the working page, the page the ECU uses, what is posted to the 25 ms task, the
  persisted file and the audit log) changes only by a write or page command made while
  calibration was unlocked, exactly as that command said, and only if it was not refused;
* DTOs are at most 8 bytes with a valid PID, and only come from lists the master started.

``run_campaign`` returns a :class:`campaigns.xcp.judge.FuzzReport`; the first violating input is
saved as a trace (`campaigns.xcp.actions`), shortened by `minimise`, and `replay` runs a saved
trace on a fresh slave (a regression test is ``assert not replay(load_trace(path)).violations``).
"""

from __future__ import annotations

import random
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from campaigns.xcp.actions import Action, Complete, save_trace
from campaigns.xcp.episodes import AddressBook, draw_episode
from campaigns.xcp.judge import FuzzReport, Judge
from ecu_runtime.calibration import Calibration
from ecu_runtime.can.contract import load_contract
from ecu_runtime.xcp.calibration_service import CalibrationService
from ecu_runtime.xcp.layout import CalibrationLayout
from ecu_runtime.xcp.mailbox import CalibrationMailbox
from ecu_runtime.xcp.measurements import measurement_registry
from ecu_runtime.xcp.persistence import AuditLog, CalibrationStore
from ecu_runtime.xcp.protocol import XcpSlave
from ecu_runtime.xcp.security import SeedKeyGuard

SECRET = bytes.fromhex("5ec2e7f00dcafe0123456789abcdef00112233445566778899aabbccddeeff01")
"""The key file's secret of the slave under test (the master knows it: it is the calibrator)."""


class SimulatedTime:
    """The back-off clock: moves only when the master waits."""

    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


@dataclass
class FuzzTarget:
    """The slave under test, its calibration service and files, and what its A2L tells a master."""

    reference: Calibration
    book: AddressBook
    mailbox: CalibrationMailbox
    service: CalibrationService
    slave: XcpSlave
    store: CalibrationStore
    audit: AuditLog
    clock: SimulatedTime
    secret: bytes

    @classmethod
    def build(cls, reference: Calibration, directory: Path, seed: int, secret: bytes = SECRET) -> FuzzTarget:
        layout = CalibrationLayout.from_calibration(reference)
        registry = measurement_registry(layout, load_contract())
        mailbox = CalibrationMailbox()
        store = CalibrationStore(directory / "working.toml")
        audit = AuditLog(directory / "calibration-log.jsonl")
        service = CalibrationService(reference, reference, layout, mailbox, store, audit)
        clock = SimulatedTime()
        guard = SeedKeyGuard(secret, clock=clock, random_bytes=random.Random(seed).randbytes)
        slave = XcpSlave(layout, service, registry, guard, peer="fuzz")
        book = AddressBook.of(layout, reference, registry, slave.info)
        return cls(reference, book, mailbox, service, slave, store, audit, clock, secret)

    def close(self) -> None:
        self.service.close()


def run_campaign(
    reference: Calibration,
    ctos: int,
    seed: int,
    directory: Path,
    trace_path: Path | None = None,
    minimise_s: float = 60.0,
) -> FuzzReport:
    """Draw episodes until ``ctos`` packets were sent; the first violating input goes to ``trace_path``."""
    rng = random.Random(seed)
    target = FuzzTarget.build(reference, directory / "slave", seed)
    judge = Judge(target)
    done: list[Action] = []
    first_violation: list[Action] | None = None
    started = time.perf_counter()
    try:
        while judge.report.ctos < ctos:
            kind, actions = draw_episode(rng, target.book)
            judge.report.episodes[kind] += 1
            for action in actions:
                before = judge.report.violation_count
                judge.act(action)
                done.append(action)
                if first_violation is None and judge.report.violation_count > before:
                    first_violation = list(done)
        judge.act(Complete())
        judge.finish()
    finally:
        target.close()
    report = judge.report
    report.seconds = time.perf_counter() - started
    if first_violation is not None and trace_path is not None:
        kind = next(iter(report.violations))
        shortened = minimise(
            first_violation, lambda a: kind in replay(reference, a, seed).violations, minimise_s
        )
        save_trace(trace_path, shortened)
        report.trace = trace_path
    return report


def replay(reference: Calibration, actions: Sequence[Action], seed: int = 0) -> FuzzReport:
    """The judge's report of ``actions`` run on a fresh slave (a saved trace, or part of one)."""
    with tempfile.TemporaryDirectory(prefix="xcp-replay-") as directory:
        target = FuzzTarget.build(reference, Path(directory), seed)
        judge = Judge(target)
        try:
            for action in actions:
                judge.act(action)
            judge.act(Complete())
            judge.finish()
        finally:
            target.close()
    return judge.report


def minimise(
    actions: list[Action], still_fails: Callable[[list[Action]], bool], budget_s: float
) -> list[Action]:
    """A shorter list that still fails: chunks removed while the failure stays (delta debugging)."""
    deadline = time.monotonic() + budget_s
    parts = 2
    while len(actions) >= 2 and time.monotonic() < deadline:
        size = -(-len(actions) // parts)
        for start in range(0, len(actions), size):
            candidate = actions[:start] + actions[start + size :]
            if candidate and still_fails(candidate):
                actions, parts = candidate, max(parts - 1, 2)
                break
        else:
            if parts >= len(actions):
                break
            parts = min(parts * 2, len(actions))
    return actions
