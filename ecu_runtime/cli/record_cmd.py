"""`ecu-runtime record`: write a CAN bus to a log file until SIGINT/SIGTERM or the duration.

The log is written as `NAME.partial.EXT` and renamed to the name asked for when the recording
ends; killed outright, the recorder leaves the partial log, which holds every frame older than a
second (`recording`), except an `.mf4`, written only at the end (`mdf_log`). An existing file is
never overwritten without `--force`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ecu_runtime.console.commands import add_command_parser
from ecu_runtime.console.output import emit
from ecu_runtime.console.outputs import OutputFile


def register(sub: argparse._SubParsersAction) -> None:
    parser = add_command_parser(sub, "record")
    parser.add_argument("--interface", required=True, help="python-can interface: socketcan, virtual, ...")
    parser.add_argument("--channel", required=True, help="CAN channel, e.g. can0, vcan0")
    parser.add_argument(
        "-o",
        "--output",
        required=True,
        type=Path,
        help="log file; the extension picks the format (.mf4: ASAM MDF4 with the DBC attached)",
    )
    parser.add_argument("--force", action="store_true", help="replace the output file if it exists")
    parser.add_argument(
        "--duration", type=float, metavar="S", help="stop after S seconds (default: on SIGINT)"
    )
    parser.add_argument("--bitrate", type=int, help="bitrate for interfaces that set it (not socketcan)")
    parser.add_argument("--fd", action="store_true", help="open the bus for CAN FD")
    parser.add_argument("--json", action="store_true", help="the summary as one JSON object on stdout")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ecu_runtime.can.bus import BusConfig, open_bus
    from ecu_runtime.replay.recording import open_recording_writer, record
    from ecu_runtime.service.signals import StopRequest, stop_on_signals

    if args.duration is not None and args.duration <= 0:
        raise ValueError("--duration must be > 0")
    output = OutputFile(args.output, args.force)
    bus = open_bus(BusConfig(args.interface, args.channel, args.fd, args.bitrate))
    try:
        writer = open_recording_writer(output.partial)
        try:
            stop = StopRequest()
            with stop_on_signals(stop):
                summary = record(bus, writer, stop, args.duration, stamp_arrival=args.interface == "virtual")
        finally:
            writer.stop()
    except BaseException:
        if output.partial.exists() and output.partial.stat().st_size == 0:
            output.discard()  # nothing recorded: no empty file left behind
        raise
    finally:
        bus.shutdown()
    output.commit()
    result = {
        "output": str(args.output),
        "frames": summary.frames,
        "by_id": {f"0x{i:03X}": n for i, n in sorted(summary.by_id.items())},
        "receive_errors": summary.receive_errors,
        "wall_s": round(summary.wall_s, 3),
        "interrupted": summary.interrupted,
    }
    return emit(result, args.json, _as_text)


def _as_text(result: dict) -> str:
    ids = ", ".join(f"{i}: {n}" for i, n in result["by_id"].items()) or "none"
    return (
        f"recorded {result['frames']} frames in {result['wall_s']:.1f} s to {result['output']}"
        f" ({ids}); {result['receive_errors']} receive errors"
    )
