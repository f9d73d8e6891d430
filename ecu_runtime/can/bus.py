"""Opening the bus (saying what to do when it cannot open), receiving, draining and sending,
none of which raises on a failing interface.

Bus failures (interface down, TX queue full) are counted per bus (`bus_counters`) instead of
raised: the 25 ms executive must keep its rhythm and let RX timeouts report the lost inputs. The
error frames a CAN controller reports (bus-off, missing ACK, error-passive ...) are counted there
too, by class: they say what is wrong on the wire, which the frames themselves do not.
"""

from __future__ import annotations

import errno
import logging
import time
import weakref
from dataclasses import dataclass, field
from logging.handlers import BufferingHandler
from pathlib import Path
from typing import Any, Protocol

import can

STANDARD_ID_MASK = 0x7FF
FILTERING_INTERFACES = ("socketcan", "lockstep")
"""Interfaces that filter below `recv`, so a rejected frame never ends a non-blocking drain."""
ERROR_CLASSES = (
    (0x001, "tx-timeout"),
    (0x002, "lost-arbitration"),
    (0x004, "controller"),
    (0x008, "protocol"),
    (0x010, "transceiver"),
    (0x020, "no-ack"),
    (0x040, "bus-off"),
    (0x080, "bus-error"),
    (0x100, "restarted"),
    (0x200, "error-counters"),
)
"""The classes of linux/can/error.h: the bits of an error frame's id (python-can's arbitration_id)."""
_KNOWN_CLASSES = sum(bit for bit, _ in ERROR_CLASSES)
IFF_UP = 0x1
NET_DEVICES = Path("/sys/class/net")
NO_KERNEL_CAN = (errno.EAFNOSUPPORT, errno.EPROTONOSUPPORT)
NOT_PERMITTED = (errno.EPERM, errno.EACCES)


class BusOpenError(RuntimeError):
    """The CAN interface could not be opened; the message says why and what to do."""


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
    last_error: str = ""
    """The latest failed send or receive, as python-can put it (e.g. the errno's text)."""
    error_frames: int = 0
    """Error frames received (SocketCAN delivers them to sockets that ask, as python-can's do)."""
    error_classes: dict[str, int] = field(default_factory=dict)
    """Error frames by class (`ERROR_CLASSES`); one frame may carry several."""


_COUNTERS: weakref.WeakKeyDictionary[can.BusABC, BusCounters] = weakref.WeakKeyDictionary()


def bus_counters(bus: can.BusABC) -> BusCounters:
    """The failure counts of `bus` (the live object; it goes away with the bus)."""
    counters = _COUNTERS.get(bus)
    if counters is None:
        counters = _COUNTERS[bus] = BusCounters()
    return counters


def error_classes(msg: can.Message) -> list[str]:
    """The classes an error frame reports, unknown bits as hex."""
    bits = msg.arbitration_id
    names = [name for bit, name in ERROR_CLASSES if bits & bit]
    unknown = bits & ~_KNOWN_CLASSES
    return [*names, f"0x{unknown:X}"] if unknown else names


def open_bus(config: BusConfig) -> can.BusABC:
    """Open a python-can bus; on socketcan and lockstep it receives only `config.receive_ids`.

    On socketcan python-can installs the filters in the kernel (setsockopt CAN_RAW_FILTER), so frames of
    other ids never wake the process (but for those that arrive between its bind and its setsockopt, on a
    busy bus: the dispatcher counts them as unknown ids); the in-process `lockstep` bus applies them the
    same way, before `recv` sees a frame. Other interfaces get no filters: python-can would filter them in
    software, and its `recv(timeout=0)` then returns None at the first rejected frame even with wanted
    frames queued behind it (hardbyte/python-can PR #1686), which would break `drain`. There the
    dispatcher ignores (and counts) the ids it has no monitor for. `virtual` keeps the sender's
    timestamps, which lockstep simulation relies on.

    A SocketCAN interface that is down is refused too (binding to it succeeds, but nothing would
    pass). Each refusal is a `BusOpenError` with the cause and what to do about it.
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
    where = f"CAN bus interface={config.interface!r} channel={config.channel!r}"
    held = _PythonCanLogs()
    try:
        bus = can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusOpenError(f"cannot open {where}: {exc}{_hint(config, exc)}") from exc
    finally:
        held.stop()
    if config.interface == "socketcan" and _is_down(config.channel):
        bus.shutdown()
        raise BusOpenError(f"cannot use {where}: the interface is down; {_bring_up(config)}")
    held.pass_on()
    return bus


class _PythonCanLogs:
    """python-can's own log records while a bus opens: it logs an error of its own before
    raising from a failed open, which the `BusOpenError` says better (and a service waiting for
    its interface to come back would repeat at every attempt). They are dropped when the open
    fails and passed on when it succeeds (a warning such as CAN FD frames refused)."""

    def __init__(self) -> None:
        self.logger = logging.getLogger("can")
        self.buffer = BufferingHandler(capacity=1 << 16)
        self._propagate = self.logger.propagate
        self.logger.addHandler(self.buffer)
        self.logger.propagate = False

    def stop(self) -> None:
        self.logger.removeHandler(self.buffer)
        self.logger.propagate = self._propagate

    def pass_on(self) -> None:
        for record in self.buffer.buffer:
            self.logger.handle(record)


def _hint(config: BusConfig, exc: BaseException) -> str:
    """What to do about a failed open, as the tail of its message ("" if nothing useful)."""
    if config.interface not in can.interfaces.VALID_INTERFACES:
        return f"; python-can's interfaces are {', '.join(sorted(can.interfaces.VALID_INTERFACES))}"
    code = exc.errno if isinstance(exc, OSError) else None
    if config.interface == "socketcan" and code in NO_KERNEL_CAN:
        return (
            "; this kernel has no SocketCAN loaded: `sudo modprobe can_raw` (and `sudo modprobe vcan` "
            "for a virtual bus); a kernel built without CAN (some containers and CI machines) cannot "
            "run it, and `tools/test-vcan.sh` runs the SocketCAN tests in a VM that has it"
        )
    if config.interface == "socketcan" and code == errno.ENODEV:
        if config.channel.startswith("vcan"):
            return f"; create it: {_create_vcan(config)}"
        return (
            f"; no network interface {config.channel}: `ip -details link show type can` lists the CAN "
            "interfaces (an adapter unplugged, or its driver not loaded?)"
        )
    if code in NOT_PERMITTED or "Permission denied" in str(exc):
        return (
            "; not permitted: a serial or USB adapter needs its device's group (`dialout`, `plugdev`), "
            "and a container may forbid CAN sockets (run it on the host's network)"
        )
    return ""


def _create_vcan(config: BusConfig) -> str:
    mtu = "mtu 72 " if config.fd else ""
    return f"`sudo ip link add dev {config.channel} type vcan && sudo ip link set {config.channel} {mtu}up`"


def _bring_up(config: BusConfig) -> str:
    channel = config.channel
    if channel.startswith("vcan"):
        return f"`sudo ip link set {channel} up`"
    return (
        f"`sudo ip link set {channel} type can bitrate 500000 restart-ms 100 && "
        f"sudo ip link set {channel} up` (with the bus's bitrate)"
    )


def interface_exists(config: BusConfig) -> bool:
    """False only for a SocketCAN channel that is no network interface here (a stat, no socket)."""
    return config.interface != "socketcan" or (NET_DEVICES / config.channel).exists()


def _is_down(channel: str) -> bool:
    """True if `channel` is a network interface without IFF_UP (False if it cannot be read)."""
    try:
        flags = int((NET_DEVICES / channel / "flags").read_text(), 16)
    except (OSError, ValueError):
        return False
    return not flags & IFF_UP


class FrameSink(Protocol):
    """Where drained frames go: an `RxDispatcher`, or a router in front of it."""

    def on_message(self, msg: can.Message, t_s: float) -> None: ...


def receive(bus: can.BusABC, timeout_s: float) -> can.Message | None:
    """The next frame within `timeout_s`, or None; never raises. A failing interface is counted
    and the timeout slept out, so that a caller waiting for input does not spin on a dead
    interface. Error frames are counted by class, and returned like any frame."""
    try:
        msg = bus.recv(timeout=timeout_s)
    except can.CanError as exc:
        _failed(bus, exc).receive_errors += 1
        time.sleep(timeout_s)
        return None
    if msg is not None and msg.is_error_frame:
        counters = bus_counters(bus)
        counters.error_frames += 1
        for name in error_classes(msg):
            counters.error_classes[name] = counters.error_classes.get(name, 0) + 1
    return msg


def drain(bus: can.BusABC, dispatcher: FrameSink, t_s: float) -> int:
    """Dispatch every frame already queued, each stamped `t_s`; return how many. Never blocks.

    Relies on the bus having no software filters (see `open_bus`), so that `recv(timeout=0)`
    returns None only when the queue is empty.
    """
    count = 0
    on_message = dispatcher.on_message
    while (msg := receive(bus, 0.0)) is not None:
        on_message(msg, t_s)
        count += 1
    return count


def send(bus: can.BusABC, msg: can.Message) -> bool:
    """Send without waiting; False (and counted) if the bus refuses (interface down, queue full)."""
    try:
        bus.send(msg, timeout=0.0)
    except can.CanError as exc:
        _failed(bus, exc).send_errors += 1
        return False
    return True


def _failed(bus: can.BusABC, exc: can.CanError) -> BusCounters:
    counters = bus_counters(bus)
    counters.last_error = str(exc)
    return counters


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
