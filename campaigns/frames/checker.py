"""The invariants of the frame-fuzzing campaign, checked at every release and counted.

A step task after the AFR and status tasks: it feeds the contract's rules (`judge.RxModel`) the
frames the ECU's dispatcher took in this release, runs the twin (the same runtime fed the same
traffic without the frames that fail E2E or are not for the ECU) through the same release, and
checks what both did against the contract, the mode table of `ecu_runtime/runtime/modes.py`, the
injector limits and the adaptation's bounds. Everything it reads of the runtime is public state;
what it compares against is worked out here or in `judge`, not taken from the runtime's code.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import can
import cantools

from campaigns.frames.judge import E2E_FIELDS, RxModel, e2e_checksum, sna_code
from ecu_runtime.calibration import Calibration
from ecu_runtime.runtime.app import Runtime
from ecu_runtime.runtime.modes import Mode

INVARIANTS = (
    "exception",
    "task_fault",
    "injector_cmd",
    "tx_frame",
    "injector_limits",
    "rx_validity",
    "stale_signal",
    "mode",
    "alpha_range",
    "alpha_frozen",
    "rejected_frame_effect",
)
"""What is checked, each counted per release that breaks it (see `docs/reliability.md`)."""
STALE_CYCLES = 3.0
"""A signal without a good frame for this many of its message's cycle times must be invalid."""
ADAPTING = (Mode.OPEN_LOOP, Mode.REGEN)
FLOAT_SLACK = 1e-9


@dataclass(frozen=True)
class Violation:
    invariant: str
    release: int
    t_s: float
    detail: str


@dataclass
class Violations:
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(INVARIANTS, 0))
    first: Violation | None = None

    def add(self, invariant: str, release: int, t_s: float, detail: str) -> None:
        self.counts[invariant] += 1
        if self.first is None:
            self.first = Violation(invariant, release, t_s, detail)

    @property
    def total(self) -> int:
        return sum(self.counts.values())


class RecordingTransmit:
    """The runtime's `Transmit`: keeps every frame a release sent and, given a bus, puts it there."""

    def __init__(self, bus: can.BusABC | None = None) -> None:
        self.bus = bus
        self.frames: list[tuple[int, bytes, bool]] = []
        self.messages: list[can.Message] = []

    def __call__(self, frame_id: int, data: bytes, is_fd: bool) -> bool:
        self.frames.append((frame_id, data, is_fd))
        if self.bus is None:
            return True
        msg = can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, is_fd=is_fd)
        self.messages.append(msg)
        try:
            self.bus.send(msg)
        except can.CanError:
            return False
        return True

    def take(self) -> list[tuple[int, bytes, bool]]:
        frames, self.frames, self.messages = self.frames, [], []
        return frames


@dataclass
class _Signal:
    monitor: str
    name: str
    cycle_s: float


class FrameInvariants:
    """Checks one runtime (and its twin) at every release; `error` holds a failure of the check
    itself, which the rig raises: a broken checker must not pass for a quiet runtime."""

    period_steps = 1

    def __init__(
        self,
        runtime: Runtime,
        twin: Runtime,
        cal: Calibration,
        db: cantools.database.Database,
        model: RxModel,
        taken: Callable[[], list[can.Message]],
        sent: RecordingTransmit,
        twin_sent: RecordingTransmit,
        violations: Violations,
    ) -> None:
        self.runtime, self.twin, self.cal, self.db = runtime, twin, cal, db
        self.model, self.taken, self.sent, self.twin_sent = model, taken, sent, twin_sent
        self.violations = violations
        self.error: Exception | None = None
        self.release = 0
        self.modes: Counter[str] = Counter()
        """Releases per mode of the table, and "alpha moved": what the run exercised."""
        self.signals = [
            _Signal(name, signal, m.cycle_s) for name, m in model.by_name.items() for signal in m.signals
        ]
        self._faults = 0
        self._alpha = runtime.afr.controller.adapter.alpha_hat
        self._tx_counters: dict[int, int] = {}
        self._started_s: float | None = None
        self._lambda_seen = False
        self._held_speed: float | None = None
        self._command = db.get_message_by_name("INJECTOR_CMD").frame_id

    def on_step(self, now_s: float) -> None:
        if self.error is not None:
            return
        try:
            self._check(self.release, now_s)
        except Exception as exc:  # the executive would count it as a task fault of the ECU
            self.error = exc
        self.release += 1

    def _check(self, k: int, t: float) -> None:
        for msg in self.taken():
            self.model.take(msg, t)
        self.model.poll(t)
        self.twin.executive.run(duration_s=self.cal.plant.sample_time_s)
        sent, twin_sent = self.sent.take(), self.twin_sent.take()
        self._task_faults(k, t)
        self._rx(k, t)
        command = self._tx(k, t, sent)
        mode = self._mode(k, t, command)
        self.modes[mode.name] += 1
        self._alpha_hat(k, t, mode)
        self._twin(k, t, sent, twin_sent)

    def _fail(self, invariant: str, k: int, t: float, detail: str) -> None:
        self.violations.add(invariant, k, t, detail)

    def _task_faults(self, k: int, t: float) -> None:
        counts = [
            (name, runtime.executive.faults, runtime.executive.inputs.router.event_faults)
            for name, runtime in (("ECU", self.runtime), ("twin", self.twin))
        ]
        total = sum(faults.count + events for _, faults, events in counts)
        if total != self._faults:
            self._faults = total
            detail = "; ".join(
                f"{name}: {faults.count} task faults (last {faults.last!r}), {events} event task faults"
                for name, faults, events in counts
            )
            self._fail("task_fault", k, t, detail)

    def _rx(self, k: int, t: float) -> None:
        for s in self.signals:
            value = self.runtime.monitors[s.monitor].valid_value(s.name)
            rule = self.model.by_name[s.monitor].signals[s.name]
            expected = rule.value if rule.valid else None
            if (value is None) != (expected is None) or (
                value is not None and not math.isclose(value, expected, rel_tol=1e-12, abs_tol=1e-12)
            ):
                self._fail(
                    "rx_validity", k, t, f"{s.monitor}.{s.name} is {value}, the contract says {expected}"
                )
            if value is not None and (
                rule.last_good_s is None or t - rule.last_good_s > STALE_CYCLES * s.cycle_s + FLOAT_SLACK
            ):
                self._fail(
                    "stale_signal", k, t, f"{s.monitor}.{s.name} valid, last good frame {rule.last_good_s}"
                )

    def _tx(self, k: int, t: float, sent: list[tuple[int, bytes, bool]]) -> dict[str, float] | None:
        """Every frame the ECU sent: the DBC's length, checksum, the next counter, values in range."""
        command = None
        commands = 0
        for frame_id, data, _fd in sent:
            message = self.db.get_message_by_frame_id(frame_id)
            problems = self._frame_problems(message, data)
            if problems:
                self._fail("tx_frame", k, t, f"{message.name} {data.hex()}: {problems}")
                continue
            if frame_id == self._command:
                commands += 1
                command = message.decode(data, decode_choices=False)
        if commands != 1:
            self._fail("injector_cmd", k, t, f"{commands} INJECTOR_CMD in the release")
        if command is not None:
            self._injector_limits(k, t, command)
        return command

    def _frame_problems(self, message: cantools.database.can.Message, data: bytes) -> str:
        if len(data) != message.length:
            return f"length {len(data)}"
        if data[0] != e2e_checksum(message.frame_id, data):
            return "checksum"
        counter = data[1] & 0x0F
        last = self._tx_counters.get(message.frame_id)
        self._tx_counters[message.frame_id] = counter
        if last is not None and counter != (last + 1) % 16:
            return f"counter {counter} after {last}"
        raw = message.decode(data, decode_choices=False, scaling=False)
        out = []
        for signal in message.signals:
            if signal.name in E2E_FIELDS or raw[signal.name] == sna_code(signal):
                continue
            value = raw[signal.name] * signal.scale + signal.offset
            if not signal.minimum - FLOAT_SLACK <= value <= signal.maximum + FLOAT_SLACK:
                out.append(f"{signal.name} = {value} outside [{signal.minimum}, {signal.maximum}]")
        return "; ".join(out)

    def _injector_limits(self, k: int, t: float, command: dict[str, float]) -> None:
        inj = self.cal.injector
        lsb = 0.0005  # half the InjectorPulse step (1 µs)
        pulse, fuel = command["InjectorPulse"], command["FuelMass"]
        fuel_max = (inj.max_pulse_ms - inj.dead_time_ms) * inj.static_flow_g_per_s + 0.005
        if pulse == 0.0:
            ok = fuel == 0.0
        else:
            ok = inj.min_pulse_ms - lsb <= pulse <= inj.max_pulse_ms + lsb and fuel <= fuel_max
        if not ok:
            self._fail("injector_limits", k, t, f"pulse {pulse} ms, fuel {fuel} mg")

    def _mode(self, k: int, t: float, command: dict[str, float] | None) -> Mode:
        """The mode (and whether fuel flows) that the table gives for the signals' validity now."""
        monitors = self.runtime.monitors
        speed = monitors["ENGINE_SPEED"].valid_value("EngineSpeed")
        air = monitors["MAF"].valid_value("AirMassFlow")
        lambda_ = monitors["LAMBDA"].valid_value("Lambda")
        regen = monitors["LNT_REGEN_REQUEST"].valid_value("RegenRequest")
        if self._started_s is None:
            self._started_s = t
        self._lambda_seen = self._lambda_seen or lambda_ is not None
        self._held_speed = speed if speed is not None else self._held_speed
        warming = not self._lambda_seen and t - self._started_s < self.cal.modes.lambda_warmup_timeout_s
        if warming:
            mode = Mode.INIT
        elif None in (speed, air, lambda_):
            mode = Mode.LIMP
        elif regen == 1:
            mode = Mode.REGEN
        else:
            mode = Mode.OPEN_LOOP
        if command is None:
            return mode
        fuel = self._held_speed is not None and self._held_speed > 0.0 and (air is None or air > 0.0)
        if command["Mode"] != mode or (command["InjectorPulse"] > 0.0) != fuel:
            self._fail(
                "mode",
                k,
                t,
                f"sent mode {command['Mode']} pulse {command['InjectorPulse']}; the table: {mode.name}, "
                f"fuel {fuel} (speed {speed}, held {self._held_speed}, air {air}, lambda {lambda_}, "
                f"regen {regen})",
            )
        return mode

    def _alpha_hat(self, k: int, t: float, mode: Mode) -> None:
        a = self.cal.adaptation
        alpha = self.runtime.afr.controller.adapter.alpha_hat
        if not a.alpha_min <= alpha <= a.alpha_max:
            self._fail("alpha_range", k, t, f"alpha_hat {alpha}")
        lambda_valid = self.runtime.monitors["LAMBDA"].valid_value("Lambda") is not None
        if alpha != self._alpha and not (lambda_valid and mode in ADAPTING):
            self._fail(
                "alpha_frozen",
                k,
                t,
                f"alpha_hat {self._alpha} -> {alpha} in {mode.name}, lambda valid {lambda_valid}",
            )
        if alpha != self._alpha:
            self.modes["alpha moved"] += 1
        self._alpha = alpha

    def _twin(
        self, k: int, t: float, sent: list[tuple[int, bytes, bool]], twin_sent: list[tuple[int, bytes, bool]]
    ) -> None:
        if sent != twin_sent:
            self._fail(
                "rejected_frame_effect", k, t, f"sent {_hex(sent)}, without rejected frames {_hex(twin_sent)}"
            )
        for s in self.signals:
            value = self.runtime.monitors[s.monitor].valid_value(s.name)
            twin = self.twin.monitors[s.monitor].valid_value(s.name)
            if value != twin:
                self._fail(
                    "rejected_frame_effect",
                    k,
                    t,
                    f"{s.monitor}.{s.name} {value}, without rejected frames {twin}",
                )
        alpha, twin_alpha = (
            self.runtime.afr.controller.adapter.alpha_hat,
            self.twin.afr.controller.adapter.alpha_hat,
        )
        if alpha != twin_alpha:
            self._fail(
                "rejected_frame_effect", k, t, f"alpha_hat {alpha}, without rejected frames {twin_alpha}"
            )


def _hex(frames: list[tuple[int, bytes, bool]]) -> str:
    return ", ".join(f"{frame_id:#x}:{data.hex()}" for frame_id, data, _ in frames)
