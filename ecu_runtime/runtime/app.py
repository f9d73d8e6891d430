"""Wiring: calibration + CAN contract + bus + clock → the executive with its tasks.

This is the one place where control, CAN and timing meet; each of them stays ignorant of the
others. The same wiring serves `ecu-runtime run` (real time) and `ecu-runtime sim` (lockstep).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import can
import cantools

from ecu_runtime.calibration import Calibration
from ecu_runtime.can.bus import drain, send
from ecu_runtime.can.codec import TxMessage
from ecu_runtime.can.contract import load_contract
from ecu_runtime.can.validity import RxDispatcher, RxMessageMonitor, ValidityConfig
from ecu_runtime.control.from_calibration import build_controller
from ecu_runtime.runtime.afr_task import AfrTask, SensorReader
from ecu_runtime.runtime.clock import Clock
from ecu_runtime.runtime.executive import Executive, StepTask
from ecu_runtime.runtime.modes import ModeManager, ModeSettings
from ecu_runtime.runtime.status_task import StatusTask
from ecu_runtime.runtime.timing import DeadlineMonitor

CONSUMED = ("ENGINE_SPEED", "MAF", "LAMBDA", "LNT_REGEN_REQUEST")
STATE_SIGNALS = {"LAMBDA": "SensorState"}


class CanInputStage:
    """Before every step: drain what arrived up to now (stamped now), then age validity."""

    def __init__(self, bus: can.BusABC, dispatcher: RxDispatcher) -> None:
        self.bus = bus
        self.dispatcher = dispatcher

    def before_step(self, now_s: float) -> None:
        drain(self.bus, self.dispatcher, now_s)
        self.dispatcher.poll(now_s)


@dataclass
class Runtime:
    executive: Executive
    afr: AfrTask
    status: StatusTask
    monitors: dict[str, RxMessageMonitor]
    dispatcher: RxDispatcher
    deadlines: DeadlineMonitor


def receive_ids(db: cantools.database.Database) -> tuple[int, ...]:
    """Frame ids the runtime consumes: the kernel receive filter on SocketCAN."""
    return tuple(db.get_message_by_name(name).frame_id for name in CONSUMED)


def mode_settings(cal: Calibration) -> ModeSettings:
    return ModeSettings(
        open_loop_lambda=cal.references.open_loop_lambda,
        regen_lambda=cal.references.regen_lambda,
        lambda_warmup_timeout_s=cal.modes.lambda_warmup_timeout_s,
        nominal_air_g_per_s_per_krpm=cal.modes.nominal_air_g_per_s_per_krpm,
        air_ratio_time_constant_s=cal.modes.air_ratio_time_constant_s,
        sample_time_s=cal.plant.sample_time_s,
    )


def build_runtime(
    cal: Calibration,
    bus: can.BusABC,
    clock: Clock,
    db: cantools.database.Database | None = None,
    validity: ValidityConfig | None = None,
    extra_tasks: Sequence[StepTask] = (),
) -> Runtime:
    db = db if db is not None else load_contract()
    config = validity if validity is not None else ValidityConfig()
    monitors = {
        name: RxMessageMonitor(db.get_message_by_name(name), config, state_signal=STATE_SIGNALS.get(name))
        for name in CONSUMED
    }
    dispatcher = RxDispatcher({m.message.frame_id: m for m in monitors.values()})

    def transmit(msg: can.Message) -> bool:
        return send(bus, msg)

    afr = AfrTask(
        controller=build_controller(cal),
        modes=ModeManager(mode_settings(cal)),
        sensors=SensorReader(
            monitors["ENGINE_SPEED"], monitors["MAF"], monitors["LAMBDA"], monitors["LNT_REGEN_REQUEST"]
        ),
        injector_cmd=TxMessage(db.get_message_by_name("INJECTOR_CMD")),
        send=transmit,
    )
    deadlines = DeadlineMonitor()
    status = StatusTask(afr, deadlines, TxMessage(db.get_message_by_name("ECU_STATUS")), transmit)
    executive = Executive(
        clock,
        cal.plant.sample_time_s,
        CanInputStage(bus, dispatcher),
        [afr, status, *extra_tasks],
        deadlines,
    )
    return Runtime(executive, afr, status, monitors, dispatcher, deadlines)
