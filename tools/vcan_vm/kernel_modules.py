"""Which kernel modules the guest loads, and in which order: from the kernel's own modules.dep."""

from __future__ import annotations

import gzip
import lzma
import re
import subprocess
from collections.abc import Mapping, Sequence
from pathlib import Path

from vcan_vm.errors import VcanVmError


def module_name(path: str) -> str:
    """Kernel module name of a modules.dep path: basename without .ko[.xz|.gz|.zst], '-' as '_'."""
    base = path.rsplit("/", 1)[-1]
    base = re.sub(r"\.ko(\.(xz|gz|zst))?$", "", base)
    return base.replace("-", "_")


def parse_modules_dep(text: str) -> dict[str, tuple[str, tuple[str, ...]]]:
    """modules.dep as {name: (path, dependency names)}."""
    table: dict[str, tuple[str, tuple[str, ...]]] = {}
    for line in text.splitlines():
        if not line.strip():
            continue
        path, sep, deps = line.partition(":")
        if not sep:
            raise VcanVmError(f"malformed modules.dep line: {line!r}")
        table[module_name(path)] = (path.strip(), tuple(module_name(d) for d in deps.split()))
    return table


def module_load_order(
    modules_dep: Mapping[str, tuple[str, Sequence[str]]], builtin: set[str], wanted: Sequence[str]
) -> list[str]:
    """Paths of `wanted` and all their dependencies, each after everything it depends on.

    Walks the dependency graph itself instead of trusting the order deps are listed in, and skips
    modules built into the kernel. A fixed order broke between two kernel revisions (virtio_pci
    needing virtio_ring first in one); this does not.
    """
    order: list[str] = []
    done: set[str] = set()
    visiting: list[str] = []

    def visit(name: str) -> None:
        name = name.replace("-", "_")
        if name in done or name in builtin:
            return
        if name in visiting:
            raise VcanVmError(f"dependency cycle in modules.dep: {' -> '.join([*visiting, name])}")
        if name not in modules_dep:
            raise VcanVmError(f"kernel module {name} is neither in modules.dep nor built in")
        visiting.append(name)
        path, deps = modules_dep[name]
        for dep in deps:
            visit(dep)
        visiting.pop()
        done.add(name)
        order.append(path)

    for name in wanted:
        visit(name)
    return order


def read_module(path: Path) -> bytes:
    """A module's ELF bytes (decompressed: busybox insmod may not read compressed modules)."""
    if path.suffix == ".xz":
        return lzma.decompress(path.read_bytes())
    if path.suffix == ".gz":
        return gzip.decompress(path.read_bytes())
    if path.suffix == ".zst":
        return subprocess.run(["zstd", "-dc", str(path)], capture_output=True, check=True).stdout
    return path.read_bytes()
