"""`ecu-runtime replay`: a recorded log through the runtime offline (simulated time, as fast as the
runtime's step allows), or onto a bus in real time against a deployed ECU (`--realtime`).

Offline, a log with the live ECU's commands is a claim the replay checks: when the replayed
commands are not the live ones (`comparison.disagreement`), the command says so in one line and
exits with status 3, the metrics still written. A log cut short is replayed up to the cut, with a
warning line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ecu_runtime.cli.overrides import add_override_arguments, apply_overrides
from ecu_runtime.cli.sim_cmd import DEFAULT_CALIBRATION
from ecu_runtime.console.commands import add_command_parser
from ecu_runtime.console.output import emit, to_jsonable, warn
from ecu_runtime.console.outputs import add_output_dir_arguments, output_dir
from ecu_runtime.replay.live_inputs import LiveInputs
from ecu_runtime.runtime.input_latch import DEFAULT_GUARD_S

if TYPE_CHECKING:
    import can
    import cantools

    from ecu_runtime.replay.auto_inputs import InputsChoice
    from ecu_runtime.replay.log_reader import LogContents
    from ecu_runtime.replay.offline import ReplayResult
    from ecu_runtime.simulation.plots import LiveEcu
    from ecu_runtime.simulation.recorder import Trace

FRAME_FORMATS = ("log", "asc", "blf")
OUTPUTS = (
    "metrics.json",
    "afr.png",
    "trace.mf4",
    *(f"replay.{f}" for f in FRAME_FORMATS),
    *(f"received.{f}" for f in FRAME_FORMATS),
)
EXIT_NOT_REPRODUCED = 3
"""The replay ran, but its commands are not the logged live ECU's (the metrics are written)."""


def register(sub: argparse._SubParsersAction) -> None:
    parser = add_command_parser(sub, "replay")
    parser.add_argument(
        "log", type=Path, help="python-can log: .log, .asc, .blf, .csv, .trc (optionally .gz)"
    )
    parser.add_argument("--calibration", default=str(DEFAULT_CALIBRATION), help="calibration TOML file")
    add_override_arguments(parser)
    add_output_dir_arguments(parser, "the runtime's frames, plots and metrics.json")
    parser.add_argument(
        "--frames-format", choices=FRAME_FORMATS, default="log", help="format of the frames log"
    )
    parser.add_argument("--json", action="store_true", help="the result as one JSON object on stdout")
    parser.add_argument(
        "--live-inputs",
        choices=[m.value for m in LiveInputs],
        default=LiveInputs.AUTO.value,
        help="how the logged live ECU took its inputs: latched at releases on the log clock's grid"
        " (ecu-runtime run on SocketCAN), as they arrived (other interfaces and ECUs), auto (the one"
        " its first seconds replay closest to; default), or ignore the live ECU",
    )
    parser.add_argument(
        "--input-guard-ms",
        type=float,
        default=DEFAULT_GUARD_S * 1e3,
        metavar="MS",
        help="with latched: the live ECU's --input-guard-ms (default %(default)g; 0 for a log of"
        " `sim`-like lockstep runs)",
    )
    rig = parser.add_argument_group("real-time replay onto a bus (rig replay against a deployed ECU)")
    rig.add_argument(
        "--realtime", action="store_true", help="play the log's frames onto --interface/--channel"
    )
    rig.add_argument("--interface", help="python-can interface, e.g. socketcan")
    rig.add_argument("--channel", help="CAN channel, e.g. can0")
    rig.add_argument("--bitrate", type=int, help="bitrate for interfaces that set it (not socketcan)")
    rig.add_argument("--fd", action="store_true", help="open the bus for CAN FD")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if args.realtime:
        if not (args.interface and args.channel):
            raise ValueError("--realtime needs --interface and --channel")
        return _run_realtime(args)
    if args.interface or args.channel:
        raise ValueError("--interface/--channel only go with --realtime")
    return _run_offline(args)


def _run_offline(args: argparse.Namespace) -> int:
    from ecu_runtime.calibration import load_calibration
    from ecu_runtime.replay.auto_inputs import choose_live_inputs
    from ecu_runtime.replay.heap import retain_freed_memory
    from ecu_runtime.replay.log_reader import read_with_contract
    from ecu_runtime.replay.log_writer import write_log
    from ecu_runtime.replay.offline import replay_offline
    from ecu_runtime.replay.progress import ProgressBar

    if args.out is not None:
        import ecu_runtime.simulation.mdf_trace  # the [mdf] extra: missing, say so before the run
        import ecu_runtime.simulation.plots  # noqa: F401 - the [sim] extra: missing, say so before the run
    retain_freed_memory()  # before the read's threads start
    cal = apply_overrides(load_calibration(args.calibration), args)
    inputs = [args.log, Path(args.calibration)]
    with output_dir(args.out, "replay", OUTPUTS, inputs, args.force) as out:
        started = time.perf_counter()
        log, db = read_with_contract(args.log)
        load_s = time.perf_counter() - started
        if log.truncated is not None:
            warn("replay", f"{args.log}: {log.truncated.describe()}; replaying what was read")
        live, guard_s = LiveInputs(args.live_inputs), args.input_guard_ms / 1e3
        choice = choose_live_inputs(cal, log, db, guard_s) if live is LiveInputs.AUTO else None
        progress = ProgressBar("replay")
        try:
            live = choice.chosen if choice is not None else live
            result = replay_offline(cal, log, db, progress=progress, live=live, input_guard_s=guard_s)
        finally:
            progress.close()
        total_s = time.perf_counter() - started
        summary = offline_summary(log, result, str(cal.adaptation.scheme), load_s, total_s, choice)
        if out is not None:
            frames_name = f"replay.{args.frames_format}"
            write_log(out.path(frames_name), result.output_frames.messages())
            title = f"replay of {args.log.name}, {summary['scheme']} scheme"
            plot_run(result.trace, title, out.path("afr.png"), live_ecu(result))
            write_trace(out.path("trace.mf4"), result, summary["scheme"], log, db)
            summary["outputs"] = {
                "frames": str(out.final(frames_name)),
                "plots": [str(out.final("afr.png"))],
                "trace": str(out.final("trace.mf4")),
            }
            out.path("metrics.json").write_text(json.dumps(to_jsonable(summary), indent=2))
    emit(summary, args.json, offline_table, written=[] if out is None else out.committed)
    if summary["not_reproduced"] is not None:
        print(
            f"ecu-runtime replay: {args.log}: the replay does not reproduce the logged live ECU"
            f" (--live-inputs {result.live_inputs}): {summary['not_reproduced']}",
            file=sys.stderr,
        )
        return EXIT_NOT_REPRODUCED
    return 0


def write_trace(
    path: Path, result: ReplayResult, scheme: str, log: LogContents, db: cantools.database.Database
) -> None:
    """The replay's trace.mf4: its step record and its own ECU_STATUS beside the log's bus."""
    from ecu_runtime.simulation.mdf_trace import write_trace_mdf

    write_trace_mdf(path, result.trace, scheme, frames=log.table, sent=result.output_frames, db=db)


def plot_run(trace: Trace, title: str, path: Path, live: LiveEcu | None) -> None:
    """The replay's figure (`simulation.plots.plot_run`), matplotlib imported only to draw it."""
    from ecu_runtime.simulation.plots import plot_run as draw

    draw(trace, title, path, live=live)


def live_ecu(result: ReplayResult) -> LiveEcu | None:
    """The logged live ECU's pulse and α̂, to draw over the replayed ones (None: none logged)."""
    from ecu_runtime.simulation.plots import LiveEcu

    commands, status = result.live_commands, result.live_status
    if commands is None:
        return None
    empty = np.empty(0)
    return LiveEcu(
        commands.t,
        commands.values["InjectorPulse"],
        empty if status is None else status.t,
        empty if status is None else status.values["AlphaHat"],
    )


def offline_summary(
    log: LogContents,
    result: ReplayResult,
    scheme: str,
    load_s: float,
    total_s: float,
    choice: InputsChoice | None = None,
) -> dict[str, Any]:
    from ecu_runtime.replay.comparison import disagreement

    replayed = result.trace.t[-1] + result.trace.period_s if len(result.trace.t) else 0.0
    problem = None if result.comparison is None else disagreement(result.comparison)
    return {
        "log": str(log.path),
        "scheme": scheme,
        "frames_read": len(log.table),
        "skipped_records": log.skipped_count,
        "skipped": [dataclasses.asdict(s) for s in log.skipped],
        "truncated": None if log.truncated is None else log.truncated.as_dict(),
        "reordered": log.reordered,
        "live_inputs": result.live_inputs,
        "live_inputs_choice": None if choice is None else choice.as_dict(),
        "reproduces_live": None if result.comparison is None else problem is None,
        "not_reproduced": problem,
        "origin_s": result.origin_s,
        "replayed_s": replayed,
        "load_s": load_s,
        "loop_wall_s": result.loop_wall_s,
        "total_wall_s": total_s,
        "replay_speed_x": replayed / result.loop_wall_s if result.loop_wall_s > 0 else None,
        "total_speed_x": replayed / total_s if total_s > 0 else None,
        "sensor_frames": result.sensor_frames,
        "before_start": result.before_start,
        "ignored_by_id": {f"0x{i:03X}": n for i, n in sorted(result.ignored_by_id.items())},
        "live_rejected_by_id": {f"0x{i:03X}": n for i, n in sorted(result.rejected_live_by_id.items())},
        "truth_frames": result.truth_frames,
        "truth_dropped": result.truth_dropped,
        "runtime": result.runtime_metrics,
        "metrics": None if result.metrics is None else result.metrics.as_dict(),
        "live": None if result.comparison is None else dataclasses.asdict(result.comparison),
        "live_safe_command": result.live_safe_command,
        "timing": dataclasses.asdict(result.timing),
        "task_faults": result.task_faults,
        "rx": result.rx_counters,
        "dispatch": result.dispatch,
    }


def offline_table(summary: dict[str, Any]) -> str:
    runtime = summary["runtime"]
    rows = [
        ("log", f"{summary['log']} ({summary['frames_read']} frames, {summary['skipped_records']} skipped)"),
        ("scheme", summary["scheme"]),
        ("replayed", f"{summary['replayed_s']:.1f} s in {summary['total_wall_s']:.2f} s wall"),
        ("speed", f"{_x(summary['replay_speed_x'])} (loop), {_x(summary['total_speed_x'])} (with loading)"),
        ("mode time", ", ".join(f"{m} {s:.1f} s" for m, s in runtime["mode_time_s"].items())),
        ("regenerations", str(runtime["regenerations"])),
        ("alpha_hat at end", _num(runtime["alpha_hat_final"], "{:.4f}")),
        ("lambda measured MAD", _num(runtime["lambda_measured_mad"], "{:.4f}")),
    ]
    metrics = summary["metrics"]
    if metrics is not None:
        rows += [
            ("alpha error MAD (truth)", _num(metrics["alpha_error_mad"], "{:.4f}")),
            ("lambda MAD (truth)", _num(metrics["lambda_mad"], "{:.4f}")),
        ]
    live = summary["live"]
    if live is not None:
        rows += [
            ("live inputs followed", _inputs(summary)),
            ("same mode sequence as live", "yes" if live["same_mode_sequence"] else "NO"),
            ("mode agreement with live", f"{100 * live['mode_agreement']:.2f} %"),
            ("commands equal to live", f"{100 * live['command_agreement']:.2f} %"),
            ("first command not equal", _num(live["first_difference_s"], "{:.3f} s into the replay")),
            ("alpha_hat vs live, max", _num(live["alpha_hat_max_abs_diff"], "{:.4f}")),
            ("live ECU reproduced", "yes" if summary["reproduces_live"] else "NO"),
        ]
    rejected = sum(summary["live_rejected_by_id"].values())
    if rejected:
        rows.append(("frames on ECU ids failing E2E", f"{rejected} (not taken as the live ECU's)"))
    if summary["truncated"] is not None:
        rows.append(("log truncated", _truncation(summary["truncated"])))
    rows.append(("task faults", str(summary["task_faults"])))
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


def _inputs(summary: dict[str, Any]) -> str:
    choice = summary["live_inputs_choice"]
    if choice is None:
        return summary["live_inputs"]
    scores = ", ".join(
        f"{m} {_num(v if v is None else 100 * v, '{:.2f} %')}" for m, v in choice["scores"].items()
    )
    return f"{choice['chosen']} (auto, over the first {choice['prefix_s']:g} s: {scores})"


def _truncation(cut: dict[str, Any]) -> str:
    where = f"line {cut['at_line']}" if "at_line" in cut else f"byte {cut['at_byte']}"
    return f"at {where}: {cut['reason']} ({cut['frames']} frames before it)"


def _x(value: float | None) -> str:
    return "-" if value is None else f"{value:.0f}x real time"


def _num(value: float | None, fmt: str) -> str:
    return "-" if value is None else fmt.format(value)


def _run_realtime(args: argparse.Namespace) -> int:
    from ecu_runtime.can.bus import BusConfig, open_bus
    from ecu_runtime.replay.log_reader import read_with_contract
    from ecu_runtime.replay.log_writer import write_log
    from ecu_runtime.replay.playback import play, playable
    from ecu_runtime.service.signals import StopRequest, stop_on_signals

    with output_dir(args.out, "replay", OUTPUTS, [args.log], args.force) as out:
        log, db = read_with_contract(args.log)
        if log.truncated is not None:
            warn("replay", f"{args.log}: {log.truncated.describe()}; playing what was read")
        frames = playable(log.frames, db)
        if not frames:
            raise ValueError(f"{args.log}: no frames to play")
        bus = open_bus(BusConfig(args.interface, args.channel, args.fd, args.bitrate))
        received: list[can.Message] = []
        stop = StopRequest()
        try:
            with stop_on_signals(stop):
                summary = play(frames, bus, stop, received.append if out is not None else None)
        finally:
            bus.shutdown()
        result: dict[str, Any] = {
            "log": str(log.path),
            "skipped_records": log.skipped_count,
            "truncated": None if log.truncated is None else log.truncated.as_dict(),
            **dataclasses.asdict(summary),
        }
        result["received_by_id"] = {f"0x{i:03X}": n for i, n in sorted(summary.received_by_id.items())}
        if out is not None:
            name = f"received.{args.frames_format}"
            write_log(out.path(name), received)
            result["outputs"] = {"received": str(out.final(name))}
    return emit(result, args.json, _realtime_text, written=[] if out is None else out.committed)


def _realtime_text(result: dict[str, Any]) -> str:
    return (
        f"played {result['frames_played']} frames ({result['played_s']:.1f} s of log)"
        f" in {result['wall_s']:.1f} s;"
        f" lateness p50 {result['lateness_p50_ms']:.2f} ms, p99 {result['lateness_p99_ms']:.2f} ms,"
        f" max {result['lateness_max_ms']:.2f} ms; {result['send_errors']} send errors"
        f"{' (interrupted)' if result['interrupted'] else ''}"
    )
