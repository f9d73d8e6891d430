"""The choice between the two paths: this kernel's own vcan0 when it has one, else the VM."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

from vcan_vm.errors import VmResult, log
from vcan_vm.host_packages import TEST_PACKAGES, ensure_packages, missing_packages
from vcan_vm.native import native_vcan0, run_native
from vcan_vm.vm import run_in_vm


def run_with_vcan(
    argv: Sequence[str],
    timeout_s: float = 900.0,
    *,
    cwd: Path | None = None,
    env: Mapping[str, str] | None = None,
    echo: bool = False,
    force_vm: bool = False,
    rebuild: bool = False,
    keep: bool = False,
) -> VmResult:
    """Run `argv` where vcan0 exists: on this host if its kernel has vcan, else in the VM.

    `rebuild` (the cached guest image) and `keep` (the run's exchange dir) imply the VM.
    """
    if not (force_vm or rebuild or keep) and native_vcan0():
        if echo:
            log("this kernel has vcan0: running natively")
        if missing_packages(TEST_PACKAGES) and os.geteuid() == 0:
            ensure_packages(TEST_PACKAGES)
        return run_native(argv, timeout_s, cwd or Path.cwd(), {**os.environ, **(env or {})}, echo)
    if echo:
        log("running in the qemu guest")
    return run_in_vm(argv, timeout_s, cwd=cwd, env=env, echo=echo, rebuild=rebuild, keep=keep)
