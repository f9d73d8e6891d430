#!/usr/bin/env bash
# The SocketCAN suite (tests marked vcan): on vcan0 if this kernel has it, else inside one qemu
# boot of a Debian kernel with the host's root shared (tools/vcan_vm.py, docs/vcan-harness.md).
# Extra arguments go to pytest.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup-env.sh"   # .venv on PATH; the guest runs the same python
# TMPDIR=/dev/shm: the tests' temporary files stay on a tmpfs, also when the checkout (and with it
# the shared /tmp) is on the host: pytest's clean-up of old temp dirs over 9p raced the host's.
exec python tools/vcan_vm.py --timeout 2400 --env TMPDIR=/dev/shm -- \
    python -m pytest -p no:cacheprovider -m vcan tests/vcan "$@"
