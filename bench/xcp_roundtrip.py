"""XCP round trips through pyxcp on python-can's virtual bus, and what calibration traffic costs the
25 ms loop.

Part 1: the slave answering from a thread of its own; round trips of SHORT_UPLOAD (4 bytes),
UPLOAD (8 bytes: SET_MTA + UPLOAD), DOWNLOAD of an 8-byte value (validated, persisted with fsync,
posted) and DOWNLOAD of a gain weight (the same plus a gain redesign).

Part 2: the runtime in real time (RealTimeClock, a sensor feed thread, XCP on the runtime's bus
answered from the executive's idle hook), `--seconds` per run: release lateness and step execution
without XCP, with calibration traffic (a gauge read every 25 ms, a write every 250 ms, DAQ of α̂ at
the 25 ms event), and with writes that redesign the gains, designed in a thread or in a child
process. The master runs in the same process (python-can's virtual bus is in-process), so its own
CPU time is part of the figures: an upper bound on what a master on another machine costs.

Part 3: the same runtime while the calibration service redesigns the gains every 250 ms, with no
master at all, in a thread or in a child process: the design's own cost to the 25 ms loop.

Run: python bench/xcp_roundtrip.py [--count N] [--seconds S] [--rounds R]
"""

from __future__ import annotations

import argparse
import itertools
import logging
import os
import statistics
import struct
import tempfile
import threading
import time
from pathlib import Path

import can
from bench_timing import report
from pyxcp.daq_stim import DaqList, DaqOnlinePolicy

from ecu_runtime import limit_blas_threads
from ecu_runtime.calibration import Calibration, load_calibration
from ecu_runtime.can.codec import TxMessage
from ecu_runtime.can.contract import load_contract
from ecu_runtime.control.from_calibration import speed_design_parameters
from ecu_runtime.runtime.app import build_runtime
from ecu_runtime.runtime.clock import RealTimeClock
from ecu_runtime.runtime.timing import TimingSummary
from ecu_runtime.xcp.calibration_service import (
    CalibrationService,
    Designer,
    ProcessDesigner,
    design_checked_table,
)
from ecu_runtime.xcp.can_transport import XcpCanTransport
from ecu_runtime.xcp.client import CalibrationClient
from ecu_runtime.xcp.layout import CalibrationLayout
from ecu_runtime.xcp.mailbox import CalibrationMailbox
from ecu_runtime.xcp.measurements import measurement_registry
from ecu_runtime.xcp.persistence import AuditLog, CalibrationStore
from ecu_runtime.xcp.protocol import EVENT_STEP, XcpSlave, slave_identity
from ecu_runtime.xcp.runtime_hook import attach_xcp
from ecu_runtime.xcp.security import SeedKeyGuard
from ecu_runtime.xcp.traffic import TrafficReport, calibration_traffic

ROOT = Path(__file__).resolve().parents[1]
SECRET = bytes(range(32))
DB = load_contract()
LAMBDA = "references.open_loop_lambda"
_channels = itertools.count()


def fresh_weight(k: int) -> float:
    """A control weight R not used before in this run (the service caches recent designs)."""
    return 80.0 + 0.01 * k


FRESH_WEIGHTS = tuple(fresh_weight(k) for k in range(10_000))


def part_1(cal: Calibration, count: int, directory: Path) -> None:
    layout = CalibrationLayout.from_calibration(cal)
    registry = measurement_registry(layout, DB)
    service = CalibrationService(
        cal,
        cal,
        layout,
        CalibrationMailbox(),
        CalibrationStore(directory / "p1.toml"),
        AuditLog(directory / "p1.jsonl"),
    )
    slave = XcpSlave(layout, service, registry, SeedKeyGuard(SECRET), peer="bench")
    channel = f"bench-xcp-{next(_channels)}"
    bus = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()
    server = threading.Thread(target=XcpCanTransport(slave, bus).serve, args=(stop,), daemon=True)
    server.start()
    identity = slave_identity(layout, registry)
    alpha = registry.measurements[0].address
    lam = layout.by_path[LAMBDA].address
    gain_r = layout.by_path["lqg.R"].address
    clock = time.perf_counter
    try:
        with CalibrationClient(layout, identity, "virtual", channel, secret=SECRET) as client:
            x = client.master

            def timed(call, n: int) -> list[int]:
                samples = []
                for k in range(n):
                    started = clock()
                    call(k)
                    samples.append(int((clock() - started) * 1e9))
                return samples

            timed(lambda k: x.shortUpload(4, alpha), 50)  # warm-up
            print(f"Part 1: slave in a thread of its own, pyxcp master, virtual bus (n={count})")
            report("SHORT_UPLOAD 4 B", timed(lambda k: x.shortUpload(4, alpha), count))
            report("SET_MTA + UPLOAD 8 B", timed(lambda k: (x.setMta(lam), x.upload(8)), count))
            values = (1.25, 1.3)
            report(
                "DOWNLOAD 8 B (validate, persist)",
                timed(lambda k: x.push(lam, 0, struct.pack("<d", values[k % 2])), count),
            )
            # A new weight every time: the service reuses recent designs, a repeated value is no redesign.
            report(
                "DOWNLOAD 8 B (+ gain redesign)",
                timed(lambda k: x.push(gain_r, 0, struct.pack("<d", fresh_weight(k))), max(count // 25, 10)),
            )
    finally:
        stop.set()
        server.join()
        service.close()
        bus.shutdown()


class SensorFeed(threading.Thread):
    """ENGINE_SPEED, MAF, LAMBDA every 10 ms and LNT_REGEN_REQUEST every 100 ms, in real time."""

    def __init__(self, bus: can.BusABC, stop: threading.Event) -> None:
        super().__init__(daemon=True)
        self.bus, self.stop = bus, stop
        self.tx = {
            n: TxMessage(DB.get_message_by_name(n))
            for n in ("ENGINE_SPEED", "MAF", "LAMBDA", "LNT_REGEN_REQUEST")
        }

    def run(self) -> None:
        next_send = time.monotonic()
        for k in itertools.count():
            if self.stop.is_set():
                return
            self.bus.send(self.tx["ENGINE_SPEED"].frame({"EngineSpeed": 1500.0}))
            self.bus.send(self.tx["MAF"].frame({"AirMassFlow": 5.0}))
            self.bus.send(self.tx["LAMBDA"].frame({"SensorState": "OK", "Lambda": 1.3}))
            if k % 10 == 0:
                self.bus.send(
                    self.tx["LNT_REGEN_REQUEST"].frame(
                        {"RegenRequest": 0, "TargetLambda": 1.0, "NoxStorage": 0}
                    )
                )
            next_send += 0.010
            self.stop.wait(max(0.0, next_send - time.monotonic()))


class CountDaq(DaqOnlinePolicy):
    def __init__(self, daq_lists: list) -> None:
        super().__init__(daq_lists, logger=logging.getLogger("pyxcp.daq"))
        self.rows = 0

    def on_daq_list(self, daq_list: int, timestamp0: int, timestamp1: int, payload: list) -> None:
        self.rows += 1


def realtime_run(
    cal: Calibration,
    seconds: float,
    directory: Path,
    write_path: str | None,
    values: tuple[float, ...] = (),
    designer: Designer = design_checked_table,
) -> tuple[TimingSummary, TrafficReport | None, int]:
    """One real-time run; with ``write_path`` a master reads every 25 ms, writes every 250 ms, DAQs α̂."""
    channel = f"bench-rt-{next(_channels)}"
    ecu_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    feed_bus = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()
    feed = SensorFeed(feed_bus, stop)
    runtime = build_runtime(cal, ecu_bus, RealTimeClock(), DB)
    store = CalibrationStore(directory / f"{channel}.toml")
    xcp = attach_xcp(
        runtime, cal, cal, ecu_bus, SECRET, store, AuditLog(directory / f"{channel}.jsonl"), designer=designer
    )
    traffic: dict[str, object] = {}
    feed.start()
    runtime.executive.run(duration_s=1.0)  # warm-up: λ valid, OPEN_LOOP
    runtime.deadlines.__init__()  # measure from here
    if write_path is not None:
        alpha = xcp.registry.measurements[0]
        daq = DaqList("afr", EVENT_STEP, False, True, [("alpha_hat", alpha.address, 0, "F32")], 0, 1)
        policy = CountDaq([daq])
        identity = xcp.slave.identity

        def master() -> None:
            client = CalibrationClient(xcp.layout, identity, "virtual", channel, secret=SECRET, policy=policy)
            with client:
                policy.setup()
                policy.start()
                traffic["report"] = calibration_traffic(client, stop, alpha.address, write_path, values)
                policy.stop()

        thread = threading.Thread(target=master, daemon=True)
        thread.start()
        traffic["thread"] = thread
    timing = runtime.executive.run(duration_s=seconds)
    stop.set()
    runtime.executive.run(duration_s=1.0)  # not measured: the master says DISCONNECT
    if "thread" in traffic:
        traffic["thread"].join(timeout=10)  # type: ignore[attr-defined]
    feed.join()
    xcp.close()
    for bus in (ecu_bus, feed_bus):
        bus.shutdown()
    rows = policy.rows if write_path is not None else 0
    return timing, traffic.get("report"), rows  # type: ignore[return-value]


def print_timing(name: str, t: TimingSummary) -> None:
    print(
        f"{name:<44} lateness p50 {t.lateness_p50_ms:6.3f} ms  p99 {t.lateness_p99_ms:6.3f} ms  "
        f"max {t.lateness_max_ms:6.3f} ms | step p50 {t.execution_p50_us:7.1f} µs  "
        f"p99 {t.execution_p99_us:7.1f} µs  max {t.execution_max_us:8.1f} µs | "
        f"overruns {t.overruns}  (n={t.steps})"
    )


def part_2(cal: Calibration, seconds: float, rounds: int, directory: Path) -> None:
    print(f"\nPart 2: the runtime in real time, {seconds:.0f} s per run (release lateness, step execution)")
    process = ProcessDesigner()
    try:
        process(speed_design_parameters(cal))  # spawn the child and import before measuring
        runs = [
            ("no XCP traffic", None, (), design_checked_table),
            ("reads 40/s + writes 4/s + DAQ α̂ (no redesign)", LAMBDA, (1.25, 1.3), design_checked_table),
            ("the same, writes of lqg.R (design in a thread)", "lqg.R", FRESH_WEIGHTS, design_checked_table),
            ("the same, writes of lqg.R (design in a process)", "lqg.R", FRESH_WEIGHTS, process),
        ]
        for round_number in range(1, rounds + 1):
            print(f"round {round_number}, load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
            for name, path, values, designer in runs:
                timing, traffic, rows = realtime_run(cal, seconds, directory, path, values, designer)
                print_timing(name, timing)
                if traffic is not None:
                    print_traffic(traffic, rows)
    finally:
        process.close()


def print_traffic(traffic: TrafficReport, daq_rows: int) -> None:
    reads, writes = traffic.read_s, traffic.write_s
    print(
        f"{'':<44} SHORT_UPLOAD median {statistics.median(reads) * 1e3:6.2f} ms  "
        f"p99 {sorted(reads)[int(0.99 * (len(reads) - 1))] * 1e3:6.2f} ms (n={len(reads)}) | "
        f"write median {statistics.median(writes) * 1e3:6.2f} ms  max {max(writes) * 1e3:6.2f} ms "
        f"(n={len(writes)}) | DAQ rows {daq_rows} | errors {len(traffic.errors)}"
    )


def designs_run(cal: Calibration, seconds: float, designer: Designer | None) -> TimingSummary:
    """The runtime in real time while the calibration service redesigns the gains every 250 ms
    (``designer`` None: no writes at all). No master: only the design's cost is in the figures."""
    channel = f"bench-design-{next(_channels)}"
    ecu_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    feed_bus = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()
    feed = SensorFeed(feed_bus, stop)
    feed.start()
    runtime = build_runtime(cal, ecu_bus, RealTimeClock(), DB)
    xcp = attach_xcp(
        runtime, cal, cal, ecu_bus, SECRET, None, None, designer=designer or design_checked_table
    )
    runtime.executive.run(duration_s=1.0)
    runtime.deadlines.__init__()

    def writer() -> None:
        for k in itertools.count():
            if stop.is_set() or designer is None:
                return
            xcp.service.submit_updates({"lqg.R": fresh_weight(k)}, "bench").result()
            stop.wait(0.25)

    thread = threading.Thread(target=writer, daemon=True)
    thread.start()
    timing = runtime.executive.run(duration_s=seconds)
    stop.set()
    thread.join()
    feed.join()
    xcp.close()
    for bus in (ecu_bus, feed_bus):
        bus.shutdown()
    return timing


def part_3(cal: Calibration, seconds: float, rounds: int) -> None:
    print(f"\nPart 3: gain redesigns every 250 ms without a master, {seconds:.0f} s per run")
    process = ProcessDesigner()
    try:
        process(speed_design_parameters(cal))
        runs = [
            ("no redesigns", None),
            ("redesigns in a thread", design_checked_table),
            ("redesigns in a process", process),
        ]
        for round_number in range(1, rounds + 1):
            print(f"round {round_number}, load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
            for name, designer in runs:
                print_timing(name, designs_run(cal, seconds, designer))
    finally:
        process.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calibration", default=str(ROOT / "calibrations" / "lean_burn_e85.toml"))
    parser.add_argument("--count", type=int, default=500, help="round trips per command in part 1")
    parser.add_argument("--seconds", type=float, default=15.0, help="length of each real-time run in part 2")
    parser.add_argument("--rounds", type=int, default=1, help="repeat the part 2 runs (interleaved)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    logging.getLogger("pyxcp").setLevel(logging.ERROR)
    cal = load_calibration(args.calibration)
    with tempfile.TemporaryDirectory() as directory:
        part_1(cal, args.count, Path(directory))
        part_2(cal, args.seconds, args.rounds, Path(directory))
        part_3(cal, args.seconds, args.rounds)


if __name__ == "__main__":
    limit_blas_threads()  # as the commands that design gains do
    main()
