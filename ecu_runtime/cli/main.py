"""`ecu-runtime`: the command line. Each sub-command lives in its own module; errors never trace back."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from ecu_runtime.calibration import CalibrationError
from ecu_runtime.can.bus import BusOpenError
from ecu_runtime.cli import analyze_cmd, design_cmd, record_cmd, replay_cmd, run_cmd, schema_cmd, sim_cmd
from ecu_runtime.control.design import DesignError
from ecu_runtime.xcp import a2l_cmd, cal_cmd

COMMANDS = (sim_cmd, run_cmd, record_cmd, replay_cmd, cal_cmd, a2l_cmd, design_cmd, analyze_cmd, schema_cmd)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ecu-runtime",
        description="Engine controller runtime: AFR tracking with biofuel-content estimation.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in COMMANDS:
        command.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except (CalibrationError, DesignError, BusOpenError, OSError, ValueError) as exc:
        print(f"ecu-runtime {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
