"""`ecu-runtime schema`: the JSON Schema of the calibration, the public parameter contract."""

from __future__ import annotations

import argparse

from ecu_runtime.calibration import calibration_json_schema
from ecu_runtime.cli.output import print_json


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("schema", help="print the JSON Schema of the calibration")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    print_json(calibration_json_schema())
    return 0
