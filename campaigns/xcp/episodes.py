"""The hostile traffic of the XCP fuzzing campaign: episodes of actions, drawn from a seeded RNG.

Each episode is a short session of one kind (random bytes, edge values, writes, the memory map's
ends, DAQ set-ups, a flood during a write, scrambled sequences, sessions and pages); the campaign
draws episodes until it has sent the number of packets asked for. What a master knows comes from
the A2L (``AddressBook``): the parameters with their shipped values, the measurements and the
three address ranges. Nothing here looks at the slave's state.
"""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Callable
from dataclasses import dataclass

from campaigns.xcp.actions import Action, Complete, Event, Send, Unlock, Wait
from campaigns.xcp.packets import DATA_FOLLOWS, LAYOUTS, download_frames, field_sizes, packet
from ecu_runtime.calibration import Calibration
from ecu_runtime.xcp.constants import MAX_CTO, Cmd, Resource
from ecu_runtime.xcp.layout import FLOAT64, CalibrationLayout, Parameter
from ecu_runtime.xcp.measurements import MeasurementRegistry
from ecu_runtime.xcp.memory import InfoArea

BACKOFF_CAP_S = 61.0
"""Longer than the slave's longest seed/key back-off: a master that waits this long may unlock."""
MAX_BLOCK = 255
"""Largest DOWNLOAD block (its count is one byte)."""
FLOOD_MAX = 300
"""Longest flood of packets sent while a write is being validated."""


@dataclass(frozen=True)
class AddressBook:
    """What a master knows from the A2L: parameters, their shipped bytes, measurements, ranges."""

    layout: CalibrationLayout
    shipped: bytes
    """The calibration segment of the shipped calibration."""
    measurements: tuple[tuple[int, int], ...]
    """(address, size) of every measurement."""
    ranges: tuple[tuple[int, int], ...]
    """(start, end) of the calibration segment, the measurements and the read-only strings."""

    @classmethod
    def of(cls, layout: CalibrationLayout, shipped: Calibration, registry: MeasurementRegistry,
           info: InfoArea) -> AddressBook:  # fmt: skip
        measurements = tuple((m.address, m.dtype.size) for m in registry.measurements)
        ranges = ((layout.base, layout.end), (registry.base, registry.end), (info.base, info.end))
        return cls(layout, layout.encode(shipped), measurements, ranges)

    @property
    def writable(self) -> list[Parameter]:
        return [p for p in self.layout.parameters if p.read_only_reason is None]

    def ends(self) -> list[int]:
        """Addresses where something starts or ends: ranges, parameters, measurements, the 32-bit edge."""
        points = [a for r in self.ranges for a in r]
        points += [a for p in self.layout.parameters for a in (p.address, p.end)]
        points += [a for address, size in self.measurements for a in (address, address + size)]
        return [*points, 0, 0xFFFF_FFFF]

    def shipped_bytes(self, start: int, end: int) -> bytes:
        base = self.layout.base
        return self.shipped[start - base : end - base]


Episode = Callable[[random.Random, AddressBook], list[Action]]


def edge_int(rng: random.Random, size: int) -> int:
    """An unsigned field value of ``size`` bytes, biased to the edges."""
    top = (1 << (8 * size)) - 1
    return rng.choice((0, 1, 2, top, top - 1, top // 2 + 1, rng.randrange(16), rng.randrange(top + 1)))


IN_SESSION = [command for command in LAYOUTS if command not in (Cmd.CONNECT, Cmd.DISCONNECT)]
"""Known commands that keep the session (CONNECT and DISCONNECT come from the session episodes, and
as any command byte)."""


def random_packet(rng: random.Random) -> bytes:
    """Any command byte (mostly ones the slave knows), any length up to 12, random bytes."""
    command = rng.choice(IN_SESSION) if rng.random() < 0.7 else rng.randrange(256)
    length = rng.choice((0, 1, 2, 3, 4, 5, 6, 7, 8, 8, 8, rng.randrange(9, 13)))
    body = bytes(rng.choice((0, 1, 0xFF, rng.randrange(256))) for _ in range(max(length - 1, 0)))
    return (bytes((command,)) + body)[:length]


def edge_packet(rng: random.Random) -> bytes:
    """A well-formed known command with edge field values, sometimes cut short or padded."""
    command = rng.choice(IN_SESSION)
    fields = [edge_int(rng, size) for size in field_sizes(command)]
    data = bytes(rng.randrange(256) for _ in range(rng.randrange(7))) if command in DATA_FOLLOWS else b""
    cto = packet(command, *fields, data=data)
    roll = rng.random()
    if roll < 0.15 and len(cto) > 1:
        return cto[: rng.randrange(1, len(cto))]
    if roll < 0.25:
        return cto + bytes(rng.randrange(1, MAX_CTO + 3))
    return cto[: MAX_CTO + 4]


def connect(rng: random.Random) -> Send:
    return Send(packet(Cmd.CONNECT, 0 if rng.random() < 0.9 else rng.randrange(256)))


def set_mta(address: int) -> Send:
    return Send(packet(Cmd.SET_MTA, 0, address & 0xFFFF_FFFF))


def unlocked(rng: random.Random, *resources: Resource) -> list[Action]:
    """CONNECT (mostly), wait out any back-off, unlock ``resources``."""
    start: list[Action] = [connect(rng)] if rng.random() < 0.8 else []
    return [*start, Wait(BACKOFF_CAP_S), *(Unlock(r) for r in resources)]


def plausible_value(rng: random.Random, p: Parameter, shipped: float) -> float:
    """Near the shipped value, at or just past a limit, or a value no float parameter takes."""
    roll = rng.random()
    if roll < 0.55:
        return shipped * (1.0 + rng.gauss(0.0, 0.03)) if shipped else rng.uniform(0.0, 1e-3)
    if roll < 0.75:
        return rng.choice(
            (p.lower, p.upper, math.nextafter(p.lower, -math.inf), math.nextafter(p.upper, math.inf))
        )
    return rng.choice((0.0, -0.0, math.nan, math.inf, -math.inf, 5e-324, -1.0, 1e300, shipped * 10))


def element_bytes(rng: random.Random, p: Parameter, shipped: bytes) -> bytes:
    """New bytes for one element of ``p`` (a float, an integer or a choice code)."""
    if rng.random() < 0.05:
        return bytes(rng.randrange(256) for _ in range(p.dtype.size))
    if p.dtype is FLOAT64:
        return struct.pack("<d", plausible_value(rng, p, struct.unpack("<d", shipped)[0]))
    current = p.dtype.unpack(shipped)
    if p.choices:
        code = rng.randrange(len(p.choices)) if rng.random() < 0.8 else rng.randrange(len(p.choices), 256)
        return p.dtype.pack(code)
    candidates = (
        current + rng.choice((-1, 1, 2)),
        int(p.lower),
        int(p.lower) - 1,
        p.dtype.minimum,
        p.dtype.maximum,
    )
    return p.dtype.pack(int(max(min(rng.choice(candidates), p.dtype.maximum), p.dtype.minimum)))


def parameter_bytes(rng: random.Random, book: AddressBook, p: Parameter) -> bytes:
    """The shipped bytes of ``p`` with one element (or, for small arrays, each) changed."""
    data = bytearray(book.shipped_bytes(p.address, p.end))
    width = p.dtype.size
    chosen = range(p.count) if p.count <= 2 or rng.random() < 0.2 else [rng.randrange(p.count)]
    for i in chosen:
        data[i * width : (i + 1) * width] = element_bytes(rng, p, bytes(data[i * width : (i + 1) * width]))
    return bytes(data)


def write_frames(rng: random.Random, book: AddressBook) -> list[Action]:
    """SET_MTA and the DOWNLOADs of one write: a parameter, a run of them, or one split in two."""
    params = book.writable
    first = rng.randrange(len(params))
    roll = rng.random()
    if roll < 0.2:  # several neighbours in one block, the bytes between them as shipped
        chosen = [params[first]]
        while first + len(chosen) < len(params) and rng.random() < 0.6:
            following = params[first + len(chosen)]
            if following.end - chosen[0].address > MAX_BLOCK:
                break
            chosen.append(following)
        start, end = chosen[0].address, chosen[-1].end
        data = bytearray(book.shipped_bytes(start, end))
        for p in chosen:
            data[p.address - start : p.end - start] = parameter_bytes(rng, book, p)
        return [set_mta(start), *map(Send, download_frames(bytes(data)))]
    p = params[first]
    data = parameter_bytes(rng, book, p)[:MAX_BLOCK]
    if roll < 0.35 and len(data) > 6:  # as pyxcp's push: DOWNLOAD(6), then the rest
        return [
            set_mta(p.address),
            *map(Send, download_frames(data[:6])),
            *map(Send, download_frames(data[6:])),
        ]
    return [set_mta(p.address), *map(Send, download_frames(data))]


def spoiled(rng: random.Random, actions: list[Action], book: AddressBook) -> list[Action]:
    """``actions`` with one thing wrong: cut, an interruption, a wrong address or a wrong count."""
    actions = list(actions)
    index = rng.randrange(len(actions))
    roll = rng.random()
    if roll < 0.25:
        return actions[:index]
    if roll < 0.5:
        return [*actions[:index], Send(random_packet(rng)), *actions[index:]]
    if roll < 0.7:
        return [set_mta(rng.choice(book.ends()) + rng.randrange(-8, 9)), *actions[1:]]
    target = actions[index]
    if isinstance(target, Send) and len(target.cto) > 1:
        cto = bytearray(target.cto)
        cto[1] = (cto[1] + rng.choice((-1, 1, 6, -6))) % 256
        actions[index] = Send(bytes(cto))
    return actions


# -- episodes -------------------------------------------------------------------------------------


def random_bytes_episode(rng: random.Random, book: AddressBook) -> list[Action]:
    """Every command code, random lengths and bytes; connected (mostly) and maybe unlocked first."""
    start = unlocked(rng, Resource.CAL_PAG, Resource.DAQ) if rng.random() < 0.3 else [connect(rng)]
    return [*start, *(Send(random_packet(rng)) for _ in range(rng.randrange(5, 60))), Complete()]


def edge_values_episode(rng: random.Random, book: AddressBook) -> list[Action]:
    """Known commands with edge field values, cut short or padded; maybe unlocked first."""
    start = unlocked(rng, Resource.CAL_PAG, Resource.DAQ) if rng.random() < 0.5 else [connect(rng)]
    body: list[Action] = []
    for _ in range(rng.randrange(5, 40)):
        body.append(Send(edge_packet(rng)))
        if rng.random() < 0.1:
            body.append(Complete())
    return [*start, *body, Complete()]


def write_episode(rng: random.Random, book: AddressBook) -> list[Action]:
    """Unlocked (mostly) writes of plausible and implausible values, some of them spoiled."""
    resources = (Resource.CAL_PAG,) if rng.random() < 0.9 else ()
    actions = unlocked(rng, *resources)
    for _ in range(rng.randrange(1, 6)):
        frames = write_frames(rng, book)
        actions += spoiled(rng, frames, book) if rng.random() < 0.3 else frames
        actions.append(Complete())
    return actions


def memory_ends_episode(rng: random.Random, book: AddressBook) -> list[Action]:
    """The MTA at and past every end of the memory map, then reads, checksums and writes across it."""
    actions = unlocked(rng, Resource.CAL_PAG) if rng.random() < 0.5 else [connect(rng)]
    for _ in range(rng.randrange(3, 20)):
        address = rng.choice(book.ends()) + rng.choice(
            (-8, -7, -4, -1, 0, 1, 4, 7, 8, rng.randrange(-300, 300))
        )
        count = rng.choice((1, 2, 4, 7, 8, 9, 255, rng.randrange(1, 256)))
        command = rng.choice(("upload", "short", "checksum", "download"))
        if command == "short":
            actions.append(Send(packet(Cmd.SHORT_UPLOAD, min(count, 8), 0, address & 0xFFFF_FFFF)))
            continue
        actions.append(set_mta(address))
        if command == "upload":
            actions.append(Send(packet(Cmd.UPLOAD, count)))
        elif command == "checksum":
            size = rng.choice((1, 8, book.layout.size, 0x10000, 0x10001, 0xFFFF_FFFF, count))
            actions.append(Send(packet(Cmd.BUILD_CHECKSUM, size)))
        else:
            actions += [
                *map(Send, download_frames(bytes(rng.randrange(256) for _ in range(count)))),
                Complete(),
            ]
    return [*actions, Complete()]


def daq_episode(rng: random.Random, book: AddressBook) -> list[Action]:
    """A DAQ set-up, mostly valid, with wrong counts, sizes, addresses, modes or order mixed in, and
    events in between (the lists the slave accepted then send their DTOs)."""

    def mostly(usual: tuple[int, ...], wrong: tuple[int, ...]) -> int:
        return rng.choice(usual) if rng.random() < 0.85 else rng.choice(wrong)

    actions = unlocked(rng, Resource.DAQ) if rng.random() < 0.9 else [connect(rng)]
    lists = mostly((1, 1, 2, 3), (0, 8, 9))
    steps: list[Action] = [Send(packet(Cmd.FREE_DAQ)), Send(packet(Cmd.ALLOC_DAQ, lists))]
    odts = [mostly((1, 1, 2), (0, 3, 252, 253)) for _ in range(max(lists, 1))]
    steps += [Send(packet(Cmd.ALLOC_ODT, daq, count)) for daq, count in enumerate(odts)]
    entries: dict[tuple[int, int], int] = {}
    for daq, count in enumerate(odts):
        for odt in range(min(count, 2)):
            entries[daq, odt] = mostly((1, 2, 2, 3), (0, 7, 8))
            steps.append(Send(packet(Cmd.ALLOC_ODT_ENTRY, daq, odt, entries[daq, odt])))
    for (daq, odt), count in entries.items():
        steps.append(Send(packet(Cmd.SET_DAQ_PTR, daq, odt, mostly((0,), (1, count, 7)))))
        steps += [write_daq(rng, book) for _ in range(mostly((count,), (0, count + 1, 8)))]
    for daq in range(len(odts)):
        mode = mostly((0x00, 0x10), (0x01, 0x02, 0x20, rng.randrange(256)))
        event, prescaler = mostly((0, 0, 1), (2, 0xFFFF)), mostly((1, 1, 2), (0, 255))
        steps.append(Send(packet(Cmd.SET_DAQ_LIST_MODE, mode, daq, event, prescaler, 0)))
        steps.append(Send(packet(Cmd.START_STOP_DAQ_LIST, mostly((1, 2), (0, 3)), daq)))
    if rng.random() < 0.3:  # two steps swapped: a set-up out of sequence
        i, j = rng.randrange(len(steps)), rng.randrange(len(steps))
        steps[i], steps[j] = steps[j], steps[i]
    actions += [*steps, Send(packet(Cmd.START_STOP_SYNCH, mostly((1,), (0, 2, 3))))]
    for _ in range(rng.randrange(1, 8)):
        actions.append(Event(mostly((0, 0, 1), (2,))))
        if rng.random() < 0.4:  # a change while the lists run
            actions.append(rng.choice((write_daq(rng, book), Send(edge_packet(rng)))))
    if rng.random() < 0.5:
        actions.append(Send(packet(Cmd.START_STOP_SYNCH, 0)))
    return actions


def write_daq(rng: random.Random, book: AddressBook) -> Send:
    """WRITE_DAQ of a measurement, a calibration parameter or an address at some end."""
    address, size = rng.choice(book.measurements)
    roll = rng.random()
    if roll < 0.1:
        p = rng.choice(book.layout.parameters)
        address, size = p.address, min(p.size, 8)
    elif roll < 0.2:
        address, size = rng.choice(book.ends()) + rng.randrange(-4, 5), rng.randrange(0, 9)
    bit_offset = 0xFF if rng.random() < 0.9 else rng.randrange(256)
    extension = 0 if rng.random() < 0.95 else 1
    return Send(packet(Cmd.WRITE_DAQ, bit_offset, size, extension, address & 0xFFFF_FFFF))


def flood_episode(rng: random.Random, book: AddressBook) -> list[Action]:
    """A write, then a flood of packets while it is validated (now and then a CONNECT in it: a
    master that gave up waiting), then its answer."""
    actions = unlocked(rng, Resource.CAL_PAG)
    actions += write_frames(rng, book)
    flood: list[Action] = [
        Send(random_packet(rng) if rng.random() < 0.5 else edge_packet(rng))
        for _ in range(rng.randrange(1, FLOOD_MAX))
    ]
    if rng.random() < 0.1:
        flood.insert(rng.randrange(len(flood) + 1), connect(rng))
    return [*actions, *flood, Complete()]


def out_of_sequence_episode(rng: random.Random, book: AddressBook) -> list[Action]:
    """Steps of valid sequences dropped, repeated or swapped; DOWNLOAD_NEXT without a start."""
    steps: list[Action] = [Send(packet(Cmd.GET_SEED, rng.choice((0, 1)), rng.choice((1, 4, 0)))),
                           Send(packet(Cmd.UNLOCK, rng.choice((8, 2, 0)), data=bytes(6))),
                           *write_frames(rng, book),
                           Send(packet(Cmd.DOWNLOAD_NEXT, rng.randrange(256), data=bytes(6))),
                           Send(packet(Cmd.ALLOC_ODT, 0, 1)), Send(packet(Cmd.ALLOC_DAQ, 1)),
                           Send(packet(Cmd.FREE_DAQ)), Send(packet(Cmd.START_STOP_SYNCH, 1)),
                           Send(packet(Cmd.GET_SEED, 1, 0)), Complete()]  # fmt: skip
    rng.shuffle(steps)
    for _ in range(rng.randrange(3)):
        steps.insert(rng.randrange(len(steps) + 1), rng.choice(steps))
    start = unlocked(rng, Resource.CAL_PAG) if rng.random() < 0.5 else [connect(rng)]
    return [*start, *steps, Complete()]


def session_episode(rng: random.Random, book: AddressBook) -> list[Action]:
    """CONNECT, DISCONNECT, wrong keys and commands while disconnected, in any order."""
    choices: list[Callable[[], Action]] = [
        lambda: connect(rng),
        lambda: Send(packet(Cmd.DISCONNECT)),
        lambda: Send(packet(Cmd.GET_STATUS)),
        lambda: Send(packet(Cmd.SYNCH)),
        lambda: Unlock(rng.choice((Resource.CAL_PAG, Resource.DAQ)), wrong=rng.random() < 0.5),
        lambda: Wait(rng.choice((0.5, 1.0, 2.0, BACKOFF_CAP_S))),
        lambda: Send(random_packet(rng)),
    ]
    return [rng.choice(choices)() for _ in range(rng.randrange(3, 20))]


def pages_episode(rng: random.Random, book: AddressBook) -> list[Action]:
    """SET/GET/COPY_CAL_PAGE with every mode, segment and page; reads of the page selected."""
    actions = unlocked(rng, Resource.CAL_PAG) if rng.random() < 0.8 else [connect(rng)]
    for _ in range(rng.randrange(2, 10)):
        roll = rng.random()
        if roll < 0.4:
            mode = rng.choice((0x01, 0x02, 0x03, 0x83, 0x00, rng.randrange(256)))
            actions.append(
                Send(packet(Cmd.SET_CAL_PAGE, mode, rng.choice((0, 0, 1)), rng.choice((0, 1, 1, 2))))
            )
        elif roll < 0.6:
            actions.append(
                Send(packet(Cmd.COPY_CAL_PAGE, 0, rng.choice((1, 1, 0, 2)), 0, rng.choice((0, 0, 1))))
            )
        elif roll < 0.8:
            actions.append(Send(packet(Cmd.GET_CAL_PAGE, rng.choice((1, 2, 3)), rng.choice((0, 1)))))
        else:
            actions += write_frames(rng, book)
        actions.append(Complete())
    return actions


EPISODES: tuple[tuple[Episode, float], ...] = (
    (random_bytes_episode, 3.0),
    (edge_values_episode, 3.0),
    (write_episode, 3.0),
    (memory_ends_episode, 2.0),
    (daq_episode, 2.0),
    (flood_episode, 1.0),
    (out_of_sequence_episode, 1.5),
    (session_episode, 1.5),
    (pages_episode, 1.0),
)
"""Every kind of episode and its weight in the draw."""


def draw_episode(rng: random.Random, book: AddressBook) -> tuple[str, list[Action]]:
    """One episode of a kind drawn by weight: its name and its actions."""
    episodes, weights = zip(*EPISODES, strict=True)
    episode = rng.choices(episodes, weights)[0]
    return episode.__name__.removesuffix("_episode"), episode(rng, book)
