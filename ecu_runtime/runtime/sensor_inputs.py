"""The AFR step's CAN inputs in one place: which DBC signal feeds each input, the record of one
step's validated values, and the reader that fills it from the RX monitors.

The consumed messages, their receive filters and their validity monitors follow from `INPUTS`,
so a new input the AFR step uses is its signal in `dbc/engine.dbc`, a row of `INPUTS`, a field of
`SensorInputs` with its line in `SensorReader.read`, and its use (docs/extending.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import NamedTuple

from ecu_runtime.can.validity import RxMessageMonitor


class InputSignal(NamedTuple):
    message: str
    signal: str


INPUTS: dict[str, InputSignal] = {
    "speed_rpm": InputSignal("ENGINE_SPEED", "EngineSpeed"),
    "air_g_per_s": InputSignal("MAF", "AirMassFlow"),
    "lambda_measured": InputSignal("LAMBDA", "Lambda"),
    "regen_requested": InputSignal("LNT_REGEN_REQUEST", "RegenRequest"),
    "target_lambda": InputSignal("LNT_REGEN_REQUEST", "TargetLambda"),
}
"""`SensorInputs` field → the DBC signal it is read from (through its message's RX monitor)."""

STATE_SIGNALS = {"LAMBDA": "SensorState"}
"""A message whose sensor reports its own state: the monitor invalidates the message's signals
while that state is not OK."""

CONSUMED = tuple(dict.fromkeys([source.message for source in INPUTS.values()]))
"""The messages the AFR step consumes, in the order of `INPUTS`."""


@dataclass(init=False)
class SensorInputs:
    """The validated inputs of one step; None means the signal is not valid now.

    A dataclass for equality and repr, with an __init__ of its own, which mypyc compiles (the
    generated one would run as Python in every step)."""

    speed_rpm: float | None
    air_g_per_s: float | None
    lambda_measured: float | None
    regen_requested: bool
    target_lambda: float | None

    def __init__(
        self,
        speed_rpm: float | None,
        air_g_per_s: float | None,
        lambda_measured: float | None,
        regen_requested: bool,
        target_lambda: float | None,
    ) -> None:
        self.speed_rpm = speed_rpm
        self.air_g_per_s = air_g_per_s
        self.lambda_measured = lambda_measured
        self.regen_requested = regen_requested
        self.target_lambda = target_lambda

    def without_lambda(self) -> SensorInputs:
        """These inputs with λ invalid and no regeneration requested: the LIMP operating point a
        safe last command is computed at."""
        return SensorInputs(self.speed_rpm, self.air_g_per_s, None, False, self.target_lambda)


class SensorReader:
    """Turns the RX monitors of the consumed messages (by message name) into one step's
    `SensorInputs`."""

    def __init__(self, monitors: Mapping[str, RxMessageMonitor]) -> None:
        self.sources = {field: (monitors[source.message], source.signal) for field, source in INPUTS.items()}

    def valid(self, field: str) -> float | None:
        """The input's value if its signal is valid now, else None."""
        monitor, signal = self.sources[field]
        return monitor.valid_value(signal)

    def read(self) -> SensorInputs:
        valid = self.valid
        return SensorInputs(
            speed_rpm=valid("speed_rpm"),
            air_g_per_s=valid("air_g_per_s"),
            lambda_measured=valid("lambda_measured"),
            regen_requested=valid("regen_requested") == 1,
            target_lambda=valid("target_lambda"),
        )
