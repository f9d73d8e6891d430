"""Offline replay: a log's sensor frames through the runtime of `build_runtime`, in simulated time.

With the live ECU's INJECTOR_CMD frames in the log, the replay's releases follow the live ones, as
`LiveInputs` says the live ECU took its inputs. `ecu-runtime run` on SocketCAN latches them
(`runtime.input_latch`): its releases lie on the period grid of the bus timestamps' clock and each
takes the frames stamped up to it, so the replay puts its releases on the same grid points and
gives each exactly the live step's inputs (LATCHED, the default). An ECU that takes what has
arrived when it drains (ARRIVAL: one without the latch) is followed up to the time it sent its
command, which is exact but for frames arriving during its step. Releases the live ECU skipped
(an overrun: no command logged for them) are skipped too, so the controller steps when the live
one did; after skipped releases of a latched one, which release a command was is read from the
command itself (`following`). Without live commands the grid starts at the first frame. The
simulated clock never sleeps, so the replay runs as fast as the runtime's step allows.

What is measured comes from the log where the log has it: the true α and λ from HIL_TRUTH frames
(virtual-engine logs) for the same metrics `sim` reports, the speed from ENGINE_SPEED; without
HIL_TRUTH only runtime-side figures are reported. With the live ECU's frames in the log the
replay is also compared with it (`comparison`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cantools
import numpy as np

from ecu_runtime.calibration import Calibration
from ecu_runtime.can.contract import load_contract
from ecu_runtime.control.from_calibration import speed_design_parameters
from ecu_runtime.control.gain_table import GainTable
from ecu_runtime.replay.collector import collector_paused
from ecu_runtime.replay.comparison import LiveComparison, compare_live, mode_runs, pair_nearest
from ecu_runtime.replay.following import ReplayWorld, follow_latched
from ecu_runtime.replay.frame_feed import TIME_TOLERANCE_S, FeedInputStage, FrameFeed, ReleaseFeed
from ecu_runtime.replay.frame_table import FrameTable
from ecu_runtime.replay.frames import Columns, SortedFrames, decode_columns, sample_at, sort_frames
from ecu_runtime.replay.live_inputs import LiveInputs
from ecu_runtime.replay.live_phase import OnPhase, live_phase
from ecu_runtime.replay.live_skips import LiveSkips
from ecu_runtime.replay.log_reader import LogContents
from ecu_runtime.replay.sent_frames import SentFrames
from ecu_runtime.replay.stamps import logged_microseconds
from ecu_runtime.runtime.app import Runtime, build_runtime, receive_ids
from ecu_runtime.runtime.clock import SimulatedClock
from ecu_runtime.runtime.input_latch import DEFAULT_GUARD_S, RESOLUTION_NS, US_PER_S, BusClockGrid
from ecu_runtime.runtime.modes import Mode
from ecu_runtime.runtime.timing import TimingSummary
from ecu_runtime.simulation.metrics import Metrics, compute_metrics
from ecu_runtime.simulation.recorder import FIELDS, Recorder, Trace, no_truth

EARLY_MARGIN_S = 0.001
"""How much earlier than the later commands the first one may come and still be on time."""
EARLY_PERCENTILE = 5.0


@dataclass(frozen=True)
class ReplayResult:
    origin_s: float
    """Log time of the replay's first release."""
    duration_s: float
    trace: Trace
    output_frames: FrameTable
    """What the runtime sent (transmitted frames on the log's sensor channel), stamped in the
    log's time base."""
    timing: TimingSummary
    task_faults: int
    rx_counters: dict[str, dict[str, int]]
    dispatch: dict[str, int]
    sensor_frames: int
    before_start: int
    ignored_by_id: dict[int, int]
    rejected_live_by_id: dict[int, int]
    """Frames on the live ECU's ids that fail E2E (not the live ECU's, left out)."""
    truth_frames: int
    truth_dropped: int
    metrics: Metrics | None
    """The `sim` metrics against HIL_TRUTH; None without it."""
    runtime_metrics: dict[str, Any]
    comparison: LiveComparison | None
    live_commands: Columns | None
    """The logged live ECU's INJECTOR_CMD signals on the replay's time base (at their releases
    for a latched one), None without them."""
    live_status: Columns | None
    """Its ECU_STATUS signals on the replay's time base."""
    live_safe_command: bool
    """The log ends with `ecu-runtime run`'s safe last command, left out of schedule and comparison."""
    loop_wall_s: float
    live_inputs: str
    """How the replay followed the live ECU (`LiveInputs`), or "none" without its commands."""


def release_origin(command_times_s: np.ndarray, first_frame_s: float, period_s: float) -> float:
    """Log time of the live ECU's first release as its commands show it, else the first frame.

    The commands' phase on the period grid is their circular mean, refined by the median of the
    residuals around it (robust to the odd late release). The grid point at or before the first
    command is taken, unless the first command sits later on the grid than its fellows ever do
    (their 5th percentile: a few very late ones wrap around and look early): then it was a late
    first step, and its release is the grid point before.
    """
    if len(command_times_s) == 0:
        return first_frame_s
    first = float(command_times_s[0])
    angle = 2.0 * np.pi * ((command_times_s - first) / period_s)
    provisional = float(np.arctan2(np.sin(angle).mean(), np.cos(angle).mean())) / (2.0 * np.pi) * period_s
    offsets = command_times_s - first - provisional
    residuals = offsets - np.round(offsets / period_s) * period_s
    phase = provisional + float(np.median(residuals))
    phase -= np.round(phase / period_s) * period_s
    if len(residuals) > 1:
        others = residuals[1:]
        early_spread = float(np.median(others) - np.percentile(others, EARLY_PERCENTILE))
        if phase > early_spread + EARLY_MARGIN_S:
            phase -= period_s
    return first + phase


def live_horizons(
    command_times_s: np.ndarray, releases: int, period_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Per release k: the time the live ECU sent its command for it (nearest within half a
    period of k·T), else k·T, never decreasing; and whether it sent one (ran release k)."""
    grid = np.arange(releases) * period_s
    on_grid, command = pair_nearest(grid, command_times_s, period_s / 2)
    horizons = grid.copy()
    horizons[on_grid] = command_times_s[command]
    ran = np.zeros(releases, dtype=bool)
    ran[on_grid] = True
    return np.maximum.accumulate(horizons), ran


@dataclass(frozen=True)
class ReleaseSchedule:
    origin_s: float
    """Log time of release 0; release k is at origin + k·T."""
    times_s: np.ndarray
    """The sensor frames' times relative to the origin."""
    duration_s: float
    horizons_s: np.ndarray
    """Per release, the time up to which it takes frames: an ARRIVAL live ECU's command, a
    LATCHED one's grid point, else its own time."""
    live_ran: np.ndarray | None
    """Per release, whether the live ECU ran it (sent a command), or None: not following it."""
    live_commands: dict[int, int] | None
    """A latched live ECU's command of each release it ran (its row of the INJECTOR_CMD frames),
    or None: not a latched one's."""
    command_releases: np.ndarray
    """Per live INJECTOR_CMD frame, the release it was the command of (-1: none)."""


def latched_releases(
    command_times_s: np.ndarray, period_s: float, guard_s: float = DEFAULT_GUARD_S
) -> tuple[int, np.ndarray]:
    """Of a latched live ECU whose releases ran `guard_s` after their grid points: the bus
    microsecond of its first command's grid point and each command's release, counted from there.
    A command belongs to the last grid point a guard or more before it, the release whose inputs it
    used (a wake-up a period or more late runs the latest due release, so that holds for late steps
    too; one that ran late into the next release's guard is still its own). A step that stalled
    past the next release before it sent the command is dated a release late here; `following`
    reads those from the commands."""
    grid = BusClockGrid.of_period(period_s, guard_s=guard_s)
    points = grid.points(command_times_s)
    return int(points[0]) * grid.period_ns // RESOLUTION_NS, points - points[0]


def release_schedule(
    frames: SortedFrames,
    last_frame_s: float,
    period_s: float,
    live: LiveInputs,
    guard_s: float = DEFAULT_GUARD_S,
) -> ReleaseSchedule:
    """The replay's releases: on the live ECU's, up to its last command; else from the first frame
    to the release that takes the last one (the first at or after its time). A latched live ECU
    ran its releases `guard_s` after its grid points, each taking the frames up to its point."""
    commands = frames.ecu["INJECTOR_CMD"]
    command_times = commands.timestamp.copy()
    ran, live_commands = None, None
    if len(command_times) and live is LiveInputs.LATCHED:
        first_point_us, index = latched_releases(command_times, period_s, guard_s)
        # The live release times, each taking inputs a guard before; the frames on the whole
        # microseconds the live latch compared, so a release takes exactly those up to its point.
        origin_us = first_point_us + round(guard_s * US_PER_S)
        origin = origin_us / US_PER_S
        times = (logged_microseconds(frames.sensor.timestamp) - origin_us) / US_PER_S
        releases = int(index[-1]) + 1
        ran = np.zeros(releases, dtype=bool)
        ran[index] = True
        live_commands = dict(zip(index.tolist(), range(len(index)), strict=True))
        horizons = np.arange(releases) * period_s - guard_s
        command_releases = index
    else:
        origin = release_origin(command_times, float(frames.sensor.timestamp[0]), period_s)
        times = frames.sensor.timestamp - origin
        command_times -= origin
        if len(command_times):
            last_release = round(command_times[-1] / period_s)
        else:
            last_release = math.ceil((last_frame_s - origin - TIME_TOLERANCE_S) / period_s)
        releases = max(last_release, 0) + 1
        horizons = np.arange(releases) * period_s  # the executive's release times, k·T
        on_grid, command = pair_nearest(horizons, command_times, period_s / 2)
        command_releases = np.full(len(command_times), -1, dtype=np.int64)
        command_releases[command] = on_grid
        if len(command_times) and live is LiveInputs.ARRIVAL:
            horizons, ran = live_horizons(command_times, releases, period_s)
            first = int(np.argmax(ran))  # the live ECU's first release: the replay's too
            if first:
                origin += first * period_s
                times = times - first * period_s
                horizons, ran = horizons[first:] - first * period_s, ran[first:]
                releases -= first
                command_releases = np.where(command_releases >= 0, command_releases - first, -1)
    return ReleaseSchedule(
        origin_s=origin,
        times_s=times,
        duration_s=(releases - 0.5) * period_s,
        horizons_s=horizons,
        live_ran=ran,
        live_commands=live_commands,
        command_releases=command_releases,
    )


def replay_offline(
    cal: Calibration,
    log: LogContents,
    db: cantools.database.Database | None = None,
    progress: Callable[[float], None] | None = None,
    on_runtime: Callable[[Runtime], None] | None = None,
    live: LiveInputs = LiveInputs.LATCHED,
    input_guard_s: float = DEFAULT_GUARD_S,
) -> ReplayResult:
    """Replay `log` through a fresh runtime built from `cal`; ValueError if it has no sensor frames,
    or if it follows a latched live ECU on a log of relative times (.asc).

    `progress(fraction)` is called every few hundred releases; `on_runtime(runtime)` once the
    runtime is built, before the run (extra tasks, instrumentation; following a latched live ECU
    through its stalls goes back to checkpoints of the runtime's state, not of an extra task's own,
    see `following`); `live`: how the live ECU of
    the log took its inputs, if its commands are logged, and `input_guard_s` how long after its
    grid points a latched one ran its releases (`ecu-runtime run --input-guard-ms`).
    """
    if live is LiveInputs.AUTO:
        raise ValueError("replay_offline follows one way of taking inputs: resolve auto first (auto_inputs)")
    with collector_paused():  # a replay keeps every frame it sends: collections would traverse them all
        return _replay(cal, log, db, progress, on_runtime, live, input_guard_s)


def _replay(
    cal: Calibration,
    log: LogContents,
    db: cantools.database.Database | None,
    progress: Callable[[float], None] | None,
    on_runtime: Callable[[Runtime], None] | None,
    live: LiveInputs,
    input_guard_s: float,
) -> ReplayResult:
    db = db if db is not None else load_contract()
    period = cal.plant.sample_time_s
    frames = sort_frames(log.table, db, cal)
    if not len(frames.sensor):
        consumed = ", ".join(
            f"{m.name} 0x{m.frame_id:03X}" for m in map(db.get_message_by_frame_id, receive_ids(db, cal))
        )
        raise ValueError(
            f"{log.path}: {len(log.table)} frames, none of an id the runtime consumes ({consumed})"
        )
    if live is LiveInputs.LATCHED and len(frames.ecu["INJECTOR_CMD"]) and log.relative_times:
        raise ValueError(
            f"{log.path}: its times count from its first frame, not on the bus clock, so the latched"
            " live ECU's releases cannot be placed on them; replay with --live-inputs arrival"
            " (or record .log or .blf)"
        )
    safe_command_dropped = _drop_safe_last_command(frames, db)
    schedule = release_schedule(frames, float(log.table.timestamp[-1]), period, live, input_guard_s)
    origin, duration = schedule.origin_s, schedule.duration_s
    world = _replay_world(cal, db, frames, schedule, period, on_runtime, progress)
    started = time.perf_counter()
    if schedule.live_commands is not None:
        cmd_id = db.get_message_by_name("INJECTOR_CMD").frame_id
        commands = frames.ecu["INJECTOR_CMD"].data.tolist()
        follow_latched(world, schedule.live_commands, commands, cmd_id)
    else:
        world.runtime.executive.run(duration_s=duration)
    loop_wall = time.perf_counter() - started
    if progress is not None:
        progress(1.0)
    runtime, recorder, feed = world.runtime, world.recorder, world.feed
    timing = runtime.deadlines.summary()
    sent = world.sent.table(origin, frames.sensor.channel[0])
    truth = decode_columns(db.get_message_by_name("HIL_TRUTH"), frames.truth, origin)
    speed_message = db.get_message_by_name("ENGINE_SPEED")
    speed = decode_columns(
        speed_message, frames.sensor.take(frames.sensor.arbitration_id == speed_message.frame_id), origin
    )
    trace = _with_log_columns(recorder.trace(), speed, truth)
    metrics = None
    if frames.truth:
        measured = np.isfinite(trace.alpha_true) & np.isfinite(trace.lambda_true)
        if measured.any():
            metrics = compute_metrics(
                _select(trace, measured), cal.adaptation.inhibit_after_transition_s, timing.overruns, None
            )
    live_output = _compare(frames, sent, db, origin, period, schedule.live_commands)
    return ReplayResult(
        origin_s=origin,
        duration_s=duration,
        trace=trace,
        output_frames=sent,
        timing=timing,
        task_faults=runtime.executive.faults.count,
        rx_counters={name: dataclasses.asdict(m.counters) for name, m in runtime.monitors.items()},
        dispatch=dataclasses.asdict(runtime.dispatcher.counters),
        sensor_frames=len(frames.sensor) - feed.before_start,
        before_start=feed.before_start,
        ignored_by_id=dict(frames.ignored_by_id),
        rejected_live_by_id=dict(frames.rejected_by_id),
        truth_frames=len(frames.truth),
        truth_dropped=truth.dropped,
        metrics=metrics,
        runtime_metrics=runtime_side_metrics(trace),
        comparison=None if live_output is None else live_output.comparison,
        live_commands=None if live_output is None else live_output.commands,
        live_status=None if live_output is None else live_output.status,
        live_safe_command=safe_command_dropped,
        loop_wall_s=loop_wall,
        live_inputs=live.value if len(frames.ecu["INJECTOR_CMD"]) else "none",
    )


def _replay_world(
    cal: Calibration,
    db: cantools.database.Database,
    frames: SortedFrames,
    schedule: ReleaseSchedule,
    period: float,
    on_runtime: Callable[[Runtime], None] | None,
    progress: Callable[[float], None] | None,
) -> ReplayWorld:
    """The runtime of `build_runtime` fed the schedule's frames, its frames kept as sent, with the
    recorder and, following a live ECU, its skips."""
    clock = SimulatedClock()
    sensor = frames.sensor
    feed = FrameFeed(
        sensor.arbitration_id.tolist(),
        sensor.data.tolist(),
        (~(sensor.is_error_frame | sensor.is_remote_frame | sensor.is_extended_id)).tolist(),
        sensor.message,
        schedule.times_s,
        period,
        schedule.horizons_s,
    )
    clock.on_advance = ReleaseFeed(feed, schedule.duration_s, progress)
    sent = SentFrames(clock)
    table = GainTable(speed_design_parameters(cal), eager=False)  # the cells the log's speeds visit
    runtime = build_runtime(
        cal,
        None,
        clock,
        db,
        inputs=lambda router: FeedInputStage(feed, router),
        gain_table=table,
        transmit=sent,
    )
    commands, status = frames.ecu["INJECTOR_CMD"], frames.ecu["ECU_STATUS"]
    phase = live_phase(
        status.timestamp, commands.timestamp, schedule.command_releases, runtime.status.period_steps
    )
    if phase:
        tasks = runtime.executive.tasks
        tasks[tasks.index(runtime.status)] = OnPhase(runtime.status, phase, period)
    recorder = Recorder(runtime.afr, no_truth, math.floor(schedule.duration_s / period) + 2, period)
    runtime.executive.tasks.append(recorder)
    if on_runtime is not None:
        on_runtime(runtime)
    skips = None
    if schedule.live_ran is not None:
        skips = LiveSkips(clock, schedule.live_ran, period)
        runtime.executive.tasks.append(skips)
    return ReplayWorld(clock, feed, sent, runtime, recorder, skips)


def _with_log_columns(trace: Trace, speed: Columns, truth: Columns) -> Trace:
    """The recorder's trace with the logged speed and, where logged, the truth filled in (NaN elsewhere)."""
    t = trace.t
    return dataclasses.replace(
        trace,
        speed_rpm=sample_at(speed, "EngineSpeed", t),
        alpha_true=sample_at(truth, "TrueAlpha", t),
        lambda_true=sample_at(truth, "TrueLambda", t),
        regen_true=sample_at(truth, "TrueRegenActive", t),
    )


def _select(trace: Trace, mask: np.ndarray) -> Trace:
    return Trace(period_s=trace.period_s, **{name: getattr(trace, name)[mask] for name in FIELDS})


def runtime_side_metrics(trace: Trace) -> dict[str, Any]:
    """What the runtime's own record says, with or without ground truth."""
    sequence, _ = mode_runs(trace.t, trace.mode)
    counts = np.bincount(trace.mode, minlength=len(Mode)) if len(trace.mode) else np.zeros(len(Mode), int)
    controlled = np.isin(trace.mode, (int(Mode.OPEN_LOOP), int(Mode.REGEN))) & np.isfinite(
        trace.lambda_measured
    )
    error = np.abs(trace.lambda_measured - trace.lambda_reference)[controlled]
    return {
        "steps": len(trace.t),
        "mode_time_s": {mode.name: float(counts[mode] * trace.period_s) for mode in Mode},
        "regenerations": sequence.count(Mode.REGEN.name),
        "mode_changes": max(len(sequence) - 1, 0),
        "lambda_measured_mad": float(error.mean()) if len(error) else None,
        "alpha_hat_final": float(trace.alpha_hat[-1]) if len(trace.alpha_hat) else None,
    }


def _drop_safe_last_command(frames: SortedFrames, db: cantools.database.Database) -> bool:
    """`ecu-runtime run` ends with one LIMP command after its last step (`service.safe_command`);
    the replayed runtime does not stop, so that frame is no release to replay or compare. It is
    recognised as a last command in LIMP right after one that was not."""
    commands = frames.ecu["INJECTOR_CMD"]
    n = len(commands)
    if n < 2:
        return False
    last_two = commands.take(np.arange(n - 2, n))
    modes = decode_columns(db.get_message_by_name("INJECTOR_CMD"), last_two).values["Mode"]
    if len(modes) == 2 and modes[1] == Mode.LIMP and modes[0] != Mode.LIMP:
        frames.ecu["INJECTOR_CMD"] = commands.take(np.arange(n - 1))
        return True
    return False


@dataclass(frozen=True)
class LiveOutput:
    comparison: LiveComparison
    commands: Columns
    status: Columns


def _compare(
    frames: SortedFrames,
    sent: FrameTable,
    db: cantools.database.Database,
    origin: float,
    period: float,
    latched_commands: dict[int, int] | None,
) -> LiveOutput | None:
    """Live and replayed frames decoded alike; a latched live ECU's commands are dated at their
    releases (`latched_commands`: release → row, as `following` read them), which is where the
    replayed ones are, so a command sent late is compared with the replayed one of its own release."""
    if not len(frames.ecu["INJECTOR_CMD"]):
        return None
    cmd, status = db.get_message_by_name("INJECTOR_CMD"), db.get_message_by_name("ECU_STATUS")
    commands = frames.ecu["INJECTOR_CMD"]
    if latched_commands is not None:
        releases = sorted(latched_commands)
        rows = np.array([latched_commands[k] for k in releases], dtype=np.int64)
        dated = origin + np.array(releases, dtype=np.int64) * period
        commands = dataclasses.replace(commands.take(rows), timestamp=dated)
    live_cmd = decode_columns(cmd, commands, origin)

    def replay_columns(message: cantools.database.can.Message) -> Columns:
        return decode_columns(message, sent.take(sent.arbitration_id == message.frame_id), origin)

    live_status = decode_columns(status, frames.ecu["ECU_STATUS"], origin)
    comparison = compare_live(
        live_cmd,
        replay_columns(cmd),
        live_status,
        replay_columns(status),
        period,
        status.cycle_time / 1000.0,  # GenMsgCycleTime, ms
    )
    return LiveOutput(comparison, live_cmd, live_status)
