"""`ecu-runtime cal list|get|set`: read and write calibration parameters of a running ECU over XCP.

A thin client on pyxcp (``client.py``). The image is the one of ``--calibration`` (the file the
ECU was started with and the A2L generated from); GET_ID must agree. ``set`` needs ``--key-file``
and checks the change on this host first, with the ECU's own model on the values the ECU runs (read
from its working page): a change the model refuses prints the model's lines and is never sent.
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING, Any

from ecu_runtime.console.commands import add_command_parser
from ecu_runtime.console.output import emit
from ecu_runtime.xcp.a2l_cmd import DEFAULT_CALIBRATION, add_can_id_arguments

if TYPE_CHECKING:
    from ecu_runtime.xcp.layout import CalibrationLayout

EXIT_ERROR = 2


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
    for action in (listing, get, put):
        action.add_argument(
            "--interface", required=True, help="python-can interface: socketcan, virtual, ..."
        )
        action.add_argument("--channel", required=True, help="CAN channel, e.g. can0, vcan0")
        action.add_argument(
            "--calibration", default=str(DEFAULT_CALIBRATION), help="the ECU's calibration file"
        )
        action.add_argument("--key-file", help="hex secret for seed & key (required by set)")
        action.add_argument("--bitrate", type=int, help="bitrate for interfaces that set it (not socketcan)")
        action.add_argument("--timeout", type=float, default=2.0, help="answer timeout, s (2)")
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
    identity = slave_identity(layout, measurement_registry(layout, load_contract()))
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
        args.timeout,
        args.bitrate,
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
