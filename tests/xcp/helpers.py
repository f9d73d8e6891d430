"""Shared pieces of the XCP tests: the slave stack on tmp files, a pyxcp master on a virtual bus,
a sensor feed for the wired runtime."""

from __future__ import annotations

import itertools
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import can
from pyxcp.master import Master

from ecu_runtime.calibration import Calibration
from ecu_runtime.can.codec import TxMessage
from ecu_runtime.can.contract import load_contract
from ecu_runtime.runtime.modes import Mode
from ecu_runtime.runtime.timing import DeadlineMonitor
from ecu_runtime.xcp.calibration_service import CalibrationService
from ecu_runtime.xcp.can_transport import XcpCanTransport
from ecu_runtime.xcp.client import WRITE_TIMEOUT_S, pyxcp_config
from ecu_runtime.xcp.layout import CalibrationLayout
from ecu_runtime.xcp.mailbox import CalibrationMailbox
from ecu_runtime.xcp.measurements import MeasurementRegistry, measurement_registry
from ecu_runtime.xcp.persistence import AuditLog, CalibrationStore
from ecu_runtime.xcp.protocol import XcpSlave
from ecu_runtime.xcp.security import SeedKeyGuard, compute_key

DB = load_contract()
SECRET = bytes.fromhex("8f0c1d2e3a4b5c6d7e8f9aabbccddeeff00112233445566778899aabbccddee0")
_counter = itertools.count()


def key_for(seed: bytes, secret: bytes = SECRET) -> bytes:
    return compute_key(secret, seed)


def unique_channel(prefix: str = "xcp") -> str:
    return f"{prefix}-{next(_counter)}-{uuid.uuid4().hex[:6]}"


@dataclass
class FakeAfr:
    """Stands in for the AFR task: the measurement getters read ``status`` only."""

    status: SimpleNamespace | None = None


def afr_status(alpha_hat: float = 1.0, mode: Mode = Mode.OPEN_LOOP) -> SimpleNamespace:
    return SimpleNamespace(
        alpha_hat=alpha_hat,
        lambda_estimate=1.3,
        lambda_measured=1.3,
        lambda_reference=1.3,
        phi_command=1 / 1.3,
        ethanol_percent=0.0,
        pulse_ms=2.0,
        fuel_mg=20.0,
        mode=mode,
        adaptation_active=True,
        lambda_valid=True,
        maf_valid=True,
        speed_valid=True,
    )


@dataclass
class Stack:
    """One slave over a calibration service with its files under ``directory``."""

    layout: CalibrationLayout
    registry: MeasurementRegistry
    mailbox: CalibrationMailbox
    service: CalibrationService
    slave: XcpSlave
    store: CalibrationStore
    audit: AuditLog
    afr: FakeAfr
    directory: Path

    def wait_idle(self, timeout_s: float = 10.0) -> list[bytes]:
        """Poll the deferred answer of the last command until it is there."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            answers = self.slave.completions()
            if answers:
                return answers
            time.sleep(0.001)
        raise AssertionError("the deferred command did not finish")


def make_stack(
    reference: Calibration,
    directory: Path,
    secret: bytes | None = SECRET,
    working: Calibration | None = None,
    guard: SeedKeyGuard | None = None,
) -> Stack:
    layout = CalibrationLayout.from_calibration(reference)
    afr = FakeAfr(afr_status())
    registry = measurement_registry(layout, DB, afr, DeadlineMonitor())  # type: ignore[arg-type]
    mailbox = CalibrationMailbox()
    store = CalibrationStore(directory / "working.toml")
    audit = AuditLog(directory / "audit.jsonl")
    service = CalibrationService(reference, working or reference, layout, mailbox, store, audit)
    slave = XcpSlave(layout, service, registry, guard or SeedKeyGuard(secret), peer="test")
    return Stack(layout, registry, mailbox, service, slave, store, audit, afr, directory)


@contextmanager
def served(slave: XcpSlave, channel: str) -> Iterator[XcpCanTransport]:
    """The slave answering on ``channel`` from a thread of its own."""
    bus = can.Bus(interface="virtual", channel=channel)
    transport = XcpCanTransport(slave, bus)
    stop = threading.Event()
    thread = threading.Thread(target=transport.serve, args=(stop,), daemon=True)
    thread.start()
    try:
        yield transport
    finally:
        stop.set()
        thread.join(timeout=5)
        bus.shutdown()


@contextmanager
def master(channel: str, secret: bytes | None = SECRET, policy: object = None) -> Iterator[Master]:
    config = pyxcp_config("virtual", channel, secret=secret, timeout_s=WRITE_TIMEOUT_S)  # writes redesign
    with Master("can", config=config, policy=policy) as x:
        yield x


class SensorFeed:
    """ENGINE_SPEED, MAF and LAMBDA every 10 ms, LNT_REGEN_REQUEST every 100 ms (no regeneration)."""

    def __init__(self, bus: can.BusABC, lambda_value: float = 1.3) -> None:
        self.bus = bus
        self.tx = {
            name: TxMessage(DB.get_message_by_name(name))
            for name in ("ENGINE_SPEED", "MAF", "LAMBDA", "LNT_REGEN_REQUEST")
        }
        self.lambda_value = lambda_value
        self.now_ms = 0

    def advance_to(self, t_s: float) -> None:
        while self.now_ms + 1 <= round(t_s * 1000):
            self.now_ms += 1
            if self.now_ms % 10 == 0:
                self.bus.send(self.tx["ENGINE_SPEED"].frame({"EngineSpeed": 1500.0}))
                self.bus.send(self.tx["MAF"].frame({"AirMassFlow": 5.0}))
                self.bus.send(self.tx["LAMBDA"].frame({"SensorState": "OK", "Lambda": self.lambda_value}))
            if self.now_ms % 100 == 0:
                frame = self.tx["LNT_REGEN_REQUEST"].frame(
                    {"RegenRequest": 0, "TargetLambda": 1.0, "NoxStorage": 0}
                )
                self.bus.send(frame)
