"""Wiring: calibration + CAN contract + bus + clock → the executive with its tasks.

This is the one place where control, CAN and timing meet; each of them stays ignorant of the
others. The same wiring serves `ecu-runtime run` (real time) and `ecu-runtime sim` (lockstep).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import can
import cantools

from ecu_runtime.calibration import Calibration
from ecu_runtime.can.bus import BusTransmit, FrameSink, Transmit, drain, receive
from ecu_runtime.can.codec import TxMessage
from ecu_runtime.can.contract import load_contract
from ecu_runtime.can.validity import RxDispatcher, RxMessageMonitor, ValidityConfig
from ecu_runtime.control.from_calibration import speed_design_parameters
from ecu_runtime.control.gain_table import GainTable
from ecu_runtime.knock.from_calibration import knock_settings
from ecu_runtime.runtime.afr_task import AfrTask, AfrTaskState
from ecu_runtime.runtime.clock import Clock, Idle
from ecu_runtime.runtime.executive import Executive, ExecutiveState, InputStage, StepTask
from ecu_runtime.runtime.input_latch import BusClockGrid, InputLatch
from ecu_runtime.runtime.knock_task import KnockTask, KnockTaskState
from ecu_runtime.runtime.sensor_inputs import CONSUMED, STATE_SIGNALS, SensorReader
from ecu_runtime.runtime.status_task import StatusTask
from ecu_runtime.runtime.timing import DeadlineMonitor

log = logging.getLogger(__name__)

KNOCK_CONSUMED = ("CRANK_SYNC", "KNOCK_SAMPLES")


class EventTask(Protocol):
    """A task driven by frames rather than by the 25 ms clock (the knock task): it gets every
    frame of its ids, in arrival order, stamped with the drain time."""

    frame_ids: tuple[int, ...]

    def on_frame(self, msg: can.Message, now_s: float) -> None: ...


class FrameRouter:
    """Routes drained frames to the event task that owns their id, else to the RX monitors.

    A failing event task is counted and never stops the drain (nor the 25 ms step after it).
    With a `latch`, the monitors' frames pass through it (held until their release).
    """

    def __init__(
        self, dispatcher: RxDispatcher, event_tasks: Sequence[EventTask] = (), latch: InputLatch | None = None
    ) -> None:
        self.dispatcher = dispatcher
        self.latch = latch
        self._sensor_sink: FrameSink = latch if latch is not None else dispatcher
        self.handlers: dict[int, EventTask] = {}
        self.event_faults = 0
        for task in event_tasks:
            self.add(task)

    def state(self) -> int:
        """The event tasks' faults counted, for `restore` (a replay's checkpoint)."""
        return self.event_faults

    def restore(self, event_faults: int) -> None:
        self.event_faults = event_faults

    def add(self, task: EventTask) -> None:
        """Route the frames of ``task``'s ids to it from now on (an XCP slave attached later)."""
        for frame_id in task.frame_ids:
            self.handlers[frame_id] = task

    def on_data(self, frame_id: int, data: bytes, t_s: float) -> bool:
        """A standard-id data frame given as id and payload (a replay's, with no Message made),
        for the RX monitors; False if it needs `on_message` instead (an event task owns the id,
        or a latch holds the monitors' frames by their stamps)."""
        if self.latch is not None or frame_id in self.handlers:
            return False
        self.dispatcher.on_data(frame_id, data, t_s)
        return True

    def on_message(self, msg: can.Message, t_s: float) -> None:
        # an error frame's id holds its error classes (a transceiver error with a restart reads
        # 0x110, CRANK_SYNC's id), not a frame an event task owns: the dispatcher counts it
        task = None if msg.is_error_frame else self.handlers.get(msg.arbitration_id)
        if task is None:
            self._sensor_sink.on_message(msg, t_s)
            return
        try:
            task.on_frame(msg, t_s)
        except Exception:  # an event task must not take the AFR loop down with it
            self.event_faults += 1
            if self.event_faults <= 3:
                log.exception("event task %s failed", type(task).__name__)


class CanInputStage:
    """Before every step: drain what arrived up to now (stamped now), then age validity; with
    the router's latch, the sensor frames are those stamped up to the step's release instead.

    Between steps, `idle` (the real-time clock's wait) takes frames one by one as they arrive,
    stamped on arrival, so an event task answers within its own execution time of its last
    frame. A bus that fails while idle (interface down) is counted and the wait sleeps on
    (`can.bus.receive`).
    """

    def __init__(self, bus: can.BusABC, router: FrameRouter, now: Callable[[], float]) -> None:
        self.bus = bus
        self.router = router
        self.now = now

    def before_step(self, now_s: float) -> None:
        latch = self.router.latch
        if latch is not None:
            latch.release(now_s)
        drain(self.bus, self.router, now_s)
        if latch is not None:
            latch.drained()
        self.router.dispatcher.poll(now_s)

    def idle(self, timeout_s: float) -> None:
        msg = receive(self.bus, timeout_s)
        if msg is not None:
            self.router.on_message(msg, self.now())


@dataclass
class Runtime:
    executive: Executive
    afr: AfrTask
    status: StatusTask
    monitors: dict[str, RxMessageMonitor]
    dispatcher: RxDispatcher
    deadlines: DeadlineMonitor
    knock: KnockTask | None
    """The knock task, when the calibration has a [knock] section."""
    latch: InputLatch | None
    """The sensor inputs' latch, when the releases lie on a bus-clock grid."""
    router: FrameRouter
    """Where received frames go (counts the event tasks' faults)."""

    def state(self) -> RuntimeState:
        """The running state of what `build_runtime` built but the RX monitors (`can.validity`'s,
        which stay copyable) and an input latch's frames, for `restore`: a replay's checkpoint
        (`replay.following`). Settings (gains, maps, the contract) are not state."""
        knock = self.knock
        return RuntimeState(
            self.executive.state(),
            self.afr.state(),
            self.status.state(),
            self.router.state(),
            None if knock is None else knock.state(),
        )

    def restore(self, state: RuntimeState) -> None:
        self.executive.restore(state.executive)
        self.afr.restore(state.afr)
        self.status.restore(state.status)
        self.router.restore(state.router)
        knock, knock_state = self.knock, state.knock
        if knock is not None and knock_state is not None:
            knock.restore(knock_state)


class RuntimeState(NamedTuple):
    executive: ExecutiveState
    afr: AfrTaskState
    status: int
    router: int
    knock: KnockTaskState | None


def receive_ids(db: cantools.database.Database, cal: Calibration | None = None) -> tuple[int, ...]:
    """Frame ids the runtime consumes (the kernel receive filter on SocketCAN): the AFR inputs,
    and the knock frames when `cal` has a [knock] section."""
    names = CONSUMED + (KNOCK_CONSUMED if cal is not None and cal.knock is not None else ())
    return tuple(db.get_message_by_name(name).frame_id for name in names)


def needs_fd(cal: Calibration) -> bool:
    """KNOCK_SAMPLES is a CAN FD frame: a bus for a knock calibration must be opened with FD."""
    return cal.knock is not None


def build_runtime(
    cal: Calibration,
    bus: can.BusABC | None,
    clock: Clock,
    db: cantools.database.Database | None = None,
    validity: ValidityConfig | None = None,
    extra_tasks: Sequence[StepTask] = (),
    event_tasks: Sequence[EventTask] = (),
    grid: BusClockGrid | None = None,
    inputs: Callable[[FrameRouter], InputStage] | None = None,
    gain_table: GainTable | None = None,
    transmit: Transmit | None = None,
) -> Runtime:
    """With a `grid`, the releases lie on it and the sensor inputs are latched at them
    (`input_latch`): what `ecu-runtime run` does on SocketCAN, whose timestamps it is for.
    `inputs(router)`, if given, is the input stage in place of draining `bus` (a replay's, which
    hands the router a log's frames), and `transmit`, if given, where the tasks send in place of
    `bus` (a replay's record of what it sent); with both, there is no bus. `gain_table`, if given,
    is the controller's (designed for `cal`), else one is designed now, every speed at once."""
    db = db if db is not None else load_contract()
    config = validity if validity is not None else ValidityConfig()
    monitors = {
        name: RxMessageMonitor(db.get_message_by_name(name), config, state_signal=STATE_SIGNALS.get(name))
        for name in CONSUMED
    }
    dispatcher = RxDispatcher({m.message.frame_id: m for m in monitors.values()})

    if transmit is None:
        if bus is None:
            raise ValueError("a runtime without a bus needs its transmit")
        transmit = BusTransmit(bus)

    afr = AfrTask(
        cal,
        gain_table if gain_table is not None else GainTable(speed_design_parameters(cal)),
        sensors=SensorReader(monitors),
        injector_cmd=TxMessage(db.get_message_by_name("INJECTOR_CMD")),
        send=transmit,
    )
    deadlines = DeadlineMonitor()
    status = StatusTask(afr, deadlines, TxMessage(db.get_message_by_name("ECU_STATUS")), transmit)
    knock = KnockTask(knock_settings(cal.knock), db, transmit) if cal.knock is not None else None
    events: list[EventTask] = [*event_tasks]
    if knock is not None:
        events.append(knock)
    latch = InputLatch(dispatcher, grid, clock.now) if grid is not None else None
    router = FrameRouter(dispatcher, events, latch)
    stage: InputStage
    idle: Idle | None = None
    if inputs is not None:
        stage = inputs(router)
    elif bus is not None:
        drained = CanInputStage(bus, router, clock.now)
        stage, idle = drained, drained.idle
    else:
        raise ValueError("a runtime without a bus needs its input stage")
    executive = Executive(
        clock,
        cal.plant.sample_time_s,
        stage,
        [afr, status, *extra_tasks],
        deadlines,
        idle=idle,
        first_release=grid.first_release if grid is not None else None,
    )
    return Runtime(executive, afr, status, monitors, dispatcher, deadlines, knock, latch, router)
