"""Wiring the XCP slave into a built runtime: the step-boundary hook, the DAQ events, start-up.

``attach_xcp`` puts :class:`XcpInputStage` in front of the executive's input stage (at the start of
every release: apply a pending calibration, then the CAN inputs, then the bounded XCP work),
appends :class:`DaqEventTask` after the AFR and status tasks (DAQ event 0 with the values of the
step just run) and, when the runtime has a knock task, fires DAQ event 1 after each knock result.
XCP either shares the runtime's bus (the transport joins the frame router as an event task, so
commands are answered as they arrive) or has a bus of its own (polled once per release).

``load_working_calibration`` is the start-up rule: the persisted working calibration if its
integrity check, the calibration model and the layout accept it, else the previous one, else the
shipped calibration; every refusal is returned as a message for the operator. ``XcpState.open``
then resolves a request the ECU stopped in (its pending audit line) against the file it loaded.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from ecu_runtime.calibration import Calibration
from ecu_runtime.can.contract import load_contract
from ecu_runtime.knock import KnockResult
from ecu_runtime.runtime.afr_task import AfrTask
from ecu_runtime.runtime.app import CanInputStage, Runtime
from ecu_runtime.runtime.executive import InputStage
from ecu_runtime.runtime.knock_task import KnockTask
from ecu_runtime.xcp.calibration_service import (
    CalibrationService,
    Designer,
    ProcessDesigner,
    design_checked_table,
)
from ecu_runtime.xcp.can_transport import DEFAULT_IDS, XcpCanIds, XcpCanTransport
from ecu_runtime.xcp.layout import CalibrationLayout
from ecu_runtime.xcp.mailbox import CalibrationMailbox, apply_change
from ecu_runtime.xcp.measurements import MeasurementRegistry, measurement_registry
from ecu_runtime.xcp.persistence import AuditLog, CalibrationStore, LoadResult
from ecu_runtime.xcp.protocol import EVENT_KNOCK, EVENT_STEP, XcpSlave
from ecu_runtime.xcp.security import SeedKeyGuard

log = logging.getLogger(__name__)


class XcpInputStage:
    """Before each release's tasks: a pending calibration takes effect, then inputs, then XCP.

    ``poll_bus`` is True when the transport has a bus of its own (it is then read here), False when
    it shares the runtime's bus (the runtime routes its frames; only deferred answers go out here).
    """

    def __init__(
        self,
        inner: InputStage,
        afr: AfrTask,
        knock: KnockTask | None,
        mailbox: CalibrationMailbox,
        transport: XcpCanTransport | None = None,
        poll_bus: bool = True,
    ) -> None:
        self.inner = inner
        self.afr = afr
        self.knock = knock
        self.mailbox = mailbox
        self.transport = transport
        self.poll_bus = poll_bus
        self.applied = 0

    def before_step(self, now_s: float) -> None:
        change = self.mailbox.take_pending()
        if change is not None:
            apply_change(self.afr, self.knock, change)
            self.applied += 1
            log.info("calibration change %d in effect from t=%.3f s", change.sequence, now_s)
        self.inner.before_step(now_s)
        if self.transport is None:
            return
        if self.poll_bus:
            self.transport.poll()
        else:
            self.transport.poll_completions()


class DaqEventTask:
    """Fires a DAQ event channel after the tasks of every ``period_steps``-th release."""

    def __init__(self, transport: XcpCanTransport, channel: int = EVENT_STEP, period_steps: int = 1) -> None:
        self.transport = transport
        self.channel = channel
        self.period_steps = period_steps

    def on_step(self, now_s: float) -> None:
        self.transport.on_event(self.channel, now_s)


def load_working_calibration(
    reference: Calibration, store: CalibrationStore, layout: CalibrationLayout
) -> tuple[Calibration, list[str]]:
    """The calibration to start with and one message per refused persisted file (see module doc)."""
    return start_calibration(reference, store, store.load(check=layout.shape_problems))


def start_calibration(
    reference: Calibration, store: CalibrationStore, result: LoadResult
) -> tuple[Calibration, list[str]]:
    """What ``load_working_calibration`` returns, from what ``store`` loaded."""
    messages = list(result.refused)
    if result.calibration is None:
        if messages:
            messages.append(f"using the shipped calibration instead of {store.path}")
        return reference, messages
    if messages:
        messages.append(f"using {result.source}")
    return result.calibration, messages


@dataclass
class XcpAttachment:
    """Everything ``attach_xcp`` built, for the caller to inspect and close."""

    layout: CalibrationLayout
    registry: MeasurementRegistry
    mailbox: CalibrationMailbox
    service: CalibrationService
    slave: XcpSlave
    transport: XcpCanTransport
    input_stage: XcpInputStage
    closers: list[Callable[[], None]] = field(default_factory=list)
    """What else to close with it (a designer process it started)."""

    def close(self) -> None:
        self.service.close()
        for close in self.closers:
            close()


@dataclass
class XcpState:
    """The calibrations a run starts from and where accepted changes go (for ``ecu-runtime run``).

    Files, by default next to the calibration file: ``<stem>.working.toml`` (the accepted
    calibration, integrity-checked, with ``.prev``) and ``<stem>.calibration-log.jsonl`` (the audit
    log). ``messages`` says which persisted files were refused at start and what is used instead;
    ``recovered`` is the audit entry resolving a request the ECU stopped in, if there was one.
    """

    reference: Calibration
    working: Calibration
    layout: CalibrationLayout
    store: CalibrationStore
    audit: AuditLog
    messages: list[str]
    recovered: dict[str, Any] | None = None

    @classmethod
    def open(cls, reference: Calibration, calibration_file: Path, state_dir: Path | None = None) -> XcpState:
        directory = state_dir if state_dir is not None else calibration_file.parent
        stem = calibration_file.stem
        layout = CalibrationLayout.from_calibration(reference)
        store = CalibrationStore(directory / f"{stem}.working.toml")
        audit = AuditLog(directory / f"{stem}.calibration-log.jsonl")
        loaded = store.load(check=layout.shape_problems)
        working, messages = start_calibration(reference, store, loaded)
        try:
            recovered = audit.resolve_interrupted(loaded)
        except OSError as exc:  # an unreadable audit log must not keep the engine from running
            log.error("cannot resolve an interrupted calibration write in %s: %s", audit.path, exc)
            recovered = None
        return cls(reference, working, layout, store, audit, messages, recovered)

    def attach(
        self,
        runtime: Runtime,
        bus: can.BusABC,
        secret: bytes | None,
        ids: XcpCanIds = DEFAULT_IDS,
        designer: Designer | None = None,
        peer: str = "xcp",
    ) -> XcpAttachment:
        """``attach_xcp`` for a runtime built from ``self.working``; gains are designed in a child
        process unless ``designer`` says otherwise (or there is no key, so no write can come)."""
        process = None
        if designer is None and secret is None:
            designer = design_checked_table  # without a key nothing can be written: no worker process
        elif designer is None:
            process = ProcessDesigner()
            designer = process
        attachment = attach_xcp(
            runtime,
            self.reference,
            self.working,
            bus,
            secret,
            self.store,
            self.audit,
            ids,
            designer,
            peer,
        )
        if process is not None:
            attachment.closers.append(process.close)
        return attachment


def attach_xcp(
    runtime: Runtime,
    reference: Calibration,
    working: Calibration,
    bus: can.BusABC,
    secret: bytes | None,
    store: CalibrationStore | None,
    audit: AuditLog | None,
    ids: XcpCanIds = DEFAULT_IDS,
    designer: Designer = design_checked_table,
    peer: str = "xcp",
) -> XcpAttachment:
    """Serve XCP on ``bus`` for ``runtime`` (built from ``working``); ``reference`` is the shipped page.

    If ``bus`` is the runtime's own bus, the transport is registered with its frame router; on
    SocketCAN the runtime's receive filter must then include ``ids.command``.
    """
    layout = CalibrationLayout.from_calibration(reference)
    registry = measurement_registry(layout, load_contract(), runtime.afr, runtime.deadlines, runtime.knock)
    mailbox = CalibrationMailbox()
    service = CalibrationService(reference, working, layout, mailbox, store, audit, designer)
    service.remember_table(working, runtime.afr.controller.table)
    slave = XcpSlave(layout, service, registry, SeedKeyGuard(secret), peer=peer)
    transport = XcpCanTransport(slave, bus, ids)
    inner = runtime.executive.inputs
    shared = isinstance(inner, CanInputStage) and inner.bus is bus
    if shared:
        inner.router.add(transport)
    stage = XcpInputStage(inner, runtime.afr, runtime.knock, mailbox, transport, poll_bus=not shared)
    runtime.executive.inputs = stage
    runtime.executive.tasks.append(DaqEventTask(transport))
    if runtime.knock is not None:
        _fire_after_knock_results(runtime, transport)
    return XcpAttachment(layout, registry, mailbox, service, slave, transport, stage)


def _fire_after_knock_results(runtime: Runtime, transport: XcpCanTransport) -> None:
    knock = runtime.knock
    assert knock is not None
    previous = knock.on_result

    def on_result(result: KnockResult, now_s: float) -> None:
        if previous is not None:
            previous(result, now_s)
        transport.on_event(EVENT_KNOCK, now_s)

    knock.on_result = on_result
