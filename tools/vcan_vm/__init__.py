"""Run a command where SocketCAN `vcan0` exists: natively if this kernel has vcan, else in a VM.

Some kernels (this CI machine's among them) are built without CAN, so `ip link add dev vcan0 type
vcan` fails and no test can touch the kernel's SocketCAN. Then the command runs inside a Debian
kernel booted under qemu (TCG: KVM hangs here) whose root file system is the host's, shared over
9p: the same files, the same Python, the same working directory, the host's PATH, and `vcan0` up
with MTU 72 (CAN FD). The kernel package is downloaded, not installed, and the initramfs (static
busybox and the virtio/9p/CAN modules in `modules.dep` order) is built once and cached per kernel
package version; later runs only boot (8-12 s here). Emulated, every Python process in the guest
pays 13-34 s of imports (numpy, scipy, cantools): group checks into few processes.

    run_with_vcan(argv, timeout_s) -> VmResult   native when possible, else the VM
    run_in_vm(argv, timeout_s) -> VmResult       always the VM

The command line is tools/vcan_vm.py (see vcan_vm.cli); docs/vcan-harness.md has the details.
"""

from vcan_vm.errors import VcanVmError, VcanVmTimeoutError, VmResult
from vcan_vm.runner import run_with_vcan
from vcan_vm.vm import run_in_vm

__all__ = ["VcanVmError", "VcanVmTimeoutError", "VmResult", "run_in_vm", "run_with_vcan"]
