"""The judge of the XCP fuzzing campaign: runs each action on the slave and checks what came back.

It keeps what a master knows from the answers it got (connected, which resources it unlocked, the
write it is assembling, the command whose answer is outstanding, whether it started DAQ) and
holds the slave to XCP and to the calibration rules with that knowledge only (see
`campaigns.xcp.fuzz` for the list). Every breach is counted by kind, with the first few
described; the campaign needs none.
"""

from __future__ import annotations

import time
import traceback
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from campaigns.violations import Violations
from campaigns.xcp.actions import Action, Complete, Event, Send, Unlock, Wait
from campaigns.xcp.packets import (
    LAYOUTS,
    answer_kind,
    error_code,
    fixed_length,
    is_positive,
    request_seed,
    send_key,
    unlock,
)
from ecu_runtime.xcp.constants import (
    DOWNLOAD_BYTES_PER_FRAME,
    MAX_CTO,
    MAX_DTO,
    PID_ERR,
    PID_MAX_DAQ,
    Cmd,
    Err,
    Resource,
)
from ecu_runtime.xcp.layout import CalibrationLayout, ValueEncodingError
from ecu_runtime.xcp.memory import WORKING_PAGE
from ecu_runtime.xcp.protocol import CAL_PAG_COMMANDS, DAQ_COMMANDS, PAGE_MODE_ECU

if TYPE_CHECKING:
    from campaigns.xcp.fuzz import FuzzTarget

ANSWER_TIMEOUT_S = 60.0
"""Longest a deferred answer may take (a gain redesign takes ~0.1 s)."""
WRITE_COMMANDS = frozenset({Cmd.DOWNLOAD, Cmd.DOWNLOAD_NEXT})


@dataclass
class FuzzReport:
    """What a campaign sent and saw; ``violations`` must stay empty."""

    ctos: int = 0
    episodes: Counter[str] = field(default_factory=Counter)
    answers: Counter[str] = field(default_factory=Counter)
    """Immediate answers by kind (``positive``, ``ERR_<name>``) and the silences by reason."""
    deferred: Counter[str] = field(default_factory=Counter)
    """Answers of deferred commands (writes, page commands) by kind."""
    violations: Violations = field(default_factory=Violations)
    accepted_changes: int = 0
    """Changes of the working page, each explained by a write or page copy."""
    page_switches: int = 0
    posted: int = 0
    """Calibrations handed to the 25 ms task (the mailbox)."""
    audit_lines: int = 0
    dtos: int = 0
    seconds: float = 0.0
    trace: Path | None = None

    @property
    def violation_count(self) -> int:
        return self.violations.total()

    @property
    def exceptions(self) -> int:
        return self.violations["exception"]

    @property
    def unexplained_changes(self) -> int:
        return sum(n for kind, n in self.violations.items() if kind.startswith("calibration"))


@dataclass
class Outstanding:
    """A command answered later: the working page and ECU page it would leave, and under which lock."""

    command: int
    image: bytes | None
    page: int | None
    unlocked: bool
    image_before: bytes
    applied: bool = False


class Judge:
    """Runs actions on the target's slave and holds every answer and change to the rules."""

    def __init__(self, target: FuzzTarget) -> None:
        self.target = target
        self.report = FuzzReport()
        self.layout = target.book.layout
        self.connected = False
        self.cal_unlocked = False
        self.daq_unlocked = False
        self.daq_started = False
        self.run: tuple[int, bytearray] | None = None
        """The write being assembled: its start address and the bytes the slave took so far."""
        self.outstanding: Outstanding | None = None
        self.orphans: list[Outstanding] = []
        """Writes whose answer a CONNECT dropped; they may still take effect."""
        self.working = target.service.working
        self.image = self.layout.encode(self.working)
        self.page = target.service.ecu_page
        self.event_time_s = 0.0

    # -- actions -----------------------------------------------------------------------------

    def act(self, action: Action) -> None:
        match action:
            case Send(cto):
                self.send(cto)
            case Unlock(resource, wrong):
                self.unlock(resource, wrong)
            case Complete():
                self.complete()
            case Event(channel):
                self.event(channel)
            case Wait(seconds):
                self.target.clock.now_s += seconds
        self.check_calibration()

    def send(self, cto: bytes) -> list[bytes]:
        """One packet to the slave, its answer judged and learnt from."""
        self.report.ctos += 1
        slave = self.target.slave
        mta = slave.mta
        try:
            answers = slave.handle(cto)
        except Exception:
            self.violation("exception", f"handle({cto.hex()}): {traceback.format_exc(limit=-3)}")
            return []
        self.judge(cto, answers)
        self.learn(cto, answers, mta)
        return answers

    def unlock(self, resource: Resource, wrong: bool) -> None:
        if not wrong:
            unlock(self.send, resource, self.target.secret)
            return
        if request_seed(self.send, resource):
            send_key(self.send, bytes(8))  # whatever the seed, eight zero bytes are a wrong key

    def complete(self) -> None:
        """The deferred answer, if one is outstanding; then the check of what it did."""
        pending = self.outstanding
        if pending is None:
            return
        deadline = time.monotonic() + ANSWER_TIMEOUT_S
        answers: list[bytes] = []
        while not answers and time.monotonic() < deadline:
            try:
                answers = self.target.slave.completions()
            except Exception:
                self.violation("exception", f"completions(): {traceback.format_exc(limit=-3)}")
                return
            if not answers:
                time.sleep(0.0005)
        self.check_calibration()  # the change it made, explained while it is still outstanding
        self.outstanding = None
        if len(answers) != 1:
            self.violation("deferred answer", f"command {pending.command:#04x}: {len(answers)} packets")
            return
        kind = answer_kind(answers[0])
        self.report.deferred[kind] += 1
        changes = pending.image is not None and not same_values(
            self.layout, pending.image_before, pending.image
        )
        if kind == "positive" and changes and not pending.applied:
            self.violation("calibration: acknowledged write not in effect", f"command {pending.command:#04x}")
        if kind != "positive" and pending.applied:
            self.violation("calibration: refused write in effect", f"{kind} to {pending.command:#04x}")
        if kind == "malformed":
            self.violation("answer", f"deferred answer {answers[0].hex()}")

    def event(self, channel: int) -> None:
        self.event_time_s += 0.025
        try:
            dtos = self.target.slave.on_event(channel, self.event_time_s)
        except Exception:
            self.violation("exception", f"on_event({channel}): {traceback.format_exc(limit=-3)}")
            return
        self.report.dtos += len(dtos)
        if dtos and not self.daq_started:
            self.violation("DTO", f"{len(dtos)} DTOs on event {channel} without a started DAQ list")
        for dto in dtos:
            if not 1 <= len(dto) <= MAX_DTO or dto[0] > PID_MAX_DAQ:
                self.violation("DTO", f"event {channel}: DTO {dto.hex()} ({len(dto)} bytes)")

    def finish(self) -> None:
        """After the last action: every write done, then the files checked against the slave."""
        self.barrier()
        service, store = self.target.service, self.target.store
        entries = self.target.audit.read()
        self.report.audit_lines = len(entries.entries)
        for line in entries.skipped:
            self.violation("audit log", f"unreadable line: {line}")
        accepted = sum(e["outcome"] == "accepted" for e in entries.entries)
        if accepted != self.report.accepted_changes:
            self.violation(
                "audit log",
                f"{accepted} accepted lines for {self.report.accepted_changes} changes of the page",
            )
        loaded = store.load().calibration
        expected = service.working if self.report.accepted_changes else None
        if loaded != expected:
            self.violation("calibration: persisted file", "the file does not hold the working page")

    # -- rules -------------------------------------------------------------------------------

    def judge(self, cto: bytes, answers: list[bytes]) -> None:
        """Is ``answers`` what XCP prescribes for ``cto``, given what the master knows?"""
        problem = self.answer_problem(cto, answers)
        for answer in answers:
            self.report.answers[answer_kind(answer)] += 1
        if problem is not None:
            self.violation("answer", f"{cto.hex()} -> {[a.hex() for a in answers]}: {problem}")

    def answer_problem(self, cto: bytes, answers: list[bytes]) -> str | None:
        expected = self.prescribed(cto)
        if expected is not None:
            return None if answers == expected else f"must be {[a.hex() for a in expected]}"
        if not answers:
            return self.silence_problem(cto)
        return self.packet_problem(cto, answers)

    def prescribed(self, cto: bytes) -> list[bytes] | None:
        """The one answer XCP allows whatever the command says, or None if it depends on it."""
        if not cto or (not self.connected and cto[0] != Cmd.CONNECT):
            self.report.answers["silent: disconnected or empty"] += 1
            return []
        if len(cto) > MAX_CTO:
            return [bytes((PID_ERR, Err.CMD_SYNTAX))] if self.connected else []
        if self.outstanding is not None and cto[0] != Cmd.CONNECT:
            return [bytes((PID_ERR, Err.CMD_BUSY))]
        return None

    def packet_problem(self, cto: bytes, answers: list[bytes]) -> str | None:
        """What is wrong with the answer packets of a command the slave had to dispatch."""
        command, positive = cto[0], is_positive(answers[0])
        short = command in LAYOUTS and command != Cmd.CONNECT and len(cto) < fixed_length(Cmd(command))
        rules = (
            (
                any(answer_kind(a) == "malformed" or len(a) > MAX_CTO for a in answers),
                "not a positive or an ERR packet of at most 8 bytes",
            ),
            (
                len(answers) > 1 and not (command == Cmd.UPLOAD and all(map(is_positive, answers))),
                "several packets",
            ),
            (
                positive and command in CAL_PAG_COMMANDS and not self.cal_unlocked,
                "accepted while CAL/PAG is locked",
            ),
            (positive and command in DAQ_COMMANDS and not self.daq_unlocked, "accepted while DAQ is locked"),
            (positive and short, "accepted although shorter than its command's layout"),
            (
                positive and command == Cmd.GET_STATUS and answers[0][2:3] != bytes((self.protection,)),
                f"GET_STATUS protection is not {self.protection:#04x}, what the master unlocked",
            ),
        )
        return next((message for broken, message in rules if broken), None)

    def silence_problem(self, cto: bytes) -> str | None:
        """No answer at all: a frame inside a block, or a command answered once validated."""
        command = cto[0]
        busy = self.target.slave.busy
        if command in WRITE_COMMANDS and len(cto) > 1 and cto[1] > DOWNLOAD_BYTES_PER_FRAME and not busy:
            self.report.answers["silent: inside a block"] += 1
            return None if self.cal_unlocked else "block accepted while locked"
        deferrable = command in (*WRITE_COMMANDS, Cmd.SET_CAL_PAGE, Cmd.COPY_CAL_PAGE)
        if busy and deferrable:
            self.report.answers["silent: deferred"] += 1
            return None if self.cal_unlocked else "write deferred while locked"
        return "unanswered"

    @property
    def protection(self) -> int:
        return (0 if self.cal_unlocked else Resource.CAL_PAG) | (0 if self.daq_unlocked else Resource.DAQ)

    # -- what the master learns --------------------------------------------------------------

    def learn(self, cto: bytes, answers: list[bytes], mta: int) -> None:
        if not cto:
            return
        command = cto[0]
        positive = bool(answers) and is_positive(answers[0])
        dispatched = self.connected and len(cto) <= MAX_CTO and self.outstanding is None
        if command == Cmd.CONNECT and positive:
            if self.outstanding is not None:
                self.orphans.append(self.outstanding)
                self.outstanding = None
                self.barrier()
            self.session_ended()
            self.connected = True
            return
        if not dispatched:
            return
        if command in WRITE_COMMANDS:
            self.learn_write(cto, answers, mta)
        else:
            self.run = None
        if command == Cmd.DISCONNECT and positive:
            self.session_ended()
        elif command == Cmd.UNLOCK and positive and len(answers[0]) > 1:
            self.cal_unlocked = not answers[0][1] & Resource.CAL_PAG
            self.daq_unlocked = not answers[0][1] & Resource.DAQ
        elif command == Cmd.UNLOCK and answers and error_code(answers[0]) == Err.ACCESS_LOCKED:
            self.session_ended()  # a wrong key ends the session
        elif command in (Cmd.START_STOP_DAQ_LIST, Cmd.START_STOP_SYNCH) and positive and cto[1:2] == b"\x01":
            self.daq_started = True
        elif not answers and command in (Cmd.SET_CAL_PAGE, Cmd.COPY_CAL_PAGE) and self.target.slave.busy:
            self.defer_page_command(cto)

    def learn_write(self, cto: bytes, answers: list[bytes], mta: int) -> None:
        """The bytes a DOWNLOAD(_NEXT) put into the write being assembled, and its submission."""
        if answers and not is_positive(answers[0]):
            self.run = None
            return
        data = cto[2 : 2 + min(cto[1], DOWNLOAD_BYTES_PER_FRAME)]
        if self.run is None or self.run[0] + len(self.run[1]) != mta:
            self.run = (mta, bytearray())
        self.run[1].extend(data)
        if answers or not self.target.slave.busy:
            return
        start, written = self.run
        image = bytearray(self.image)
        offset = start - self.layout.base
        image[offset : offset + len(written)] = written
        self.outstanding = Outstanding(cto[0], bytes(image), None, self.cal_unlocked, self.image)
        self.run = None

    def defer_page_command(self, cto: bytes) -> None:
        if cto[0] == Cmd.COPY_CAL_PAGE:
            image = self.layout.encode(self.target.reference)
            self.outstanding = Outstanding(cto[0], image, None, self.cal_unlocked, self.image)
        elif cto[1] & PAGE_MODE_ECU:
            self.outstanding = Outstanding(cto[0], None, cto[3], self.cal_unlocked, self.image)

    def session_ended(self) -> None:
        self.connected = self.cal_unlocked = self.daq_unlocked = self.daq_started = False
        self.run = None

    # -- the calibration ---------------------------------------------------------------------

    def barrier(self) -> None:
        """Wait until the calibration worker has done everything submitted (an empty change)."""
        self.target.service.submit_updates({}, "campaign barrier").result(timeout=ANSWER_TIMEOUT_S)
        self.check_calibration()
        self.orphans.clear()

    def check_calibration(self) -> None:
        """Any change of the working page or the ECU's page must be one a command asked for."""
        service = self.target.service
        working, page = service.working, service.ecu_page
        candidates = [c for c in (self.outstanding, *self.orphans) if c is not None]
        if working is not self.working:
            image = self.layout.encode(working)
            if image != self.image:
                matching = [
                    c for c in candidates if c.image is not None and same_values(self.layout, c.image, image)
                ]
                self.explain(image, matching)
            self.working, self.image = working, image
        if page != self.page:
            self.report.page_switches += 1
            if not [c for c in candidates if c.page == page and c.unlocked]:
                self.violation("calibration: ECU page", f"page {self.page} -> {page} without a command")
            self.page = page
        self.check_posted()

    def explain(self, image: bytes, matching: list[Outstanding]) -> None:
        changed = [p.path for p in self.layout.changed(self.image, image)]
        if not matching:
            self.violation(
                "calibration: unexplained change", f"{changed} changed without a write that said so"
            )
            return
        matching[0].applied = True
        self.report.accepted_changes += 1
        if not matching[0].unlocked:
            self.violation("calibration: change while locked", f"{changed}")
        read_only = [path for path in changed if self.layout.by_path[path].read_only_reason]
        if read_only:
            self.violation("calibration: read-only parameter changed", f"{read_only}")
        if not self.orphans:
            loaded = self.target.store.load().calibration
            if loaded != self.target.service.working:
                self.violation("calibration: persisted file", f"after {changed}: not the working page")

    def check_posted(self) -> None:
        """What the 25 ms task would take: the calibration of the page the ECU uses, nothing else."""
        posted = self.target.mailbox.take_pending()
        if posted is None:
            return
        self.report.posted += 1
        service = self.target.service
        expected = service.working if service.ecu_page == WORKING_PAGE else service.reference
        if posted.calibration is not expected:
            self.violation("calibration: posted", "the 25 ms task was handed another calibration")

    def violation(self, kind: str, detail: str) -> None:
        self.report.violations.add(kind, detail)


def same_values(layout: CalibrationLayout, a: bytes, b: bytes) -> bool:
    """Whether two images of the segment hold equal values (-0.0 and 0.0 are equal; bytes that do
    not decode, e.g. an unknown choice code, are a difference)."""
    try:
        return all(
            p.decode(a[p.address - layout.base : p.end - layout.base])
            == p.decode(b[p.address - layout.base : p.end - layout.base])
            for p in layout.changed(a, b)
        )
    except ValueEncodingError:
        return False
