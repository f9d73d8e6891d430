"""What every part of the harness shares: its errors, its result, its log line, running a tool."""

from __future__ import annotations

import shlex
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal


class VcanVmError(RuntimeError):
    """The harness could not run the command (missing tool, download, boot or setup failure)."""


class VcanVmTimeoutError(VcanVmError):
    """The command (or the boot) did not finish in time."""


@dataclass(frozen=True)
class VmResult:
    returncode: int
    stdout: str
    stderr: str
    where: Literal["native", "vm"]
    boot_s: float = 0.0
    """Start of qemu to the command's start (0 when native)."""
    run_s: float = 0.0
    """The command's own wall time, as the host saw it."""


def log(message: str) -> None:
    print(f"vcan-vm: {message}", file=sys.stderr, flush=True)


def run_tool(argv: Sequence[str], cwd: Path | None = None) -> str:
    """Run a setup tool; its failure is a VcanVmError that shows the tool's own output."""
    try:
        done = subprocess.run(argv, cwd=cwd, capture_output=True, text=True, check=False)
    except FileNotFoundError as exc:
        raise VcanVmError(f"{argv[0]} not found: {exc}") from exc
    if done.returncode != 0:
        raise VcanVmError(f"{shlex.join(argv)} failed ({done.returncode}): {done.stderr.strip()}")
    return done.stdout
