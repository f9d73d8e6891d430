"""`run_service` in real time on python-can's virtual bus, the virtual engine in a thread.

python-can's virtual bus connects buses of one process only, so the engine, a listener and the
service run as threads here; the cross-process runs on vcan0 are the VM suite's (tests/vcan).
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field

import can

import hil_sim
from ecu_runtime.calibration import Calibration
from ecu_runtime.can.bus import BusConfig
from ecu_runtime.can.codec import decode
from ecu_runtime.can.contract import load_contract
from ecu_runtime.runtime.app import Runtime, receive_ids
from ecu_runtime.service.reopening_bus import ReopeningBus
from ecu_runtime.service.service import Closable, ServiceSettings, run_service
from ecu_runtime.service.signals import StopRequest
from tests.service.faulty_bus import FaultyInterface

DB = load_contract()
INJECTOR_CMD = DB.get_message_by_name("INJECTOR_CMD")
PERIOD_S = 0.025


class Background(threading.Thread):
    def __init__(self, body: Callable[[threading.Event], None]) -> None:
        super().__init__(daemon=True)
        self.body = body
        self.stop = threading.Event()

    def run(self) -> None:
        self.body(self.stop)


@dataclass
class Rig:
    """A channel with (if `engine`) the engine playing steady-gasoline in real time, and a
    listener keeping every INJECTOR_CMD as (monotonic arrival, frame); the frame's timestamp is
    the wall time (time.time) it was sent at."""

    channel: str = field(default_factory=lambda: f"run-{uuid.uuid4().hex}")
    commands: list[tuple[float, can.Message]] = field(default_factory=list)
    threads: list[Background] = field(default_factory=list)
    buses: list[can.BusABC] = field(default_factory=list)

    def config(self) -> BusConfig:
        return BusConfig("virtual", self.channel, receive_ids=receive_ids(DB))

    def bus(self, **kwargs: object) -> can.BusABC:
        """Another node on the channel (closed with the rig)."""
        bus = can.Bus(interface="virtual", channel=self.channel, **kwargs)
        self.buses.append(bus)
        return bus

    def faulty_interface(self) -> tuple[FaultyInterface, ReopeningBus]:
        """The engine and the listener started, and the service's bus on a `FaultyInterface`."""
        self.start_engine()
        self.start_listener()
        interface = FaultyInterface()
        return interface, ReopeningBus(self.config(), opener=interface.open)

    def start_engine(self) -> None:
        engine = hil_sim.VirtualEngine(
            self.bus(preserve_timestamps=True), hil_sim.load_scenario("steady-gasoline")
        )

        def drive(stop: threading.Event) -> None:
            start = time.monotonic()
            while not stop.is_set():
                engine.advance_to(time.monotonic() - start)
                time.sleep(0.001)

        self._start(drive)

    def start_listener(self) -> None:
        listen_bus = self.bus()

        def listen(stop: threading.Event) -> None:
            while not stop.is_set():
                msg = listen_bus.recv(timeout=0.05)
                if msg is not None and msg.arbitration_id == INJECTOR_CMD.frame_id:
                    self.commands.append((time.monotonic(), msg))

        self._start(listen)

    def _start(self, body: Callable[[threading.Event], None]) -> None:
        thread = Background(body)
        thread.start()
        self.threads.append(thread)

    def close(self) -> None:
        for thread in self.threads:
            thread.stop.set()
            thread.join()
        for bus in self.buses:
            bus.shutdown()


@dataclass
class Service:
    """`run_service` in a thread; `summary` is filled when it returns."""

    bus: ReopeningBus
    stop: StopRequest
    thread: threading.Thread
    summary: dict

    def finish(self, reason: str = "test") -> dict:
        self.stop.request(reason)
        self.thread.join(timeout=5)
        time.sleep(0.1)  # the listener takes the last frame
        self.bus.shutdown()
        assert not self.thread.is_alive()
        return self.summary


def start_service(
    cal: Calibration,
    bus: ReopeningBus,
    settings: ServiceSettings | None = None,
    attach: Callable[[Runtime], Closable] | None = None,
) -> Service:
    stop = StopRequest()
    summary: dict = {}
    settings = settings if settings is not None else ServiceSettings()
    thread = threading.Thread(
        target=lambda: summary.update(run_service(cal, bus, stop, settings, db=DB, attach=attach)),
        daemon=True,
    )
    thread.start()
    return Service(bus, stop, thread, summary)


def modes(commands: list[tuple[float, can.Message]]) -> list[str]:
    return [str(decode(INJECTOR_CMD, bytes(m.data))["Mode"]) for _, m in commands]


def events(records: list, *names: str) -> list[tuple[str, dict]]:
    """The structured events among log `records` (those of `names`, if given), in order."""
    return [(r.event, r.fields) for r in records if hasattr(r, "event") and (not names or r.event in names)]
