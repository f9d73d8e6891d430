"""Persisted calibrations: exact round trip, atomic replacement with the previous one kept, corrupt
files refused with a reason, and the audit log, with requests a power cut interrupted resolved at
start."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from ecu_runtime.calibration import load_calibration, parse_calibration, with_updates
from ecu_runtime.xcp.persistence import (
    HEADER_PREFIX,
    AuditLog,
    CalibrationStore,
    LoadResult,
    StoreError,
    calibration_digest,
    serialise,
    toml_text,
)

LAMBDA = "references.open_loop_lambda"


def test_toml_text_parses_back_to_the_same_calibration(calibration):
    tuned = with_updates(
        calibration, {"adaptation.schedule_gain": [1e-4, 2.5e-4, 5e-4, 6.2e-3, 0.0125, 1 / 3]}
    )
    assert parse_calibration(tomllib.loads(toml_text(tuned))) == tuned


def test_a_knock_calibration_with_tables_and_a_blend_map_round_trips(tmp_path):
    """[knock] has nested tables (the blend map's points) and optional keys left out."""
    diesel = load_calibration(Path(__file__).resolve().parents[2] / "calibrations" / "diesel_biodiesel.toml")
    table = {"speed_rpm": [1200.0, 1500.0], "load_imep_bar": [5.0], "values": [[0.7], [0.9]]}
    tuned = with_updates(diesel, {"knock.threshold": table})
    assert parse_calibration(tomllib.loads(toml_text(tuned))) == tuned
    store = CalibrationStore(tmp_path / "working.toml")
    store.save(tuned)
    assert store.load().calibration == tuned


def test_saved_file_is_an_ordinary_calibration_file(calibration, tmp_path):
    store = CalibrationStore(tmp_path / "working.toml")
    store.save(calibration)
    assert store.path.read_text().startswith(HEADER_PREFIX)
    assert load_calibration(store.path) == calibration


def test_save_keeps_the_previous_file_and_leaves_no_temporary(calibration, tmp_path):
    store = CalibrationStore(tmp_path / "working.toml")
    first = with_updates(calibration, {"references.open_loop_lambda": 1.25})
    second = with_updates(calibration, {"references.open_loop_lambda": 1.2})
    store.save(first)
    store.save(second)
    assert load_calibration(store.path) == second
    assert load_calibration(store.previous) == first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["working.toml", "working.toml.prev"]


def test_load_returns_the_saved_calibration(calibration, tmp_path):
    store = CalibrationStore(tmp_path / "working.toml")
    store.save(calibration)
    result = store.load()
    assert result.calibration == calibration
    assert result.source == store.path
    assert result.refused == ()


def _corrupt_one_byte(path, offset: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x01
    path.write_bytes(bytes(data))


def test_a_corrupt_file_is_refused_and_the_previous_one_used(calibration, tmp_path):
    store = CalibrationStore(tmp_path / "working.toml")
    good = with_updates(calibration, {"references.open_loop_lambda": 1.25})
    store.save(good)
    store.save(with_updates(calibration, {"references.open_loop_lambda": 1.2}))
    _corrupt_one_byte(store.path, len(store.path.read_bytes()) - 5)
    result = store.load()
    assert result.calibration == good
    assert result.source == store.previous
    assert result.refused == (f"{store.path}: refused: integrity check failed: "
                              "SHA-256 of the content does not match its header",)  # fmt: skip


def test_a_truncated_file_is_refused(calibration, tmp_path):
    store = CalibrationStore(tmp_path / "working.toml")
    store.save(calibration)
    store.path.write_bytes(store.path.read_bytes()[:200])
    result = store.load()
    assert result.calibration is None
    assert "integrity check failed" in result.refused[0]


def test_a_file_without_integrity_line_is_refused(calibration, tmp_path):
    store = CalibrationStore(tmp_path / "working.toml")
    store.path.write_text(toml_text(calibration))
    assert "no integrity line" in store.load().refused[0]


def test_a_consistent_file_the_model_refuses_is_refused_with_the_rule(calibration, tmp_path):
    store = CalibrationStore(tmp_path / "working.toml")
    text = toml_text(calibration).replace("open_loop_lambda = 1.3", "open_loop_lambda = 7.0")
    body = text.encode()
    store.path.write_bytes(f"{HEADER_PREFIX}{hashlib.sha256(body).hexdigest()}\n".encode() + body)
    assert store.load().refused == (f"{store.path}: refused: references.open_loop_lambda = 7.0: must be < 3",)


def test_a_layout_check_can_refuse_a_file(calibration, tmp_path):
    store = CalibrationStore(tmp_path / "working.toml")
    store.path.write_bytes(serialise(calibration))
    result = store.load(check=lambda cal: ["adaptation.schedule_gain: shape (3,), the layout has (6,)"])
    assert result.calibration is None
    assert result.refused[0].endswith("adaptation.schedule_gain: shape (3,), the layout has (6,)")


def test_write_failure_is_a_store_error(calibration, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    store = CalibrationStore(blocker / "working.toml")
    with pytest.raises(StoreError, match="cannot write"):
        store.save(calibration)


def test_audit_log_records_who_when_what_and_outcome(tmp_path):
    audit = AuditLog(tmp_path / "audit.jsonl")
    audit.record("xcp session 1", {"references.open_loop_lambda": (1.3, 1.25)}, "accepted")
    audit.record("xcp session 1", {"lqg.Q": ((1.0, 2.0), (3.0, 4.0))}, "refused", "gain design refused")
    lines = (tmp_path / "audit.jsonl").read_text().splitlines()
    first, second = (json.loads(line) for line in lines)
    assert first["who"] == "xcp session 1"
    assert first["changes"] == [{"path": "references.open_loop_lambda", "old": 1.3, "new": 1.25}]
    assert first["outcome"] == "accepted"
    assert first["time"].endswith("+00:00")
    assert second["changes"][0]["old"] == [1.0, 2.0]
    assert second["reason"] == "gain design refused"


def test_an_append_after_a_line_cut_short_starts_a_line_of_its_own(tmp_path):
    """A power cut during an append leaves a fragment without its newline: the next entry must
    not be glued onto it, and the reader skips the fragment and says where it is."""
    audit = AuditLog(tmp_path / "audit.jsonl")
    audit.record("xcp session 1", {"references.open_loop_lambda": (1.3, 1.25)}, "accepted")
    with open(audit.path, "ab") as file:
        file.write(b'{"time": "2026-01-01T00:00:00.000+00:00", "who": "xcp se')
    audit.record("xcp session 2", {"references.open_loop_lambda": (1.25, 1.2)}, "accepted")
    records = audit.read()
    assert [entry["who"] for entry in records.entries] == ["xcp session 1", "xcp session 2"]
    assert len(records.skipped) == 1
    assert records.skipped[0].startswith(f"{audit.path}:2: not a JSON line")
    assert audit.path.read_bytes().endswith(b"}\n")


def test_a_damaged_file_does_not_replace_the_previous_one(calibration, tmp_path):
    """After a start that refused a damaged working file and used .prev, the next save must keep
    that .prev (the last good file), not the damaged one."""
    store = CalibrationStore(tmp_path / "working.toml")
    good = with_updates(calibration, {"references.open_loop_lambda": 1.25})
    store.save(good)
    store.save(with_updates(calibration, {"references.open_loop_lambda": 1.2}))
    _corrupt_one_byte(store.path, len(store.path.read_bytes()) - 5)
    assert store.load().calibration == good
    store.save(with_updates(calibration, {"references.open_loop_lambda": 1.22}))
    assert load_calibration(store.previous) == good


def test_a_save_removes_the_temporaries_of_writers_that_died_mid_save(calibration, tmp_path):
    gone = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], check=True, capture_output=True, text=True
    )
    dead, alive = int(gone.stdout), os.getppid()
    for pid in (dead, alive):
        (tmp_path / f".working.toml.{pid}.tmp").write_bytes(b"# ecu-runtime calibration sha256=")
        (tmp_path / f".working.toml.prev.{pid}.tmp").write_bytes(b"")
    CalibrationStore(tmp_path / "working.toml").save(calibration)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        f".working.toml.{alive}.tmp",
        f".working.toml.prev.{alive}.tmp",
        "working.toml",
    ]


def test_a_loaded_file_is_named_by_the_digest_of_its_integrity_line(calibration, tmp_path):
    store = CalibrationStore(tmp_path / "working.toml")
    tuned = with_updates(calibration, {LAMBDA: 1.25})
    store.save(tuned)
    header = store.path.read_text().splitlines()[0]
    assert store.load().sha256 == calibration_digest(tuned) == header.removeprefix(HEADER_PREFIX)


def test_a_pending_line_is_read_but_is_no_outcome(tmp_path):
    audit = AuditLog(tmp_path / "audit.jsonl")
    request = audit.begin("xcp session 1", {LAMBDA: (1.3, 1.25)}, "ab" * 32)
    (pending,) = audit.read().entries
    assert pending["outcome"] == "pending"
    assert (pending["request"], pending["sha256"]) == (request, "ab" * 32)
    assert pending["changes"] == [{"path": LAMBDA, "old": 1.3, "new": 1.25}]
    assert audit.entries() == []
    audit.record("xcp session 1", {LAMBDA: (1.3, 1.25)}, "accepted", request=request, sha256="ab" * 32)
    assert [entry["outcome"] for entry in audit.entries()] == ["accepted"]
    assert audit.entries()[0]["request"] == request


def _interrupted(calibration, tmp_path, renamed: bool) -> tuple[CalibrationStore, AuditLog, str]:
    """A store and audit log as a power cut leaves them after a request's pending line: with the new
    file renamed into place (the outcome line not written yet) or not."""
    store, audit = CalibrationStore(tmp_path / "working.toml"), AuditLog(tmp_path / "audit.jsonl")
    store.save(calibration)
    new = with_updates(calibration, {LAMBDA: 1.25})
    request = audit.begin("xcp session 1", {LAMBDA: (1.3, 1.25)}, calibration_digest(new))
    if renamed:
        store.save(new)
    return store, audit, request


def test_a_start_finds_the_interrupted_request_in_force_and_logs_it_accepted(calibration, tmp_path):
    store, audit, request = _interrupted(calibration, tmp_path, renamed=True)
    recovered = audit.resolve_interrupted(store.load())
    assert audit.read().entries[-1] == recovered
    assert recovered["outcome"] == "accepted"
    assert recovered["resolved_at_start"] is True
    assert (recovered["request"], recovered["who"]) == (request, "xcp session 1")
    assert recovered["changes"] == [{"path": LAMBDA, "old": 1.3, "new": 1.25}]
    assert recovered["reason"] == (
        f"the ECU stopped during the request; at start its file was in force ({store.path})"
    )
    assert audit.resolve_interrupted(store.load()) is None  # resolved once
    assert len(audit.read().entries) == 2


def test_a_start_that_does_not_run_the_interrupted_request_logs_it_lost(calibration, tmp_path):
    store, audit, request = _interrupted(calibration, tmp_path, renamed=False)
    recovered = audit.resolve_interrupted(store.load())
    assert (recovered["outcome"], recovered["request"]) == ("lost", request)
    assert recovered["reason"].endswith(f"at start its file was not in force (running {store.path})")
    assert [entry["outcome"] for entry in audit.entries()] == ["lost"]


def test_the_shipped_calibration_never_counts_as_the_interrupted_file(calibration, tmp_path):
    """Both files refused: even a request that wrote the shipped values did not take effect."""
    audit = AuditLog(tmp_path / "audit.jsonl")
    audit.begin("xcp session 1", {LAMBDA: (1.25, 1.3)}, calibration_digest(calibration))
    recovered = audit.resolve_interrupted(LoadResult(None, None))
    assert recovered["outcome"] == "lost"
    assert recovered["reason"].endswith("(running the shipped calibration)")


def test_a_fragment_after_the_pending_line_does_not_hide_it(calibration, tmp_path):
    """A cut during the outcome line's append leaves its start after the pending line."""
    store, audit, _ = _interrupted(calibration, tmp_path, renamed=True)
    with open(audit.path, "ab") as file:
        file.write(b'{"time": "2026-01-01T00:00:00.000+00:00", "who": "xcp se')
    assert audit.resolve_interrupted(store.load())["outcome"] == "accepted"
    records = audit.read()
    assert [entry["outcome"] for entry in records.entries] == ["pending", "accepted"]
    assert len(records.skipped) == 1


def test_a_pending_line_followed_by_other_requests_is_not_resolved_at_start(calibration, tmp_path):
    """Only the last request can have been cut by the stop; an earlier one without its outcome
    line (an append that failed while the ECU ran on) is not judged against a later file."""
    store, audit, _ = _interrupted(calibration, tmp_path, renamed=True)
    audit.record("xcp session 1", {LAMBDA: (1.25, 7.0)}, "refused", "references.open_loop_lambda = 7.0")
    assert audit.resolve_interrupted(store.load()) is None
