"""`--scheme` and `--set PATH=VALUE`: calibration overrides shared by the commands that run a loop."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from ecu_runtime.control.adaptation import Scheme

if TYPE_CHECKING:
    from ecu_runtime.calibration import Calibration


def add_override_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scheme", choices=[s.value for s in Scheme], help="override adaptation.scheme")
    parser.add_argument(
        "--set",
        dest="updates",
        action="append",
        default=[],
        metavar="PATH=VALUE",
        help="override one calibration parameter (repeatable), e.g. adaptation.gain_regular=0.0025",
    )


def apply_overrides(cal: Calibration, args: argparse.Namespace) -> Calibration:
    """`cal` with the command line's overrides, validated together (CalibrationError if not)."""
    from ecu_runtime.calibration import parse_assignment, with_updates  # noqa: PLC0415 - as cal is

    updates = dict(parse_assignment(text) for text in args.updates)
    if args.scheme:
        updates["adaptation.scheme"] = args.scheme
    return with_updates(cal, updates) if updates else cal
