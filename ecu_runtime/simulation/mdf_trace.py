"""A run's `trace.mf4`: the runtime's step record, the engine's truth and the CAN traffic as one
ASAM MDF4 measurement, for a calibration engineer's tools (asammdf, CANape, INCA).

Channel groups: the ECU's 25 ms step (what it decided, with units, comments, and the mode and the
adaptation scheme as value-to-text), its 100 ms raster (the ECU_STATUS it sent, decoded as the DBC
says, with the DBC's names, units and value tables), the engine's truth where the run has one (the
virtual engine of `sim`), the knock results per combustion cycle of a diesel run, and the bus as
ASAM bus logging (`CAN_DataFrame`, `dbc/engine.dbc` attached) that `MDF.extract_bus_logging`
decodes. Each group is
appended as whole columns: asammdf's append per sample would cost a replay more than the replay.
Times count from the measurement's start, the first frame's (or step's) whole second.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import NamedTuple

import cantools
import numpy as np
from asammdf import Signal

from ecu_runtime.can.contract import load_contract
from ecu_runtime.control.adaptation import Scheme
from ecu_runtime.mdf_text import value_to_text
from ecu_runtime.replay.frame_table import FrameTable
from ecu_runtime.replay.frames import decode_columns
from ecu_runtime.replay.mdf_log import BlockMF4Writer
from ecu_runtime.runtime.modes import Mode
from ecu_runtime.simulation.knock_record import KnockTrace
from ecu_runtime.simulation.recorder import Trace

STEP_GROUP = "ECU 25 ms step"
STATUS_GROUP = "ECU 100 ms status"
STATUS_MESSAGE = "ECU_STATUS"
TRUTH_GROUP = "virtual engine truth"
KNOCK_GROUP = "knock per cycle"
COMPRESSION = 0
"""Uncompressed, as CANape writes by default: deflate (asammdf's level 1) makes a 10-minute replay's
file 6x smaller (3.8 MB) but takes 0.1 s more, which alone is 10 % of that replay's time."""


class Column(NamedTuple):
    field: str
    """The `Trace` (or `KnockTrace`) attribute."""
    name: str
    unit: str
    comment: str


STEP_COLUMNS = (
    Column("alpha_hat", "alpha_hat", "", "α̂: estimated fuel gain (1 gasoline, about 1.4 E85)"),
    Column("lambda_reference", "lambda_reference", "", "λ reference of the tracker"),
    Column("lambda_measured", "lambda_measured", "", "λ the ECU measured (NaN: no valid λ)"),
    Column("lambda_estimate", "lambda_estimate", "", "Kalman estimate of the sensor's λ"),
    Column("ethanol_percent", "ethanol", "%", "ethanol content of the fuel from α̂"),
    Column("phi_command", "phi_command", "", "Φ command: fuel-air equivalence ratio"),
    Column("pulse_ms", "injector_pulse", "ms", "injector pulse width"),
    Column("fuel_mg", "fuel_mass", "mg", "commanded fuel mass per injection"),
    Column("ecu_speed_rpm", "ecu_speed", "rpm", "engine speed the step used (measured, else held)"),
    Column("ecu_air_g_per_s", "ecu_air_flow", "g/s", "air the step used (MAF, else speed-density)"),
    Column("speed_valid", "speed_valid", "", "the step's engine speed input was valid (1/0)"),
    Column("maf_valid", "maf_valid", "", "the step's MAF input was valid (1/0)"),
    Column("lambda_valid", "lambda_valid", "", "the step's λ input was valid (1/0)"),
    Column("adaptation_active", "adaptation_active", "", "α̂ adapted in the step (1/0)"),
)
TRUTH_COLUMNS = (
    Column("alpha_true", "alpha_true", "", "the engine's true fuel gain α"),
    Column("lambda_true", "lambda_true", "", "the engine's true exhaust λ"),
    Column("speed_rpm", "engine_speed", "rpm", "the engine's speed"),
    Column("regen_true", "regen_active", "", "LNT regeneration active in the engine (1/0)"),
)
KNOCK_COLUMNS = (
    Column("mfb75_estimate_deg", "mfb75_estimate", "°CA ATDC", "MFB75 located from the knock sensor"),
    Column("mfb75_true_deg", "mfb75_true", "°CA ATDC", "MFB75 from the cylinder pressure"),
    Column("knock_int", "knock_int", "V·°", "knock sensor integral TDC..TDC+20°"),
    Column("blend_estimate", "blend_estimate", "", "smoothed biodiesel fraction estimate"),
    Column("blend_class", "blend_class", "", "smoothed blend class as a fraction (0, 0.5, 1)"),
    Column("blend_true", "blend_true", "", "the engine's biodiesel fraction"),
    Column("valid", "knock_valid", "", "the cycle's knock result is valid (1/0)"),
    Column("speed_rpm", "knock_speed", "rpm", "engine speed of the cycle"),
)
MODE_TEXTS = {int(mode): mode.name for mode in Mode}
SCHEME_TEXTS = dict(enumerate(scheme.value for scheme in Scheme))


def has_truth(trace: Trace) -> bool:
    """A virtual engine's run (a replay's trace holds NaN where the engine's truth would be)."""
    return bool(np.isfinite(trace.alpha_true).any())


def write_trace_mdf(
    path: Path,
    trace: Trace,
    scheme: str,
    frames: FrameTable | None = None,
    knock: KnockTrace | None = None,
    sent: FrameTable | None = None,
    db: cantools.database.Database | None = None,
) -> None:
    """Write `trace.mf4` at `path`: the step record, the ECU_STATUS of `sent` (the runtime's own
    frames, on the trace's time base) as the 100 ms raster, the truth if any, `knock`, and `frames`
    (the bus, in time order) as bus logging. `db`: the contract they were sent on, if the caller
    has it parsed (else the shipped DBC is)."""
    writer = BlockMF4Writer(path, compression_level=COMPRESSION)
    try:
        firsts = [a[0] for a in (trace.t, () if frames is None else frames.timestamp) if len(a)]
        if firsts:
            writer.start_at(float(min(firsts)))
        if frames is not None:
            writer.write_table(frames)
        step_t = trace.t - writer.start_s
        mode = _coded("mode", "ECU mode (the DBC's Mode value table)", trace.mode, step_t, MODE_TEXTS)
        scheme_code = next(code for code, text in SCHEME_TEXTS.items() if text == scheme)
        schemes = np.full(len(step_t), scheme_code)
        scheme_signal = _coded("adaptation_scheme", "α adaptation scheme", schemes, step_t, SCHEME_TEXTS)
        _append(writer, STEP_GROUP, trace, STEP_COLUMNS, step_t, extra=[mode, scheme_signal])
        if sent is not None:
            status = status_signals(sent, writer.start_s, db if db is not None else load_contract())
            if status:
                writer.mdf.append(status, acq_name=STATUS_GROUP, comment=STATUS_GROUP)
        if has_truth(trace):
            _append(writer, TRUTH_GROUP, trace, TRUTH_COLUMNS, step_t)
        if knock is not None and len(knock.t_s):
            _append(writer, KNOCK_GROUP, knock, KNOCK_COLUMNS, knock.t_s - writer.start_s)
    finally:
        writer.stop()


def status_channel(signal: str) -> str:
    """`status_<signal in snake case>`: asammdf's names of the bus it decodes on loading (`Mode`,
    `ECU_STATUS.Mode`) and of the step group (`mode`) are taken."""
    return "status_" + re.sub(r"(?<!^)(?=[A-Z])", "_", signal).lower()


def status_signals(sent: FrameTable, origin_s: float, db: cantools.database.Database) -> list[Signal]:
    """The ECU_STATUS frames of `sent`, each signal a channel (`status_channel`) scaled as the DBC
    says; a signal whose value table names its whole range (Mode, Scheme) is read as its texts."""
    message = db.get_message_by_name(STATUS_MESSAGE)
    columns = decode_columns(message, sent.take(sent.arbitration_id == message.frame_id), origin_s)
    if not len(columns.t):
        return []
    signals = []
    for signal in message.signals:
        if signal.name not in columns.values:
            continue  # the E2E fields
        values, name = columns.values[signal.name], status_channel(signal.name)
        comment, unit = str(signal.comment or ""), "" if signal.unit in (None, "-") else str(signal.unit)
        texts = {int(code): str(text) for code, text in (signal.choices or {}).items()}
        if (
            signal.minimum is not None
            and signal.maximum is not None
            and set(texts) == set(range(int(signal.minimum), int(signal.maximum) + 1))
        ):
            signals.append(_coded(name, comment, values, columns.t, texts))
        else:
            signals.append(Signal(values, columns.t, unit=unit, name=name, comment=comment))
    return signals


def _coded(name: str, comment: str, codes: np.ndarray, t: np.ndarray, texts: dict[int, str]) -> Signal:
    """A channel of codes that tools show as their texts."""
    return Signal(codes.astype(np.uint8), t, name=name, comment=comment, conversion=value_to_text(texts))


def _append(
    writer: BlockMF4Writer,
    group: str,
    record: Trace | KnockTrace,
    columns: tuple[Column, ...],
    timestamps: np.ndarray,
    extra: list[Signal] | None = None,
) -> None:
    signals = [
        Signal(
            np.asarray(getattr(record, c.field), dtype=np.float64),
            timestamps,
            unit=c.unit,
            name=c.name,
            comment=c.comment,
        )
        for c in columns
    ]
    writer.mdf.append([*signals, *(extra or [])], acq_name=group, comment=group)
