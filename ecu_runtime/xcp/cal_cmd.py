"""`ecu-runtime cal list|get|set|measure`: calibration parameters and measurements of a running ECU
over XCP.

A thin client on pyxcp (``client.py``). The image is the one of ``--calibration`` (the file the
ECU was started with and the A2L generated from); GET_ID must agree. ``set`` needs ``--key-file``
and checks the change on this host first, with the ECU's own model on the values the ECU runs (read
from its working page): a change the model refuses prints the model's lines and is never sent.
``measure`` records A2L measurements by DAQ into an MDF4 file (``measure.py``); it needs the key
too, since DAQ is locked like calibration.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ecu_runtime.console.commands import add_command_parser
from ecu_runtime.console.output import emit
from ecu_runtime.xcp.a2l_cmd import DEFAULT_CALIBRATION, add_can_id_arguments

if TYPE_CHECKING:
    from ecu_runtime.xcp.layout import CalibrationLayout
    from ecu_runtime.xcp.measurements import MeasurementRegistry
    from ecu_runtime.xcp.protocol import SlaveIdentity

EXIT_ERROR = 2
ANSWER_TIMEOUT_S = 2.0
"""How long a command other than a write waits for its answer, unless --timeout says otherwise."""


def register(sub: argparse._SubParsersAction) -> None:
    parser = add_command_parser(sub, "cal")
    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    listing = actions.add_parser("list", help="every parameter with its value and unit")
    get = actions.add_parser("get", help="the values of some parameters")
    get.add_argument("paths", nargs="+", metavar="PATH", help="e.g. references.open_loop_lambda")
    put = actions.add_parser("set", help="write parameters (one atomic change per block of neighbours)")
    put.add_argument(
        "assignments", nargs="+", metavar="PATH=VALUE", help="e.g. references.open_loop_lambda=1.25"
    )
    measure = actions.add_parser("measure", help="record measurements by DAQ into an MDF4 file")
    measure.add_argument(
        "--signals",
        required=True,
        type=lambda text: [name.strip() for name in text.split(",") if name.strip()],
        metavar="NAME,...",
        help="A2L measurement names, e.g. afr.alpha_hat,afr.lambda_estimate",
    )
    measure.add_argument(
        "--duration", type=float, metavar="S", help="stop after S seconds (default: on SIGINT)"
    )
    measure.add_argument("-o", "--output", required=True, type=Path, help="the MDF4 file to write (.mf4)")
    measure.add_argument("--force", action="store_true", help="replace the output file if it exists")
    for action in (listing, get, put, measure):
        action.add_argument(
            "--interface", required=True, help="python-can interface: socketcan, virtual, ..."
        )
        action.add_argument("--channel", required=True, help="CAN channel, e.g. can0, vcan0")
        action.add_argument(
            "--calibration", default=str(DEFAULT_CALIBRATION), help="the ECU's calibration file"
        )
        action.add_argument("--key-file", help="hex secret for seed & key (required by set)")
        action.add_argument("--bitrate", type=int, help="bitrate for interfaces that set it (not socketcan)")
        action.add_argument(
            "--timeout",
            type=float,
            help="answer timeout, s (default 2; a write's answer waits 30: it follows the ECU's redesign "
            "and stability check)",
        )
        action.add_argument("--json", action="store_true", help="one JSON object on stdout")
        add_can_id_arguments(action)
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ecu_runtime.calibration import CalibrationError, load_calibration, parse_assignment
    from ecu_runtime.can.contract import load_contract
    from ecu_runtime.xcp.calibration_service import validated_change
    from ecu_runtime.xcp.can_transport import XcpCanIds
    from ecu_runtime.xcp.client import CalibrationClient, ClientError
    from ecu_runtime.xcp.layout import CalibrationLayout
    from ecu_runtime.xcp.measurements import measurement_registry
    from ecu_runtime.xcp.protocol import slave_identity
    from ecu_runtime.xcp.security import load_secret

    cal = load_calibration(args.calibration)
    layout = CalibrationLayout.from_calibration(cal)
    registry = measurement_registry(layout, load_contract())
    identity = slave_identity(layout, registry)
    if args.action == "measure":
        return _measure(args, layout, registry, identity)
    updates = dict(parse_assignment(text) for text in args.assignments) if args.action == "set" else {}
    if args.action == "set" and args.key_file is None:
        return _fail("set needs --key-file (calibration is locked after CONNECT)")
    secret = load_secret(args.key_file) if args.key_file else None
    client = CalibrationClient(
        layout,
        identity,
        args.interface,
        args.channel,
        XcpCanIds(args.can_id_master, args.can_id_slave),
        secret,
        args.timeout or ANSWER_TIMEOUT_S,
        args.bitrate,
        write_timeout_s=args.timeout,
    )
    try:
        with client:
            if args.action == "list":
                values = client.read_all()
            elif args.action == "get":
                values = client.read(args.paths)
            else:
                image = client.read_image()
                try:
                    validated_change(layout, client.running_calibration(cal, image), updates)
                except CalibrationError as exc:
                    return _fail(*exc.problems)
                blocks = client.write(updates, image)
                values = client.read(list(updates))
                summary = {"written": values, "blocks": [list(b.paths) for b in blocks]}
                return emit(summary, args.json, lambda s: _render(layout, s["written"]))
    except ClientError as exc:
        return _fail(str(exc))
    return emit(values, args.json, lambda s: _render(layout, s))


def _measure(
    args: argparse.Namespace,
    layout: CalibrationLayout,
    registry: MeasurementRegistry,
    identity: SlaveIdentity,
) -> int:
    """Record until --duration or SIGINT; the file is complete either way. If the ECU stops
    sending or answering, what arrived is kept in the partial file, named in the error."""
    from datetime import UTC, datetime

    from ecu_runtime.console.outputs import OutputFile
    from ecu_runtime.service.signals import StopRequest, stop_on_signals
    from ecu_runtime.xcp.can_transport import XcpCanIds
    from ecu_runtime.xcp.client import CalibrationClient, ClientError
    from ecu_runtime.xcp.measure import (
        DaqRecorder,
        MeasureError,
        event_groups,
        resolve_signals,
        wait_while_streaming,
        write_measurement,
    )
    from ecu_runtime.xcp.security import load_secret

    if args.duration is not None and args.duration <= 0:
        return _fail("--duration must be > 0")
    groups = event_groups(resolve_signals(registry, args.signals))
    output = OutputFile(args.output, args.force)
    if args.key_file is None:
        return _fail("measure needs --key-file (DAQ is locked after CONNECT)")
    recorder = DaqRecorder(groups)
    ids = XcpCanIds(args.can_id_master, args.can_id_slave)
    timeout = args.timeout or ANSWER_TIMEOUT_S
    secret = load_secret(args.key_file)
    client = CalibrationClient(
        layout, identity, args.interface, args.channel, ids, secret, timeout, args.bitrate, recorder
    )
    started = datetime.now(UTC)
    stop = StopRequest()
    try:
        with client, stop_on_signals(stop):
            with client._errors("DAQ setup"):
                recorder.arm()
            try:
                wait_while_streaming(recorder, stop, args.duration, timeout)
            except MeasureError:
                with contextlib.suppress(ClientError), client._errors("DAQ stop"):
                    recorder.stop()  # the ECU is silent: its silence is the error to report
                raise
            with client._errors("DAQ stop"):
                recorder.stop()
    except (ClientError, MeasureError) as exc:
        if not recorder.samples:
            return _fail(str(exc))
        write_measurement(output.partial, recorder, started)
        return _fail(f"{exc}; the {recorder.samples} samples received are in {output.partial}")
    try:
        summaries = write_measurement(output.partial, recorder, started)
    except BaseException:
        output.discard()
        raise
    output.commit()
    result = {
        "output": str(args.output),
        "groups": [vars(s) for s in summaries],
        "interrupted": stop.reason is not None,
    }
    return emit(result, args.json, _measure_text)


def _measure_text(result: dict[str, Any]) -> str:
    parts = []
    for g in result["groups"]:
        signals = f"{g['signals']} signal" + ("s" if g["signals"] != 1 else "")
        text = f"{g['event']}: {g['samples']} samples of {signals}"
        if g["gaps"]:
            text += f", {g['gaps']} gaps ({g['missing']} periods without a sample)"
        elif g["gaps"] is not None:
            text += ", no gap"
        parts.append(text)
    return f"measured to {result['output']}: " + "; ".join(parts)


def _render(layout: CalibrationLayout, values: dict[str, Any]) -> str:
    width = max((len(path) for path in values), default=0)
    lines = []
    for path, value in values.items():
        unit = layout.by_path[path].unit
        lines.append(f"{path:<{width}}  {value!r}" + (f" {unit}" if unit and unit != "-" else ""))
    return "\n".join(lines)


def _fail(*lines: str) -> int:
    """One error line per problem (a change the model refuses may break several of its rules)."""
    for line in lines:
        print(f"ecu-runtime cal: error: {line}", file=sys.stderr)
    return EXIT_ERROR
