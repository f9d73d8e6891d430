"""The native path: this kernel has vcan, so the command runs right here."""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO

from vcan_vm.errors import VcanVmError, VcanVmTimeoutError, VmResult, log

CAN_FD_MTU = 72
IFF_UP = 0x1


def _ip(*args: str) -> bool:
    ip = shutil.which("ip")
    return ip is not None and subprocess.run([ip, *args], capture_output=True, check=False).returncode == 0


def native_vcan0() -> bool:
    """True if this kernel has vcan0 up (created, set to MTU 72 and brought up where root may).

    A vcan0 that is down and cannot be brought up is an error rather than a silent VM run: the
    user has a CAN kernel and one command to type.
    """
    sysfs = Path("/sys/class/net/vcan0")
    root = os.geteuid() == 0
    if not sysfs.exists() and not (root and _ip("link", "add", "dev", "vcan0", "type", "vcan")):
        return False
    if root:
        if int((sysfs / "mtu").read_text()) != CAN_FD_MTU:  # vcan refuses an MTU change while up
            _ip("link", "set", "vcan0", "down")
            _ip("link", "set", "vcan0", "mtu", str(CAN_FD_MTU))
        _ip("link", "set", "vcan0", "up")
    if not int((sysfs / "flags").read_text(), 16) & IFF_UP:
        raise VcanVmError("vcan0 exists but is down: sudo ip link set vcan0 mtu 72 up")
    if int((sysfs / "mtu").read_text()) != CAN_FD_MTU:
        log(f"vcan0 has MTU {(sysfs / 'mtu').read_text().strip()}, not {CAN_FD_MTU}: CAN FD frames will fail")
    return True


def run_native(
    argv: Sequence[str], timeout_s: float, cwd: Path, env: Mapping[str, str], echo: bool
) -> VmResult:
    """The command on this host's own vcan0, its output captured (and echoed live if asked)."""
    started = time.monotonic()
    try:
        proc = subprocess.Popen(
            argv, cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE
        )
    except OSError as exc:
        raise VcanVmError(f"cannot run {shlex.join(argv)}: {exc}") from exc
    assert proc.stdout is not None and proc.stderr is not None
    buffers = (bytearray(), bytearray())
    sinks = (sys.stdout.buffer, sys.stderr.buffer) if echo else (None, None)
    pumps = [
        threading.Thread(target=_copy, args=(pipe, buf, sink), daemon=True)
        for pipe, buf, sink in zip((proc.stdout, proc.stderr), buffers, sinks, strict=True)
    ]
    for pump in pumps:
        pump.start()
    try:
        returncode = proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired as exc:
        proc.kill()
        raise VcanVmTimeoutError(f"{shlex.join(argv)} did not finish in {timeout_s:.0f} s") from exc
    for pump in pumps:
        pump.join()
    return VmResult(
        returncode,
        buffers[0].decode(errors="replace"),
        buffers[1].decode(errors="replace"),
        "native",
        run_s=time.monotonic() - started,
    )


def _copy(pipe: IO[bytes], buffer: bytearray, sink: IO[bytes] | None) -> None:
    while chunk := pipe.read1(65536):  # type: ignore[attr-defined]
        buffer += chunk
        if sink is not None:
            sink.write(chunk)
            sink.flush()
