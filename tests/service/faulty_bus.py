"""A bus wrapper whose interface can be taken down: send and recv then raise CanOperationError, as
python-can's SocketCAN bus does after `ip link set vcan0 down` (ENETDOWN)."""

from __future__ import annotations

import can


class FaultyBus(can.BusABC):
    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self.down = False
        super().__init__(channel=inner.channel_info)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.down:
            raise can.CanOperationError("Failed to transmit: Network is down", 100)
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.down:
            raise can.CanOperationError("Failed to receive: Network is down", 100)
        return self.inner.recv(timeout), True

    def shutdown(self) -> None:
        self.inner.shutdown()
        super().shutdown()
