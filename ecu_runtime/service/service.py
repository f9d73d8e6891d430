"""The service loop of `ecu-runtime run`: the runtime of `build_runtime` on a real bus in real time.

Order of a run: build the runtime (with the bus-health, bus-silence and watchdog tasks), apply
and report the real-time options, tell systemd it is ready, run the 25 ms executive until a stop
request or the duration, then at the next aligned release send the safe last command (see
`safe_command`) and log the run summary. The safe command goes out even when the loop itself
fails, before the error propagates.
"""

from __future__ import annotations

import dataclasses
import gc
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import cantools

from ecu_runtime.calibration import Calibration
from ecu_runtime.runtime.app import Runtime, build_runtime
from ecu_runtime.runtime.clock import Clock, RealTimeClock
from ecu_runtime.runtime.executive import StepTask
from ecu_runtime.runtime.input_latch import DEFAULT_GUARD_S, BusClockGrid
from ecu_runtime.runtime.timing import TimingSummary
from ecu_runtime.service.bus_health import BusHealthTask
from ecu_runtime.service.bus_silence import SilenceWatch
from ecu_runtime.service.logs import log_event
from ecu_runtime.service.realtime_setup import (
    GcPolicy,
    OptionReport,
    RealtimeOptions,
    RealtimeSetupError,
    apply_realtime,
)
from ecu_runtime.service.reopening_bus import ReopeningBus
from ecu_runtime.service.safe_command import send_safe_command
from ecu_runtime.service.sd_notify import SystemdNotifier, WatchdogTask
from ecu_runtime.service.signals import StopRequest


@dataclass(frozen=True)
class ServiceSettings:
    realtime: RealtimeOptions = field(default_factory=RealtimeOptions)
    require_realtime: bool = False
    """Refuse to run (RealtimeSetupError) if any requested real-time option failed."""
    duration_s: float | None = None
    """Stop after this long; None: until a stop request."""
    latch_inputs: bool = False
    """Releases on the grid of the bus's CLOCK_REALTIME timestamps, sensor inputs latched at
    them (`runtime.input_latch`): for SocketCAN, so that a bus log replays step for step. The
    grid is read against time.monotonic, the default real-time clock's."""
    input_guard_s: float = DEFAULT_GUARD_S
    """With the latch: how long after its grid point each release runs (`runtime.input_latch`)."""


class Closable(Protocol):
    def close(self) -> None: ...


def run_service(
    cal: Calibration,
    bus: ReopeningBus,
    stop: StopRequest,
    settings: ServiceSettings,
    clock: Clock | None = None,
    db: cantools.database.Database | None = None,
    notifier: SystemdNotifier | None = None,
    attach: Callable[[Runtime], Closable] | None = None,
) -> dict[str, Any]:
    """Run until `stop` is requested or the duration; returns the summary it also logs.

    The caller owns the bus (opens and shuts it down) and the signal handlers that set `stop`;
    the run opens the bus again if its interface is deleted and re-created (`BusHealthTask`).
    `attach(runtime)` adds a service to the built runtime before it starts (the XCP slave) and is
    closed when the run ends.
    """
    clock = clock if clock is not None else RealTimeClock()
    own_notifier = notifier is None
    notifier = notifier if notifier is not None else SystemdNotifier()
    health = BusHealthTask(bus)
    extra: list[StepTask] = [health]
    if notifier.watchdog_s is not None:
        extra.append(WatchdogTask(notifier, cal.plant.sample_time_s))
    grid = (
        BusClockGrid.of_system_clock(cal.plant.sample_time_s, settings.input_guard_s)
        if settings.latch_inputs
        else None
    )
    runtime = build_runtime(cal, bus, clock, db, extra_tasks=extra, grid=grid)
    silence = SilenceWatch(lambda: consumed_frames(runtime))
    runtime.executive.tasks.append(silence)
    attachment = attach(runtime) if attach is not None else None
    reports = apply_realtime(settings.realtime)
    try:
        _report(reports, settings.require_realtime)
        notifier.notify("READY=1")
        log_event(
            "running",
            period_ms=cal.plant.sample_time_s * 1e3,
            scheme=str(cal.adaptation.scheme),
            duration_s=settings.duration_s,
            systemd=notifier.enabled,
            watchdog_s=notifier.watchdog_s,
            input_latch="bus-clock grid" if grid is not None else "off",
            bus_clock_offset_s=grid.offset_ns / 1e9 if grid is not None else None,
            input_guard_ms=grid.guard_ns / 1e6 if grid is not None else None,
        )
        started = time.monotonic()
        try:
            timing = runtime.executive.run(duration_s=settings.duration_s, stop=stop)
        finally:
            notifier.notify("STOPPING=1")
            _send_safe_command(runtime, clock)
        reason = stop.reason or "duration reached"
        summary = run_summary(runtime, timing, health, silence, reason, time.monotonic() - started)
        log_event("summary", **summary)
        return summary
    finally:
        _restore_gc(settings.realtime.gc_policy)
        if attachment is not None:
            attachment.close()
        if own_notifier:
            notifier.close()


def _report(reports: list[OptionReport], required: bool) -> None:
    for report in reports:
        level = logging.INFO if report.applied else logging.WARNING
        log_event("rt_option", level=level, **dataclasses.asdict(report))
    failed = [r for r in reports if not r.applied]
    if failed and required:
        names = ", ".join(f"{r.option} ({r.detail})" for r in failed)
        raise RealtimeSetupError(f"real-time options required but not applied: {names}")


def _send_safe_command(runtime: Runtime, clock: Clock) -> None:
    """At the next aligned release, so the receiver sees the usual 25 ms cadence up to the end."""
    executive = runtime.executive
    if executive.start_s is not None:
        clock.wait_until(executive.start_s + executive.release_index * executive.period_s)
    try:
        command, sent = send_safe_command(runtime.afr, clock.now())
    except Exception:  # the stop path must finish and log even if building the command fails
        logging.getLogger(__name__).exception("safe last command could not be built")
        return
    log_event("safe_command", sent=sent, **{**dataclasses.asdict(command), "mode": command.mode.name})


def _restore_gc(policy: GcPolicy) -> None:
    """Leave the interpreter as found (the service may run inside a larger process, e.g. tests)."""
    if policy is GcPolicy.DISABLE:
        gc.enable()
    elif policy is GcPolicy.FREEZE:
        gc.unfreeze()


def consumed_frames(runtime: Runtime) -> int:
    """Frames of the consumed ids received so far, good or bad (they reached an RX monitor)."""
    return sum(monitor.counters.frames for monitor in runtime.monitors.values())


def run_summary(
    runtime: Runtime,
    timing: TimingSummary,
    health: BusHealthTask,
    silence: SilenceWatch,
    reason: str,
    wall_s: float,
) -> dict[str, Any]:
    """Deadline statistics and every counter of the run, as one structured log line."""
    executive = runtime.executive
    status = runtime.afr.status
    bus = health.counters
    return {
        "reason": reason,
        "wall_s": round(wall_s, 3),
        "timing": dataclasses.asdict(timing),
        "task_faults": {
            "count": executive.faults.count,
            "by_task": dict(executive.faults.by_task),
            "last": executive.faults.last,
        },
        "event_faults": runtime.router.event_faults,
        "rx": {name: dataclasses.asdict(m.counters) for name, m in runtime.monitors.items()},
        "dispatch": dataclasses.asdict(runtime.dispatcher.counters),
        "input_latch": None
        if runtime.latch is None
        else {
            "late_frames": runtime.latch.late_frames,
            "late_age_max_ms": round(runtime.latch.late_age_max_s * 1e3, 3),
            "first_late_stamp_s": runtime.latch.first_late_stamp_s,
        },
        "bus": {
            "send_errors": bus.send_errors,
            "receive_errors": bus.receive_errors,
            "last_error": bus.last_error,
            "outages": health.outages,
            "error_frames": bus.error_frames,
            "error_classes": dict(bus.error_classes),
            "reopens": health.bus.reopens,
            "silences": silence.silences,
        },
        "final": None
        if status is None
        else {
            "mode": status.mode.name,
            "alpha_hat": status.alpha_hat,
            "ethanol_percent": status.ethanol_percent,
        },
        "gc": {"enabled": gc.isenabled(), "collections": [s["collections"] for s in gc.get_stats()]},
    }
