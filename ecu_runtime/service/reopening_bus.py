"""The service's bus, opened again when its interface is deleted and re-created.

A SocketCAN socket is bound to an interface index, not to a name. After `ip link del vcan0` (or a
USB adapter unplugged, a driver reloaded) the kernel unbinds it: `recv` reports ENODEV once and
then waits for ever, every send fails with ENXIO, and so it stays when a new `vcan0` appears
under another index. `ReopeningBus` notes those errors (`lost`), and `reopen()` opens the same
`BusConfig` (receive filters, CAN FD) on the interface of that name. Whatever holds the bus (the
input stage, the tasks' transmit, the XCP transport) holds this object, so all of it follows a
reopen without being told, and `can.bus.bus_counters` of this object count across reopens.
An interface that is only down (`ip link set vcan0 down`) keeps its index: its errors are
ENETDOWN, and the same socket works again once it is up.
"""

from __future__ import annotations

import errno
from collections.abc import Callable

import can

from ecu_runtime.can.bus import BusConfig, BusOpenError, interface_exists, open_bus

INTERFACE_GONE = frozenset({errno.ENODEV, errno.ENXIO})


class ReopeningBus(can.BusABC):
    """A python-can bus of `config` that can be opened again in place (see the module doc)."""

    def __init__(self, config: BusConfig, opener: Callable[[BusConfig], can.BusABC] = open_bus) -> None:
        """Opens the bus now (`BusOpenError` if it cannot); `opener` is how, now and on reopen."""
        self.config = config
        self._opener = opener
        self.inner = opener(config)
        self.lost = False
        """The interface this socket was bound to is gone; only `reopen` helps."""
        self.reopens = 0
        super().__init__(channel=config.channel)
        self.channel_info = self.inner.channel_info

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        try:
            self.inner.send(msg, timeout)
        except can.CanError as exc:
            self._note(exc)
            raise

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            return self.inner.recv(timeout), True  # the inner bus has applied the filters
        except can.CanError as exc:
            self._note(exc)
            raise

    def _note(self, exc: can.CanError) -> None:
        if exc.error_code in INTERFACE_GONE:
            self.lost = True

    def reopen(self) -> bool:
        """Open the interface of the same name again; False (still lost) while it cannot be.
        While a SocketCAN interface of that name does not exist, no socket is tried."""
        if not interface_exists(self.config):
            return False
        try:
            fresh = self._opener(self.config)
        except BusOpenError:
            return False
        stale, self.inner = self.inner, fresh
        stale.shutdown()
        self.lost = False
        self.reopens += 1
        return True

    def shutdown(self) -> None:
        self.inner.shutdown()
        super().shutdown()
