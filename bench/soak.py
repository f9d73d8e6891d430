"""Soak: `run_service` in real time against the virtual engine for M minutes; prints RSS at start
and end and its growth per hour after the first minute, exceptions, deadline misses, overruns and
lateness p50/p99/max (also of the run's first and last tenth, to compare), and whether the
requirement (RSS growth <= 2 MB/h, 0 exceptions) is met. What runs and how it is measured:
`campaigns/soak.py`. Exit status 1 if the requirement is not met.

Run: python bench/soak.py [--minutes M] [--seed N] [--calibration FILE]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from campaigns.soak import SHIPPED, report_lines, run_soak
from ecu_runtime import limit_blas_threads


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0, help="length of the run (default 30)")
    parser.add_argument("--seed", type=int, default=1, help="the engine's noise seed (default 1)")
    parser.add_argument("--calibration", type=Path, default=SHIPPED, help="calibration TOML file")
    args = parser.parse_args(argv)
    if args.minutes <= 0:
        print("soak: --minutes must be > 0", file=sys.stderr)
        return 2
    report = run_soak(args.minutes, args.calibration, args.seed)
    for line in report_lines(report):
        print(line)
    return 0 if report.met else 1


if __name__ == "__main__":
    limit_blas_threads()  # as the commands that design gains do
    sys.exit(main())
