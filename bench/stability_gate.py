"""The robust-stability gate of calibration writes: how long the check takes, and what it costs the
25 ms loop while it runs.

Part 1: `analysis.gate.certify` of the shipped calibration in the design process (`ProcessDesigner`,
as `ecu-runtime run` runs it): cold (the first check of a freshly spawned child: cvxpy import and
problem compilation included) and warm (the same child again), median and max of N runs each; then,
warm, a calibration whose breakpoints need the full (3.55)-(3.56) search (α̂ down to 0.23 at
b = 0.5) and one the gate refuses (the same at b = 1). Requirement: the shipped check within 5 s.

Part 2: the runtime in real time with XCP attached (bench/xcp_roundtrip.py's part 3 run: RealTimeClock,
a sensor feed thread), `--seconds` per run, without writes and with writes of lqg.R through the
calibration service, each a new value, so each one redesigns the table and runs the gate in the
design process, the next 250 ms after the last one's answer: the checks run back to back but for
those pauses. The same writes with the gate answered from a stored verdict (as for a cached one)
separate the gate's cost from the design's; the run without writes while the design process
certifies the shipped calibration back to back (asked from a thread of the bench) is the gate's
cost alone. Interleaved for `--rounds`: release lateness p50/p99/max and step execution.
Requirement: lateness p99 unchanged. `--rt-priority N` runs the loop under SCHED_FIFO, as
`ecu-runtime run --rt-priority N` does (the design process, spawned before, stays an ordinary task).

Run: python bench/stability_gate.py [--runs N] [--seconds S] [--rounds R] [--rt-priority N]
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import threading
import time
from pathlib import Path

from xcp_roundtrip import designs_run, print_timing

from ecu_runtime import limit_blas_threads
from ecu_runtime.analysis.gate import GateParameters, GateVerdict, gate_parameters
from ecu_runtime.calibration import Calibration, load_calibration, with_updates
from ecu_runtime.control.gain_table import GainTable
from ecu_runtime.runtime.timing import TimingSummary
from ecu_runtime.service.realtime_setup import apply_fifo_priority
from ecu_runtime.xcp.calibration_service import ProcessDesigner, design_checked_table

ROOT = Path(__file__).resolve().parents[1]
WIDE_ALPHA = {"adaptation.alpha_min": 0.23}


def timed_check(designer: ProcessDesigner, params: GateParameters, table: GainTable) -> tuple[float, str]:
    started = time.perf_counter()
    verdict = designer.certify(params, table)
    return time.perf_counter() - started, verdict.reason


def print_times(name: str, seconds: list[float], reason: str) -> None:
    print(
        f"{name:<46} median {statistics.median(seconds):6.2f} s  max {max(seconds):6.2f} s  "
        f"(n={len(seconds)})\n{'':<46} {reason}"
    )


def part_1(cal: Calibration, runs: int) -> None:
    print(f"Part 1: the check in the design process, load average {load()}")
    params = gate_parameters(cal)
    table = design_checked_table(params.design)
    cold, warm = [], []
    reason = ""
    for _ in range(runs):
        designer = ProcessDesigner()
        try:
            designer(params.design)  # the child is up, with NumPy and SciPy: what `run` has at a write
            elapsed, reason = timed_check(designer, params, table)
            cold.append(elapsed)
            warm += [timed_check(designer, params, table)[0] for _ in range(runs)]
        finally:
            designer.close()
    print_times("shipped calibration, cold child", cold, reason)
    print_times("shipped calibration, warm", warm, reason)
    designer = ProcessDesigner()
    try:
        designer(params.design)
        timed_check(designer, params, table)  # warm
        for name, updates in (
            ("α̂ ≥ 0.23 at b = 0.5 (full LMI solves), warm", {**WIDE_ALPHA, "adaptation.rate_bound": 0.5}),
            ("α̂ ≥ 0.23 at b = 1 (refused), warm", WIDE_ALPHA),
        ):
            wide = gate_parameters(with_updates(cal, updates))
            results = [timed_check(designer, wide, table) for _ in range(runs)]
            print_times(name, [t for t, _ in results], results[-1][1])
    finally:
        designer.close()


class CountingDesigner(ProcessDesigner):
    """The design process, counting the gate checks the calibration service asks it for; with
    `checking` False it answers them with `stored`, as the service does for a verdict it has cached,
    so a run measures the design alone."""

    def __init__(self) -> None:
        super().__init__()
        self.checks = 0
        self.checking = True
        self.stored: GateVerdict | None = None

    def certify(self, params: GateParameters, table: GainTable) -> GateVerdict:
        self.checks += 1
        if not self.checking and self.stored is not None:
            return self.stored
        return super().certify(params, table)


def with_checks_back_to_back(designer: CountingDesigner, cal: Calibration, seconds: float) -> TimingSummary:
    """`designs_run` without writes while a thread has the design process certify `cal` back to back."""
    params = gate_parameters(cal)
    table = design_checked_table(params.design)  # not sent: the design process certifies its own
    stop = threading.Event()

    def checking() -> None:
        while not stop.is_set():
            designer.certify(params, table)

    thread = threading.Thread(target=checking, daemon=True)
    thread.start()
    try:
        return designs_run(cal, seconds, None)
    finally:
        stop.set()
        thread.join()


def part_2(cal: Calibration, seconds: float, rounds: int, rt_priority: int | None) -> None:
    print(f"\nPart 2: the runtime in real time, {seconds:.0f} s per run")
    designer = CountingDesigner()
    params = gate_parameters(cal)
    try:
        designer.stored = designer.certify(params, designer(params.design))  # spawn, import, compile
        if rt_priority is not None:  # after the spawn, as `run` applies it
            print(f"loop: {apply_fifo_priority(rt_priority).detail}")
        for round_number in range(1, rounds + 1):
            print(f"round {round_number}, load average {load()}")
            print_timing("no writes", designs_run(cal, seconds, None))
            before = designer.checks
            timing = with_checks_back_to_back(designer, cal, seconds)
            print_timing(f"no writes, gate checks back to back: {designer.checks - before}", timing)
            for checking, name in ((False, "design only (verdict stored)"), (True, "design + gate check")):
                designer.checking, before = checking, designer.checks
                timing = designs_run(cal, seconds, designer)
                print_timing(f"lqg.R writes, {name}: {designer.checks - before}", timing)
    finally:
        designer.close()


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calibration", default=str(ROOT / "calibrations" / "lean_burn_e85.toml"))
    parser.add_argument("--runs", type=int, default=5, help="checks per figure of part 1 (cold: children)")
    parser.add_argument("--seconds", type=float, default=20.0, help="length of each real-time run")
    parser.add_argument("--rounds", type=int, default=2, help="repeat the part 2 runs (interleaved)")
    parser.add_argument("--rt-priority", type=int, metavar="N", help="the loop under SCHED_FIFO N in part 2")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    cal = load_calibration(args.calibration)
    part_1(cal, args.runs)
    part_2(cal, args.seconds, args.rounds, args.rt_priority)


if __name__ == "__main__":
    limit_blas_threads()  # as the commands that design gains do
    main()
