"""`ecu-runtime schema`: the calibration's parameter contract, as JSON Schema (the default, for tools)
or as a table for people (``--format table``: key, unit, range, default, description)."""

from __future__ import annotations

import argparse
import json
import sys

from ecu_runtime.console.commands import add_command_parser
from ecu_runtime.xcp.a2l_cmd import DEFAULT_CALIBRATION


def register(sub: argparse._SubParsersAction) -> None:
    parser = add_command_parser(sub, "schema")
    parser.add_argument(
        "--format", choices=("json", "table"), default="json", help="JSON Schema (default) or a table"
    )
    parser.add_argument(
        "--calibration",
        default=str(DEFAULT_CALIBRATION),
        help="the table's defaults: this file's values (the shipped lean-burn calibration)",
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ecu_runtime.calibration import calibration_json_schema, load_calibration

    schema = calibration_json_schema()
    if args.format == "json":
        _print_utf8(json.dumps(schema, indent=2, ensure_ascii=False))
        return 0
    from ecu_runtime.cli.schema_table import render_table, schema_rows

    _print_utf8(render_table(schema_rows(schema, load_calibration(args.calibration))))
    return 0


def _print_utf8(text: str) -> None:
    """UTF-8 whatever the locale (α, λ, ∞ are in the text): an ASCII console would fail on them."""
    sys.stdout.flush()
    sys.stdout.buffer.write(text.encode() + b"\n")
    sys.stdout.buffer.flush()
