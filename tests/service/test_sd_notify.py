"""sd_notify datagrams and the watchdog interval, against a socket standing in for systemd."""

from __future__ import annotations

import os
import socket
from pathlib import Path

from ecu_runtime.service.sd_notify import SystemdNotifier, WatchdogTask


def test_ready_reaches_the_notify_socket(tmp_path: Path):
    address = str(tmp_path / "notify")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as systemd:
        systemd.bind(address)
        notifier = SystemdNotifier({"NOTIFY_SOCKET": address})
        assert notifier.enabled
        assert notifier.notify("READY=1")
        assert systemd.recv(64) == b"READY=1"
        notifier.close()


def test_without_systemd_nothing_is_sent():
    notifier = SystemdNotifier({})
    assert not notifier.enabled
    assert not notifier.notify("READY=1")
    assert notifier.watchdog_s is None


def test_watchdog_interval_only_for_this_process():
    assert SystemdNotifier({"WATCHDOG_USEC": "2000000"}).watchdog_s == 2.0
    assert SystemdNotifier({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())}).watchdog_s == 2.0
    assert SystemdNotifier({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"}).watchdog_s is None
    assert SystemdNotifier({"WATCHDOG_USEC": "junk"}).watchdog_s is None


def test_watchdog_pings_at_half_the_interval(tmp_path: Path):
    address = str(tmp_path / "notify")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as systemd:
        systemd.bind(address)
        notifier = SystemdNotifier({"NOTIFY_SOCKET": address, "WATCHDOG_USEC": "2000000"})
        task = WatchdogTask(notifier, 0.025)
        assert task.period_steps == 40  # 1 s at 25 ms
        task.on_step(0.0)
        assert systemd.recv(64) == b"WATCHDOG=1" and task.pings == 1
        notifier.close()
