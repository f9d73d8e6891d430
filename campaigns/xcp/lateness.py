"""What a flood of hostile XCP traffic costs the 25 ms loop: release lateness with and without it.

The runtime runs in real time (`RealTimeClock`) against the virtual engine on python-can's virtual
bus, with XCP on the runtime's own bus as in `ecu-runtime run` (commands answered from the
executive's idle hook). Quiet phases and flood phases alternate in the same run; in a flood a
master sends the fuzzing campaign's random and edge-value packets (a CONNECT now and then) at the
rate a saturated 500 kbit/s bus would carry them. The flood never unlocks calibration, so the
working calibration must stay the one the run started with and nothing may be persisted; every
answer is counted by kind, and no slave fault or task fault may occur.
"""

from __future__ import annotations

import random
import threading
import time
import uuid
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import can

from campaigns.xcp.episodes import edge_packet, random_packet
from campaigns.xcp.fuzz import SECRET
from campaigns.xcp.packets import answer_kind, packet
from ecu_runtime.calibration import Calibration
from ecu_runtime.can.contract import load_contract
from ecu_runtime.runtime.app import build_runtime
from ecu_runtime.runtime.clock import RealTimeClock
from ecu_runtime.runtime.timing import DeadlineMonitor, TimingSummary
from ecu_runtime.xcp.can_transport import DEFAULT_IDS
from ecu_runtime.xcp.constants import Cmd
from ecu_runtime.xcp.persistence import AuditLog, CalibrationStore
from ecu_runtime.xcp.runtime_hook import attach_xcp
from hil_sim.node import VirtualEngine
from hil_sim.scenario import load_scenario

SATURATED_BUS_CTOS_PER_S = 2000
"""Commands per second when they and their answers fill a 500 kbit/s classic CAN bus (an 8-byte
frame takes about 0.23 ms)."""
ENGINE_STEP_S = 0.002
"""How often the virtual engine is advanced to the wall clock (it sends its frames then)."""
CONNECT_EVERY = 40
"""One packet in this many is a CONNECT, so the flood reaches a connected slave."""
WARM_UP_S = 1.0
"""Before the first phase: λ valid, the loop in OPEN_LOOP."""
ENGINE_SCENARIO = "steady-gasoline"


@dataclass
class LatenessReport:
    quiet: TimingSummary
    flood: TimingSummary
    rounds: int
    seconds_per_phase: float
    ctos: int = 0
    answers: Counter[str] = field(default_factory=Counter)
    slave_faults: int = 0
    task_faults: int = 0
    calibration_changed: bool = False
    persisted: bool = False

    @property
    def violations(self) -> list[str]:
        problems = []
        if self.slave_faults:
            problems.append(f"{self.slave_faults} exceptions in the XCP slave")
        if self.task_faults:
            problems.append(f"{self.task_faults} task faults")
        if self.calibration_changed or self.persisted:
            problems.append("the calibration changed without an unlocked write")
        if self.answers["malformed"]:
            problems.append(f"{self.answers['malformed']} answers neither positive nor an XCP error")
        return problems


class Flood(threading.Thread):
    """Sends the campaign's hostile packets at ``rate_hz`` and counts the answers by kind."""

    def __init__(self, bus: can.BusABC, rate_hz: float, seed: int, stop: threading.Event) -> None:
        super().__init__(daemon=True, name="xcp-flood")
        self.bus, self.rate_hz, self.stop = bus, rate_hz, stop
        self.rng = random.Random(seed)
        self.sent = 0
        self.answers: Counter[str] = Counter()

    def run(self) -> None:
        period = 1.0 / self.rate_hz
        due = time.monotonic()
        while not self.stop.is_set():
            cto = self.next_packet()
            self.bus.send(can.Message(arbitration_id=DEFAULT_IDS.command, is_extended_id=False, data=cto))
            self.sent += 1
            self.collect()
            due += period
            pause = due - time.monotonic()
            if pause > 0:
                self.stop.wait(pause)
        time.sleep(0.05)  # the answers to the last packets
        self.collect()

    def next_packet(self) -> bytes:
        if self.sent % CONNECT_EVERY == 0:
            return packet(Cmd.CONNECT, 0)
        return random_packet(self.rng) if self.rng.random() < 0.5 else edge_packet(self.rng)

    def collect(self) -> None:
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            if msg.arbitration_id == DEFAULT_IDS.response:
                self.answers[answer_kind(bytes(msg.data))] += 1


class EngineThread(threading.Thread):
    """The virtual engine against the wall clock, advanced every ``ENGINE_STEP_S``."""

    def __init__(self, bus: can.BusABC, stop: threading.Event) -> None:
        super().__init__(daemon=True, name="virtual-engine")
        self.engine = VirtualEngine(bus, load_scenario(ENGINE_SCENARIO))
        self.stop = stop

    def run(self) -> None:
        start = time.monotonic()
        while not self.stop.is_set():
            self.engine.advance_to(time.monotonic() - start)
            self.stop.wait(ENGINE_STEP_S)


def lateness_campaign(
    reference: Calibration,
    seconds_per_phase: float,
    rounds: int,
    seed: int,
    directory: Path,
    rate_hz: float = SATURATED_BUS_CTOS_PER_S,
) -> LatenessReport:
    """``rounds`` of a quiet phase and a flood phase, each ``seconds_per_phase`` long."""
    channel = f"xcp-lateness-{uuid.uuid4().hex[:8]}"
    filters = [{"can_id": DEFAULT_IDS.response, "can_mask": 0x7FF, "extended": False}]
    buses = [
        can.Bus(interface="virtual", channel=channel, preserve_timestamps=True),
        can.Bus(interface="virtual", channel=channel),
        can.Bus(interface="virtual", channel=channel, can_filters=filters),
    ]
    ecu_bus, engine_bus, master_bus = buses
    store = CalibrationStore(directory / "working.toml")
    runtime = build_runtime(reference, ecu_bus, RealTimeClock(), load_contract())
    xcp = attach_xcp(
        runtime, reference, reference, ecu_bus, SECRET, store, AuditLog(directory / "audit.jsonl")
    )
    stop_engine = threading.Event()
    engine = EngineThread(engine_bus, stop_engine)
    engine.start()
    executive = runtime.executive
    monitors = {"quiet": DeadlineMonitor(), "flood": DeadlineMonitor()}
    report_counts: Counter[str] = Counter()
    sent = 0
    try:
        executive.run(duration_s=WARM_UP_S)
        for round_number in range(rounds):
            executive.deadlines = monitors["quiet"]
            executive.run(duration_s=seconds_per_phase)
            stop_flood = threading.Event()
            flood = Flood(master_bus, rate_hz, seed + round_number, stop_flood)
            flood.start()
            executive.deadlines = monitors["flood"]
            executive.run(duration_s=seconds_per_phase)
            stop_flood.set()
            executive.deadlines = DeadlineMonitor()  # the flood's last answers are not measured
            executive.run(duration_s=0.1)
            flood.join()
            sent += flood.sent
            report_counts.update(flood.answers)
    finally:
        stop_engine.set()
        engine.join()
        xcp.close()
        for bus in buses:
            bus.shutdown()
    return LatenessReport(
        quiet=monitors["quiet"].summary(),
        flood=monitors["flood"].summary(),
        rounds=rounds,
        seconds_per_phase=seconds_per_phase,
        ctos=sent,
        answers=report_counts,
        slave_faults=xcp.transport.faults,
        task_faults=executive.faults.count,
        calibration_changed=xcp.service.working is not reference,
        persisted=store.path.exists(),
    )
