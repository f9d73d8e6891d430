"""The harness (tools/vcan_vm) without booting: module load order, guest script and env, native path.

Not marked `vcan` (see conftest.py): these run with the host suite, on any Linux.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


sys.path.insert(0, str(ROOT / "tools"))  # the harness is a tool, not part of the installed package
cli = importlib.import_module("vcan_vm.cli")
errors = importlib.import_module("vcan_vm.errors")
kernel_modules = importlib.import_module("vcan_vm.kernel_modules")
native = importlib.import_module("vcan_vm.native")
guest_image = importlib.import_module("vcan_vm.guest_image")
vm = importlib.import_module("vcan_vm.vm")

# The shape of a Debian 6.1 modules.dep (trimmed, directories shortened); the listed order is
# deliberately not a load order.
MODULES_DEP = """\
v/virtio_pci.ko: v/virtio_pci_legacy_dev.ko v/virtio_pci_modern_dev.ko v/virtio.ko v/virtio_ring.ko
v/virtio_ring.ko:
v/virtio.ko: v/virtio_ring.ko
v/virtio_pci_modern_dev.ko:
v/virtio_pci_legacy_dev.ko:
net/can/can-raw.ko.xz: net/can/can.ko.xz
net/can/can.ko.xz:
drivers/can/vcan.ko: drivers/can/dev/can-dev.ko
drivers/can/dev/can-dev.ko:
"""


def test_module_names_ignore_compression_and_dash_underscore() -> None:
    assert kernel_modules.module_name("kernel/net/can/can-raw.ko.xz") == "can_raw"
    assert kernel_modules.module_name("kernel/fs/9p/9p.ko") == "9p"
    assert kernel_modules.module_name("kernel/net/9p/9pnet_virtio.ko.zst") == "9pnet_virtio"


def test_every_module_loads_after_its_dependencies() -> None:
    table = kernel_modules.parse_modules_dep(MODULES_DEP)
    order = [
        kernel_modules.module_name(p)
        for p in kernel_modules.module_load_order(table, set(), ["virtio_pci", "can-raw", "vcan"])
    ]
    assert sorted(order) == sorted(table)
    for name, (_, deps) in table.items():
        assert all(order.index(dep) < order.index(name) for dep in deps), (name, order)
    assert order.index("virtio_ring") < order.index("virtio")


def test_builtin_modules_are_not_loaded() -> None:
    table = kernel_modules.parse_modules_dep(MODULES_DEP)
    order = kernel_modules.module_load_order(table, {"virtio_ring", "can_dev"}, ["virtio", "vcan"])
    assert [kernel_modules.module_name(p) for p in order] == ["virtio", "vcan"]


def test_unknown_module_and_cycle_are_clear_errors() -> None:
    table = kernel_modules.parse_modules_dep(MODULES_DEP)
    with pytest.raises(errors.VcanVmError, match=r"can_bcm is neither in modules\.dep nor built in"):
        kernel_modules.module_load_order(table, set(), ["can_bcm"])
    cyclic = kernel_modules.parse_modules_dep("a.ko: b.ko\nb.ko: a.ko\n")
    with pytest.raises(errors.VcanVmError, match="cycle"):
        kernel_modules.module_load_order(cyclic, set(), ["a"])


def test_guest_script_runs_the_command_in_cwd_with_the_given_env(tmp_path: Path) -> None:
    """The generated script, run by /bin/sh here with `ip` and busybox stubbed out."""
    stubs = tmp_path / "stubs"
    stubs.mkdir()
    script = vm.guest_script(
        ["sh", "-c", 'echo "out $GREETING $(pwd)"; echo err >&2; exit 7'],
        tmp_path,
        {"PATH": os.environ["PATH"], "GREETING": "hello world"},
        tmp_path,
    )
    script = script.replace(vm.shutil.which("ip") or "/usr/sbin/ip", "true").replace("/bin/busybox", "true")
    subprocess.run(["/bin/sh", "-c", script], check=True, capture_output=True)
    assert (tmp_path / "status").read_text() == "7\n"
    assert (tmp_path / "stdout").read_text() == f"out hello world {tmp_path}\n"
    assert (tmp_path / "stderr").read_text() == "err\n"
    assert (tmp_path / "started").exists()


def test_guest_environment_keeps_path_and_python_drops_the_rest(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PYTHONHASHSEED", "0")
    monkeypatch.setenv("SSH_AUTH_SOCK", "/run/agent")
    env = vm.guest_environment({"EXTRA": "1"})
    assert env["PATH"] == os.environ["PATH"]
    assert env["PYTHONHASHSEED"] == "0"
    assert env["EXTRA"] == "1"
    assert "SSH_AUTH_SOCK" not in env


def test_native_run_captures_output_and_exit_status(tmp_path: Path) -> None:
    code = "import os, sys; print(os.getcwd()); print('e', file=sys.stderr); sys.exit(3)"
    result = native.run_native([sys.executable, "-c", code], 30.0, tmp_path, dict(os.environ), echo=False)
    assert (result.returncode, result.stdout, result.stderr, result.where) == (
        3,
        f"{tmp_path}\n",
        "e\n",
        "native",
    )


def test_native_run_times_out() -> None:
    with pytest.raises(errors.VcanVmTimeoutError, match="did not finish in 1 s"):
        native.run_native(
            [sys.executable, "-c", "import time; time.sleep(30)"], 1.0, ROOT, dict(os.environ), echo=False
        )


def test_cli_needs_a_command() -> None:
    with pytest.raises(SystemExit):
        cli.parse_args(["--timeout", "5"])
    assert cli.parse_args(["--", "python", "-m", "pytest", "-x"]).command == ["python", "-m", "pytest", "-x"]


def test_an_unresolvable_kernel_falls_back_to_the_cached_image(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Offline (apt cannot resolve or download): boot what an earlier run built for this recipe."""
    cached = tmp_path / f"linux-image-6.1.0-1-amd64_6.1.1-1_{guest_image.recipe_hash()}"
    cached.mkdir()
    (cached / "manifest.json").write_text('{"kernel_release": "6.1.0-1-amd64"}')

    def offline() -> tuple[str, str]:
        raise errors.VcanVmError("apt-cache depends linux-image-amd64 failed")

    monkeypatch.setenv("VCAN_VM_CACHE", str(tmp_path))
    monkeypatch.setattr(guest_image, "resolve_kernel_package", offline)
    monkeypatch.setattr(guest_image.os, "geteuid", lambda: 1000)  # no apt-get update
    image = guest_image.guest_image()
    assert (image.kernel, image.kernel_release) == (cached / "vmlinuz", "6.1.0-1-amd64")
    with pytest.raises(errors.VcanVmError, match="apt-cache depends"):
        guest_image.guest_image(rebuild=True)
