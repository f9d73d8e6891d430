"""XCP fuzzing campaign: hostile command packets against the slave, what they cost the 25 ms loop,
and how fast seed & key can be guessed.

Part 1 (campaigns/xcp/fuzz.py): `--ctos` random and malformed packets against the slave in process,
over a real calibration service (validation, design, fsync'd persistence, audit log): every
command code with random lengths and fields, edge values, commands out of sequence, DOWNLOAD_NEXT
without a start, the MTA at and past every end, DAQ lists set up wrongly, floods while a write is
validated. Every answer and every change of the calibration is judged; the first violating input
is saved (minimised) to `--trace`.

Part 2 (campaigns/xcp/lateness.py): the runtime in real time with XCP on its bus, quiet phases and
phases with a flood of the same packets at a saturated bus's rate, alternating in one run: release
lateness with and without the flood.

Part 3 (campaigns/xcp/brute_force.py): reconnect, seed, wrong key, as fast as the slave allows, on
a simulated 500 kbit/s bus for `--brute-minutes` (with the back-off, and for a minute without it
for comparison), then for `--brute-seconds` on the wall clock over python-can's virtual bus.

Run: python bench/fuzz_xcp.py [--ctos 100000] [--seed 1] [--seconds 10] [--rounds 3]
Exit status 1 if any invariant was violated.
"""

from __future__ import annotations

import argparse
import datetime
import logging
import os
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

from campaigns.xcp.brute_force import BruteForceReport, real_time_brute_force, simulated_brute_force
from campaigns.xcp.fuzz import run_campaign
from campaigns.xcp.judge import FuzzReport
from campaigns.xcp.lateness import SATURATED_BUS_CTOS_PER_S, LatenessReport, lateness_campaign
from ecu_runtime import limit_blas_threads
from ecu_runtime.calibration import load_calibration
from ecu_runtime.runtime.timing import TimingSummary

ROOT = Path(__file__).resolve().parents[1]


def print_fuzz(report: FuzzReport) -> None:
    print(f"Part 1: {report.ctos} CTOs in {report.seconds:.1f} s ({report.ctos / report.seconds:.0f} CTOs/s)")
    print("  episodes: " + ", ".join(f"{k} {n}" for k, n in report.episodes.most_common()))
    print("  answers:")
    for kind, count in report.answers.most_common():
        print(f"    {kind:<42} {count:>8}")
    print(
        "  answers of deferred commands: " + ", ".join(f"{k} {n}" for k, n in report.deferred.most_common())
    )
    print(f"  exceptions: {report.exceptions} (required 0)")
    print(f"  calibration changes unexplained: {report.unexplained_changes} (required 0)")
    print(
        f"  calibration changes by valid unlocked writes: {report.accepted_changes}, ECU page switches "
        f"{report.page_switches}, handed to the 25 ms task {report.posted}, audit lines {report.audit_lines}"
    )
    print(f"  DTOs sampled: {report.dtos}")
    print(f"  violations: {report.violation_count} (required 0)")
    for kind, examples in report.violations.examples.items():
        print(f"    {kind}: {report.violations[kind]}, e.g. {examples[0]}")
    if report.trace is not None:
        print(f"  first violating input, minimised: {report.trace}")


def print_timing(name: str, t: TimingSummary) -> None:
    print(
        f"  {name:<12} lateness p50 {t.lateness_p50_ms:6.3f} ms  p99 {t.lateness_p99_ms:6.3f} ms  "
        f"max {t.lateness_max_ms:6.3f} ms | step p50 {t.execution_p50_us:6.0f} µs  p99 "
        f"{t.execution_p99_us:6.0f} µs | overruns {t.overruns}  (n={t.steps})"
    )


def print_lateness(report: LatenessReport, rate_hz: float) -> None:
    print(
        f"\nPart 2: the runtime in real time, {report.rounds} x ({report.seconds_per_phase:.0f} s quiet, "
        f"{report.seconds_per_phase:.0f} s flood of {rate_hz:.0f} CTOs/s), load average "
        f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
    print_timing("no flood", report.quiet)
    print_timing("flood", report.flood)
    print(
        f"  flood: {report.ctos} CTOs, answers "
        + ", ".join(f"{k} {n}" for k, n in report.answers.most_common())
    )
    print(
        f"  slave exceptions {report.slave_faults}, task faults {report.task_faults}, calibration changed "
        f"{report.calibration_changed}, persisted {report.persisted} (required 0, 0, False, False)"
    )


def print_brute_force(
    with_backoff: BruteForceReport, without: BruteForceReport, real: BruteForceReport
) -> None:
    minutes = with_backoff.per_minute()
    later = minutes[1:] or [0]
    print(f"\nPart 3: seed & key brute force, simulated 500 kbit/s bus, {len(minutes)} minutes")
    print(
        f"  with the back-off: {sum(minutes)} wrong keys checked; minute 1: {minutes[0]}, later minutes: "
        f"max {max(later)}, mean {statistics.mean(later):.2f} per minute; "
        f"seeds refused {with_backoff.refused_seeds}"
    )
    print(f"  without the back-off (same bus, 1 minute): {sum(without.per_minute())} attempts per minute")
    print(
        f"  wall clock, virtual bus, {real.seconds:.0f} s: {len(real.attempt_times_s)} attempts "
        f"(at {', '.join(f'{t:.1f}' for t in real.attempt_times_s[:12])} s)"
    )
    unlocked = with_backoff.unlocked + without.unlocked + real.unlocked
    print(f"  guesses that unlocked: {unlocked} (required 0)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calibration", type=Path, default=ROOT / "calibrations" / "lean_burn_e85.toml")
    parser.add_argument("--ctos", type=int, default=100_000, help="command packets of part 1")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--trace", type=Path, default=Path("xcp-fuzz-violation.jsonl"))
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each phase of part 2")
    parser.add_argument("--rounds", type=int, default=3, help="quiet + flood rounds of part 2")
    parser.add_argument("--rate", type=float, default=SATURATED_BUS_CTOS_PER_S, help="flood CTOs per second")
    parser.add_argument("--brute-minutes", type=float, default=60.0, help="simulated minutes of part 3")
    parser.add_argument("--brute-seconds", type=float, default=60.0, help="wall-clock seconds of part 3")
    args = parser.parse_args()
    logging.basicConfig(level=logging.CRITICAL)  # the slave logs every refusal it makes
    warnings.filterwarnings("ignore")  # SciPy's warnings on the designs of absurd parameters
    cal = load_calibration(args.calibration)
    print(f"{datetime.date.today()}: python bench/fuzz_xcp.py {' '.join(sys.argv[1:])}")
    with tempfile.TemporaryDirectory(prefix="fuzz-xcp-") as directory:
        work = Path(directory)
        started = time.perf_counter()
        fuzz = run_campaign(cal, args.ctos, args.seed, work, args.trace)
        print_fuzz(fuzz)
        lateness = lateness_campaign(cal, args.seconds, args.rounds, args.seed, work / "lateness", args.rate)
        print_lateness(lateness, args.rate)
        with_backoff = simulated_brute_force(cal, args.brute_minutes, True, work / "bf1", args.seed)
        without = simulated_brute_force(cal, 1.0, False, work / "bf2", args.seed)
        real = real_time_brute_force(cal, args.brute_seconds, work / "bf3", args.seed)
        print_brute_force(with_backoff, without, real)
    problems = lateness.violations
    if fuzz.violation_count:
        problems.append(f"{fuzz.violation_count} violations in part 1")
    if with_backoff.unlocked + without.unlocked + real.unlocked:
        problems.append("a guessed key unlocked")
    print(f"\n{'FAILED: ' + '; '.join(problems) if problems else 'every invariant held'}")
    print(f"total {time.perf_counter() - started:.0f} s")
    failed = bool(problems)
    return 1 if failed else 0


if __name__ == "__main__":
    limit_blas_threads()  # as the commands that design gains do
    sys.exit(main())
