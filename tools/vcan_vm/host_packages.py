"""The Debian packages the harness and the vcan tests need, installed when missing (as root)."""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
from collections.abc import Sequence

from vcan_vm.errors import VcanVmError, log

VM_PACKAGES = ("qemu-system-x86", "busybox-static", "cpio", "kmod")
TEST_PACKAGES = ("can-utils", "iproute2")
"""cansend/candump for the tests, and the iproute2 `ip` that knows `type vcan` (busybox's may not)."""


def missing_packages(packages: Sequence[str]) -> list[str]:
    """The Debian packages of `packages` that dpkg does not report as installed."""
    done = subprocess.run(
        ["dpkg-query", "-W", "-f=${Package} ${db:Status-Status}\n", *packages],
        capture_output=True,
        text=True,
        check=False,
    )
    installed = {
        line.split()[0] for line in done.stdout.splitlines() if line.endswith(" installed") and line.split()
    }
    return [p for p in packages if p not in installed]


def ensure_packages(packages: Sequence[str]) -> None:
    """apt-get install what is missing (as root, printed); else a VcanVmError naming the packages."""
    if shutil.which("dpkg-query") is None:
        raise VcanVmError("dpkg-query not found: the VM harness needs a Debian-based host")
    missing = missing_packages(packages)
    if not missing:
        return
    if os.geteuid() != 0:
        raise VcanVmError(f"missing packages (install as root): apt-get install {' '.join(missing)}")
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    install = ["apt-get", "install", "-y", "--no-install-recommends", *missing]
    log(f"running: {shlex.join(install)}")
    if subprocess.run(install, env=env, stdout=sys.stderr, check=False).returncode != 0:
        log("install failed; running: apt-get update, then retrying")
        subprocess.run(["apt-get", "update"], env=env, stdout=sys.stderr, check=False)
        if subprocess.run(install, env=env, stdout=sys.stderr, check=False).returncode != 0:
            raise VcanVmError(f"{shlex.join(install)} failed")
