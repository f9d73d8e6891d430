"""XCP on CAN: the slave bound to a python-can bus (classic CAN, 11-bit ids 0x7E0 / 0x7E1).

Three ways to drive it, all with bounded work per call and one lock around the slave:

- As an event task of the runtime (``frame_ids`` + ``on_frame``) on the runtime's own bus: the
  runtime's frame router hands it every command frame, at the drain of each release and, in real
  time, while the executive waits for the next release (its idle hook), so a command is answered
  as soon as it arrives.
- ``poll()`` on a bus of its own: non-blocking, at most ``max_frames_per_poll`` received frames (of
  any id) per call, then the deferred answers; called from the input stage, a command is answered
  within one 25 ms period.
- ``serve(stop)``: a blocking loop for a thread of its own (tests, benches), answering at once.

The answer of a deferred command (a write, once validated, designed and persisted by the
calibration worker) is sent by ``poll_completions()``, which the worker calls when it is done
(and the input stage every release). ``on_event(channel, now_s)`` sends the DTOs of that event
channel; the 25 ms task (or the knock task) calls it after its step. No failure of the slave
escapes these calls.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import can

from ecu_runtime.can.bus import BusConfig, bus_counters, open_bus, send
from ecu_runtime.xcp.protocol import XcpSlave

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class XcpCanIds:
    """Identifiers of XCP on CAN: commands master → ECU, everything ECU → master."""

    command: int = 0x7E0
    response: int = 0x7E1


DEFAULT_IDS = XcpCanIds()


def open_xcp_bus(interface: str, channel: str, ids: XcpCanIds = DEFAULT_IDS) -> can.BusABC:
    """A bus of its own for the slave; on SocketCAN the kernel delivers only the command id."""
    return open_bus(BusConfig(interface=interface, channel=channel, receive_ids=(ids.command,)))


class XcpCanTransport:
    """Receives CTOs on ``ids.command``, sends responses and DTOs on ``ids.response``."""

    def __init__(
        self,
        slave: XcpSlave,
        bus: can.BusABC,
        ids: XcpCanIds = DEFAULT_IDS,
        max_frames_per_poll: int = 32,
    ) -> None:
        self.slave = slave
        self.bus = bus
        self.ids = ids
        self.max_frames_per_poll = max_frames_per_poll
        self.commands = 0
        self.faults = 0
        self._lock = threading.RLock()  # re-entered when a deferred command finishes at once
        slave.completion_listener = self.poll_completions

    @property
    def frame_ids(self) -> tuple[int, ...]:
        """The ids this transport consumes when the runtime's frame router feeds it (EventTask)."""
        return (self.ids.command,)

    def on_frame(self, msg: can.Message, now_s: float) -> None:
        """Answer one frame routed to it (EventTask); ``now_s`` is not needed by XCP."""
        with self._lock:
            self._handle(msg)

    def poll_completions(self) -> None:
        """Send the answers of deferred commands that have finished."""
        with self._lock:
            self._send(self._guarded(self.slave.completions))

    def poll(self) -> int:
        """Handle what has arrived (bounded), then send finished deferred answers; returns frames read."""
        read = 0
        with self._lock:
            while read < self.max_frames_per_poll:
                try:
                    msg = self.bus.recv(timeout=0.0)
                except can.CanError:
                    bus_counters(self.bus).receive_errors += 1
                    break
                if msg is None:
                    break
                read += 1
                self._handle(msg)
            self._send(self._guarded(self.slave.completions))
        return read

    def serve(self, stop: threading.Event, idle_s: float = 0.002) -> None:
        """Answer commands as they arrive until ``stop`` is set (run it in a thread of its own)."""
        while not stop.is_set():
            try:
                msg = self.bus.recv(timeout=idle_s)
            except can.CanError:
                bus_counters(self.bus).receive_errors += 1
                msg = None
            with self._lock:
                if msg is not None:
                    self._handle(msg)
                self._send(self._guarded(self.slave.completions))

    def on_event(self, channel: int, now_s: float) -> None:
        """Send the DTOs of ``channel`` (call after the step that produced the values)."""
        with self._lock:
            self._send(self._guarded(self.slave.on_event, channel, now_s))

    def _handle(self, msg: can.Message) -> None:
        if msg.arbitration_id != self.ids.command or msg.is_extended_id or msg.is_remote_frame:
            return
        if msg.is_error_frame:
            return
        self.commands += 1
        self._send(self._guarded(self.slave.handle, bytes(msg.data)))

    def _guarded(self, call: Callable[..., list[bytes]], *args: object) -> Iterable[bytes]:
        try:
            return call(*args)
        except Exception:  # a protocol fault must never reach the control loop
            self.faults += 1
            if self.faults <= 3:
                log.exception("XCP slave fault")
            return ()

    def _send(self, packets: Iterable[bytes]) -> None:
        for packet in packets:
            send(self.bus, can.Message(arbitration_id=self.ids.response, is_extended_id=False, data=packet))
