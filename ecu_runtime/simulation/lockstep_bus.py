"""A single-threaded in-process CAN bus for lockstep simulation (python-can interface ``lockstep``).

python-can's ``virtual`` bus is built for threads: every send takes queue locks and deep-copies the
frame once per receiver, which made the transport the largest cost of a lockstep run (≈ 8–17 µs per
frame, ≈ 20 frames per 25 ms step). In lockstep the engine and the runtime take turns in one
thread, so a frame can be handed over as it is: each bus on a channel gets a reference in its own
deque. Delivery order, ``receive_own_messages``, the sender's timestamp (as ``virtual`` with
``preserve_timestamps``) and acceptance filters (applied as a frame arrives, like the kernel's
``CAN_RAW_FILTER``, with the verdict kept per id) behave as on a real bus; frames are shared, not
copied, so receivers must treat them as read-only, as every reader in this project does. Not
thread-safe by design: use ``virtual`` or SocketCAN when sender and receiver run in different
threads or processes.
"""

from __future__ import annotations

from collections import deque
from typing import Any, ClassVar

import can
from can.typechecking import CanFilters


class LockstepBus(can.BusABC):
    """One endpoint on a named in-process channel; see the module docstring for the contract."""

    _channels: ClassVar[dict[Any, list[LockstepBus]]] = {}

    def __init__(
        self,
        channel: Any = "lockstep",
        can_filters: CanFilters | None = None,
        receive_own_messages: bool = False,
        **kwargs: Any,
    ) -> None:
        self._accept: tuple[tuple[int, int, bool | None], ...] = ()
        self._verdicts: dict[int, bool] = {}
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)
        self.channel_id = channel
        self.channel_info = f"lockstep bus channel {channel}"
        self.receive_own_messages = receive_own_messages
        self._queue: deque[can.Message] = deque()
        self._peers = self._channels.setdefault(channel, [])
        self._peers.append(self)
        self._open = True

    def _apply_filters(self, filters: CanFilters | None) -> None:
        self._accept = tuple(
            (f["can_id"] & f["can_mask"], f["can_mask"], f.get("extended")) for f in filters or ()
        )
        self._verdicts = {}

    def _matches(self, arbitration_id: int, is_extended_id: bool) -> bool:
        for can_id, mask, extended in self._accept:
            if (arbitration_id & mask) == can_id and (extended is None or extended == is_extended_id):
                return True
        return not self._accept

    def _deliver(self, msg: can.Message) -> None:
        """Queue `msg` if it passes this endpoint's filters (bit 31 of the key marks extended ids)."""
        key = msg.arbitration_id | (msg.is_extended_id << 31)
        verdict = self._verdicts.get(key)
        if verdict is None:
            verdict = self._verdicts[key] = self._matches(msg.arbitration_id, msg.is_extended_id)
        if verdict:
            self._queue.append(msg)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            raise can.CanOperationError("lockstep bus is shut down")
        for bus in self._peers:
            if bus is not self or self.receive_own_messages:
                bus._deliver(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next queued frame, or None at once: in one thread nothing can arrive while we
        wait, so a timeout never waits (and no timeout at all is an error)."""
        if not self._open:
            raise can.CanOperationError("lockstep bus is shut down")
        if self._queue:
            return self._queue.popleft()
        if timeout is None:
            raise can.CanOperationError("blocking receive on an empty lockstep bus would never return")
        return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), True

    def shutdown(self) -> None:
        if self._open:
            self._open = False
            self._peers.remove(self)
            if not self._peers:
                del self._channels[self.channel_id]
        super().shutdown()
