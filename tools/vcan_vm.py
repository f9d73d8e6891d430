#!/usr/bin/env python3
"""Run a command with SocketCAN vcan0 up: natively if this kernel has vcan, else in a qemu guest.

    python tools/vcan_vm.py [--timeout S] [--force-vm] [--rebuild] [--keep] [--env NAME[=VALUE]]
                            -- CMD ARGS...

Exits with CMD's status (124 on timeout, 125 when the harness itself fails, 130 when
interrupted). The implementation is the package beside this file, tools/vcan_vm/ (a package
directory wins over this file on import, so `import vcan_vm` below finds the package).
"""

import sys

from vcan_vm.cli import main

if __name__ == "__main__":
    sys.exit(main())
