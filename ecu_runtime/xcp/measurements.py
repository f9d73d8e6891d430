"""Measurement signals for UPLOAD and DAQ: a registry of name → getter, type, unit and limits.

Each task publishes a status object (the AFR task its ``AfrStatus``); the registry maps its fields
onto a read-only address range so a master can measure them (STYLE.md: live state exposed to
gauges automatically). The list is open: a task registers its signals with
:meth:`MeasurementRegistry.add` (the knock task's results follow the AFR signals) and gets
addresses after the ones already there, and the A2L lists whatever is registered.

Values are sampled once per :meth:`MeasurementRegistry.snapshot`, so all ODTs of one DAQ event come
from the same step. A getter that fails or has nothing yet (before the first step) reads as NaN
(reals) or 0 (integers): a measurement must never take the control loop down.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import cantools

from ecu_runtime.can.layout import MessageLayout
from ecu_runtime.runtime.afr_task import AfrStatus, AfrTask
from ecu_runtime.runtime.knock_task import KnockTask
from ecu_runtime.runtime.modes import Mode
from ecu_runtime.runtime.timing import DeadlineMonitor
from ecu_runtime.xcp.layout import FLOAT32, UBYTE, ULONG, CalibrationLayout, ScalarType

log = logging.getLogger(__name__)

MEAS_BASE = 0x0002_0000
MEAS_STRIDE_MAX = 0x1000
STEP_EVENT = "task_25ms"
KNOCK_EVENT = "knock_cycle"
"""The DAQ event channels (A2L EVENT names, ``protocol.DEFAULT_EVENTS``) after which a signal is new:
a master measures a signal at its own event, so each sample is the one its task just computed."""

Getter = Callable[[], float | int | bool | None]


@dataclass(frozen=True, slots=True)
class Measurement:
    name: str
    address: int
    dtype: ScalarType
    unit: str
    lower: float
    upper: float
    description: str
    getter: Getter
    choices: tuple[str, ...] = ()
    """For an enumeration: the names of the codes 0, 1, ..."""
    event: str = STEP_EVENT
    """The DAQ event channel whose task computes the value (``STEP_EVENT`` or ``KNOCK_EVENT``)."""


class MeasurementRegistry:
    """Measurement signals in registration order, each aligned to its size from ``MEAS_BASE``."""

    def __init__(self, base: int = MEAS_BASE) -> None:
        self.base = base
        self.measurements: list[Measurement] = []
        self._end = base
        self._failures = 0

    @property
    def end(self) -> int:
        return self._end

    def contains(self, address: int, length: int) -> bool:
        return self.base <= address and address + length <= self._end

    def add(
        self,
        name: str,
        getter: Getter,
        dtype: ScalarType,
        unit: str,
        lower: float,
        upper: float,
        description: str,
        choices: tuple[str, ...] = (),
        event: str = STEP_EVENT,
    ) -> Measurement:
        if any(m.name == name for m in self.measurements):
            raise ValueError(f"measurement {name!r} is already registered")
        if not lower <= upper:
            raise ValueError(f"measurement {name!r}: lower limit {lower} above upper limit {upper}")
        address = -(-self._end // dtype.size) * dtype.size
        if address + dtype.size > self.base + MEAS_STRIDE_MAX:
            raise ValueError(f"measurement {name!r}: no room left in the {MEAS_STRIDE_MAX}-byte range")
        measurement = Measurement(
            name, address, dtype, unit, lower, upper, description, getter, choices, event
        )
        self.measurements.append(measurement)
        self._end = address + dtype.size
        return measurement

    def snapshot(self) -> bytes:
        """The whole range as bytes, every getter called once (unused alignment bytes zero)."""
        image = bytearray(self._end - self.base)
        for m in self.measurements:
            start = m.address - self.base
            image[start : start + m.dtype.size] = m.dtype.pack(self._sample(m))
        return bytes(image)

    def _sample(self, m: Measurement) -> float | int:
        try:
            value = m.getter()
        except Exception:  # a faulty getter reads as "no value", DAQ goes on
            self._failures += 1
            if self._failures <= 3:
                log.exception("measurement %s failed", m.name)
            value = None
        if m.dtype is FLOAT32:
            return math.nan if value is None else float(value)
        return 0 if value is None else int(value)


def _signal_range(db: cantools.database.Database, message: str, signal: str) -> tuple[float, float]:
    """The DBC range of the signal as its message's layout holds it (the receive path's)."""
    field = MessageLayout(db.get_message_by_name(message)).signal(signal)
    return field.minimum, field.maximum


def add_afr_measurements(
    registry: MeasurementRegistry,
    db: cantools.database.Database,
    layout: CalibrationLayout,
    afr: AfrTask | None = None,
    deadlines: DeadlineMonitor | None = None,
) -> None:
    """The AFR task's published state (what ECU_STATUS and INJECTOR_CMD carry, at full precision).

    Display limits are those of the CAN contract's signal for the same quantity, and of the
    calibration's λ references for the reference, so both descriptions agree. Without ``afr`` and
    ``deadlines`` (generating an A2L) the same signals are registered, reading as "no value".
    """

    def status() -> AfrStatus | None:
        return None if afr is None else afr.status

    def field(name: str) -> Getter:
        def get() -> float | int | bool | None:
            current = status()
            return None if current is None else getattr(current, name)

        return get

    def mode() -> int | None:
        current = status()
        return None if current is None else int(current.mode)

    def overruns() -> int | None:
        return None if deadlines is None else deadlines.overruns

    reference = layout.by_path["references.open_loop_lambda"]
    real = [
        ("alpha_hat", "α̂, the estimated fuel gain (1 = gasoline)", "-", ("ECU_STATUS", "AlphaHat")),
        (
            "lambda_estimate",
            "λ the estimator expects the sensor to read",
            "-",
            ("ECU_STATUS", "LambdaEstimate"),
        ),
        ("lambda_measured", "λ from the sensor, NaN when not valid", "-", ("LAMBDA", "Lambda")),
        ("lambda_reference", "λ set-point of this step", "-", None),
        ("phi_command", "Φ = 1/λ command applied this step", "-", ("INJECTOR_CMD", "PhiCommand")),
        ("ethanol_percent", "Ethanol content estimated from α̂", "%", ("ECU_STATUS", "EthanolContent")),
        ("pulse_ms", "Commanded injector pulse", "ms", ("INJECTOR_CMD", "InjectorPulse")),
        ("fuel_mg", "Commanded fuel mass per injection", "mg", ("INJECTOR_CMD", "FuelMass")),
    ]
    for name, description, unit, signal in real:
        lower, upper = (reference.lower, reference.upper) if signal is None else _signal_range(db, *signal)
        registry.add(f"afr.{name}", field(name), FLOAT32, unit, lower, upper, description)
    registry.add(
        "afr.mode",
        mode,
        UBYTE,
        "",
        0,
        len(Mode) - 1,
        "Operating mode of the AFR task",
        choices=tuple(m.name for m in Mode),
    )
    for name, description in (
        ("adaptation_active", "α adaptation running this step"),
        ("lambda_valid", "λ sensor signal valid"),
        ("maf_valid", "MAF signal valid"),
        ("speed_valid", "Engine speed signal valid"),
    ):
        registry.add(f"afr.{name}", field(name), UBYTE, "", 0, 1, description, choices=("false", "true"))
    registry.add(
        "runtime.deadline_misses",
        overruns,
        ULONG,
        "-",
        0,
        ULONG.maximum,
        "25 ms releases that finished after the next release (overruns) since start",
    )


def add_knock_measurements(
    registry: MeasurementRegistry, db: cantools.database.Database, knock: KnockTask | None = None
) -> None:
    """The knock task's last cycle result (what ECU_KNOCK carries, at full precision); NaN = none."""

    def result(name: str) -> Getter:
        def get() -> float | int | bool | None:
            last = None if knock is None else knock.last_result
            if last is None:
                return None
            if name == "blend_percent":
                return None if last.blend_fraction is None else 100.0 * last.blend_fraction
            return getattr(last, name)

        return get

    for name, dtype, unit, signal, description in (
        ("cycle", ULONG, "-", "CycleCounter", "Combustion cycle of the last result"),
        ("mfb75_deg", FLOAT32, "deg", "Mfb75Angle", "Detected MFB75 (4.7)-(4.9), NaN when none"),
        ("knock_int", FLOAT32, "signal*deg", "KnockIntegral", "KnockInt (4.5) of the last cycle"),
        ("blend_percent", FLOAT32, "%", "BlendEstimate", "Smoothed blend estimate, NaN before the first"),
    ):
        lower, upper = _signal_range(db, "ECU_KNOCK", signal)
        registry.add(
            f"knock_result.{name}", result(name), dtype, unit, lower, upper, description, event=KNOCK_EVENT
        )
    registry.add(
        "knock_result.valid",
        result("valid"),
        UBYTE,
        "",
        0,
        1,
        "Last cycle's window complete and processed",
        choices=("false", "true"),
        event=KNOCK_EVENT,
    )


def measurement_registry(
    layout: CalibrationLayout,
    db: cantools.database.Database,
    afr: AfrTask | None = None,
    deadlines: DeadlineMonitor | None = None,
    knock: KnockTask | None = None,
) -> MeasurementRegistry:
    """The runtime's measurement list; the same call with no tasks gives the A2L the same addresses.

    The knock results are measured when the calibration (and so the layout) has a ``[knock]``
    section, which is exactly when the runtime runs a knock task.
    """
    registry = MeasurementRegistry()
    add_afr_measurements(registry, db, layout, afr, deadlines)
    if any(p.path.startswith("knock.") for p in layout.parameters):
        add_knock_measurements(registry, db, knock)
    return registry
