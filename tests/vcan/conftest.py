"""Tests on the kernel's SocketCAN: every test here is marked `vcan` and skipped without vcan0.

They run natively on a Linux box with vcan0 up (`ip link add dev vcan0 type vcan; ip link set
vcan0 mtu 72 up`), or, where the kernel has no CAN, inside the VM harness (one boot for all):

    python tools/vcan_vm.py -- python -m pytest -p no:cacheprovider -m vcan tests/vcan

`test_vcan_harness.py` tests tools/vcan_vm.py itself without booting and stays unmarked, so it
runs with the host suite. Measured figures (timing) are printed in a summary section at the end.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

CHANNEL = "vcan0"
HERE = Path(__file__).resolve().parent
HOST_SIDE = frozenset({"test_vcan_harness.py"})
FIGURES = pytest.StashKey[list[str]]()


def is_frame_of(msg: can.Message | None, frame_id: int) -> bool:
    """Whether `msg` is a data frame of `frame_id`. A socket's kernel filter alone does not say so:
    python-can binds the socket before it installs the filter, so a frame that arrives in between
    (the ECU sends 50 a second) is received whatever its id, and error frames pass every filter
    (python-can asks for them). Once such a frame ended the wait for the engine's first frame at
    once, and the whole timeline of the two-process run was judged from a start 22 s early."""
    return msg is not None and not msg.is_error_frame and msg.arbitration_id == frame_id


def has_vcan0() -> bool:
    return Path("/sys/class/net", CHANNEL).exists()


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "vcan: needs the SocketCAN interface vcan0 (tools/vcan_vm.py)")
    config.stash[FIGURES] = []


@pytest.hookimpl(tryfirst=True)  # before `-m` deselects by marker
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    skip = pytest.mark.skip(reason=f"no {CHANNEL} interface (run through tools/vcan_vm.py)")
    present = has_vcan0()
    for item in items:
        path = Path(item.path)
        if HERE not in path.parents or path.name in HOST_SIDE:
            continue
        item.add_marker(pytest.mark.vcan)
        if not present:
            item.add_marker(skip)


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter, config: pytest.Config) -> None:
    figures = config.stash.get(FIGURES, [])
    if figures:
        terminalreporter.section("vcan figures (measured in this run)")
        for line in figures:
            terminalreporter.write_line(line)


@pytest.fixture
def report_figure(request: pytest.FixtureRequest) -> Callable[[str], None]:
    """Record one line of measured figures for the end-of-run summary (never asserted on)."""
    return request.config.stash[FIGURES].append


@pytest.fixture
def socketcan_pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """(sender, receiver): two raw CAN FD sockets on vcan0, as two processes would have them."""
    tx = can.Bus(interface="socketcan", channel=CHANNEL, fd=True)
    rx = can.Bus(interface="socketcan", channel=CHANNEL, fd=True)
    yield tx, rx
    tx.shutdown()
    rx.shutdown()
