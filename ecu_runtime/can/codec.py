"""TX encoding with E2E protection, and decoding with SNA recognised.

"SNA" (signal not available) is the value-table name the contract gives the raw code a sender
uses when it has no value (e.g. EngineSpeed raw 0xFFFF).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import can
from cantools.database.can import Message, Signal
from cantools.database.namedsignalvalue import NamedSignalValue

from ecu_runtime.can.bus import Transmit
from ecu_runtime.can.contract import ContractError
from ecu_runtime.can.e2e import COUNTER_MODULO, e2e_checksum
from ecu_runtime.can.layout import COUNTER_START, SNA, MessageLayout, SignalLayout


def is_sna(value: object) -> bool:
    return isinstance(value, NamedSignalValue) and value.name == SNA


def decode(message: Message, data: bytes | bytearray) -> dict[str, Any]:
    """Physical values, value-table entries as cantools `NamedSignalValue` (test `is_sna` for SNA)."""
    decoded = message.decode(bytes(data), decode_choices=True, scaling=True)
    assert isinstance(decoded, dict)  # a frame's payload decodes to a dict (container messages aside)
    return decoded


def int16_block(message: Message, names: Sequence[str]) -> tuple[int, int]:
    """(byte offset, count) of ``names`` if they are consecutive signed 16-bit Intel raw samples
    (scale 1, offset 0), so a frame's samples can be read as one ``numpy.frombuffer`` view; the
    layout comes from, and is checked against, the DBC."""
    signals = [message.get_signal_by_name(name) for name in names]
    first = signals[0].start
    for k, sig in enumerate(signals):
        expected = (first + 16 * k, 16, True, "little_endian", 1, 0)
        if (sig.start, sig.length, sig.is_signed, sig.byte_order, sig.scale, sig.offset) != expected:
            raise ContractError(f"{message.name}.{sig.name}: not the {k}th of consecutive int16 samples")
    if first % 8 or first // 8 + 2 * len(signals) > message.length:
        raise ContractError(f"{message.name}: the sample block is not byte-aligned inside the frame")
    return first // 8, len(signals)


def _require_raw_codes_fit(message: str, signal: Signal, lo: float, hi: float) -> None:
    """The raw codes of the DBC range's ends and of the value table lie in the signal's field."""
    if signal.is_signed:
        low, high = -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    else:
        low, high = 0, (1 << signal.length) - 1
    codes = [int(raw) for raw in (signal.choices or {})]
    codes += [round((v - signal.offset) / signal.scale) for v in (lo, hi) if math.isfinite(v)]
    if any(not low <= code <= high for code in codes):
        raise ContractError(f"{message}.{signal.name}: range or value table beyond its {signal.length} bits")


class _TxField:
    """What encoding one signal needs, from its layout, as typed attributes of its own (read
    unboxed on the compiled path, one lookup each)."""

    __slots__ = ("choice_to_number", "hi", "lo", "mask", "name", "offset", "scale", "sna", "start")

    def __init__(self, field: SignalLayout, choice_to_number: Callable[[str], int]) -> None:
        self.name = field.name
        self.lo = field.minimum
        self.hi = field.maximum
        self.sna = field.sna
        self.offset = field.offset
        self.scale = field.scale
        self.choice_to_number = choice_to_number
        self.start = field.start
        self.mask = field.mask


class TxMessage:
    """One transmitted message: encodes signal values and fills Checksum and its own rolling Counter.

    `encode` is the hot path (every 25 ms): each value goes to its raw code in one pass (value-table
    names through the signal's own conversion; numbers saturated to the DBC range, because a raw
    field that wraps, or lands on the SNA code, is worse on the bus than a clipped value; then
    scale and offset as cantools computes them), each OR'd into the payload as one little-endian
    integer at its start bit (two's complement for signed fields; every raw code the DBC range and
    value table allow fits its field, checked here). Equal to cantools' ``Message.encode`` for
    every in-range value (tested on every message).
    `check_ranges` reports what would have been saturated.
    """

    def __init__(self, message: Message) -> None:
        if message.is_multiplexed():
            raise ContractError(f"{message.name}: the send path takes plain (not multiplexed) messages only")
        layout = MessageLayout(message)
        self.message = message
        self.frame_id: int = message.frame_id
        self.is_fd: bool = message.is_fd
        self.counter = 0
        self._length = layout.length
        self._limits: dict[str, tuple[float, float]] = {f.name: (f.minimum, f.maximum) for f in layout.fields}
        signals = [message.get_signal_by_name(f.name) for f in layout.fields]
        for s in signals:
            _require_raw_codes_fit(message.name, s, *self._limits[s.name])
        self._fields = [
            _TxField(f, s.conversion.choice_to_number) for f, s in zip(layout.fields, signals, strict=True)
        ]

    def encode(self, values: Mapping[str, float | str]) -> bytes:
        """Payload with Checksum and Counter; every non-E2E signal must be given (KeyError otherwise).

        NaN encodes as SNA where the signal has one; elsewhere it is the caller's bug (ValueError).
        """
        payload = self.counter << COUNTER_START
        for f in self._fields:
            value = values[f.name]
            if isinstance(value, str):
                raw = f.choice_to_number(value)
            elif math.isnan(value):
                if f.sna is None:
                    raise ValueError(f"{self.message.name}.{f.name}: NaN and no SNA code")
                raw = f.sna
            else:
                lo, hi = f.lo, f.hi
                raw = round(((lo if value < lo else hi if value > hi else value) - f.offset) / f.scale)
            payload |= (raw & f.mask) << f.start
        checksum = e2e_checksum(self.frame_id, payload.to_bytes(self._length, "little"))
        self.counter = (self.counter + 1) % COUNTER_MODULO
        return (payload | checksum).to_bytes(self._length, "little")

    def send(self, transmit: Transmit, values: Mapping[str, float | str]) -> bool:
        """Encode `values` and hand the frame (this message's id and FD flag) to `transmit`."""
        return transmit(self.frame_id, self.encode(values), self.is_fd)

    def frame(self, values: Mapping[str, float | str]) -> can.Message:
        return can.Message(
            arbitration_id=self.frame_id,
            data=self.encode(values),
            is_extended_id=False,
            is_fd=self.is_fd,
        )

    def check_ranges(self, values: Mapping[str, float | str]) -> list[str]:
        """Problems of `values` against the DBC (missing, unknown, outside min/max, unknown choice)."""
        problems = [f"{name}: unknown signal" for name in values if name not in self._limits]
        for name, (lo, hi) in self._limits.items():
            if name not in values:
                problems.append(f"{name}: missing")
                continue
            value = values[name]
            if isinstance(value, str):
                choices: Mapping[int, object] = self.message.get_signal_by_name(name).choices or {}
                if value not in {str(c) for c in choices.values()}:
                    problems.append(f"{name}: {value!r} is not in the value table")
            elif not lo <= value <= hi:
                problems.append(f"{name}: {value} outside [{lo}, {hi}]")
        return problems
