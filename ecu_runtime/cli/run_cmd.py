"""`ecu-runtime run`: the runtime as a real-time service on a CAN interface, until SIGINT/SIGTERM.

Everything it says is a structured log line on stderr (JSON by default: journald keeps it, tools
parse it): `start`, one `rt_option` per requested real-time option, `running`, the bus's events
(`bus_silent` / `bus_frames_back`, `bus_error` / `bus_recovered`, `bus_lost` / `bus_reopened`,
`bus_error_frames`), then at shutdown `safe_command` and `summary`. A problem that prevents the
start (calibration, a bus that cannot open, a required real-time option) is one `error` line that
says what to do, and exit status 2.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import os
from pathlib import Path
from typing import TYPE_CHECKING

from ecu_runtime.console.commands import add_command_parser
from ecu_runtime.runtime.input_latch import DEFAULT_GUARD_S
from ecu_runtime.service.logs import FORMATTERS, log_event, routed_logging
from ecu_runtime.service.realtime_setup import GcPolicy

if TYPE_CHECKING:
    from ecu_runtime.runtime.app import Runtime
    from ecu_runtime.xcp.runtime_hook import XcpAttachment

EXIT_ERROR = 2
KERNEL_TIMESTAMPED = ("socketcan",)
"""Interfaces whose frames carry the kernel's CLOCK_REALTIME receive time: the inputs are latched
at releases on that clock's grid (`runtime.input_latch`), so a bus log replays step for step."""


def register(sub: argparse._SubParsersAction) -> None:
    parser = add_command_parser(sub, "run")
    parser.add_argument("--interface", required=True, help="python-can interface: socketcan, virtual, ...")
    parser.add_argument("--channel", required=True, help="CAN channel, e.g. can0, vcan0")
    parser.add_argument("--calibration", required=True, help="calibration TOML file")
    parser.add_argument("--bitrate", type=int, help="bitrate for interfaces that set it (not socketcan)")
    parser.add_argument(
        "--fd", action="store_true", help="open the bus for CAN FD (implied by a calibration with [knock])"
    )
    parser.add_argument("--rt-priority", type=int, metavar="N", help="SCHED_FIFO priority of the loop (1-99)")
    parser.add_argument("--cpu", type=int, metavar="N", help="pin the loop to this CPU")
    parser.add_argument("--mlockall", action="store_true", help="lock current and future memory in RAM")
    parser.add_argument(
        "--gc", choices=[p.value for p in GcPolicy], default=GcPolicy.DEFAULT.value, help="garbage collector"
    )
    parser.add_argument(
        "--require-rt", action="store_true", help="exit (status 2) if a requested real-time option fails"
    )
    parser.add_argument(
        "--input-guard-ms",
        type=float,
        default=DEFAULT_GUARD_S * 1e3,
        metavar="MS",
        help="on socketcan: run each release this long after its grid point, for frames stamped "
        "before it that the kernel hands over late (default %(default)g; a replay needs the same)",
    )
    parser.add_argument("--log-format", choices=sorted(FORMATTERS), default="json", help="log line format")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: never)")
    parser.add_argument(
        "--xcp-key-file",
        type=Path,
        help="hex file with the XCP seed/key secret; without it calibration and DAQ stay locked",
    )
    parser.add_argument(
        "--xcp-state-dir",
        type=Path,
        help="where accepted calibration writes and their log are kept (default: the calibration's "
        "directory)",
    )
    parser.set_defaults(run=run)


def start_errors() -> tuple[type[Exception], ...]:
    """What prevents a start: one `error` line, exit status 2."""
    from ecu_runtime.calibration import CalibrationError
    from ecu_runtime.can.bus import BusOpenError
    from ecu_runtime.can.contract import ContractError
    from ecu_runtime.control.design import DesignError

    return (CalibrationError, ContractError, DesignError, BusOpenError, OSError, ValueError)


def run(args: argparse.Namespace) -> int:
    with routed_logging(args.log_format):
        return serve(args)


def serve(args: argparse.Namespace) -> int:
    """`run`: the service until stopped, its logs on stderr."""
    from ecu_runtime.calibration import load_calibration
    from ecu_runtime.can.bus import BusConfig
    from ecu_runtime.can.contract import load_contract
    from ecu_runtime.runtime.app import needs_fd, receive_ids
    from ecu_runtime.runtime.input_latch import check_guard
    from ecu_runtime.service.realtime_setup import RealtimeOptions
    from ecu_runtime.service.reopening_bus import ReopeningBus
    from ecu_runtime.service.service import ServiceSettings, run_service
    from ecu_runtime.service.signals import StopRequest, stop_on_signals
    from ecu_runtime.xcp.can_transport import DEFAULT_IDS
    from ecu_runtime.xcp.runtime_hook import XcpState
    from ecu_runtime.xcp.security import load_secret

    refused = start_errors()
    if args.duration is not None and args.duration <= 0:
        log_event("error", "--duration must be > 0", logging.ERROR)
        return EXIT_ERROR
    try:
        reference = load_calibration(args.calibration)
        state = XcpState.open(reference, Path(args.calibration), args.xcp_state_dir)
        for message in state.messages:
            log_event("calibration_refused", message, logging.WARNING)
        if state.recovered is not None:  # a write the last run stopped in, resolved in the audit log
            fields = {key: state.recovered.get(key) for key in ("outcome", "request", "who", "changes")}
            log_event("calibration_recovered", state.recovered["reason"], logging.WARNING, **fields)
        secret = load_secret(args.xcp_key_file) if args.xcp_key_file else None
        warn_without_gate(secret)
        cal = state.working  # the last accepted calibration writes, else the file
        check_guard(cal.plant.sample_time_s, args.input_guard_ms / 1e3)
        db = load_contract()
        fd = args.fd or needs_fd(cal)  # a knock calibration receives KNOCK_SAMPLES (CAN FD)
        ids = (*receive_ids(db, cal), DEFAULT_IDS.command)
        config = BusConfig(args.interface, args.channel, fd, args.bitrate, ids)
        log_event(
            "start",
            pid=os.getpid(),
            interface=args.interface,
            channel=args.channel,
            fd=fd,
            calibration=str(Path(args.calibration).resolve()),
            calibration_sha256=_digest(args.calibration),
            scheme=str(cal.adaptation.scheme),
            receive_ids=[f"0x{i:03X}" for i in config.receive_ids],
        )
        bus = ReopeningBus(config)
    except refused as exc:
        log_event("error", str(exc), logging.ERROR)
        return EXIT_ERROR
    settings = ServiceSettings(
        realtime=RealtimeOptions(args.rt_priority, args.cpu, args.mlockall, GcPolicy(args.gc)),
        require_realtime=args.require_rt,
        duration_s=args.duration,
        latch_inputs=args.interface in KERNEL_TIMESTAMPED,
        input_guard_s=args.input_guard_ms / 1e3,
    )
    stop = StopRequest()
    try:
        with stop_on_signals(stop):
            peer = f"{args.interface}:{args.channel}"

            def attach_xcp(runtime: Runtime) -> XcpAttachment:
                return state.attach(runtime, bus, secret, peer=peer)

            run_service(cal, bus, stop, settings, db=db, attach=attach_xcp)
    except refused as exc:
        log_event("error", str(exc), logging.ERROR)
        return EXIT_ERROR
    finally:
        bus.shutdown()
    return 0


def warn_without_gate(secret: bytes | None) -> None:
    """One warning at start when calibration writes are possible but the robust-stability gate
    cannot run here (no [analysis] extra): such writes will be refused, not accepted unchecked."""
    from ecu_runtime.analysis.gate import missing_analysis_extra

    problem = missing_analysis_extra() if secret is not None else None
    if problem is not None:
        log_event(
            "calibration_gate_unavailable",
            f"calibration writes the robust-stability gate must check will be refused: {problem}",
            logging.WARNING,
        )


def _digest(path: str) -> str:
    """Which calibration a log line belongs to, even after the file was edited in place."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]
