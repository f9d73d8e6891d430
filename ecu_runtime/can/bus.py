"""Opening the bus, draining it without blocking, and sending without raising.

Bus failures (interface down, TX buffer full) are counted per bus (`bus_counters`) instead of
raised: the 25 ms executive must keep its rhythm and let RX timeouts report the lost inputs.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import Any, Protocol

import can

STANDARD_ID_MASK = 0x7FF
FILTERING_INTERFACES = ("socketcan", "lockstep")
"""Interfaces that filter below `recv`, so a rejected frame never ends a non-blocking drain."""


class BusOpenError(RuntimeError):
    """The CAN interface could not be opened (unknown interface, missing channel, no permission)."""


@dataclass(frozen=True)
class BusConfig:
    interface: str
    channel: str
    fd: bool = False
    bitrate: int | None = None
    receive_ids: tuple[int, ...] = ()
    """11-bit ids to receive; empty: receive everything."""


@dataclass(slots=True)
class BusCounters:
    send_errors: int = 0
    receive_errors: int = 0


_COUNTERS: weakref.WeakKeyDictionary[can.BusABC, BusCounters] = weakref.WeakKeyDictionary()


def bus_counters(bus: can.BusABC) -> BusCounters:
    """The failure counts of `bus` (the live object; it goes away with the bus)."""
    counters = _COUNTERS.get(bus)
    if counters is None:
        counters = _COUNTERS[bus] = BusCounters()
    return counters


def open_bus(config: BusConfig) -> can.BusABC:
    """Open a python-can bus; on socketcan and lockstep it receives only `config.receive_ids`.

    On socketcan python-can installs the filters in the kernel (setsockopt CAN_RAW_FILTER), so
    frames of other ids never wake the process; the in-process `lockstep` bus applies them the same
    way, before `recv` sees a frame. Other interfaces get no filters: python-can would
    filter them in software, and its `recv(timeout=0)` then returns None at the first rejected
    frame even with wanted frames queued behind it (hardbyte/python-can PR #1686), which would
    break `drain`. There the dispatcher ignores (and counts) the ids it has no monitor for.
    `virtual` keeps the sender's timestamps, which lockstep simulation relies on.
    """
    kwargs: dict[str, Any] = {"interface": config.interface, "channel": config.channel, "fd": config.fd}
    if config.bitrate is not None:
        kwargs["bitrate"] = config.bitrate
    if config.receive_ids and config.interface in FILTERING_INTERFACES:
        kwargs["can_filters"] = [
            {"can_id": i, "can_mask": STANDARD_ID_MASK, "extended": False} for i in config.receive_ids
        ]
    if config.interface == "virtual":
        kwargs["preserve_timestamps"] = True
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusOpenError(
            f"cannot open CAN bus interface={config.interface!r} channel={config.channel!r}: {exc}"
        ) from exc


class FrameSink(Protocol):
    """Where drained frames go: an `RxDispatcher`, or a router in front of it."""

    def on_message(self, msg: can.Message, t_s: float) -> None: ...


def drain(bus: can.BusABC, dispatcher: FrameSink, t_s: float) -> int:
    """Dispatch every frame already queued, each stamped `t_s`; return how many. Never blocks.

    Relies on the bus having no software filters (see `open_bus`), so that `recv(timeout=0)`
    returns None only when the queue is empty.
    """
    count = 0
    on_message = dispatcher.on_message
    try:
        while (msg := bus.recv(timeout=0.0)) is not None:
            on_message(msg, t_s)
            count += 1
    except can.CanError:
        bus_counters(bus).receive_errors += 1
    return count


def send(bus: can.BusABC, msg: can.Message) -> bool:
    """Send without waiting; False (and counted) if the bus refuses (interface down, buffer full)."""
    try:
        bus.send(msg, timeout=0.0)
    except can.CanError:
        bus_counters(bus).send_errors += 1
        return False
    return True


class Transmit(Protocol):
    """How the runtime's tasks send a frame: its standard id, its payload and whether it is
    CAN FD; False if it was not sent. A replay records the frames without a bus (no
    `can.Message` per frame); live they go onto one (`BusTransmit`)."""

    def __call__(self, frame_id: int, data: bytes, is_fd: bool) -> bool: ...


class BusTransmit:
    """`Transmit` onto a python-can bus, never raising (`send`)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus

    def __call__(self, frame_id: int, data: bytes, is_fd: bool) -> bool:
        return send(
            self.bus, can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, is_fd=is_fd)
        )
