"""The systemd notification protocol (sd_notify(3)) without libsystemd: READY, STOPPING, WATCHDOG.

With `Type=notify` systemd counts the service as started only once the runtime is built and the
loop is about to run; with `WatchdogSec=` it restarts a service whose loop stops pinging. The ping
is a step task, so it stops exactly when the 25 ms loop stops (a hung send, a deadlock), not when
the process dies.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping


class SystemdNotifier:
    """Datagrams to $NOTIFY_SOCKET; does nothing when systemd did not start the process."""

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        self._address = "\0" + address[1:] if address.startswith("@") else address
        self._socket: socket.socket | None = None
        if self._address:
            self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.watchdog_s = _watchdog_interval_s(env)

    @property
    def enabled(self) -> bool:
        return self._socket is not None

    def notify(self, state: str) -> bool:
        """Send e.g. "READY=1"; False if not under systemd or the send failed (never raises)."""
        if self._socket is None:
            return False
        try:
            self._socket.sendto(state.encode(), self._address)
        except OSError:
            return False
        return True

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None


def _watchdog_interval_s(env: Mapping[str, str]) -> float | None:
    """WatchdogSec as seconds if it is meant for this process (WATCHDOG_PID unset or ours)."""
    usec = env.get("WATCHDOG_USEC")
    pid = env.get("WATCHDOG_PID")
    if not usec or (pid and pid != str(os.getpid())):
        return None
    try:
        value = int(usec)
    except ValueError:
        return None
    return value / 1e6 if value > 0 else None


class WatchdogTask:
    """Pings WATCHDOG=1 at half the watchdog interval, from inside the loop."""

    def __init__(self, notifier: SystemdNotifier, period_s: float) -> None:
        interval = notifier.watchdog_s or 1.0
        self.notifier = notifier
        self.period_steps = max(1, int(interval / 2.0 / period_s))
        self.pings = 0

    def on_step(self, now_s: float) -> None:
        if self.notifier.notify("WATCHDOG=1"):
            self.pings += 1
