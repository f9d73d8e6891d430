"""A bus wrapper that fails as python-can's SocketCAN bus does, and an interface that can be deleted.

`FaultyBus.down`: `ip link set vcan0 down`, send and recv raise ENETDOWN. `FaultyBus.queue_full`:
a full TX queue, sends raise ENOBUFS. `FaultyInterface.delete()`: `ip link del vcan0`, its open
socket reports ENODEV once on recv and then nothing, sends ENXIO for ever; opening it fails
until `create()`.
"""

from __future__ import annotations

import errno
import os

import can

from ecu_runtime.can.bus import BusConfig, BusOpenError, open_bus


def _error(what: str, code: int) -> can.CanOperationError:
    return can.CanOperationError(f"{what}: {os.strerror(code)}", code)


class FaultyBus(can.BusABC):
    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self.down = False
        self.queue_full = False
        self.deleted = False
        self._enodev_pending = False
        self.closed = False
        super().__init__(channel=inner.channel_info)

    def delete(self) -> None:
        self.deleted = self._enodev_pending = True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.deleted:
            raise _error("Failed to transmit", errno.ENXIO)
        if self.down:
            raise _error("Failed to transmit", errno.ENETDOWN)
        if self.queue_full:
            raise _error("Failed to transmit", errno.ENOBUFS)
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._enodev_pending:
            self._enodev_pending = False
            raise _error("Error receiving", errno.ENODEV)
        if self.down:
            raise _error("Failed to receive", errno.ENETDOWN)
        if self.deleted:  # an unbound socket: what the others send never arrives
            self.inner.recv(timeout)
            return None, True
        return self.inner.recv(timeout), True

    def shutdown(self) -> None:
        self.closed = True
        self.inner.shutdown()
        super().shutdown()


class FaultyInterface:
    """The interface of one channel: `open` is a `ReopeningBus` opener, each bus a `FaultyBus`."""

    def __init__(self) -> None:
        self.present = True
        self.opened: list[tuple[BusConfig, FaultyBus]] = []

    @property
    def bus(self) -> FaultyBus:
        """The bus opened last."""
        return self.opened[-1][1]

    def open(self, config: BusConfig) -> FaultyBus:
        if not self.present:
            raise BusOpenError(f"cannot open {config.channel}: [Errno 19] No such device")
        bus = FaultyBus(open_bus(config))
        self.opened.append((config, bus))
        return bus

    def delete(self) -> None:
        self.present = False
        self.bus.delete()

    def create(self) -> None:
        self.present = True
