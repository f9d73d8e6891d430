"""`ecu-runtime replay`: a recorded log through the runtime offline (simulated time, as fast as the
runtime's step allows), or onto a bus in real time against a deployed ECU (`--realtime`)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import can

from ecu_runtime.calibration import load_calibration
from ecu_runtime.can.bus import BusConfig, open_bus
from ecu_runtime.cli.output import emit, to_jsonable
from ecu_runtime.cli.overrides import add_override_arguments, apply_overrides
from ecu_runtime.cli.sim_cmd import DEFAULT_CALIBRATION
from ecu_runtime.replay.heap import retain_freed_memory
from ecu_runtime.replay.log_reader import LogContents, read_with_contract
from ecu_runtime.replay.log_writer import write_log
from ecu_runtime.replay.offline import LiveInputs, ReplayResult, replay_offline
from ecu_runtime.replay.playback import play, playable
from ecu_runtime.replay.progress import ProgressBar
from ecu_runtime.runtime.input_latch import DEFAULT_GUARD_S
from ecu_runtime.service.signals import StopRequest, stop_on_signals
from ecu_runtime.simulation.plots import plot_run

FRAME_FORMATS = ("log", "asc", "blf")


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("replay", help="replay a recorded CAN log through the runtime (or onto a bus)")
    parser.add_argument(
        "log", type=Path, help="python-can log: .log, .asc, .blf, .csv, .trc (optionally .gz)"
    )
    parser.add_argument("--calibration", default=str(DEFAULT_CALIBRATION), help="calibration TOML file")
    add_override_arguments(parser)
    parser.add_argument("--out", type=Path, help="write the runtime's frames, plots and metrics.json here")
    parser.add_argument(
        "--frames-format", choices=FRAME_FORMATS, default="log", help="format of the frames log"
    )
    parser.add_argument("--json", action="store_true", help="the result as one JSON object on stdout")
    parser.add_argument(
        "--live-inputs",
        choices=[m.value for m in LiveInputs],
        default=LiveInputs.LATCHED.value,
        help="how the logged live ECU took its inputs: latched at releases on the log clock's grid"
        " (ecu-runtime run on SocketCAN), as they arrived (other ECUs), or ignore the live ECU",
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
    retain_freed_memory()  # before the read's threads start
    cal = load_calibration(args.calibration)
    cal = apply_overrides(cal, args)
    started = time.perf_counter()
    log, db = read_with_contract(args.log)
    load_s = time.perf_counter() - started
    progress = ProgressBar("replay")
    try:
        live, guard_s = LiveInputs(args.live_inputs), args.input_guard_ms / 1e3
        result = replay_offline(cal, log, db, progress=progress, live=live, input_guard_s=guard_s)
    finally:
        progress.close()
    total_s = time.perf_counter() - started
    summary = offline_summary(log, result, str(cal.adaptation.scheme), load_s, total_s)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        frames_path = args.out / f"replay.{args.frames_format}"
        write_log(frames_path, result.output_frames.messages())
        plots = plot_run(result.trace, f"replay of {args.log.name}, {summary['scheme']} scheme", args.out)
        summary["outputs"] = {"frames": str(frames_path), "plots": [str(p) for p in plots]}
        (args.out / "metrics.json").write_text(json.dumps(to_jsonable(summary), indent=2))
    return emit(summary, args.json, offline_table)


def offline_summary(
    log: LogContents, result: ReplayResult, scheme: str, load_s: float, total_s: float
) -> dict[str, Any]:
    replayed = result.trace.t[-1] + result.trace.period_s if len(result.trace.t) else 0.0
    return {
        "log": str(log.path),
        "scheme": scheme,
        "frames_read": len(log.table),
        "skipped_records": log.skipped_count,
        "skipped": [dataclasses.asdict(s) for s in log.skipped],
        "truncated": log.truncated,
        "reordered": log.reordered,
        "live_inputs": result.live_inputs,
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
            ("same mode sequence as live", "yes" if live["same_mode_sequence"] else "NO"),
            ("mode agreement with live", f"{100 * live['mode_agreement']:.2f} %"),
            ("commands equal to live", f"{100 * live['command_agreement']:.2f} %"),
            ("first command not equal", _num(live["first_difference_s"], "{:.3f} s into the replay")),
            ("alpha_hat vs live, max", _num(live["alpha_hat_max_abs_diff"], "{:.4f}")),
        ]
    rows.append(("task faults", str(summary["task_faults"])))
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


def _x(value: float | None) -> str:
    return "-" if value is None else f"{value:.0f}x real time"


def _num(value: float | None, fmt: str) -> str:
    return "-" if value is None else fmt.format(value)


def _run_realtime(args: argparse.Namespace) -> int:
    log, db = read_with_contract(args.log)
    frames = playable(log.frames, db)
    if not frames:
        raise ValueError(f"{args.log}: no frames to play")
    bus = open_bus(BusConfig(args.interface, args.channel, args.fd, args.bitrate))
    received: list[can.Message] = []
    stop = StopRequest()
    try:
        with stop_on_signals(stop):
            summary = play(frames, bus, stop, received.append if args.out is not None else None)
    finally:
        bus.shutdown()
    result: dict[str, Any] = {
        "log": str(log.path),
        "skipped_records": log.skipped_count,
        **dataclasses.asdict(summary),
    }
    result["received_by_id"] = {f"0x{i:03X}": n for i, n in sorted(summary.received_by_id.items())}
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        path = args.out / f"received.{args.frames_format}"
        write_log(path, received)
        result["outputs"] = {"received": str(path)}
    return emit(result, args.json, _realtime_text)


def _realtime_text(result: dict[str, Any]) -> str:
    return (
        f"played {result['frames_played']} frames ({result['played_s']:.1f} s of log)"
        f" in {result['wall_s']:.1f} s;"
        f" lateness p50 {result['lateness_p50_ms']:.2f} ms, p99 {result['lateness_p99_ms']:.2f} ms,"
        f" max {result['lateness_max_ms']:.2f} ms; {result['send_errors']} send errors"
        f"{' (interrupted)' if result['interrupted'] else ''}"
    )
