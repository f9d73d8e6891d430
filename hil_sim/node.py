"""The virtual engine on a python-can bus: the ENGINE, LNT and HIL nodes of dbc/engine.dbc around
the engine model.

The node reads INJECTOR_CMD (E2E-checked; the engine holds the last good command), steps the model
to each send tick and sends the cyclic frames of `hil_sim.signals` when the DBC's cycle times make
them due, with the scenario's fault windows applied to them, and the diesel's knock frames after
each cycle's knock window. Frames carry their simulated send time as timestamp.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import can

from hil_sim.codec import SignalReader, TxMessage, load_dbc, multiplexer_pages
from hil_sim.e2e import checksum
from hil_sim.faults import FRAME_FAULTS, FaultTimeline
from hil_sim.knock_frames import KnockFrames
from hil_sim.model.diesel_cylinder import DieselCylinder
from hil_sim.model.engine import EngineModel, Truth
from hil_sim.model.sensors import SNA
from hil_sim.model.ticks import NEVER, TICK_S, TICKS_PER_S
from hil_sim.scenario import FaultKind, Scenario
from hil_sim.signals import Source, signal_sources

__all__ = ["INJECTOR_CMD", "EngineStats", "VirtualEngine"]

INJECTOR_CMD = "INJECTOR_CMD"


@dataclass(frozen=True, slots=True)
class EngineStats:
    """Counters since start."""

    commands_received: int
    commands_applied: int
    commands_rejected_checksum: int
    commands_rejected_counter: int  # repeated counter: a stale or frozen sender
    command_counter_gaps: int  # accepted, but frames were lost before it
    injections: int
    frames_sent: dict[str, int]
    frames_suppressed: int  # by *_silent faults


class _Plan:
    """How one message's next frames are built under the active faults."""

    __slots__ = ("bad_checksum", "freeze_counter", "silent", "sources")

    def __init__(self, sources: dict[str, Source], faults: frozenset[FaultKind], message: str) -> None:
        effects = [FRAME_FAULTS[kind] for kind in sorted(faults) if FRAME_FAULTS[kind].message == message]
        self.silent = any(effect.silent for effect in effects)
        self.bad_checksum = any(effect.bad_checksum for effect in effects)
        self.freeze_counter = any(effect.freeze_counter for effect in effects)
        replaced = dict(sources)
        for effect in effects:
            if effect.signal is not None:
                replaced[effect.signal] = _replaced(replaced[effect.signal], effect.value)
        self.sources = tuple(replaced.items())


def _replaced(source: Source, value: float | int | str) -> Source:
    """``value`` instead of the reading, unless the sensor reads SNA; an SNA value takes no reading."""
    if value == SNA:
        return lambda tick: SNA
    return lambda tick: SNA if source(tick) == SNA else value


class _Sender:
    __slots__ = ("plan", "sources", "tx")

    def __init__(self, tx: TxMessage, sources: dict[str, Source]) -> None:
        missing, unknown = set(tx.signals) - set(sources), set(sources) - set(tx.signals)
        if missing or unknown:
            raise ValueError(
                f"{tx.name}: the DBC's signals {sorted(tx.signals)} need one source each in "
                f"hil_sim.signals (without: {sorted(missing)}; not in the DBC: {sorted(unknown)})"
            )
        self.tx, self.sources = tx, sources
        self.plan = _Plan(sources, frozenset(), tx.name)


class VirtualEngine:
    """A single- (or multi-) cylinder lean-burn flex-fuel engine (or the Chapter 4 diesel) with its
    λ sensor, MAF and LNT, on ``bus``.

    ``advance_to(t)`` reads the bus once (applying received INJECTOR_CMD from its first tick on),
    then steps 1 ms ticks up to ``t``, sending every frame due at or before ``t`` with its simulated
    send time as timestamp. Deterministic for a given scenario, seed and command sequence.
    """

    def __init__(
        self,
        bus: can.BusABC,
        scenario: Scenario,
        seed: int | None = None,
        dbc_path: str | os.PathLike[str] | None = None,
        *,
        fd: bool = False,
    ) -> None:
        self.scenario = scenario
        self._bus = bus
        db = load_dbc(dbc_path)
        self._cmd = db.get_message_by_name(INJECTOR_CMD)
        self._read_pulse = SignalReader(self._cmd, "InjectorPulse")
        self.model = EngineModel(scenario, seed)
        self._senders: list[_Sender] = []
        for name, sources in signal_sources(self.model).items():
            message = db.get_message_by_name(name)
            tx = TxMessage(message, TICK_S, fd, pages=multiplexer_pages(message))
            self._senders.append(_Sender(tx, sources))
        self.diesel: DieselCylinder | None = self.model.diesel
        """The Chapter 4 diesel cylinder (its cycles' truths), when the scenario has [diesel]."""
        truth_tx = next(sender.tx for sender in self._senders if sender.tx.name == "HIL_TRUTH")
        self._knock = None if self.diesel is None else KnockFrames(self.diesel, db, truth_tx)
        self._faults = FaultTimeline(scenario.faults, TICKS_PER_S)
        self._commands_received = self._commands_applied = 0
        self._rejected_checksum = self._rejected_counter = self._counter_gaps = 0
        self._suppressed = 0
        self._last_command_counter: int | None = None
        self._next_frame_tick = 0

    # ---------------------------------------------------------------- public
    @property
    def now_s(self) -> float:
        """Simulated time of the last tick stepped (0 before the first advance)."""
        return self.model.now_s

    def advance_to(self, t_s: float) -> None:
        """Apply received commands, then simulate and transmit up to ``t_s`` (no-op if in the past)."""
        self._drain()
        target = math.floor(t_s * TICKS_PER_S + 1e-6)
        model = self.model
        cylinder = model.cylinder
        tick = model.tick
        while tick < target:
            tick = min(target, model.next_event_tick, self._next_frame_tick, cylinder.window_end_tick)
            model.step_to(tick)
            if tick == self._next_frame_tick:
                self._send_frames(tick)
            if tick == cylinder.window_end_tick:
                self._send_knock(tick)

    @property
    def truth(self) -> Truth:
        return self.model.truth

    def step_truth(self) -> tuple[float, float, float, bool]:
        """(α, exhaust λ, speed, regeneration active) now: the part of `truth` a closed-loop trace
        records every 25 ms, without building all of it."""
        return self.model.step_truth()

    @property
    def stats(self) -> EngineStats:
        return EngineStats(
            commands_received=self._commands_received,
            commands_applied=self._commands_applied,
            commands_rejected_checksum=self._rejected_checksum,
            commands_rejected_counter=self._rejected_counter,
            command_counter_gaps=self._counter_gaps,
            injections=self.model.injections,
            frames_sent={sender.tx.name: sender.tx.sent for sender in self._senders}
            | ({} if self._knock is None else self._knock.frames_sent),
            frames_suppressed=self._suppressed,
        )

    # ---------------------------------------------------------------- commands
    def _drain(self) -> None:
        recv, cmd_id = self._bus.recv, self._cmd.frame_id
        while (msg := recv(0.0)) is not None:
            if msg.arbitration_id == cmd_id and not msg.is_extended_id:
                self._on_command(msg.data)

    def _on_command(self, data: bytearray) -> None:
        """Apply an INJECTOR_CMD that passes E2E; the engine holds the last good one otherwise."""
        self._commands_received += 1
        if len(data) != 8 or checksum(data, self._cmd.frame_id) != data[0]:
            self._rejected_checksum += 1
            return
        counter = data[1] & 0x0F
        last = self._last_command_counter
        if counter == last:
            self._rejected_counter += 1
            return
        if last is not None and counter != (last + 1) % 16:
            self._counter_gaps += 1
        self._last_command_counter = counter
        self.model.command(self._read_pulse(data))
        self._commands_applied += 1

    # ---------------------------------------------------------------- frames
    def _send_frames(self, tick: int) -> None:
        faults = self._faults
        if tick >= faults.next_change_tick:
            active = faults.advance(tick)
            for sender in self._senders:
                sender.plan = _Plan(sender.sources, active, sender.tx.name)
        send, next_tick, t_s = self._bus.send, NEVER, tick * TICK_S
        for sender in self._senders:
            tx = sender.tx
            if tx.next_tick == tick:
                tx.next_tick += tx.period_ticks
                plan = sender.plan
                if plan.silent:
                    self._suppressed += 1
                else:
                    values = tx.values
                    for name, source in plan.sources:
                        values[name] = source(tick)
                    send(tx.frame(t_s, bad_checksum=plan.bad_checksum, freeze_counter=plan.freeze_counter))
            next_tick = min(next_tick, tx.next_tick)
        self._next_frame_tick = next_tick

    def _send_knock(self, tick: int) -> None:
        assert self._knock is not None
        self._knock.send_due(tick, self._bus.send)
