"""Power loss during calibration writes: SIGKILL at random points of persisted writes, then a restart.

A writer process does what the ECU's calibration worker does for an XCP write: the start-up rule
of `ecu-runtime run` (`XcpState.open`: the working file, else ``.prev``, else the shipped
calibration, each refusal said), then one validated, persisted and audited change after another
through `CalibrationService` (each writes `references.open_loop_lambda` and `regen_lambda`
together, values never written before). The campaign kills it with SIGKILL at a random moment,
mostly inside a write (the window follows the measured write time), and starts the next writer
on the same directory: that start is the restart judged. A share of the kills is aimed (``aimed``):
the writer stops itself just before or just after its first write renames the new file into
place and is killed stopped, so that both sides of the rename are hit in every campaign, however
fast or slow the machine's fsync makes the rest of a write. Writers are forked from the campaign's
process (call it from a process without other threads, as `bench/power_loss.py` is), so a kill
and restart cost milliseconds, not an interpreter start.

A SIGKILL loses no data the kernel has taken, so the campaign also does what a power cut does
beyond it, at random (``torn``, ``damage``): it leaves the start of an audit line without its
newline, as an append cut short, and it damages the working file or both files (a flipped byte),
as a failing medium would. Judged after each restart (`judge_restart`; `judge_audit` reads the
log the restart left once the writer after it is killed, so that no append is under way):

* the calibration it runs is the old one (the last acknowledged write's) or the new one (the
  write in flight), both parameters from the same write: never a mix, never anything else;
* the shipped calibration only with a message saying why, and a file refused only if the
  campaign damaged exactly that file (never one the store made bad by copying a damaged one);
* the audit log parses, but for the fragments the campaign left and the appends a kill cut short
  (a SIGKILL can stop a write(2) at a page boundary; each fragment reported, none glued onto the
  next entry), and no line names a value that was never written;
* every write in force, acknowledged or run by a restart, has an accepted line (at the time or
  resolved at start); none has one whose file was never in place, a restart resolves as accepted
  only the write it runs and as lost only one it does not, and no request stays pending (but the
  one the last kill interrupted) or gets two outcomes.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import random
import signal
import statistics
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from campaigns.violations import Violations
from ecu_runtime.calibration import load_calibration
from ecu_runtime.control.from_calibration import speed_design_parameters
from ecu_runtime.control.gain_table import GainTable
from ecu_runtime.xcp.calibration_service import CalibrationService
from ecu_runtime.xcp.mailbox import CalibrationMailbox
from ecu_runtime.xcp.persistence import ACCEPTED, PENDING, AuditLog
from ecu_runtime.xcp.runtime_hook import XcpState

PATHS = ("references.open_loop_lambda", "references.regen_lambda")
"""The parameters every write changes, together."""
SHORTEST_WINDOW_S = 0.03
"""The kill lands at least this long after a writer's start, at the most (a few fsyncs)."""
WINDOW_WRITES = 3.0
"""... or within this many median write times, if that is longer: the kills fall into the first
few writes of each writer, at any point of them."""
START_TIMEOUT_S = 60.0
FILE_IN_PLACE = ("file renamed, outcome line not written", "outcome line written, not answered")
"""The kill points at which the write in flight had its new file in place."""
AIMS = ("before the rename", "after the rename")
"""Where an aimed kill falls: the new file written and fsynced, or renamed into place."""

Values = tuple[float, ...]


def values_of(k: int) -> Values:
    """The values of the k-th write of a campaign: every write a pair never written before."""
    return (1.2 + 1e-5 * k, 0.95 + 1e-5 * k)


# -- the writer (runs in the killed processes) -----------------------------------------------------


def emit(events: Path, **event: object) -> None:
    """One line of the writer's record; a single write(2), so a kill leaves whole lines only."""
    fd = os.open(events, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, (json.dumps({"t": time.monotonic(), **event}) + "\n").encode())
    finally:
        os.close(fd)


def stop_at_the_rename(working: Path, after: bool) -> None:
    """This process stops itself (SIGSTOP) just before or after a rename onto ``working``: the
    campaign then kills it at exactly that point. Only in a forked writer, which dies stopped."""
    rename = os.replace

    def replace(source: str | os.PathLike[str], target: str | os.PathLike[str]) -> None:
        onto_working = Path(target) == working
        if onto_working and not after:
            os.kill(os.getpid(), signal.SIGSTOP)
        rename(source, target)
        if onto_working and after:
            os.kill(os.getpid(), signal.SIGSTOP)

    os.replace = replace


def writer(
    calibration_file: Path,
    state_dir: Path,
    events: Path,
    first: int,
    table: GainTable,
    aim: str | None = None,
) -> None:
    """Start as the ECU does, then write values_of(first), values_of(first + 1), ... until killed;
    ``aim`` (one of AIMS) stops it at that side of its first write's rename."""
    reference = load_calibration(calibration_file)
    state = XcpState.open(reference, calibration_file, state_dir)
    if aim is not None:
        stop_at_the_rename(state.store.path, after=aim == AIMS[1])
    emit(events, loaded=[state.working.references.open_loop_lambda, state.working.references.regen_lambda],
         messages=state.messages)  # fmt: skip
    service = CalibrationService(
        reference, state.working, state.layout, CalibrationMailbox(), state.store, state.audit
    )
    service.remember_table(state.working, table)  # the writes below keep the design
    k = first
    while True:
        emit(events, begin=k)
        outcome = service.submit_updates(dict(zip(PATHS, values_of(k), strict=True)), "power-loss campaign")
        emit(events, done=k, accepted=outcome.result().accepted)
        k += 1


# -- the campaign ------------------------------------------------------------------------------------


@dataclass
class History:
    """What the campaign knows of the writes: acknowledged, in flight, and every value written."""

    shipped: Values
    current: Values
    """The last acknowledged write's values (or what the last restart loaded, if none since)."""
    in_flight: Values | None = None
    acknowledged: list[Values] = field(default_factory=list)
    written: set[Values] = field(default_factory=set)
    run_at_restart: set[Values] = field(default_factory=set)
    """Writes a restart ran (so in force: each must have an accepted line)."""
    in_place: set[Values] = field(default_factory=set)
    """Writes in flight at a kill whose new file was in place (damage may have undone it since)."""
    damaged: dict[Path, str] = field(default_factory=dict)
    """Files the campaign damaged, with the SHA-256 of the damaged content."""
    fragments: int = 0
    """Audit-log fragments the campaign left or a kill cut short (each stays an unreadable line)."""
    audit_size: int = 0
    """The audit log's size when the campaign last looked at it (a fragment at its end that is
    older than the last writer is not that writer's)."""

    def old_or_new(self) -> tuple[Values, Values | None]:
        return self.current, self.in_flight


@dataclass
class PowerLossReport:
    kills: int = 0
    outcomes: Counter[str] = field(default_factory=Counter)
    """``old``, ``new``, ``refused-with-message``, ``corrupt``, ``default``."""
    kill_points: Counter[str] = field(default_factory=Counter)
    injected: Counter[str] = field(default_factory=Counter)
    write_times_s: list[float] = field(default_factory=list)
    longest_unfinished_s: float = 0.0
    """The longest a killed write had run: a lower bound of the write time while none finished."""
    audit_lines: int = 0
    audit_skipped: int = 0
    audit_cut_by_kills: int = 0
    """Appends a kill cut short (the rest of the fragments are injected)."""
    audit_outcomes: Counter[str] = field(default_factory=Counter)
    """The outcome lines of the last log judged: ``accepted``, ``accepted at start``, ``lost``, ..."""
    leftover_temporaries: int = 0
    violations: Violations = field(default_factory=Violations)
    seconds: float = 0.0


def classify(loaded: Values, messages: list[str], history: History) -> str:
    """The outcome of a restart that runs ``loaded`` after saying ``messages``."""
    old, new = history.old_or_new()
    if messages:
        return "refused-with-message" if loaded in history.written | {history.shipped} else "corrupt"
    if loaded == new:
        return "new"
    if loaded == old:
        return "old"
    return "default" if loaded == history.shipped else "corrupt"


def refused_files(messages: list[str]) -> list[Path]:
    """The files a start-up refused (each refusal is ``<file>: refused: <reason>``)."""
    return [Path(m.split(": refused: ", 1)[0]) for m in messages if ": refused: " in m]


def judge_restart(
    loaded: Values,
    messages: list[str],
    found: dict[Path, str | None],
    history: History,
    report: PowerLossReport,
) -> None:
    """What a restart runs and says (see the module doc), ``found`` the SHA-256 of each file before
    it started; the history then starts from ``loaded``."""
    outcome = classify(loaded, messages, history)
    report.outcomes[outcome] += 1
    if outcome in ("corrupt", "default"):
        report.violations.add(
            outcome, f"loaded {loaded}; old {history.current}, new {history.in_flight}, {messages}"
        )
    for path in refused_files(messages):
        if history.damaged.get(path) != found.get(path):
            report.violations.add(
                "refused", f"{path} was refused, but the campaign did not damage it: {messages}"
            )
    if messages and not any(m.startswith("using ") for m in messages):
        report.violations.add("silent", f"refusals without saying what is used instead: {messages}")
    if loaded in history.written:
        history.run_at_restart.add(loaded)
    history.current, history.in_flight = loaded, None


def judge_audit(audit: AuditLog, history: History, report: PowerLossReport) -> None:
    """The audit log after a restart: parseable but for the campaign's fragments, complete, true."""
    records = audit.read()
    report.audit_lines, report.audit_skipped = len(records.entries), len(records.skipped)
    if len(records.skipped) != history.fragments:
        report.violations.add(
            "audit log",
            f"{len(records.skipped)} unreadable lines, {history.fragments} cut by the campaign or a kill",
        )
    entries = records.entries
    report.audit_outcomes = Counter(outcome_kind(e) for e in entries if e["outcome"] != PENDING)
    accepted = {values_in(e) for e in entries if e["outcome"] == ACCEPTED}
    if not accepted <= history.written:
        report.violations.add("audit log", "an accepted line names values that were never written")
    in_force = [*history.acknowledged, *sorted(history.run_at_restart)]
    missing = [v for v in in_force if v not in accepted]
    if missing:
        report.violations.add("audit log", f"writes in force without an accepted line: {missing[:3]}")
    never_in_place = accepted - set(history.acknowledged) - history.run_at_restart - history.in_place
    if never_in_place:
        report.violations.add("audit log", f"accepted, never in place: {sorted(never_in_place)[:3]}")
    judge_resolutions(entries, history, report)


def judge_resolutions(entries: list[dict], history: History, report: PowerLossReport) -> None:
    """Each pending request closed by one outcome; those resolved at start true to what it ran."""
    at_start = [(e["outcome"], values_in(e)) for e in entries if e.get("resolved_at_start")]
    wrong = [
        (outcome, v) for outcome, v in at_start if (v in history.run_at_restart) != (outcome == ACCEPTED)
    ]
    if wrong:
        report.violations.add("audit log", f"resolved at start against what it runs: {wrong[:3]}")
    closed = Counter(e.get("request") for e in entries if e["outcome"] != PENDING)
    still_open = [e for e in entries if e["outcome"] == PENDING and not closed[e["request"]]]
    if still_open and still_open[-1] is entries[-1] and values_in(entries[-1]) == history.in_flight:
        still_open.pop()  # the request the last kill interrupted: the next restart resolves it
    if still_open:
        report.violations.add("audit log", f"requests left pending: {[values_in(e) for e in still_open[:3]]}")
    twice = [request for request, n in closed.items() if request is not None and n > 1]
    if twice:
        report.violations.add("audit log", f"requests with more than one outcome: {twice[:3]}")


def values_in(entry: dict) -> Values:
    return tuple(c["new"] for c in entry["changes"])


def outcome_kind(entry: dict) -> str:
    return f"{entry['outcome']} at start" if entry.get("resolved_at_start") else entry["outcome"]


def sha256_of(path: Path) -> str | None:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return None


def read_events(events: Path) -> list[dict]:
    """The writer's complete lines (one being written while this reads is left for later)."""
    text = events.read_text() if events.exists() else ""
    return [json.loads(line) for line in text.split("\n")[:-1]]


def kill_point(state: XcpState, history: History, pid: int) -> str:
    """Where the kill of writer ``pid`` landed, told from the files it left."""
    if history.in_flight is None:
        return "between writes"
    stored = state.store.load().calibration
    on_disk = None if stored is None else (stored.references.open_loop_lambda, stored.references.regen_lambda)
    entries = state.audit.read().entries
    if on_disk != history.in_flight:
        if not any(e["outcome"] == PENDING and values_in(e) == history.in_flight for e in entries):
            return "before the pending line"
        temporary = state.store.path.with_name(f".{state.store.path.name}.{pid}.tmp")
        return "temporary file written, not renamed" if temporary.exists() else "pending line written"
    if any(e["outcome"] == ACCEPTED and values_in(e) == history.in_flight for e in entries):
        return FILE_IN_PLACE[1]
    return FILE_IN_PLACE[0]


def note_kill(state: XcpState, history: History, pid: int, report: PowerLossReport) -> str:
    """The kill point; the write in flight remembered as in place if its file was, and an append
    the kill cut short counted as a fragment."""
    point = kill_point(state, history, pid)
    if point in FILE_IN_PLACE and history.in_flight is not None:
        history.in_place.add(history.in_flight)
    content = state.audit.path.read_bytes() if state.audit.path.exists() else b""
    if len(content) > history.audit_size and not content.endswith(b"\n"):
        history.fragments += 1
        report.audit_cut_by_kills += 1
    history.audit_size = len(content)
    return point


@dataclass
class Injection:
    """What a power cut does beyond a SIGKILL, with its probabilities per kill."""

    torn: float = 0.1
    """A fragment of an audit line left without its newline."""
    damage: float = 0.05
    """A flipped byte in the working file (its ``.prev`` too, in a fifth of these)."""

    def apply(self, rng: random.Random, state: XcpState, history: History, report: PowerLossReport) -> None:
        if rng.random() < self.torn and state.audit.path.exists() and state.audit.path.stat().st_size:
            cut_an_audit_line(rng, state.audit.path)
            history.fragments += 1
            history.audit_size = state.audit.path.stat().st_size
            report.injected["audit line cut short"] += 1
        if rng.random() < self.damage:
            targets = [state.store.path, state.store.previous] if rng.random() < 0.2 else [state.store.path]
            for path in filter(Path.exists, targets):
                flip_a_byte(rng, path)
                report.injected[f"damaged {path.name.split('.', 1)[1]}"] += 1
            for path in (state.store.path, state.store.previous):  # and what shares an inode with them
                if path.exists() and any(t.exists() and path.samefile(t) for t in targets):
                    history.damaged[path] = sha256_of(path) or ""


def cut_an_audit_line(rng: random.Random, audit: Path) -> None:
    """The start of an entry appended without the rest, as `AuditLog.record` would have begun it."""
    content = audit.read_bytes()
    entry = content.split(b"\n", 1)[0]  # the first line is always a whole entry
    fragment = entry[: rng.randrange(1, len(entry))]
    with open(audit, "ab") as file:
        file.write(fragment if content.endswith(b"\n") else b"\n" + fragment)


def flip_a_byte(rng: random.Random, path: Path) -> None:
    """A bit flipped in place (the file keeps its inode, so a hard link to it sees it too)."""
    with open(path, "r+b") as file:
        size = file.seek(0, os.SEEK_END)
        offset = rng.randrange(size)
        file.seek(offset)
        byte = file.read(1)[0]
        file.seek(offset)
        file.write(bytes((byte ^ 1 << rng.randrange(8),)))


def power_loss_campaign(
    calibration_file: Path,
    kills: int,
    seed: int,
    directory: Path,
    injection: Injection | None = None,
    aimed: float = 0.1,
) -> PowerLossReport:
    """``kills`` writers killed at random points of their writes (``aimed`` of them at one side of
    a rename), each restart judged."""
    injection = injection if injection is not None else Injection()
    rng = random.Random(seed)
    reference = load_calibration(calibration_file)
    state_dir = directory / "state"
    state = XcpState.open(reference, calibration_file, state_dir)
    shipped = (reference.references.open_loop_lambda, reference.references.regen_lambda)
    history = History(shipped, shipped)
    report = PowerLossReport()
    table = GainTable(speed_design_parameters(reference))
    started = time.monotonic()
    next_k = 0
    for number in range(kills + 1):
        events = directory / f"writer-{number}.jsonl"
        found = {path: sha256_of(path) for path in (state.store.path, state.store.previous)}
        aim = rng.choice(AIMS) if number < kills and rng.random() < aimed else None
        pid = start_writer(calibration_file, state_dir, events, next_k, table, aim)
        try:
            loaded = wait_for_line(events, pid)
            if number:  # every writer but the first starts after a kill: a restart
                judge_restart(tuple(loaded["loaded"]), loaded["messages"], found, history, report)
            if aim is not None:
                wait_until_stopped(pid)
            elif number < kills:
                time.sleep(rng.uniform(0.0, kill_window(report)))
        finally:
            with contextlib.suppress(ProcessLookupError, ChildProcessError):  # unless it died by itself
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
        next_k = max(next_k, follow(read_events(events), time.monotonic(), history, report) + 1)
        point = note_kill(state, history, pid, report)
        if number < kills:  # the last writer is killed only to end the campaign once its start is judged
            report.kills += 1
            report.kill_points[point] += 1
            injection.apply(rng, state, history, report)
        judge_audit(state.audit, history, report)
    report.leftover_temporaries = len(list(state_dir.glob(".*.tmp")))
    report.seconds = time.monotonic() - started
    return report


def start_writer(
    calibration_file: Path, state_dir: Path, events: Path, first: int, table: GainTable, aim: str | None
) -> int:
    """A writer forked from this process (which must have no other threads); its pid."""
    pid = os.fork()
    if pid:
        return pid
    try:
        writer(calibration_file, state_dir, events, first, table, aim)  # returns only by an exception
    finally:
        os._exit(1)


def wait_until_stopped(pid: int) -> None:
    """Until an aimed writer has stopped itself at the rename; an error if it exited instead."""
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        waited, status = os.waitpid(pid, os.WNOHANG | os.WUNTRACED)
        if waited and os.WIFSTOPPED(status):
            return
        if waited:
            raise RuntimeError("an aimed writer exited before its rename")
        time.sleep(0.001)
    raise RuntimeError(f"an aimed writer did not reach its rename within {START_TIMEOUT_S} s")


def kill_window(report: PowerLossReport) -> float:
    """A few median write times; while no write has finished (a disk whose fsync is slower than
    the shortest window), twice the longest a killed one had run, so that the window grows until
    kills fall after renames too."""
    times = report.write_times_s[-50:]
    if not times:
        return max(SHORTEST_WINDOW_S, 2.0 * report.longest_unfinished_s)
    return max(SHORTEST_WINDOW_S, WINDOW_WRITES * statistics.median(times))


def follow(events: list[dict], killed_at: float, history: History, report: PowerLossReport) -> int:
    """The killed writer's record into the history (``killed_at`` on the writer's clock); the last
    write number it began."""
    last = -1
    began: dict[int, float] = {}
    for event in events:
        if "begin" in event:
            last = event["begin"]
            began[last] = event["t"]
            history.in_flight = values_of(last)
            history.written.add(history.in_flight)
        elif "done" in event:
            report.write_times_s.append(event["t"] - began[event["done"]])
            if event["accepted"]:
                history.current = values_of(event["done"])
                history.acknowledged.append(history.current)
            history.in_flight = None
    if history.in_flight is not None and last in began:
        report.longest_unfinished_s = max(report.longest_unfinished_s, killed_at - began[last])
    return last


def wait_for_line(events: Path, pid: int) -> dict:
    """The writer's first line (what it loaded at start); an error if it died or took too long."""
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        lines = read_events(events)
        if lines:
            return lines[0]
        if os.waitpid(pid, os.WNOHANG) != (0, 0):
            raise RuntimeError("the writer exited before it loaded the calibration")
        time.sleep(0.001)
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGKILL)
    raise RuntimeError(f"the writer did not load the calibration within {START_TIMEOUT_S} s")
