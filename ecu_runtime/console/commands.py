"""The table of `ecu-runtime` sub-commands: name, one-line help, the module that implements it.

The top-level parser is built from this table alone, so `ecu-runtime --help` loads no command's
module: a module is imported only to run its command or to print that command's own --help, and
what it needs beyond its parser (numpy's linear algebra, scipy, the runtime, the virtual engine,
cvxpy, matplotlib, pyxcp) it imports in `run`. Importing all of them took 1.2-2.1 s before any
command could start.
"""

from __future__ import annotations

import argparse
import textwrap
from dataclasses import dataclass


@dataclass(frozen=True)
class Command:
    name: str
    help: str
    module: str
    """Defines `register(sub)`, which adds the command's parser with `add_command_parser`."""
    linear_algebra: bool = False
    """Designs gains or solves LMIs: the BLAS thread pools are limited first
    (`ecu_runtime.limit_blas_threads`)."""


COMMANDS = (
    Command("sim", "closed loop on the virtual engine over the virtual bus", "ecu_runtime.cli.sim_cmd", True),
    Command(
        "run",
        "run the runtime on a CAN interface in real time (the service)",
        "ecu_runtime.cli.run_cmd",
        True,
    ),
    Command(
        "record",
        "record a CAN bus to a log (.log, .asc, .blf, ... by extension)",
        "ecu_runtime.cli.record_cmd",
    ),
    Command(
        "replay",
        "replay a recorded CAN log through the runtime (or onto a bus)",
        "ecu_runtime.cli.replay_cmd",
        True,
    ),
    Command(
        "cal", "list, read or write calibration parameters of a running ECU (XCP)", "ecu_runtime.xcp.cal_cmd"
    ),
    Command("a2l", "write the A2L that describes the XCP slave for a calibration", "ecu_runtime.xcp.a2l_cmd"),
    Command(
        "design", "design the Kalman and LQ-integral gains and print them", "ecu_runtime.cli.design_cmd", True
    ),
    Command(
        "analyze",
        "LMI robust-stability test (3.55)-(3.56) of the design",
        "ecu_runtime.cli.analyze_cmd",
        True,
    ),
    Command("schema", "print the JSON Schema of the calibration", "ecu_runtime.cli.schema_cmd"),
    Command("batch", "many sim or replay runs at once on a Dask cluster", "ecu_runtime.cli.batch_cmd"),
)
BY_NAME = {command.name: command for command in COMMANDS}

EXTRAS = {
    "cvxpy": "analysis",
    "clarabel": "analysis",
    "matplotlib": "sim",
    "pyxcp": "cal",
    "asammdf": "mdf",
    "dask": "batch",
    "distributed": "batch",
    "pyarrow": "batch",
}
"""The optional dependencies, by the extra of the distribution that installs them."""


def missing_extra(error: ModuleNotFoundError) -> str | None:
    """What to install for a module an extra provides (None: not an extra's module)."""
    package = (error.name or "").partition(".")[0]
    extra = EXTRAS.get(package)
    return None if extra is None else f"needs {package}: pip install 'ecu-runtime[{extra}]'"


class LineKeepingFormatter(argparse.HelpFormatter):
    """Wraps each line of a help text on its own, so a list (the scenarios of `sim --scenario`)
    keeps one entry a line, an entry `- ...` with a hanging indent; a help without line breaks is
    wrapped as argparse always does."""

    def _split_lines(self, text: str, width: int) -> list[str]:
        lines: list[str] = []
        for line in text.splitlines():
            indent = "  " if line.startswith("- ") else ""
            lines += textwrap.wrap(" ".join(line.split()), width, subsequent_indent=indent) or [""]
        return lines


def add_command_parser(sub: argparse._SubParsersAction, name: str) -> argparse.ArgumentParser:
    """The parser of command `name`, with its help from the table (and as its description)."""
    text = BY_NAME[name].help
    return sub.add_parser(
        name, help=text, description=text[0].upper() + text[1:] + ".", formatter_class=LineKeepingFormatter
    )
