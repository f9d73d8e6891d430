"""Validation, redesign, persistence and logging of calibration changes, off the hot path.

A change request (dotted path → value, from an XCP DOWNLOAD or a page copy) runs on one worker
thread, in order:

1. ``with_updates`` on the working calibration: type, range and cross-field rules of the model;
2. if anything the gain design depends on changed (plant time constants, speed grid, Q, R, W, V:
   whatever ``speed_design_parameters`` reads), a new speed table is designed by ``designer`` and
   refused unless every breakpoint's LQ-integral loop and estimator are stable; otherwise the
   running table is reused (no design, microseconds);
   if anything the robust-stability certificate reads changed (``analysis.gate.GATE_PATHS``), the
   table must pass it at ``adaptation.rate_bound`` (``analysis.gate.certify``, by ``certifier``:
   in the design process with a :class:`ProcessDesigner`), else the request is refused naming the
   breakpoint, the LMI and the margin; verdicts are cached by what the certificate depends on, and
   without the [analysis] extra such a request is refused, never accepted unchecked; before it,
   a request that changes what ``analysis.gate.adaptation_rate`` reads (the adaptation gains,
   normalisation and α limits, ``lqg.u_max``, the open-loop reference) is refused if the gains can
   move δ faster than ``adaptation.rate_bound`` (no solver: checked on this thread);
3. the controller is built; the audit log gets the request's pending line (who, what, old → new,
   the new file's digest), and only then the calibration is written to the store (atomic,
   integrity-checked): a request whose pending line cannot be written is refused, so no change
   takes effect that its audit trail could miss after a power cut;
4. only then it becomes the working calibration and is posted to the mailbox (if the ECU uses the
   working page), so the runtime applies it at its next 25 ms boundary;
5. the audit log records the outcome, refused requests included.

A refused request changes nothing. The design itself can run in a separate process
(:class:`ProcessDesigner`) so that its ~50 ms of NumPy/SciPy work never holds the interpreter lock
the 25 ms task needs; the worker thread only waits for it.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import logging
import multiprocessing
import os
import threading
from collections.abc import Callable, Mapping
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

import numpy as np

from ecu_runtime import limit_blas_threads
from ecu_runtime.analysis.gate import (
    GATE_PATHS,
    RATE_PATHS,
    GateParameters,
    GateVerdict,
    adaptation_rate,
    certify,
    gate_parameters,
)
from ecu_runtime.calibration import Calibration, CalibrationError, get_parameter, with_updates
from ecu_runtime.console.commands import missing_extra
from ecu_runtime.control.design import DesignError
from ecu_runtime.control.from_calibration import build_controller, speed_design_parameters
from ecu_runtime.control.gain_table import GainTable, SpeedDesignParameters
from ecu_runtime.control.report import table_rows
from ecu_runtime.xcp.constants import Err
from ecu_runtime.xcp.layout import CalibrationLayout, plain_value
from ecu_runtime.xcp.mailbox import CalibrationChange, CalibrationMailbox
from ecu_runtime.xcp.memory import REFERENCE_PAGE, WORKING_PAGE
from ecu_runtime.xcp.persistence import (
    ACCEPTED,
    REFUSED,
    AuditLog,
    CalibrationStore,
    StoreError,
    calibration_digest,
)

log = logging.getLogger(__name__)

Designer = Callable[[SpeedDesignParameters], GainTable]
Certifier = Callable[[GateParameters, GainTable], GateVerdict]

BACKGROUND_NICE = 10
"""Niceness of the calibration worker and the design process (lower priority than the loop)."""

TABLE_CACHE_SIZE = 4
"""Designs kept for reuse: the working and reference pages' and a couple of recent ones."""


@dataclass(frozen=True)
class ChangeOutcome:
    """The verdict on one request; ``error`` is the XCP error code of a refusal."""

    accepted: bool
    error: Err | None = None
    reason: str = ""


def design_checked_table(params: SpeedDesignParameters) -> GainTable:
    """The speed table, refused (DesignError) unless every loop and estimator in it is stable."""
    table = GainTable(params)
    if not np.all(np.isfinite(table.rows)):
        raise DesignError("the designed gains are not finite")
    for row in table_rows(table):
        if not row.closed_loop_radius < 1.0:
            raise DesignError(
                f"LQ-integral loop unstable at {row.speed_rpm:.0f} rpm "
                f"(spectral radius {row.closed_loop_radius:.4f})"
            )
        if not row.estimator_radius < 1.0:
            raise DesignError(
                f"estimator unstable at {row.speed_rpm:.0f} rpm (spectral radius {row.estimator_radius:.4f})"
            )
    return table


def validated_change(layout: CalibrationLayout, cal: Calibration, updates: Mapping[str, Any]) -> Calibration:
    """``cal`` with ``updates``, checked as the ECU checks a write: the model's rules, then the shapes of
    the layout the memory image has. One function for both sides, so ``cal set`` refuses on the host
    exactly what the ECU would, with the model's lines (CalibrationError)."""
    new = with_updates(cal, updates)
    problems = layout.shape_problems(new)
    if problems:
        raise CalibrationError(problems)
    return new


def run_in_background() -> None:
    """Make the calling thread (or process) an ordinary one, away from the real-time loop.

    Threads and children inherit the scheduling policy and CPU affinity of their creator: without
    this, a calibration worker started from a SCHED_FIFO loop pinned to one CPU would compete with
    that loop at its priority on its CPU. Best effort: where it is not allowed it changes nothing.
    """
    with contextlib.suppress(AttributeError, OSError, PermissionError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    with contextlib.suppress(AttributeError, OSError, PermissionError):
        os.sched_setaffinity(0, range(os.cpu_count() or 1))
    with contextlib.suppress(OSError, PermissionError):
        os.setpriority(os.PRIO_PROCESS, 0, BACKGROUND_NICE)


def _design_process() -> None:
    """The design process runs in the background with one BLAS thread: its matrices are at most
    14×14, and pools of spinning BLAS threads would take the loop's CPU (`limit_blas_threads`)."""
    run_in_background()
    limit_blas_threads()


def _ready() -> bool:
    return True


class ProcessDesigner:
    """Runs :func:`design_checked_table` and the robust-stability gate (:meth:`certify`) in a child
    process, spawned here (not at the first write, so it starts before real-time options are applied
    to the loop) and reused: cvxpy is never imported by, nor runs under the interpreter lock of, the
    25 ms loop.

    The start is not waited for: a spawned interpreter importing NumPy/SciPy takes ~1 s here and
    tens of seconds on an emulated CPU, and the runtime must not wait for it to begin its loop.
    The first design waits up to `start_timeout_s` for the child, every design up to `timeout_s`.
    """

    def __init__(self, timeout_s: float = 30.0, start_timeout_s: float = 600.0) -> None:
        self.timeout_s = timeout_s
        self.start_timeout_s = start_timeout_s
        self._pool = concurrent.futures.ProcessPoolExecutor(
            max_workers=1, mp_context=multiprocessing.get_context("spawn"), initializer=_design_process
        )
        self._started: concurrent.futures.Future[bool] | None = self._pool.submit(_ready)

    def __call__(self, params: SpeedDesignParameters) -> GainTable:
        if self._started is not None:
            self._started.result(timeout=self.start_timeout_s)
            self._started = None
        return self._pool.submit(_design_and_keep, params).result(timeout=self.timeout_s)

    def certify(self, params: GateParameters, table: GainTable) -> GateVerdict:
        """:func:`analysis.gate.certify` in the child of the table designed for ``params.design``:
        the one it designed last if that is it (it is after a design), so ``table`` (the same) is not
        pickled under the loop's interpreter lock to be sent there, else designed again there."""
        return self._pool.submit(_certify_designed, params).result(timeout=self.timeout_s)

    def prepare(self, params: GateParameters) -> None:
        """Certify ``params`` in the child without waiting: it imports cvxpy and compiles the problems
        then, not during the first write that needs them (a second or more; a master waits 2 s)."""
        self._pool.submit(_certify_designed, params)

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


_designed: list[tuple[SpeedDesignParameters, GainTable]] = []
"""In the design process: the last table it designed and its parameters."""


def _design_and_keep(params: SpeedDesignParameters) -> GainTable:
    table = design_checked_table(params)
    _designed[:] = [(params, table)]
    return table


def _certify_designed(params: GateParameters) -> GateVerdict:
    kept = [table for design, table in _designed if same_design(design, params.design)]
    return certify(params, kept[0] if kept else None)


def same_design(a: SpeedDesignParameters, b: SpeedDesignParameters) -> bool:
    """Whether two parameter sets give the same gain table (so the running one can be reused)."""
    return all(
        np.array_equal(getattr(a, f.name), getattr(b, f.name))
        for f in dataclasses.fields(SpeedDesignParameters)
    )


class CalibrationService:
    """The working and reference calibrations and the one worker that changes the working one."""

    def __init__(
        self,
        reference: Calibration,
        working: Calibration,
        layout: CalibrationLayout,
        mailbox: CalibrationMailbox,
        store: CalibrationStore | None = None,
        audit: AuditLog | None = None,
        designer: Designer = design_checked_table,
        certifier: Certifier | None = None,
    ) -> None:
        """``certifier`` defaults to the designer's own process (:meth:`ProcessDesigner.certify`), else
        :func:`analysis.gate.certify` on the worker thread."""
        self.reference = reference
        self.layout = layout
        self.mailbox = mailbox
        self.store = store
        self.audit = audit
        self.designer = designer
        if certifier is None and isinstance(designer, ProcessDesigner):
            certifier = designer.certify
            designer.prepare(gate_parameters(working))
        self.certifier = certifier or certify
        self._verdicts: dict[tuple[object, ...], GateVerdict] = {}
        self._lock = threading.Lock()
        self._working = working
        self._tables: list[tuple[SpeedDesignParameters, GainTable]] = []
        self._ecu_page = WORKING_PAGE
        self._sequence = 0
        self._worker = concurrent.futures.ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="xcp-calibration", initializer=run_in_background
        )

    @property
    def working(self) -> Calibration:
        with self._lock:
            return self._working

    @property
    def ecu_page(self) -> int:
        return self._ecu_page

    def page_calibration(self, page: int) -> Calibration:
        return self.working if page == WORKING_PAGE else self.reference

    def submit_updates(self, updates: Mapping[str, Any], who: str) -> Future[ChangeOutcome]:
        """Validate, design, persist and post ``updates`` (dotted path → value) as one atomic change."""
        return self._worker.submit(self._guarded, self._change, dict(updates), None, who)

    def submit_revert(self, who: str) -> Future[ChangeOutcome]:
        """Make the working page a copy of the reference page (COPY_CAL_PAGE reference → working)."""
        return self._worker.submit(self._guarded, self._change, None, self.reference, who)

    def submit_ecu_page(self, page: int, who: str) -> Future[ChangeOutcome]:
        """Let the runtime use ``page`` (SET_CAL_PAGE for the ECU): its calibration is posted."""
        return self._worker.submit(self._guarded, self._select_page, page, who)

    def close(self) -> None:
        self._worker.shutdown(wait=True)

    def _guarded(self, call: Callable[..., ChangeOutcome], *args: Any) -> ChangeOutcome:
        try:
            return call(*args)
        except Exception as exc:  # the worker must answer every request, whatever went wrong
            log.exception("calibration request failed")
            return ChangeOutcome(False, Err.GENERIC, f"{type(exc).__name__}: {exc}")

    def _change(
        self, updates: dict[str, Any] | None, replacement: Calibration | None, who: str
    ) -> ChangeOutcome:
        old = self.working
        if replacement is not None:
            updates = {
                p.update_path: get_parameter(replacement, p.update_path) for p in self.layout.parameters
            }
        assert updates is not None
        changes = {path: (plain_value(_old_value(old, path)), plain_value(v)) for path, v in updates.items()}
        try:
            new = validated_change(self.layout, old if replacement is None else replacement, updates)
        except CalibrationError as exc:
            return self._refuse(who, changes, Err.OUT_OF_RANGE, "; ".join(exc.problems))
        changes = {
            path: (old_value, plain_value(get_parameter(new, path)))
            for path, (old_value, _) in changes.items()
        }
        changes = {path: pair for path, pair in changes.items() if _differs(*pair)}
        if not changes:
            return ChangeOutcome(True)
        try:
            table = self._table_for(new)
            controller = build_controller(new, table)
            problem = self._gate_problem(new, table, changes)
        except (DesignError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            problem = f"gain design refused: {exc}"
        if problem is not None:
            return self._refuse(who, changes, Err.OUT_OF_RANGE, problem)
        request = digest = ""
        if self.store is not None:
            digest = calibration_digest(new)
            if self.audit is not None:
                try:
                    request = self.audit.begin(who, changes, digest)
                except OSError as exc:
                    reason = f"cannot write the audit log {self.audit.path}: {exc.strerror or exc}"
                    return self._refuse(who, changes, Err.GENERIC, reason)
            try:
                self.store.save(new)
            except StoreError as exc:
                return self._refuse(who, changes, Err.GENERIC, str(exc), request)
        with self._lock:
            self._working = new
            self._sequence += 1
            sequence = self._sequence
        if self._ecu_page == WORKING_PAGE:
            self.mailbox.post(CalibrationChange(new, controller, sequence))
        self._record(who, changes, ACCEPTED, request=request, sha256=digest)
        return ChangeOutcome(True)

    def _select_page(self, page: int, who: str) -> ChangeOutcome:
        if page == self._ecu_page:
            return ChangeOutcome(True)
        cal = self.page_calibration(page)
        try:
            controller = build_controller(cal, self._table_for(cal))
        except (DesignError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            return ChangeOutcome(False, Err.PAGE_NOT_VALID, f"gain design refused: {exc}")
        with self._lock:
            self._sequence += 1
            sequence = self._sequence
        self._ecu_page = page
        self.mailbox.post(CalibrationChange(cal, controller, sequence))
        name = "reference" if page == REFERENCE_PAGE else "working"
        log.info("%s: the runtime now uses the %s page", who, name)
        return ChangeOutcome(True)

    def remember_table(self, cal: Calibration, table: GainTable) -> None:
        """Register the table the runtime already runs for ``cal``, so changes that keep the design reuse
        it (and keep the LQ integrator, see mailbox.py) instead of designing it again."""
        self._tables.insert(0, (speed_design_parameters(cal), table))
        del self._tables[TABLE_CACHE_SIZE:]

    def _table_for(self, cal: Calibration) -> GainTable:
        """A cached table designed for the same parameters, else a new (checked) design."""
        params = speed_design_parameters(cal)
        for cached_params, table in self._tables:
            if same_design(cached_params, params):
                return table
        table = self.designer(params)
        self._tables.insert(0, (params, table))
        del self._tables[TABLE_CACHE_SIZE:]
        return table

    def _gate_problem(self, cal: Calibration, table: GainTable, changes: Mapping[str, object]) -> str | None:
        """Why ``cal`` fails the robust-stability gate (one line), or None: the adaptation's rate
        (no solver: checked here) if ``changes`` touch what it reads, then the certificate if they
        touch what it reads (verdicts cached)."""
        if any(path in RATE_PATHS for path in changes):
            too_fast = adaptation_rate(cal).refusal(cal.adaptation.rate_bound)
            if too_fast is not None:
                return too_fast
        if not any(path in GATE_PATHS for path in changes):
            return None
        params = gate_parameters(cal)
        verdict = self._verdicts.get(params.key)
        if verdict is None:
            try:
                verdict = self.certifier(params, table)
            except ModuleNotFoundError as exc:
                return f"robust-stability gate unavailable: {missing_extra(exc) or exc}"
            if len(self._verdicts) >= TABLE_CACHE_SIZE:
                del self._verdicts[next(iter(self._verdicts))]
            self._verdicts[params.key] = verdict
            log.info("calibration gate: %s (%.2f s)", verdict.reason, verdict.elapsed_s)
        return None if verdict.passed else verdict.reason

    def _refuse(
        self, who: str, changes: Mapping[str, tuple[Any, Any]], error: Err, reason: str, request: str = ""
    ) -> ChangeOutcome:
        log.warning("calibration change by %s refused: %s", who, reason)
        self._record(who, changes, REFUSED, reason=reason, request=request)
        return ChangeOutcome(False, error, reason)

    def _record(self, who: str, changes: Mapping[str, tuple[Any, Any]], outcome: str, **fields: str) -> None:
        """An outcome line (``fields`` as `AuditLog.record` takes them); one that cannot be written
        is logged, and its pending line stays open."""
        if self.audit is None:
            return
        try:
            self.audit.record(who, changes, outcome, **fields)
        except OSError:
            log.exception("cannot write the calibration audit log %s", self.audit.path)


def _old_value(cal: Calibration, path: str) -> Any:
    try:
        return get_parameter(cal, path)
    except (CalibrationError, AttributeError):
        return None


def _differs(old: Any, new: Any) -> bool:
    return plain_value(old) != plain_value(new)
