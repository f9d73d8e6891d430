"""Soak: the real-time service against the virtual engine for minutes, its memory and timing watched.

A deployed ECU runs for days: memory that grows by a little every step, an exception that only a
rare path raises, or lateness that creeps up would not show in a test of seconds. The soak runs
what `ecu-runtime run` runs (`run_service` on a RealTimeClock, XCP attached as `run` attaches it,
the default real-time options) in the calling thread, and the virtual engine in a thread of the
same process under hil-sim's own real-time loop (`hil_sim.cli.run`), both on python-can's
`virtual` interface: it connects buses of one process only, and this host has no kernel CAN. The
engine drives a generated scenario of the run's length (`soak_scenario`): the operating point
changes every two minutes, the fuel switches between gasoline and E85 every ten, and the trap
asks for a regeneration about once a minute.

Measured: RSS (VmRSS of /proc/self/status, the whole process, engine included) sampled through
the run, its growth per hour as the slope of a least-squares line through the samples after the
first minute (imports finish, every path allocates its first objects and the allocator's arenas
settle in it); exceptions (task faults + event-task faults + error log records: a fault is also
logged, so one fault may count twice, and the requirement is 0 either way); releases, overruns,
deadline misses (releases skipped) and lateness p50/p99/max, also for the first and the last tenth
of the run, to show whether lateness drifts; the time in each mode and the regenerations.
"""

from __future__ import annotations

import logging
import math
import tempfile
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import can
import numpy as np

import hil_sim
from ecu_runtime.calibration import load_calibration
from ecu_runtime.can.bus import BusConfig
from ecu_runtime.can.contract import load_contract
from ecu_runtime.runtime.app import Runtime, receive_ids
from ecu_runtime.runtime.modes import Mode
from ecu_runtime.runtime.timing import N_BINS, LatencyHistogram
from ecu_runtime.service.reopening_bus import ReopeningBus
from ecu_runtime.service.service import ServiceSettings, run_service
from ecu_runtime.service.signals import StopRequest
from ecu_runtime.xcp.can_transport import DEFAULT_IDS
from ecu_runtime.xcp.runtime_hook import XcpAttachment, XcpState
from hil_sim.cli import RunSummary
from hil_sim.cli import run as run_engine
from hil_sim.scenario import FuelSection, LntSection, ProfilePoint, Scenario, StepSegment

SHIPPED = Path(__file__).resolve().parents[1] / "calibrations" / "lean_burn_e85.toml"
RSS_LIMIT_MB_PER_H = 2.0
SETTLE_S = 60.0
"""RSS growth is fitted after this much of the run (or its first half, in a shorter run)."""
OPERATING_POINTS = ((1500.0, 0.58), (2500.0, 0.50), (2000.0, 0.70), (1200.0, 0.45), (3000.0, 0.60))
"""(speed rpm, relative load) held in turn."""
HOLD_S = 120.0
RAMP_S = 10.0
FUEL_SWITCH_S = 600.0
ENGINE_MARGIN_S = 10.0
"""The engine runs this much longer than the service, so the service never sees it stop."""
ERROR_LINES_KEPT = 20


def soak_scenario(minutes: float, seed: int = 1) -> Scenario:
    """`minutes` (plus a margin) of driving: each operating point held two minutes with a 10 s
    ramp to the next, gasoline → E85 → gasoline steps every ten minutes, the trap nearly full at
    the start (a regeneration within seconds) and then filling at its default rate."""
    duration_s = minutes * 60.0 + ENGINE_MARGIN_S
    profile = []
    k = 0
    while k * HOLD_S <= duration_s:
        speed, load = OPERATING_POINTS[k % len(OPERATING_POINTS)]
        profile.append(ProfilePoint(t_s=k * HOLD_S + (RAMP_S if k else 0.0), speed_rpm=speed, load=load))
        profile.append(ProfilePoint(t_s=(k + 1) * HOLD_S, speed_rpm=speed, load=load))
        k += 1
    switches = int(duration_s // FUEL_SWITCH_S)
    segments = tuple(
        StepSegment(
            kind="step", start_s=(i + 1) * FUEL_SWITCH_S, to_ethanol_percent=85.0 if i % 2 == 0 else 0.0
        )
        for i in range(switches)
    )
    return Scenario(
        name="soak",
        description=f"{minutes:g} min of operating-point changes, fuel switches and regenerations",
        duration_s=duration_s,
        seed=seed,
        profile=tuple(profile),
        lnt=LntSection(initial_storage_percent=77.0),
        fuel=FuelSection(segments=segments),
    )


def rss_mb() -> float:
    """Resident set size of this process (VmRSS), MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


class ErrorLog(logging.Handler):
    """Counts the warning and error records of the run and keeps the first few as lines."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.counts: Counter[str] = Counter()
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.counts[record.levelname] += 1
        if len(self.lines) < ERROR_LINES_KEPT:
            self.lines.append(
                f"{record.levelname} {getattr(record, 'event', record.name)} {record.getMessage()}"
            )


class ModeTally:
    """Step task: releases spent in each mode, and how often REGEN was entered."""

    period_steps = 1

    def __init__(self, runtime: Runtime) -> None:
        self.afr = runtime.afr
        self.steps: Counter[str] = Counter()
        self.regenerations = 0
        self._last: Mode | None = None

    def on_step(self, now_s: float) -> None:
        status = self.afr.status
        if status is None:
            return
        self.steps[status.mode.name] += 1
        if status.mode is Mode.REGEN and self._last is not Mode.REGEN:
            self.regenerations += 1
        self._last = status.mode


class Background:
    """The engine under hil-sim's real-time loop and the RSS and lateness sampler, each in a
    thread, started once the service's runtime is built (`start`, from its attach hook).

    The sampler allocates nothing while the run goes on (its own growth would be measured):
    RSS samples and the four copies of the lateness histogram (at the start, after a tenth of
    the run, at nine tenths and at the end) go into arrays filled before the start."""

    def __init__(self, engine: hil_sim.VirtualEngine, sample_s: float, duration_s: float) -> None:
        self.engine = engine
        self.sample_s = sample_s
        self.runtime: Runtime | None = None
        self.t0 = 0.0
        self.rss = np.full((math.ceil(duration_s / sample_s) + 3, 2), np.nan)
        """(time, RSS MB) rows, NaN where not (yet) sampled."""
        self.samples = 0
        self.histogram_at_s = np.array([0.0, duration_s / 10, duration_s * 0.9, math.inf])
        self.histograms = np.full((len(self.histogram_at_s), N_BINS + 1), -1, dtype=np.int64)
        """Copies of the lateness histogram's counts: the releases between two of them."""
        self._histograms_taken = 0
        self.engine_run: RunSummary | None = None
        self._engine_stop = SimpleNamespace(stop=False)  # the flag hil-sim's loop polls
        self._sampler_stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def start(self, runtime: Runtime) -> None:
        self.runtime = runtime
        self.t0 = time.monotonic()
        self.sample()
        self._spawn(self._drive)
        self._spawn(self._sample_until_stopped)

    def stop(self) -> None:
        self._sampler_stop.set()
        self._engine_stop.stop = True
        for thread in self._threads:
            thread.join()
        if self.runtime is not None:
            self.histogram_at_s[self._histograms_taken :] = 0.0  # the ones still due (the last): now
            self.sample()

    def sample(self) -> None:
        now = time.monotonic() - self.t0
        row = min(self.samples, len(self.rss) - 1)
        self.rss[row] = now, rss_mb()
        self.samples = row + 1
        if self.runtime is None:
            return
        while (taken := self._histograms_taken) < len(self.histograms) and now >= self.histogram_at_s[taken]:
            self.histograms[taken] = self.runtime.deadlines.lateness.counts
            self.histogram_at_s[taken] = now
            self._histograms_taken = taken + 1

    def _drive(self) -> None:
        self.engine_run = run_engine(self.engine, self.engine.scenario.duration_s, 1.0, self._engine_stop)

    def _sample_until_stopped(self) -> None:
        while not self._sampler_stop.wait(self.sample_s):
            self.sample()

    def _spawn(self, body: Callable[[], None]) -> None:
        thread = threading.Thread(target=body, daemon=True)
        thread.start()
        self._threads.append(thread)


@dataclass(frozen=True)
class SoakReport:
    minutes: float
    wall_s: float
    rss_start_mb: float
    rss_settled_mb: float
    rss_end_mb: float
    rss_growth_mb_per_h: float
    rss_fit_after_s: float
    rss_samples: int
    task_faults: int
    event_faults: int
    logged_errors: int
    logged_warnings: int
    log_lines: list[str]
    steps: int
    overruns: int
    deadline_misses: int
    late_wakeups: int
    lateness_ms: dict[str, float]
    """p50, p99, max of the whole run."""
    lateness_first_tenth_ms: dict[str, float]
    lateness_last_tenth_ms: dict[str, float]
    execution_us: dict[str, float]
    mode_share: dict[str, float]
    regenerations: int
    engine_late_slots: int
    engine_worst_lateness_ms: float
    summary: dict[str, Any]
    """The service's own run summary."""

    @property
    def exceptions(self) -> int:
        return self.task_faults + self.event_faults + self.logged_errors

    @property
    def met(self) -> bool:
        return self.exceptions == 0 and self.rss_growth_mb_per_h <= RSS_LIMIT_MB_PER_H


def run_soak(
    minutes: float, calibration: Path = SHIPPED, seed: int = 1, sample_s: float = 10.0
) -> SoakReport:
    """Run the soak for `minutes` (see the module doc); RSS is sampled every `sample_s`, or
    more often in a short run (30 samples at least)."""
    if minutes <= 0:
        raise ValueError(f"minutes must be > 0, got {minutes}")
    duration_s = minutes * 60.0
    cal = load_calibration(calibration)
    db = load_contract()
    channel = f"soak-{uuid.uuid4().hex}"
    config = BusConfig("virtual", channel, receive_ids=(*receive_ids(db, cal), DEFAULT_IDS.command))
    ecu_bus = ReopeningBus(config)
    engine_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)  # as hil-sim's
    engine = hil_sim.VirtualEngine(engine_bus, soak_scenario(minutes, seed))
    background = Background(engine, min(sample_s, duration_s / 30), duration_s)
    tally: list[ModeTally] = []
    log = ErrorLog()
    root = logging.getLogger()
    root.addHandler(log)
    try:
        with tempfile.TemporaryDirectory() as state_dir:
            state = XcpState.open(cal, calibration, Path(state_dir))

            def attach(runtime: Runtime) -> XcpAttachment:
                tally.append(ModeTally(runtime))
                runtime.executive.tasks.append(tally[0])
                attachment = state.attach(runtime, ecu_bus, None, peer=f"virtual:{channel}")
                background.start(runtime)
                return attachment

            settings = ServiceSettings(duration_s=duration_s)
            try:
                summary = run_service(cal, ecu_bus, StopRequest(), settings, db=db, attach=attach)
            finally:
                background.stop()
    finally:
        root.removeHandler(log)
        ecu_bus.shutdown()
        engine_bus.shutdown()
    assert background.engine_run is not None
    return _report(minutes, summary, background, tally[0], log, background.engine_run)


def _report(
    minutes: float,
    summary: dict[str, Any],
    background: Background,
    tally: ModeTally,
    log: ErrorLog,
    engine: RunSummary,
) -> SoakReport:
    t, rss = background.rss[: background.samples].T
    wall_s = float(t[-1])
    fit_after = min(SETTLE_S, wall_s / 2)
    settled = t >= fit_after
    slope_per_s = float(np.polyfit(t[settled], rss[settled], 1)[0]) if settled.sum() >= 2 else float("nan")
    timing = summary["timing"]
    steps = sum(tally.steps.values())
    max_s = timing["lateness_max_ms"] / 1e3
    return SoakReport(
        minutes=minutes,
        wall_s=wall_s,
        rss_start_mb=float(rss[0]),
        rss_settled_mb=float(rss[settled][0]),
        rss_end_mb=float(rss[-1]),
        rss_growth_mb_per_h=slope_per_s * 3600.0,
        rss_fit_after_s=fit_after,
        rss_samples=int(settled.sum()),
        task_faults=summary["task_faults"]["count"],
        event_faults=summary["event_faults"],
        logged_errors=log.counts["ERROR"] + log.counts["CRITICAL"],
        logged_warnings=log.counts["WARNING"],
        log_lines=list(log.lines),
        steps=timing["steps"],
        overruns=timing["overruns"],
        deadline_misses=timing["skipped_releases"],
        late_wakeups=timing["late_wakeups"],
        lateness_ms={
            "p50": timing["lateness_p50_ms"],
            "p99": timing["lateness_p99_ms"],
            "max": timing["lateness_max_ms"],
        },
        lateness_first_tenth_ms=_window(background.histograms[0], background.histograms[1], max_s),
        lateness_last_tenth_ms=_window(background.histograms[2], background.histograms[3], max_s),
        execution_us={
            "p50": timing["execution_p50_us"],
            "p99": timing["execution_p99_us"],
            "max": timing["execution_max_us"],
        },
        mode_share={mode: n / steps for mode, n in sorted(tally.steps.items())} if steps else {},
        regenerations=tally.regenerations,
        engine_late_slots=engine.late_slots,
        engine_worst_lateness_ms=engine.worst_lateness_s * 1e3,
        summary=summary,
    )


def _window(before: np.ndarray, after: np.ndarray, max_s: float) -> dict[str, float]:
    """Lateness p50 and p99 of the releases between two copies of the histogram (`max_s`, the
    run's, stands past its last bin)."""
    window = LatencyHistogram()
    window.counts = (after - before).tolist()
    window.count = sum(window.counts)
    window.max_s = max_s
    return {"p50": window.percentile(50) * 1e3, "p99": window.percentile(99) * 1e3}


def report_lines(report: SoakReport) -> list[str]:
    """The figures as the soak command prints them."""
    r = report
    verdict = "met" if r.met else "NOT met"

    def ms(d: dict[str, float]) -> str:
        return ", ".join(f"{k} {v:.3f} ms" for k, v in d.items())

    bus = r.summary["bus"]
    return [
        f"soak: {r.minutes:g} min ({r.wall_s:.1f} s wall) of `run_service` on a RealTimeClock against "
        "the virtual engine (hil-sim's loop in a thread), python-can virtual bus, XCP attached",
        f"RSS: start {r.rss_start_mb:.1f} MB, at {r.rss_fit_after_s:.0f} s {r.rss_settled_mb:.1f} MB, "
        f"end {r.rss_end_mb:.1f} MB; growth {r.rss_growth_mb_per_h:+.3f} MB/h (line through "
        f"{r.rss_samples} samples after {r.rss_fit_after_s:.0f} s; limit {RSS_LIMIT_MB_PER_H:g} MB/h)",
        f"exceptions: {r.exceptions} (task faults {r.task_faults}, event faults {r.event_faults}, "
        f"logged errors {r.logged_errors}); warnings logged {r.logged_warnings}",
        f"releases: {r.steps} steps, {r.overruns} overruns, {r.deadline_misses} deadline misses "
        f"(releases skipped), {r.late_wakeups} wake-ups a period late",
        f"lateness: {ms(r.lateness_ms)}",
        f"  first tenth of the run: {ms(r.lateness_first_tenth_ms)}; "
        f"last tenth: {ms(r.lateness_last_tenth_ms)}",
        "step time: " + ", ".join(f"{k} {v:.0f} µs" for k, v in r.execution_us.items()),
        "modes: "
        + ", ".join(f"{m} {100 * s:.1f} %" for m, s in r.mode_share.items())
        + f"; {r.regenerations} regenerations; final α̂ {r.summary['final']['alpha_hat']:.4f}",
        f"engine: {r.engine_late_slots} late 1 ms slots (worst {r.engine_worst_lateness_ms:.2f} ms)",
        f"bus: send errors {bus['send_errors']}, receive errors {bus['receive_errors']}, "
        f"silences {bus['silences']}, error frames {bus['error_frames']}",
        *[f"  log: {line}" for line in r.log_lines],
        f"requirement (RSS growth <= {RSS_LIMIT_MB_PER_H:g} MB/h after the first minute, "
        f"0 exceptions): {verdict}",
    ]
