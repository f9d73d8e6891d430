"""DBC access and frame construction for the virtual engine's transmitters.

The DBC is the only thing shared with the runtime. Each transmitted message keeps a packer compiled
from its cantools ``Message`` and a reusable signal dict, so a frame costs one pack (the sensor
models already clamp physical values to the signal ranges), one CRC and one bus send.
"""

from __future__ import annotations

import os
from collections.abc import Collection
from functools import cache
from pathlib import Path

import can
import cantools
from cantools.database.can import Database, Message

from hil_sim.e2e import COUNTER_MODULUS, crc8

__all__ = [
    "FRAME_LENGTH",
    "SignalPacker",
    "SignalReader",
    "SimFrame",
    "TxMessage",
    "default_dbc_path",
    "load_dbc",
    "multiplexer_pages",
]

FRAME_LENGTH = 8
E2E_FIELDS = {"Checksum": (0, 8), "Counter": (8, 4)}  # (start bit, length) fixed by the contract
COUNTER_SHIFT = E2E_FIELDS["Counter"][0]


def default_dbc_path() -> Path:
    """``dbc/engine.dbc`` beside the package, i.e. in the checkout root."""
    return Path(__file__).resolve().parents[1] / "dbc" / "engine.dbc"


@cache
def _load(path: str) -> Database:
    return cantools.database.load_file(path)  # type: ignore[return-value]


def load_dbc(path: str | os.PathLike[str] | None = None) -> Database:
    """The engine contract, parsed once per path."""
    return _load(os.fspath(Path(path).resolve() if path is not None else default_dbc_path()))


def multiplexer_pages(message: Message) -> tuple[int, ...]:
    """The multiplexer values a message's signals are defined for, ascending (none: not multiplexed)."""
    return tuple(sorted({page for signal in message.signals for page in signal.multiplexer_ids or ()}))


class SimFrame(can.Message):
    """A ``can.Message`` that is cheap to deep-copy.

    python-can's virtual bus deep-copies every frame for every receiver; ``Message.__deepcopy__``
    rebuilds through ``__init__`` and deep-copies the bytearray generically, ~5 µs, which alone
    would eat the engine's per-frame budget. The copy here is field-for-field and equal in value.
    """

    __slots__ = ()

    @classmethod
    def make(cls, timestamp: float, arbitration_id: int, data: bytearray, is_fd: bool) -> SimFrame:
        """A standard-id data frame without ``Message.__init__``'s argument handling."""
        frame = cls.__new__(cls)
        frame.timestamp = timestamp
        frame.arbitration_id = arbitration_id
        frame.is_extended_id = False
        frame.is_remote_frame = False
        frame.is_error_frame = False
        frame.channel = None
        frame.dlc = len(data)
        frame.data = data
        frame.is_fd = is_fd
        frame.is_rx = False
        frame.bitrate_switch = is_fd
        frame.error_state_indicator = False
        return frame

    def __deepcopy__(self, memo: dict[int, object] | None) -> SimFrame:
        copy = SimFrame.make(self.timestamp, self.arbitration_id, bytearray(self.data), self.is_fd)
        copy.channel = self.channel
        copy.is_rx = self.is_rx
        return copy


class SignalPacker:
    """Physical signal values to the 8-byte payload, compiled from the cantools signal definitions.

    Same result as ``Message.encode(values, strict=False)`` for every in-range value (the tests
    compare them), at a quarter of the cost: cantools' per-call validation and dict building
    would take ~25 µs of the engine's 45 µs budget per 25 ms. The DBC stays the only source of the
    layout. The E2E fields (Checksum, Counter) are left 0 for the caller. Intel (little-endian)
    unsigned integer signals only, which is what the contract uses. A multiplexed message packs
    one ``page``: its multiplexer set to the page, the signals of that page and the common ones.
    """

    __slots__ = ("_constant", "_fields", "names")

    def __init__(
        self, message: Message, page: int | None = None, names: Collection[str] | None = None
    ) -> None:
        """``names``: pack only these signals (e.g. the header of a frame whose samples follow)."""
        if message.is_multiplexed() == (page is None):
            raise ValueError(f"{message.name}: a page is needed exactly when the message is multiplexed")
        fields = []
        self._constant = 0
        for signal in message.signals:
            if signal.name in E2E_FIELDS or (names is not None and signal.name not in names):
                continue
            if signal.is_multiplexer:
                self._constant = page << signal.start
                continue
            if signal.multiplexer_ids is not None and page not in signal.multiplexer_ids:
                continue
            if signal.byte_order != "little_endian" or signal.is_signed or signal.is_float:
                raise ValueError(
                    f"{message.name}.{signal.name}: only Intel unsigned integer signals are supported"
                )
            choices = {str(name): raw for raw, name in (signal.choices or {}).items()}
            fields.append(
                (signal.name, signal.start, signal.scale, signal.offset, (1 << signal.length) - 1, choices)
            )
        self._fields = tuple(fields)
        self.names = tuple(field[0] for field in fields)
        """The signals packed (E2E fields excluded)."""

    def pack(self, values: dict[str, float | int | str]) -> int:
        """The payload as a little-endian integer (byte 0 = 0)."""
        word = self._constant
        for name, shift, scale, offset, top, choices in self._fields:
            value = values[name]
            raw = choices[value] if value.__class__ is str else round((value - offset) / scale)
            word |= (top if raw > top else 0 if raw < 0 else raw) << shift
        return word


class SignalReader:
    """One physical signal of an 8-byte payload, compiled from its cantools definition: the
    engine reads only InjectorPulse of each command, and ``Message.decode`` of all four signals
    costs more than the rest of the command's handling. Same value as cantools' decode (tested)."""

    __slots__ = ("_mask", "_offset", "_scale", "_shift")

    def __init__(self, message: Message, name: str) -> None:
        signal = message.get_signal_by_name(name)
        if signal.byte_order != "little_endian" or signal.is_signed or signal.is_float:
            raise ValueError(f"{message.name}.{name}: only Intel unsigned integer signals are supported")
        self._shift, self._mask = signal.start, (1 << signal.length) - 1
        self._scale, self._offset = signal.scale, signal.offset

    def __call__(self, data: bytes | bytearray) -> float:
        return ((int.from_bytes(data, "little") >> self._shift) & self._mask) * self._scale + self._offset


class TxMessage:
    """One cyclic message the engine sends: signal values, alive counter, checksum, schedule."""

    __slots__ = (
        "_id_byte",
        "_is_fd",
        "_pack",
        "_pages",
        "counter",
        "frame_id",
        "name",
        "next_tick",
        "period_ticks",
        "sent",
        "signals",
        "values",
    )

    def __init__(self, message: Message, tick_s: float, is_fd: bool, pages: tuple[int, ...] = ()) -> None:
        """``pages``: the multiplexer values this sender uses, the first one on its cycle. An event
        message (GenMsgSendType Event) has no cycle: ``period_ticks`` 0, sent by its owner."""
        event = message.send_type == "Event"
        if not message.cycle_time and not event:
            raise ValueError(f"{message.name}: the DBC gives no GenMsgCycleTime")
        layout = {signal.name: (signal.start, signal.length) for signal in message.signals}
        if message.length != FRAME_LENGTH or any(layout.get(name) != at for name, at in E2E_FIELDS.items()):
            raise ValueError(
                f"{message.name}: not an {FRAME_LENGTH}-byte frame with the contract's Checksum and Counter"
            )
        self.name = message.name
        self.frame_id = message.frame_id
        self.period_ticks = 0 if event else round(message.cycle_time / 1000.0 / tick_s)
        self.next_tick = 0
        self.counter = COUNTER_MODULUS - 1  # the first frame carries counter 0
        self.sent = 0
        self.values: dict[str, float | int | str] = {
            signal.name: 0
            for signal in message.signals
            if signal.name not in E2E_FIELDS and not signal.is_multiplexer
        }
        packers = {page: SignalPacker(message, page) for page in pages}
        cyclic = packers[pages[0]] if pages else SignalPacker(message)
        self.signals = cyclic.names
        """The signals of the frames sent on the cycle (the first page's)."""
        self._pages = {page: packer.pack for page, packer in packers.items()}
        self._pack = cyclic.pack
        self._id_byte = (message.frame_id & 0xFF) << 56  # follows data bytes 1..7 in the CRC input
        self._is_fd = is_fd

    def frame(
        self,
        timestamp: float,
        *,
        bad_checksum: bool = False,
        freeze_counter: bool = False,
        page: int | None = None,
    ) -> SimFrame:
        """Encode ``values`` (of ``page``, else the first page) with the next counter and the
        checksum (optionally corrupted). All pages share the one alive counter of the frame id."""
        if not freeze_counter:
            self.counter = (self.counter + 1) % COUNTER_MODULUS
        pack = self._pack if page is None else self._pages[page]
        word = pack(self.values) | self.counter << COUNTER_SHIFT
        crc = crc8((word >> 8 | self._id_byte).to_bytes(8, "little"))
        self.sent += 1
        data = bytearray((word | (crc ^ 0xFF if bad_checksum else crc)).to_bytes(8, "little"))
        return SimFrame.make(timestamp, self.frame_id, data, self._is_fd)
