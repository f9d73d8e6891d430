"""Power loss during calibration writes, short and seeded: the campaign command (40 SIGKILLs of a
writer, power-cut effects injected often), its judge on crafted histories and audit logs, and what
`ecu-runtime run` says and uses when both persisted files are refused or a write was interrupted."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from campaigns.power_loss.writes import (
    PATHS,
    History,
    PowerLossReport,
    classify,
    follow,
    judge_audit,
    judge_restart,
    kill_window,
    note_kill,
    values_of,
)
from ecu_runtime.calibration import load_calibration, with_updates
from ecu_runtime.cli.main import main
from ecu_runtime.xcp.persistence import AuditLog, CalibrationStore, LoadResult, calibration_digest
from ecu_runtime.xcp.runtime_hook import XcpState
from tests.conftest import ROOT, SHIPPED

SHIPPED_VALUES = (1.3, 1.0)


def test_the_campaign_command_holds_every_invariant():
    done = subprocess.run(
        [sys.executable, "bench/power_loss.py", "--kills", "40", "--seed", "3",
         "--torn", "0.3", "--damage", "0.3", "--aimed", "0.25", "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:] + done.stdout[-2000:]
    figures = json.loads(done.stdout)
    assert figures["violations"] == {}
    assert figures["kills"] == 40
    outcomes = figures["outcomes"]
    assert outcomes["corrupt"] == outcomes["default"] == 0
    assert sum(outcomes.values()) == 40
    assert outcomes["old"] > 0 and outcomes["new"] > 0  # kills before and after the rename
    points = figures["kill_points"]  # the aimed kills hit both sides of it on any machine
    assert points["temporary file written, not renamed"] > 0
    assert points["file renamed, outcome line not written"] > 0
    assert outcomes["refused-with-message"] > 0 and figures["injected"]["damaged working.toml"] > 0
    injected = figures["injected"]["audit line cut short"]
    assert figures["audit_lines_skipped"] == injected + figures["audit_lines_cut_by_kills"] and injected > 0
    assert len(figures["kill_points"]) >= 3
    resolved = figures["audit_outcomes"]  # kills between a pending line and its outcome, resolved
    assert resolved.get("accepted at start", 0) + resolved.get("lost at start", 0) > 0


def test_the_kill_window_grows_while_no_write_finishes():
    """A disk whose fsync outlasts the shortest window: kills must still reach past the rename."""
    h, report = History(SHIPPED_VALUES, SHIPPED_VALUES), PowerLossReport()
    shortest = kill_window(report)
    follow([{"t": 10.0, "begin": 0}], 10.0 + 2 * shortest, h, report)  # killed in its first write
    assert h.in_flight == values_of(0) and kill_window(report) == pytest.approx(4 * shortest)
    follow([{"t": 20.0, "begin": 1}, {"t": 20.5, "done": 1, "accepted": True}], 21.0, h, report)
    assert kill_window(report) == pytest.approx(3 * 0.5)  # then a few measured write times


def history(**kwargs: object) -> History:
    h = History(SHIPPED_VALUES, values_of(1), values_of(2))
    h.written = {values_of(1), values_of(2)}
    for name, value in kwargs.items():
        setattr(h, name, value)
    return h


@pytest.mark.parametrize(
    ("loaded", "messages", "outcome"),
    [
        (values_of(1), [], "old"),
        (values_of(2), [], "new"),
        ((values_of(1)[0], values_of(2)[1]), [], "corrupt"),  # half of each write
        (SHIPPED_VALUES, [], "default"),
        (
            SHIPPED_VALUES,
            ["f: refused: integrity check failed", "using the shipped calibration"],
            "refused-with-message",
        ),
        ((2.0, 2.0), ["f: refused: integrity check failed", "using f.prev"], "corrupt"),  # never written
    ],
)
def test_a_restart_is_old_new_or_refused_with_a_message(loaded, messages, outcome):
    assert classify(loaded, messages, history()) == outcome


def test_a_refused_file_the_campaign_did_not_damage_is_a_violation(tmp_path):
    prev = tmp_path / "w.toml.prev"
    report = PowerLossReport()
    messages = [f"{prev}: refused: integrity check failed", "using the shipped calibration instead of w.toml"]
    judge_restart(SHIPPED_VALUES, messages, {prev: "abc"}, history(damaged={prev: "abc"}), report)
    assert report.violations == {}
    judge_restart(SHIPPED_VALUES, messages, {prev: "abc"}, history(damaged={}), report)
    assert set(report.violations) == {"refused"}


def changes(old: tuple[float, ...], new: tuple[float, ...]) -> dict[str, tuple[float, float]]:
    return dict(zip(PATHS, zip(old, new, strict=True), strict=True))


def record(audit: AuditLog, old: tuple[float, ...], new: tuple[float, ...]) -> None:
    audit.record("w", changes(old, new), "accepted")


def test_an_entry_glued_onto_a_fragment_is_a_violation(tmp_path):
    """What appending without a newline after a cut-short line did: the next entry is lost."""
    audit, glued = AuditLog(tmp_path / "audit.jsonl"), AuditLog(tmp_path / "glued.jsonl")
    record(audit, SHIPPED_VALUES, values_of(1))
    record(glued, values_of(1), values_of(2))
    with open(audit.path, "ab") as file:
        file.write(b'{"time": "20' + glued.path.read_bytes())
    report = PowerLossReport()
    judge_audit(audit, history(fragments=1, acknowledged=[values_of(1), values_of(2)]), report)
    assert report.violations["audit log"] == 1
    assert "writes in force without an accepted line" in report.violations.examples["audit log"][0]


def test_an_acknowledged_write_without_its_audit_line_is_a_violation(tmp_path):
    report = PowerLossReport()
    judge_audit(AuditLog(tmp_path / "audit.jsonl"), history(acknowledged=[values_of(1)]), report)
    assert "writes in force without an accepted line" in report.violations.examples["audit log"][0]


def test_an_append_a_kill_cut_short_is_a_fragment_of_its_own(calibration, tmp_path):
    """A SIGKILL can stop a write(2) at a page boundary: the log then ends inside a line."""
    state = XcpState.open(calibration, tmp_path / "engine.toml")
    record(state.audit, SHIPPED_VALUES, values_of(1))
    with open(state.audit.path, "ab") as file:
        file.write(b'{"time": "2026-12-24T00:00:00.000+00:00", "who": "w", "chan')
    h, report = history(acknowledged=[values_of(1)], in_flight=None), PowerLossReport()
    assert note_kill(state, h, os.getpid(), report) == "between writes"
    assert (h.fragments, report.audit_cut_by_kills) == (1, 1)
    note_kill(state, h, os.getpid(), report)  # the next writer appended nothing: not its fragment
    assert (h.fragments, report.audit_cut_by_kills) == (1, 1)
    record(state.audit, values_of(1), values_of(2))
    h.acknowledged.append(values_of(2))
    judge_audit(state.audit, h, report)
    assert report.violations == {}
    assert report.audit_skipped == 1


def interrupted(audit: AuditLog, new: tuple[float, ...], resolved_as: str | None) -> None:
    """The pending line of a write of ``new`` and, if a start resolved it, that start's outcome line."""
    audit.begin("w", changes(values_of(1), new), "00" * 32)
    if resolved_as is not None:
        in_force = "00" * 32 if resolved_as == "accepted" else None
        assert audit.resolve_interrupted(LoadResult(None, None, sha256=in_force))["outcome"] == resolved_as


def judged(audit: AuditLog, h: History) -> list[str]:
    report = PowerLossReport()
    judge_audit(audit, h, report)
    return report.violations.examples.get("audit log", [])


def test_a_write_a_restart_runs_needs_an_accepted_line(tmp_path):
    """The gap closed: the new file renamed into place, the power cut before its audit line."""
    audit = AuditLog(tmp_path / "audit.jsonl")
    record(audit, SHIPPED_VALUES, values_of(1))
    interrupted(audit, values_of(2), None)
    ran_it = history(acknowledged=[values_of(1)], run_at_restart={values_of(2)}, in_flight=None)
    assert judged(audit, ran_it)[0] == f"writes in force without an accepted line: {[values_of(2)]}"
    assert "requests left pending" in judged(audit, ran_it)[1]


@pytest.mark.parametrize(
    ("run_at_restart", "outcome", "violation"),
    [
        ({values_of(2)}, "accepted", None),
        (set(), "lost", None),
        (set(), "accepted", "accepted, never in place"),  # and resolved against what it runs
        ({values_of(2)}, "lost", "writes in force without an accepted line"),
    ],
)
def test_a_resolution_at_start_must_say_what_the_restart_runs(tmp_path, run_at_restart, outcome, violation):
    audit = AuditLog(tmp_path / "audit.jsonl")
    record(audit, SHIPPED_VALUES, values_of(1))
    interrupted(audit, values_of(2), outcome)
    h = history(acknowledged=[values_of(1)], run_at_restart=run_at_restart, in_flight=None)
    found = judged(audit, h)
    if violation is None:
        assert found == []
    else:
        assert found[0].startswith(violation)
        assert found[-1].startswith("resolved at start against what it runs")


def test_only_the_write_the_last_kill_interrupted_may_stay_pending(tmp_path):
    audit = AuditLog(tmp_path / "audit.jsonl")
    interrupted(audit, values_of(2), None)
    assert judged(audit, history(in_flight=values_of(2))) == []
    assert judged(audit, history(in_flight=values_of(3)))[0].startswith("requests left pending")


def test_both_files_refused_the_run_command_says_so_and_runs_the_shipped_calibration(tmp_path, capsys):
    """Not silently the shipped default: one warning per refused file and one naming what is used."""
    calibration = tmp_path / "engine.toml"
    calibration.write_text(SHIPPED.read_text())
    store = CalibrationStore(tmp_path / "state" / "engine.working.toml")
    shipped = load_calibration(calibration)
    for value in (1.25, 1.2):
        store.save(with_updates(shipped, {"references.open_loop_lambda": value}))
    for path in (store.path, store.previous):
        path.write_bytes(path.read_bytes().replace(b"open_loop_lambda", b"open_loop_lambdA"))
    channel = f"power-loss-{uuid.uuid4().hex}"
    args = ["run", "--interface", "virtual", "--channel", channel, "--calibration", str(calibration),
            "--xcp-state-dir", str(tmp_path / "state"), "--duration", "0.2"]  # fmt: skip
    assert main(args) == 0
    events = [json.loads(line) for line in capsys.readouterr().err.splitlines() if line.startswith("{")]
    refused = [e for e in events if e["event"] == "calibration_refused"]
    assert [e["level"] for e in refused] == ["warning"] * 3
    assert refused[0]["msg"].startswith(f"{store.path}: refused: integrity check failed")
    assert refused[1]["msg"].startswith(f"{store.previous}: refused: integrity check failed")
    assert refused[2]["msg"] == f"using the shipped calibration instead of {store.path}"
    (start,) = [e for e in events if e["event"] == "start"]
    assert start["calibration"] == str(Path(calibration).resolve())


def test_a_restart_of_the_run_command_logs_and_audits_the_write_it_found_in_force(tmp_path, capsys):
    """The power cut fell after the rename, before the outcome line: the write is accepted at start."""
    calibration = tmp_path / "engine.toml"
    calibration.write_text(SHIPPED.read_text())
    shipped = load_calibration(calibration)
    store = CalibrationStore(tmp_path / "state" / "engine.working.toml")
    audit = AuditLog(tmp_path / "state" / "engine.calibration-log.jsonl")
    new = with_updates(shipped, {"references.open_loop_lambda": 1.25})
    request = audit.begin(
        "vcan0 session 1", {"references.open_loop_lambda": (1.3, 1.25)}, calibration_digest(new)
    )
    store.save(new)
    channel = f"power-loss-{uuid.uuid4().hex}"
    args = ["run", "--interface", "virtual", "--channel", channel, "--calibration", str(calibration),
            "--xcp-state-dir", str(tmp_path / "state"), "--duration", "0.2"]  # fmt: skip
    assert main(args) == 0
    events = [json.loads(line) for line in capsys.readouterr().err.splitlines() if line.startswith("{")]
    (recovered,) = [e for e in events if e["event"] == "calibration_recovered"]
    assert (recovered["level"], recovered["outcome"]) == ("warning", "accepted")
    assert (recovered["request"], recovered["who"]) == (request, "vcan0 session 1")
    assert recovered["msg"].endswith(f"at start its file was in force ({store.path})")
    assert recovered["changes"] == [{"path": "references.open_loop_lambda", "old": 1.3, "new": 1.25}]
    (entry,) = audit.entries()
    assert (entry["outcome"], entry["request"], entry["resolved_at_start"]) == ("accepted", request, True)
