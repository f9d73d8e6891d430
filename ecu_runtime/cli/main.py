"""`ecu-runtime`: the command line. Each sub-command lives in its own module, loaded only when it
runs or prints its own --help (`console.commands`); errors never trace back."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from ecu_runtime import limit_blas_threads
from ecu_runtime.console.commands import BY_NAME, COMMANDS, Command, missing_extra

EXIT_ERROR = 2
ONE_LINE_ERRORS = {
    "ecu_runtime.calibration": "CalibrationError",
    "ecu_runtime.control.design": "DesignError",
    "ecu_runtime.can.bus": "BusOpenError",
}
"""The errors a command reports in one line, by the module that defines them, beside OSError and
ValueError (bad input: a missing file, an invalid value)."""


class _VersionAction(argparse.Action):
    """`--version`: the installed distribution's version, looked up only when asked for."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: object) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, help="print the version")

    def __call__(self, parser: argparse.ArgumentParser, *_: object) -> None:
        from importlib.metadata import version  # noqa: PLC0415 - only for --version

        print(f"ecu-runtime {version('ecu-runtime')}")
        parser.exit()


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of `ecu-runtime` with the whole parser of `command`; every other command is
    known by its name and help only, and its module is not imported."""
    parser = argparse.ArgumentParser(
        prog="ecu-runtime",
        description="Engine controller runtime: AFR tracking with biofuel-content estimation.",
    )
    parser.add_argument("--version", action=_VersionAction)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for each in COMMANDS:
        if each.name == command:
            importlib.import_module(each.module).register(sub)
        else:
            sub.add_parser(each.name, help=each.help)
    return parser


def selected_command(argv: Sequence[str]) -> Command | None:
    """The command named on the line: the first argument that is no option (the top level has
    no option that takes a value)."""
    first = next((arg for arg in argv if not arg.startswith("-")), None)
    return BY_NAME.get(first) if first is not None else None


def one_line_errors() -> tuple[type[Exception], ...]:
    """`ONE_LINE_ERRORS` of the modules loaded: one that is not loaded raised none, and loading
    it (scipy, for the design's) would cost a command that needs none of it half a second."""
    loaded = [getattr(sys.modules[m], name) for m, name in ONE_LINE_ERRORS.items() if m in sys.modules]
    return (*loaded, OSError, ValueError)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = selected_command(argv)
    args = build_parser(command.name if command else None).parse_args(argv)
    try:
        if command is not None and command.linear_algebra:
            limit_blas_threads()
        return args.run(args)
    except ModuleNotFoundError as exc:
        problem = missing_extra(exc)
        if problem is None:
            raise
        print(f"ecu-runtime {args.command}: error: {problem}", file=sys.stderr)
        return EXIT_ERROR
    except one_line_errors() as exc:
        print(f"ecu-runtime {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
