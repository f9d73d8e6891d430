"""`python tools/vcan_vm.py [options] -- CMD ARGS...`: exits with CMD's exit status."""

from __future__ import annotations

import argparse
import os
import signal
import sys
from collections.abc import Sequence

from vcan_vm.errors import VcanVmError, VcanVmTimeoutError, log
from vcan_vm.runner import run_with_vcan

EXIT_TIMEOUT = 124
EXIT_HARNESS_FAILED = 125
EXIT_INTERRUPTED = 130


def _env_pair(text: str) -> tuple[str, str]:
    name, sep, value = text.partition("=")
    if not name:
        raise argparse.ArgumentTypeError(f"--env wants NAME or NAME=VALUE, got {text!r}")
    if not sep:
        if name not in os.environ:
            raise argparse.ArgumentTypeError(f"--env {name}: not set on the host")
        value = os.environ[name]
    return name, value


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="vcan_vm.py",
        description="Run a command with SocketCAN vcan0 up: natively if the kernel has vcan, else in qemu.",
    )
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds for boot + command (900)")
    parser.add_argument("--force-vm", action="store_true", help="use the VM even if this kernel has vcan")
    parser.add_argument("--rebuild", action="store_true", help="rebuild the cached kernel + initramfs")
    parser.add_argument("--keep", action="store_true", help="keep the run's exchange dir (console log)")
    parser.add_argument(
        "--env",
        type=_env_pair,
        action="append",
        default=[],
        metavar="NAME[=VALUE]",
        help="pass one more environment variable into the guest (repeatable)",
    )
    parser.add_argument("command", nargs=argparse.REMAINDER, help="-- CMD ARGS...")
    args = parser.parse_args(argv)
    if args.command[:1] == ["--"]:
        args.command = args.command[1:]
    if not args.command:
        parser.error("no command: python tools/vcan_vm.py -- CMD ARGS...")
    return args


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt  # SIGTERM (a CI job's timeout) must not orphan qemu: unwind, kill it


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    signal.signal(signal.SIGTERM, _interrupt)
    env = dict(args.env)
    env.setdefault("PYTHONUNBUFFERED", os.environ.get("PYTHONUNBUFFERED", "1"))  # live output
    try:
        result = run_with_vcan(
            args.command,
            args.timeout,
            env=env,
            echo=True,
            force_vm=args.force_vm,
            rebuild=args.rebuild,
            keep=args.keep,
        )
    except VcanVmTimeoutError as exc:
        log(str(exc))
        return EXIT_TIMEOUT
    except VcanVmError as exc:
        log(str(exc))
        return EXIT_HARNESS_FAILED
    except KeyboardInterrupt:
        log("interrupted (the guest, if any, was stopped)")
        return EXIT_INTERRUPTED
    if result.where == "vm":
        log(f"boot {result.boot_s:.1f} s, command {result.run_s:.1f} s, exit status {result.returncode}")
    return result.returncode
