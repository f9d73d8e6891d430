"""`ecu-runtime schema`: the JSON Schema of the calibration, the public parameter contract."""

from __future__ import annotations

import argparse

from ecu_runtime.console.commands import add_command_parser
from ecu_runtime.console.output import print_json


def register(sub: argparse._SubParsersAction) -> None:
    parser = add_command_parser(sub, "schema")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ecu_runtime.calibration import calibration_json_schema

    print_json(calibration_json_schema())
    return 0
