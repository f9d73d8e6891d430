"""How fast can a master guess keys? A brute force of seed & key, with and without the back-off.

The attacker reconnects, asks for a seed and sends a wrong key, as fast as the slave lets it; a
refused seed (the back-off) is asked for again ``POLL_S`` later (the figure per minute then lies
at most that much per attempt below what a busier poller would get). ``simulated_brute_force`` runs it against
the slave in process on a simulated 500 kbit/s bus: every command and answer costs the time its
frame takes on the wire (no stuffing bits: the fastest the attacker could be), and the back-off
runs on the same clock, so an hour takes seconds. ``real_time_brute_force`` runs it over python-
can's virtual bus against the slave answering from a thread, on the wall clock. The key check
itself must never let a guess through.
"""

from __future__ import annotations

import random
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import can

from campaigns.xcp.can_master import CanMaster
from campaigns.xcp.fuzz import FuzzTarget, SimulatedTime
from campaigns.xcp.packets import Request, error_code, packet, request_seed, send_key
from ecu_runtime.calibration import Calibration
from ecu_runtime.xcp.can_transport import XcpCanTransport
from ecu_runtime.xcp.constants import KEY_LENGTH, Cmd, Err, Resource
from ecu_runtime.xcp.security import SeedKeyGuard

BITRATE = 500_000
POLL_S = 0.1
FRAME_OVERHEAD_BITS = 47
"""Bits of a classic CAN frame with an 11-bit id around its data, the 3-bit interframe space included."""


@dataclass
class BruteForceReport:
    """Wrong keys the slave checked, by minute; and whether a guess ever unlocked."""

    seconds: float
    attempt_times_s: list[float] = field(default_factory=list)
    refused_seeds: int = 0
    unlocked: int = 0

    def per_minute(self) -> list[int]:
        minutes = [0] * max(1, int(self.seconds // 60))
        for t in self.attempt_times_s:
            if int(t // 60) < len(minutes):
                minutes[int(t // 60)] += 1
        return minutes


def frame_time_s(data: bytes, bitrate: int = BITRATE) -> float:
    return (FRAME_OVERHEAD_BITS + 8 * len(data)) / bitrate


def attack(
    request: Request, clock: SimulatedTime | None, seconds: float, rng: random.Random
) -> BruteForceReport:
    """Reconnect, seed, wrong key, for ``seconds`` of ``clock`` (the wall clock if None)."""
    now = (lambda: clock.now_s) if clock is not None else time.monotonic
    start = now()
    report = BruteForceReport(seconds)
    while (elapsed := now() - start) < seconds:
        request(packet(Cmd.CONNECT, 0))
        if not request_seed(request, Resource.CAL_PAG):
            report.refused_seeds += 1
            if clock is not None:
                clock.now_s += POLL_S
            else:
                time.sleep(POLL_S)
            continue
        answer = send_key(request, rng.randbytes(KEY_LENGTH))
        report.attempt_times_s.append(elapsed)
        if answer is None or error_code(answer) != Err.ACCESS_LOCKED:
            report.unlocked += 1
    return report


def simulated_brute_force(
    reference: Calibration, minutes: float, backoff: bool, directory: Path, seed: int = 1
) -> BruteForceReport:
    """The attack on a simulated bus for ``minutes``; ``backoff`` False: the slave without one."""
    target = FuzzTarget.build(reference, directory, seed)
    clock = target.clock
    if not backoff:
        target.slave.guard = SeedKeyGuard(target.secret, clock=clock, first_backoff_s=0.0)

    def request(cto: bytes) -> list[bytes]:
        clock.now_s += frame_time_s(cto)
        answers = target.slave.handle(cto)
        clock.now_s += sum(map(frame_time_s, answers))
        return answers

    try:
        return attack(request, clock, minutes * 60.0, random.Random(seed))
    finally:
        target.close()


def real_time_brute_force(
    reference: Calibration, seconds: float, directory: Path, seed: int = 1
) -> BruteForceReport:
    """The attack over python-can's virtual bus on the wall clock, the slave in a thread of its own."""
    target = FuzzTarget.build(reference, directory, seed)
    target.slave.guard = SeedKeyGuard(target.secret)
    channel = f"xcp-brute-force-{uuid.uuid4().hex[:8]}"
    slave_bus = can.Bus(interface="virtual", channel=channel)
    master_bus = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()
    server = threading.Thread(
        target=XcpCanTransport(target.slave, slave_bus).serve, args=(stop,), daemon=True
    )
    server.start()
    try:
        return attack(CanMaster(master_bus, timeout_s=0.5).request, None, seconds, random.Random(seed))
    finally:
        stop.set()
        server.join()
        target.close()
        slave_bus.shutdown()
        master_bus.shutdown()
