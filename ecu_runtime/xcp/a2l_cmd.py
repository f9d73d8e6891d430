"""`ecu-runtime a2l`: the A2L of the XCP slave for a calibration file (addresses, types, limits, units)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ecu_runtime.console.commands import add_command_parser
from ecu_runtime.console.outputs import OutputFile

DEFAULT_CALIBRATION = Path(__file__).resolve().parents[2] / "calibrations" / "lean_burn_e85.toml"


def can_id(text: str) -> int:
    """An 11-bit CAN id, decimal or 0x-hex."""
    value = int(text, 0)
    if not 0 <= value <= 0x7FF:
        raise argparse.ArgumentTypeError(f"{text}: not an 11-bit CAN id")
    return value


def add_can_id_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--can-id-master", type=can_id, default=0x7E0, help="master → ECU id (0x7E0)")
    parser.add_argument("--can-id-slave", type=can_id, default=0x7E1, help="ECU → master id (0x7E1)")


def register(sub: argparse._SubParsersAction) -> None:
    parser = add_command_parser(sub, "a2l")
    parser.add_argument("--calibration", default=str(DEFAULT_CALIBRATION), help="calibration TOML file")
    parser.add_argument(
        "-o", "--output", type=Path, help="A2L file to write (default: the ASAM MC2 name + .a2l, here)"
    )
    parser.add_argument("--force", action="store_true", help="replace the A2L file if it exists")
    add_can_id_arguments(parser)
    parser.add_argument("--bitrate", type=int, default=500_000, help="CAN bit rate announced (500000)")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ecu_runtime.calibration import load_calibration
    from ecu_runtime.can.contract import load_contract
    from ecu_runtime.xcp.a2l import CanSettings, generate_a2l, object_names
    from ecu_runtime.xcp.layout import CalibrationLayout
    from ecu_runtime.xcp.measurements import measurement_registry
    from ecu_runtime.xcp.protocol import slave_identity

    cal = load_calibration(args.calibration)
    layout = CalibrationLayout.from_calibration(cal)
    registry = measurement_registry(layout, load_contract())
    identity = slave_identity(layout, registry)
    output = args.output if args.output is not None else Path(f"{identity.mc2_name}.a2l")
    target = OutputFile(output, args.force, inputs=[Path(args.calibration)])
    text = generate_a2l(
        layout, registry, identity, CanSettings(args.can_id_master, args.can_id_slave, args.bitrate)
    )
    target.partial.write_text(text, encoding="ascii")
    target.commit()
    axes = len(layout.axes)
    characteristics = len(object_names(layout)) - axes
    measurements = len(registry.measurements)
    print(f"{output}: {characteristics} characteristics, {axes} AXIS_PTS, {measurements} measurements")
    print(f"ASAM MC2 name (GET_ID 1, EPK): {identity.mc2_name}")
    if output.stem != identity.mc2_name:
        print(f"note: masters that look the A2L up by GET_ID expect it as {identity.mc2_name}.a2l")
    return 0
