"""The robust-stability gate on XCP writes: a write the breakpoint check accepts but the LMI certificate
refuses changes nothing and says why; the same write at a rate bound that is proven is accepted."""

from __future__ import annotations

import dataclasses
import importlib.util
import logging
import sys

import pytest

from ecu_runtime.analysis import gate
from ecu_runtime.analysis.lmi import DEFAULT_MIN_MARGIN
from ecu_runtime.calibration import with_updates
from ecu_runtime.cli import run_cmd
from ecu_runtime.control.from_calibration import speed_design_parameters
from ecu_runtime.xcp.calibration_service import ProcessDesigner, design_checked_table
from ecu_runtime.xcp.client import CalibrationClient, ClientError
from ecu_runtime.xcp.protocol import slave_identity

from .helpers import SECRET, served, unique_channel

# α̂ allowed down to 0.23 stretches δ_max to 1/0.23 − 1 = 3.35: every frozen loop is still stable,
# but at 600 rpm no certificate holds when δ may jump across its whole range (b = 1); at b = 0.5 one
# does (ecu-runtime's gate, measured: margin 3.8e-05).
WIDE_ALPHA = {"adaptation.alpha_min": 0.23}
REFUSED_AT_ONE = "robust-stability certificate infeasible at b = 1: LMI (3.5"


def client(stack, channel: str) -> CalibrationClient:
    identity = slave_identity(stack.layout, stack.registry)
    return CalibrationClient(stack.layout, identity, "virtual", channel, secret=SECRET, timeout_s=30.0)


class Counting:
    """The service's certifier, counted."""

    def __init__(self, certifier):
        self.certifier = certifier
        self.calls = 0

    def __call__(self, params, table):
        self.calls += 1
        return self.certifier(params, table)


def test_a_write_only_the_certificate_refuses_changes_nothing_and_says_which_lmi(stack, calibration):
    proposed = with_updates(calibration, WIDE_ALPHA)
    design_checked_table(speed_design_parameters(proposed))  # the breakpoint check alone would accept it
    channel = unique_channel()
    with served(stack.slave, channel), client(stack, channel) as ecu:
        with pytest.raises(ClientError, match="ERR_OUT_OF_RANGE") as refused:
            ecu.write(WIDE_ALPHA)
        reason = ecu.last_refusal()
        assert ecu.read(["adaptation.alpha_min"]) == {"adaptation.alpha_min": 0.6}
    assert reason.startswith(REFUSED_AT_ONE)
    assert "\n" not in reason
    assert reason in str(refused.value)
    assert " rpm) margin " in reason
    assert float(reason.rsplit("margin ", 1)[1]) < DEFAULT_MIN_MARGIN
    assert stack.service.working == calibration
    assert stack.mailbox.take_pending() is None
    (entry,) = stack.audit.entries()
    assert (entry["outcome"], entry["reason"]) == ("refused", reason)
    assert entry["changes"] == [{"path": "adaptation.alpha_min", "old": 0.6, "new": 0.23}]


def test_the_same_write_at_a_rate_bound_the_certificate_proves_is_accepted(stack):
    channel = unique_channel()
    slow = {"adaptation.gain_regular": 0.001}  # α̂ down to 0.23 makes the shipped Γ too fast for b = 0.5
    with served(stack.slave, channel), client(stack, channel) as ecu:
        ecu.write({**WIDE_ALPHA, "adaptation.rate_bound": 0.5, **slow})
    assert stack.service.working.adaptation.alpha_min == 0.23
    assert stack.service.working.adaptation.rate_bound == 0.5
    assert stack.mailbox.take_pending().calibration.adaptation.alpha_min == 0.23
    assert [entry["outcome"] for entry in stack.audit.entries()] == ["accepted"]


def test_gains_faster_than_the_rate_bound_are_refused_before_any_solve(stack, calibration):
    counted = stack.service.certifier = Counting(stack.service.certifier)
    channel = unique_channel()
    with served(stack.slave, channel), client(stack, channel) as ecu:
        with pytest.raises(ClientError, match="ERR_OUT_OF_RANGE"):
            ecu.write({"adaptation.rate_bound": 0.05})  # the shipped Γ moves δ up to 8.8 % a sample
        reason = ecu.last_refusal()
        ecu.write({"adaptation.rate_bound": 0.05, "adaptation.gain_regular": 0.005})  # 2.9 %: proven
    assert reason == gate.adaptation_rate(calibration).refusal(0.05)
    assert reason.startswith("adaptation too fast for the robust-stability certificate: Γ = 0.015 ")
    assert counted.calls == 1  # only the accepted write reached the LMI test
    assert stack.service.working.adaptation.rate_bound == 0.05
    assert [entry["outcome"] for entry in stack.audit.entries()] == ["refused", "accepted"]


def test_only_writes_of_what_the_certificate_reads_run_it_and_a_verdict_is_reused(stack):
    counted = stack.service.certifier = Counting(stack.service.certifier)
    submit = stack.service.submit_updates
    assert submit({"references.open_loop_lambda": 1.25}, "test").result(timeout=60).accepted
    assert submit({"adaptation.gain_regular": 0.02}, "test").result(timeout=60).accepted
    assert counted.calls == 0
    assert submit({"lqg.R": 80.0}, "test").result(timeout=60).accepted
    assert submit({"lqg.R": 100.0}, "test").result(timeout=60).accepted
    assert counted.calls == 2
    assert submit({"lqg.R": 80.0}, "test").result(timeout=60).accepted  # that certificate is known
    assert counted.calls == 2


def test_without_the_analysis_extra_a_write_that_needs_the_gate_is_refused_naming_it(stack, monkeypatch):
    monkeypatch.setitem(sys.modules, "cvxpy", None)  # `import cvxpy` now fails as if not installed
    monkeypatch.delitem(sys.modules, "ecu_runtime.analysis.lmi", raising=False)
    channel = unique_channel()
    with served(stack.slave, channel), client(stack, channel) as ecu:
        with pytest.raises(ClientError, match="ERR_OUT_OF_RANGE"):
            ecu.write({"lqg.R": 80.0})
        assert ecu.last_refusal() == (
            "robust-stability gate unavailable: needs cvxpy: pip install 'ecu-runtime[analysis]'"
        )
        ecu.write({"references.open_loop_lambda": 1.25})  # what the gate does not read is unaffected
    assert stack.service.working.lqg.R == 100.0
    assert stack.service.working.references.open_loop_lambda == 1.25


def test_the_design_process_certifies_in_the_child_with_the_same_verdict(calibration):
    proposed = with_updates(calibration, WIDE_ALPHA)
    params = gate.gate_parameters(proposed)
    table = design_checked_table(params.design)
    designer = ProcessDesigner()
    try:
        in_child = designer.certify(params, table)
    finally:
        designer.close()
    assert not in_child.passed
    assert in_child.reason.startswith(REFUSED_AT_ONE)
    assert dataclasses.replace(gate.certify(params, table), elapsed_s=in_child.elapsed_s) == in_child


def test_run_warns_once_at_start_when_writes_are_possible_but_the_gate_cannot_run(monkeypatch, caplog):
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name: None if name == "cvxpy" else find_spec(name)
    )
    with caplog.at_level(logging.WARNING):
        run_cmd.warn_without_gate(None)  # no key: nothing can be written, nothing to say
        assert caplog.records == []
        run_cmd.warn_without_gate(SECRET)
    (record,) = caplog.records
    assert record.event == "calibration_gate_unavailable"
    assert record.getMessage() == (
        "calibration writes the robust-stability gate must check will be refused: "
        "needs cvxpy: pip install 'ecu-runtime[analysis]'"
    )
