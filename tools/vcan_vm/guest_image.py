"""The guest's kernel and initramfs: downloaded and built once per kernel package, then cached.

The kernel package is the one `linux-image-amd64` points to (its ABI number changes with Debian
point releases), fetched with `apt-get download` and unpacked with `dpkg-deb -x`, never
installed. The initramfs holds static busybox, /init and the modules in modules.dep order.
"""

from __future__ import annotations

import contextlib
import fcntl
import gzip
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from vcan_vm.errors import VcanVmError, log, run_tool
from vcan_vm.kernel_modules import module_load_order, module_name, parse_modules_dep, read_module

RECIPE_VERSION = "1"
"""Bump when the initramfs recipe changes in a way the hash of INIT_SCRIPT does not capture."""

GUEST_MODULES = ("virtio_pci", "9pnet_virtio", "9p", "vcan", "can_raw", "can_bcm")
"""What the guest needs beyond the kernel image; their dependencies come from modules.dep."""

INIT_SCRIPT = r"""#!/bin/busybox sh
# PID 1 of the initramfs: load the modules, mount the host's root over 9p, switch into the run script.
B=/bin/busybox
$B mkdir -p /proc /sys /dev /newroot
$B mount -t proc proc /proc
$B mount -t sysfs sysfs /sys
$B mount -t devtmpfs devtmpfs /dev
say() { $B echo "vcan-vm: $*"; }
die() { say "FATAL: $*"; $B sleep 1; $B poweroff -f; }
while read -r m; do
    $B insmod "/lib/modules/$m" || die "insmod $m failed"
done < /etc/modules.order
say "modules loaded"
exchange=$($B sed -n 's/.*vcanvm\.exchange=\([^ ]*\).*/\1/p' /proc/cmdline)
[ -n "$exchange" ] || die "no vcanvm.exchange= on the kernel command line"
hosttmp=$($B sed -n 's/.*vcanvm\.hosttmp=\([^ ]*\).*/\1/p' /proc/cmdline)
# The root with cache=loose: three Python starts (numpy, scipy, cantools) took 47-73 s instead of
# 97-142 s with no cache; nothing on the host changes under a run. The run's exchange dir (command
# output, exit status) without cache, so the host sees the output as it is written.
opts=trans=virtio,version=9p2000.L,msize=512000
$B mount -t 9p -o $opts,cache=loose hostroot /newroot || die "9p mount of the host root failed"
for d in proc sys dev; do $B mount --move /$d /newroot/$d || die "cannot move /$d"; done
if [ "$hosttmp" != 1 ]; then  # else the checkout lives in the host's /tmp: keep it visible
    $B mount -t tmpfs -o mode=1777 tmpfs /newroot/tmp || die "tmpfs /tmp"
fi
$B mount -t tmpfs -o mode=755 tmpfs /newroot/run || die "tmpfs /run"
$B mkdir -p /newroot/dev/pts /newroot/dev/shm
$B mount -t devpts devpts /newroot/dev/pts
$B mount -t tmpfs -o mode=1777 tmpfs /newroot/dev/shm
$B mkdir -p "/newroot$exchange"
$B mount -t 9p -o $opts exchange "/newroot$exchange" || die "9p mount of $exchange failed"
say "host root mounted"
exec $B switch_root /newroot /bin/sh "$exchange/guest.sh"
"""


@dataclass(frozen=True)
class GuestImage:
    kernel: Path
    initrd: Path
    kernel_release: str


def cache_root() -> Path:
    if "VCAN_VM_CACHE" in os.environ:
        return Path(os.environ["VCAN_VM_CACHE"])
    if os.geteuid() == 0:
        return Path("/var/cache/ecu-vcan-vm")
    return Path.home() / ".cache" / "ecu-vcan-vm"


def recipe_hash() -> str:
    recipe = "\n".join([RECIPE_VERSION, INIT_SCRIPT, *GUEST_MODULES])
    return hashlib.sha256(recipe.encode()).hexdigest()[:12]


def resolve_kernel_package() -> tuple[str, str]:
    """(package, version) of the kernel image `linux-image-amd64` currently points to.

    The ABI number in the name (linux-image-6.1.0-N-amd64) changes with Debian point releases.
    """
    depends = run_tool(["apt-cache", "depends", "linux-image-amd64"])
    names = re.findall(r"Depends:\s*(linux-image-[0-9][^\s]*)", depends)
    if not names:
        raise VcanVmError(f"apt-cache depends linux-image-amd64 names no kernel image:\n{depends}")
    package = names[0]
    show = run_tool(["apt-cache", "show", "--no-all-versions", package])
    version = re.search(r"^Version:\s*(\S+)", show, re.MULTILINE)
    if version is None:
        raise VcanVmError(f"apt-cache show {package} gives no Version")
    return package, version.group(1)


def _image_at(directory: Path) -> GuestImage | None:
    manifest = directory / "manifest.json"
    if not manifest.is_file():
        return None
    release = json.loads(manifest.read_text())["kernel_release"]
    return GuestImage(directory / "vmlinuz", directory / "initrd.img", release)


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive lock, so two runs never build the same image at once."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        yield


def guest_image(rebuild: bool = False) -> GuestImage:
    """The cached kernel + initramfs for the current kernel package, built on first use.

    If resolving or downloading fails, root runs `apt-get update` and tries once more (stale or
    missing package lists: a point release removes the old kernel from the mirror); failing that,
    the newest image already cached for this recipe is used, so an offline machine still boots.
    """
    try:
        return _current_image(rebuild)
    except VcanVmError as exc:
        error = exc
    if os.geteuid() == 0:
        log(f"{error}; running apt-get update and retrying")
        with contextlib.suppress(OSError):
            subprocess.run(["apt-get", "update"], stdout=sys.stderr, check=False)
        try:
            return _current_image(rebuild)
        except VcanVmError as exc:
            error = exc
    cached = sorted(cache_root().glob(f"*_{recipe_hash()}"), key=lambda p: p.stat().st_mtime)
    image = _image_at(cached[-1]) if cached and not rebuild else None
    if image is None:
        raise error
    log(f"{error}; using the cached {cached[-1].name}")
    return image


def _current_image(rebuild: bool) -> GuestImage:
    package, version = resolve_kernel_package()
    root = cache_root()
    directory = root / f"{package}_{version}_{recipe_hash()}"
    with _locked(root / ".lock"):
        if rebuild and directory.exists():
            shutil.rmtree(directory)
        image = _image_at(directory)
        if image is None:
            image = build_guest_image(package, version, directory)
    return image


def build_guest_image(package: str, version: str, directory: Path) -> GuestImage:
    """Download the kernel package, unpack it (no install), and build the initramfs beside it."""
    started = time.monotonic()
    directory.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="build-", dir=directory.parent) as tmp:
        work = Path(tmp)
        log(f"downloading {package}={version} (apt-get download, not installed)")
        run_tool(["apt-get", "download", f"{package}={version}"], cwd=work)
        deb = next(work.glob("*.deb"))
        tree = work / "tree"
        run_tool(["dpkg-deb", "-x", str(deb), str(tree)])
        releases = sorted(p.name for p in (tree / "lib" / "modules").iterdir())
        if len(releases) != 1:
            raise VcanVmError(f"{deb.name}: expected one lib/modules/<release>, found {releases}")
        release = releases[0]
        run_tool(["depmod", "-b", str(tree), release])
        out = work / "image"
        out.mkdir()
        shutil.copyfile(tree / "boot" / f"vmlinuz-{release}", out / "vmlinuz")
        modules = _write_initramfs(tree / "lib" / "modules" / release, work / "initramfs", out / "initrd.img")
        manifest = {"package": package, "version": version, "kernel_release": release, "modules": modules}
        (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
        out.rename(directory)
    for stale in directory.parent.glob("linux-image-*"):
        if stale != directory:
            shutil.rmtree(stale, ignore_errors=True)  # older kernels or recipes
    log(f"guest image for {release} built in {time.monotonic() - started:.0f} s: {directory}")
    image = _image_at(directory)
    assert image is not None
    return image


def _write_initramfs(modules_dir: Path, staging: Path, initrd: Path) -> list[str]:
    """Static busybox, /init, and the modules in load order; returns the load order."""
    builtin_file = modules_dir / "modules.builtin"
    builtin = {module_name(p) for p in builtin_file.read_text().split()} if builtin_file.exists() else set()
    order = module_load_order(
        parse_modules_dep((modules_dir / "modules.dep").read_text()), builtin, GUEST_MODULES
    )
    (staging / "bin").mkdir(parents=True)
    (staging / "etc").mkdir()
    (staging / "lib" / "modules").mkdir(parents=True)
    shutil.copyfile("/bin/busybox", staging / "bin" / "busybox")
    (staging / "bin" / "busybox").chmod(0o755)
    (staging / "bin" / "sh").symlink_to("busybox")
    names = []
    for index, path in enumerate(order):
        name = f"{index:02d}-{module_name(path)}.ko"
        (staging / "lib" / "modules" / name).write_bytes(read_module(modules_dir / path))
        names.append(name)
    (staging / "etc" / "modules.order").write_text("".join(f"{n}\n" for n in names))
    (staging / "init").write_text(INIT_SCRIPT)
    (staging / "init").chmod(0o755)
    entries = sorted(str(p.relative_to(staging)) for p in staging.rglob("*"))
    archive = subprocess.run(
        ["cpio", "-o", "-H", "newc", "--quiet"],
        cwd=staging,
        input="\n".join(entries).encode(),
        capture_output=True,
        check=False,
    )
    if archive.returncode != 0:
        raise VcanVmError(f"cpio failed: {archive.stderr.decode(errors='replace')}")
    initrd.write_bytes(gzip.compress(archive.stdout, compresslevel=6))
    return [module_name(p) for p in order]
