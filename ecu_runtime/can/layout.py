"""One layout per contract message: the single description every decoder of a frame reads.

Built once from the DBC's cantools `Message` (opendbc's ``MessageState`` is the model): each
signal as a shift and mask on the payload read as one little-endian integer (every signal of the
contract is Intel), with its signedness, scale and offset, DBC range and SNA code; and the E2E
facts of the message (its length, the Checksum byte, the Counter nibble). The receive path's
validity, the knock task, the replay's columns (`ecu_runtime.can.columns`, the same shifts and
masks over numpy arrays) and XCP's measurement limits all read it, so that a value decodes, and a
frame is judged, one way only. A layout is immutable once built: the state of a receive path
(`RxDispatcher.state`) leaves it out.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from typing import Final, Protocol

from cantools.database.can import Message, Signal

from ecu_runtime.can.contract import ContractError
from ecu_runtime.can.e2e import CounterCheck, CounterResult, counter_of, e2e_checksum

SNA = "SNA"
CHECKSUM = "Checksum"
COUNTER = "Counter"
E2E_SIGNALS = (CHECKSUM, COUNTER)
COUNTER_START = 8
"""The contract's E2E layout: Checksum in byte 0, Counter from bit 8 (4 bits)."""

_FROM_BYTES: Final = int.from_bytes
"""Bound once: compiled code would look the method up on `int` for every frame."""


def sna_raw(signal: Signal) -> int | None:
    """The raw code named SNA in the signal's value table, if it has one."""
    for raw, name in (signal.choices or {}).items():
        if str(name) == SNA:
            return int(raw)
    return None


def require_e2e_layout(message: Message) -> None:
    """The contract's E2E layout: Checksum at bit 0 (8 bits), Counter at bit 8 (4 bits)."""
    for name, start, length in ((CHECKSUM, 0, 8), (COUNTER, COUNTER_START, 4)):
        try:
            sig = message.get_signal_by_name(name)
        except KeyError:
            raise ContractError(f"{message.name}: no {name} signal") from None
        if (sig.start, sig.length, sig.byte_order) != (start, length, "little_endian"):
            raise ContractError(f"{message.name}.{name}: expected start bit {start}, length {length}, Intel")


class Reason(enum.Enum):
    """Why a frame is dropped (MALFORMED, CHECKSUM, STALE_COUNTER: `MessageLayout.e2e_check`) or a
    signal is not valid (the rest: `ecu_runtime.can.validity`)."""

    OK = "ok"
    NEVER_RECEIVED = "never received"
    TIMEOUT = "timeout"
    CHECKSUM = "checksum"
    STALE_COUNTER = "stale counter"
    MALFORMED = "malformed"
    OUT_OF_RANGE = "out of range"
    SNA = "signal not available"
    SENSOR_STATE = "sensor state"


class DropCounts(Protocol):
    """Counts of the frames an E2E check dropped, by reason: the receive path's and the knock
    task's counters, each with their own other counts."""

    malformed: int
    checksum_errors: int
    stale: int


def count_drop(counts: DropCounts, reason: Reason) -> None:
    """Count one frame `MessageLayout.e2e_check` dropped for `reason`."""
    if reason is Reason.MALFORMED:
        counts.malformed += 1
    elif reason is Reason.CHECKSUM:
        counts.checksum_errors += 1
    else:
        counts.stale += 1


class SignalLayout:
    """One signal: raw code = (payload >> start) & mask, two's complement if signed; physical =
    raw · scale + offset, NaN for the SNA code; [minimum, maximum] the DBC range (±inf if absent)."""

    __slots__ = (
        "is_signed",
        "length",
        "mask",
        "maximum",
        "minimum",
        "multiplexer_ids",
        "name",
        "offset",
        "scale",
        "sign_bit",
        "sna",
        "start",
    )

    def __init__(self, message: str, signal: Signal) -> None:
        if signal.byte_order != "little_endian" or signal.is_float:
            raise ContractError(f"{message}.{signal.name}: the contract takes integer Intel signals only")
        self.name: str = signal.name
        self.start: int = signal.start
        self.length: int = signal.length
        self.mask = (1 << signal.length) - 1
        self.is_signed: bool = signal.is_signed
        self.sign_bit = 1 << (signal.length - 1)
        self.scale = float(signal.scale)
        self.offset = float(signal.offset)
        self.minimum = -math.inf if signal.minimum is None else float(signal.minimum)
        self.maximum = math.inf if signal.maximum is None else float(signal.maximum)
        self.sna: int | None = sna_raw(signal)
        self.multiplexer_ids: tuple[int, ...] | None = (
            None if signal.multiplexer_ids is None else tuple(signal.multiplexer_ids)
        )
        """The multiplexer values whose frames carry this signal; None: every frame."""

    def raw(self, payload: int) -> int:
        raw = (payload >> self.start) & self.mask
        if self.is_signed and raw & self.sign_bit:
            return raw - (self.mask + 1)
        return raw

    def physical(self, payload: int) -> float:
        raw = self.raw(payload)
        return math.nan if raw == self.sna else raw * self.scale + self.offset


class MessageLayout:
    """Every signal of one message (`signals`, by name; `fields`: those other than Checksum and
    Counter, in DBC order) and its E2E check."""

    def __init__(self, message: Message) -> None:
        require_e2e_layout(message)
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        self.signals: dict[str, SignalLayout] = {
            s.name: SignalLayout(message.name, s) for s in message.signals
        }
        self.fields: tuple[SignalLayout, ...] = tuple(
            field for name, field in self.signals.items() if name not in E2E_SIGNALS
        )
        multiplexers = [s.name for s in message.signals if s.is_multiplexer]
        self.multiplexer: SignalLayout | None = self.signals[multiplexers[0]] if multiplexers else None

    def signal(self, name: str) -> SignalLayout:
        """One signal's layout; a clear error for a name the message does not have."""
        try:
            return self.signals[name]
        except KeyError:
            raise ContractError(f"{self.name}: no signal {name!r}") from None

    def select(self, names: Sequence[str]) -> tuple[SignalLayout, ...]:
        """The layouts of `names`, for `physical_values`: checked once, where the names are set."""
        return tuple(self.signal(name) for name in names)

    @staticmethod
    def payload(data: bytes) -> int:
        """The frame's bytes as the one little-endian integer the signal layouts read."""
        return _FROM_BYTES(data, "little")

    def e2e_check(self, data: bytes, counter: CounterCheck) -> Reason | None:
        """None if the frame is intact and fresh: exact length, Checksum (byte 0) over the rest and
        the id, Counter (low nibble of byte 1) not a repeat (`counter` is updated: its `lost` says
        how many frames a jump skipped); otherwise why the frame is to be dropped."""
        if len(data) != self.length:
            return Reason.MALFORMED
        if data[0] != e2e_checksum(self.frame_id, data):
            return Reason.CHECKSUM
        if counter.update(counter_of(data)) is CounterResult.REPEATED:
            return Reason.STALE_COUNTER
        return None


def physical_values(fields: tuple[SignalLayout, ...], data: bytes) -> dict[str, float]:
    """Physical values of `fields` (`MessageLayout.select`) in one frame of their message's
    length (the caller has checked it): raw · scale + offset, NaN for a raw SNA code."""
    payload = _FROM_BYTES(data, "little")
    return {field.name: field.physical(payload) for field in fields}
