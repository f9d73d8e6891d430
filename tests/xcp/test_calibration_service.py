"""Calibration changes: validated by the model, redesigned when the design changes, refused when the
design is not stabilising, logged as pending before they are persisted and with their outcome after,
posted for the next step; refusals change nothing."""

from __future__ import annotations

import pytest

from ecu_runtime.calibration import with_updates
from ecu_runtime.control.design import DesignError
from ecu_runtime.control.from_calibration import speed_design_parameters
from ecu_runtime.control.gain_table import GainTable
from ecu_runtime.xcp.calibration_service import (
    CalibrationService,
    ChangeOutcome,
    ProcessDesigner,
    design_checked_table,
)
from ecu_runtime.xcp.constants import Err
from ecu_runtime.xcp.layout import CalibrationLayout
from ecu_runtime.xcp.mailbox import CalibrationMailbox
from ecu_runtime.xcp.memory import REFERENCE_PAGE, WORKING_PAGE
from ecu_runtime.xcp.persistence import AuditLog, CalibrationStore

UNSTABLE_Q = [[-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 0.0, 0.0, -1.0]]


@pytest.fixture(scope="module")
def shipped_table(calibration) -> GainTable:
    return GainTable(speed_design_parameters(calibration))


@pytest.fixture
def service(calibration, tmp_path, shipped_table):
    layout = CalibrationLayout.from_calibration(calibration)
    store = CalibrationStore(tmp_path / "working.toml")
    audit = AuditLog(tmp_path / "audit.jsonl")
    s = CalibrationService(calibration, calibration, layout, CalibrationMailbox(), store, audit)
    s.remember_table(calibration, shipped_table)
    yield s
    s.close()


def test_accepted_change_is_persisted_posted_and_logged(service, shipped_table):
    outcome = service.submit_updates({"references.open_loop_lambda": 1.25}, "tester").result()
    assert outcome.accepted
    assert service.working.references.open_loop_lambda == 1.25
    assert service.store.load().calibration == service.working
    change = service.mailbox.take_pending()
    assert change.calibration == service.working
    assert change.controller.table is shipped_table  # nothing of the design changed: no redesign
    (entry,) = service.audit.entries()
    assert entry["who"] == "tester"
    assert entry["changes"] == [{"path": "references.open_loop_lambda", "old": 1.3, "new": 1.25}]
    assert entry["outcome"] == "accepted"
    assert entry["sha256"] == service.store.load().sha256


def test_the_pending_line_is_on_disk_before_the_file_is_replaced(service, monkeypatch):
    """What a power cut between the two must find: the request, with the digest of the new file."""
    seen_at_save = []
    save = service.store.save

    def observed_save(cal):
        seen_at_save.append(service.audit.read().entries)
        save(cal)

    monkeypatch.setattr(service.store, "save", observed_save)
    assert service.submit_updates({"references.open_loop_lambda": 1.25}, "tester").result().accepted
    ((pending,),) = seen_at_save
    assert (pending["outcome"], pending["who"]) == ("pending", "tester")
    assert pending["changes"] == [{"path": "references.open_loop_lambda", "old": 1.3, "new": 1.25}]
    assert pending["sha256"] == service.store.load().sha256
    assert service.audit.read().entries[1]["request"] == pending["request"]


def write_once(
    calibration, table: GainTable, store: CalibrationStore, audit: AuditLog
) -> tuple[ChangeOutcome, CalibrationService]:
    """One write of ``references.open_loop_lambda`` by a service on ``store`` and ``audit``."""
    layout = CalibrationLayout.from_calibration(calibration)
    service = CalibrationService(calibration, calibration, layout, CalibrationMailbox(), store, audit)
    service.remember_table(calibration, table)
    try:
        return service.submit_updates({"references.open_loop_lambda": 1.25}, "tester").result(), service
    finally:
        service.close()


def test_a_change_whose_pending_line_cannot_be_written_is_refused(calibration, tmp_path, shipped_table):
    """No change may take effect that its audit trail could miss after a power cut."""
    store = CalibrationStore(tmp_path / "working.toml")
    (tmp_path / "audit.jsonl").mkdir()  # the log cannot be appended to
    audit = AuditLog(tmp_path / "audit.jsonl")
    outcome, service = write_once(calibration, shipped_table, store, audit)
    assert outcome.error is Err.GENERIC
    assert outcome.reason.startswith(f"cannot write the audit log {audit.path}: ")
    assert service.working == calibration
    assert service.mailbox.take_pending() is None
    assert not store.path.exists()


@pytest.mark.parametrize(
    ("updates", "reason"),
    [
        ({"references.open_loop_lambda": 5.0}, "references.open_loop_lambda = 5.0: must be < 3"),
        ({"adaptation.alpha_min": 1.2}, "alpha_min = 1.2, alpha_max = 1.1: alpha_min must be < alpha_max"),
        ({"adaptation.scheme": "fast"}, "adaptation.scheme"),
    ],
)
def test_invalid_change_is_refused_and_changes_nothing(service, calibration, updates, reason):
    outcome = service.submit_updates(updates, "tester").result()
    assert not outcome.accepted
    assert outcome.error is Err.OUT_OF_RANGE
    assert reason in outcome.reason
    assert service.working == calibration
    assert service.mailbox.take_pending() is None
    assert not service.store.path.exists()
    assert service.audit.entries()[0]["outcome"] == "refused"


def test_change_of_a_design_weight_redesigns_the_gains(service, shipped_table):
    outcome = service.submit_updates({"lqg.R": 50.0}, "tester").result()
    assert outcome.accepted
    table = service.mailbox.take_pending().controller.table
    assert table is not shipped_table
    expected = GainTable(speed_design_parameters(service.working))
    assert table.rows == pytest.approx(expected.rows)


def test_a_design_that_is_not_stabilising_is_refused(service, calibration):
    outcome = service.submit_updates({"lqg.Q": UNSTABLE_Q}, "tester").result()
    assert not outcome.accepted
    assert outcome.error is Err.OUT_OF_RANGE
    assert outcome.reason.startswith("gain design refused: LQ-integral loop is not stable")
    assert service.working == calibration
    assert service.mailbox.take_pending() is None


def test_the_checked_design_refuses_unstable_weights(calibration):
    with pytest.raises(ValueError, match="not stable"):
        design_checked_table(speed_design_parameters(with_updates(calibration, {"lqg.Q": UNSTABLE_Q})))


def test_writing_the_current_value_changes_nothing(service):
    outcome = service.submit_updates({"references.open_loop_lambda": 1.3}, "tester").result()
    assert outcome.accepted
    assert service.mailbox.take_pending() is None
    assert not service.store.path.exists()


def test_revert_copies_the_reference_page_into_the_working_page(service, calibration):
    service.submit_updates(
        {"references.open_loop_lambda": 1.25, "references.regen_lambda": 0.98}, "t"
    ).result()
    service.mailbox.take_pending()
    assert service.submit_revert("tester").result().accepted
    assert service.working == calibration
    assert service.mailbox.take_pending().calibration == calibration
    changes = {c["path"]: (c["old"], c["new"]) for c in service.audit.entries()[-1]["changes"]}
    assert changes == {"references.open_loop_lambda": (1.25, 1.3), "references.regen_lambda": (0.98, 1.0)}


def test_the_runtime_can_be_switched_to_the_reference_page(service, calibration):
    service.submit_updates({"references.open_loop_lambda": 1.25}, "tester").result()
    service.mailbox.take_pending()
    assert service.submit_ecu_page(REFERENCE_PAGE, "tester").result().accepted
    assert service.ecu_page == REFERENCE_PAGE
    assert service.mailbox.take_pending().calibration == calibration
    service.submit_updates({"references.regen_lambda": 0.98}, "tester").result()
    assert service.mailbox.take_pending() is None  # the runtime does not use the working page now
    assert service.submit_ecu_page(WORKING_PAGE, "tester").result().accepted
    posted = service.mailbox.take_pending().calibration
    assert (posted.references.open_loop_lambda, posted.references.regen_lambda) == (1.25, 0.98)


def test_a_failed_write_to_disk_refuses_the_change(calibration, tmp_path, shipped_table):
    blocker = tmp_path / "file"
    blocker.write_text("")
    audit = AuditLog(tmp_path / "audit.jsonl")
    outcome, service = write_once(calibration, shipped_table, CalibrationStore(blocker / "w.toml"), audit)
    assert outcome.error is Err.GENERIC
    assert "cannot write" in outcome.reason
    assert service.working == calibration
    pending, refused = audit.read().entries  # the pending request is closed by its refusal
    assert (pending["outcome"], refused["outcome"]) == ("pending", "refused")
    assert refused["request"] == pending["request"]


def test_the_process_designer_gives_the_same_table_and_the_same_refusals(calibration, shipped_table):
    designer = ProcessDesigner()
    try:
        table = designer(speed_design_parameters(calibration))
        assert table.rows == pytest.approx(shipped_table.rows, rel=1e-12)
        unstable = with_updates(calibration, {"lqg.Q": UNSTABLE_Q})
        with pytest.raises(DesignError, match="not stable"):
            designer(speed_design_parameters(unstable))
    finally:
        designer.close()
