"""Power loss during calibration writes: SIGKILLs at random points of persisted writes, each
restart judged (campaigns/power_loss/writes.py).

A writer process starts as `ecu-runtime run` does (the persisted working calibration, else
`.prev`, else the shipped one) and writes one validated, persisted, audited change after another
until it is killed; the next writer is the restart. Beyond what a SIGKILL does, a power cut's
effects are injected at random: an audit line cut short (`--torn`), a damaged working file, now
and then both files (`--damage`). A share of the kills (`--aimed`) falls exactly just before or
just after a write's rename, whatever the machine's fsync time. After every restart the
calibration must be the old or the new value, never corrupt, never silently the shipped one; the
audit log must parse, every write in force must have its accepted line (at the time, or resolved
at start when the kill fell between its pending and outcome lines) and none that never took
effect may have one.

With `--ecu-run` the victims are real `ecu-runtime run` processes on `--interface`/`--channel`
(SocketCAN: the VM suite's vcan0, or a vcan box), each taking XCP writes from a master on the bus
and killed with its process group during one (campaigns/power_loss/ecu_processes.py).

Run: python bench/power_loss.py [--kills 200] [--seed 1] [--torn 0.1] [--damage 0.05] [--aimed 0.1] [--json]
     python bench/power_loss.py --ecu-run [--kills 20] [--interface socketcan] [--channel vcan0]
Exit status 1 if any invariant was violated.
"""

from __future__ import annotations

import argparse
import datetime
import json
import logging
import sys
import tempfile
from pathlib import Path

import numpy as np

from campaigns.power_loss.ecu_processes import process_campaign
from campaigns.power_loss.writes import Injection, PowerLossReport, power_loss_campaign
from ecu_runtime import limit_blas_threads

ROOT = Path(__file__).resolve().parents[1]
OUTCOMES = ("old", "new", "refused-with-message", "corrupt", "default")


def summary(report: PowerLossReport, victim: str) -> dict[str, object]:
    writes_ms = np.asarray(report.write_times_s or [np.nan]) * 1e3
    return {
        "victim": victim,
        "kills": report.kills,
        "seconds": round(report.seconds, 1),
        "outcomes": {name: report.outcomes[name] for name in OUTCOMES},
        "kill_points": dict(report.kill_points.most_common()),
        "injected": dict(report.injected.most_common()),
        "write_ms": {
            "median": round(float(np.median(writes_ms)), 2),
            "p99": round(float(np.percentile(writes_ms, 99)), 2),
            "max": round(float(writes_ms.max()), 2),
            "n": len(report.write_times_s),
        },
        "audit_lines_parsed": report.audit_lines,
        "audit_lines_skipped": report.audit_skipped,
        "audit_lines_cut_by_kills": report.audit_cut_by_kills,
        "audit_outcomes": dict(report.audit_outcomes.most_common()),
        "temporaries_left": report.leftover_temporaries,
        "violations": dict(report.violations),
        "examples": report.violations.examples,
    }


def print_summary(s: dict) -> None:
    outcomes = ", ".join(f"{name} {count}" for name, count in s["outcomes"].items())
    w = s["write_ms"]
    print(f"{s['kills']} SIGKILLs of {s['victim']} at random points of its writes, in {s['seconds']} s")
    print(f"  outcomes after restart: {outcomes} (corrupt and default required 0)")
    print("  kill points: " + ", ".join(f"{k} {n}" for k, n in s["kill_points"].items()))
    print(
        "  power-cut effects injected: " + (", ".join(f"{k} {n}" for k, n in s["injected"].items()) or "none")
    )
    print(
        f"  writes answered (validate, persist, audit): median {w['median']} ms, p99 {w['p99']} ms, "
        f"max {w['max']} ms "
        f"(n={w['n']})"
    )
    print(
        f"  audit log: {s['audit_lines_parsed']} lines parsed, {s['audit_lines_skipped']} skipped and "
        f"reported (the fragments injected, and {s['audit_lines_cut_by_kills']} appends a kill cut short); "
        f"temporaries left {s['temporaries_left']}"
    )
    print("  audit outcomes: " + ", ".join(f"{k} {n}" for k, n in s["audit_outcomes"].items()))
    print(f"  violations: {sum(s['violations'].values())} (required 0)")
    for kind, examples in s["examples"].items():
        print(f"    {kind}: {s['violations'][kind]}, e.g. {examples[0]}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calibration", type=Path, default=ROOT / "calibrations" / "lean_burn_e85.toml")
    parser.add_argument("--kills", type=int, help="default 200, with --ecu-run 20")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--torn", type=float, default=0.1, help="share of kills that leave an audit fragment")
    parser.add_argument("--damage", type=float, default=0.05, help="share of kills that damage the file")
    parser.add_argument(
        "--aimed",
        type=float,
        default=0.1,
        help="share of kills aimed at one side of a rename (not with --ecu-run)",
    )
    parser.add_argument(
        "--dir", type=Path, help="keep the writers' files here (default: a temporary directory)"
    )
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    parser.add_argument(
        "--ecu-run", action="store_true", help="kill real `ecu-runtime run` processes (SocketCAN)"
    )
    parser.add_argument("--interface", default="socketcan", help="with --ecu-run")
    parser.add_argument("--channel", default="vcan0", help="with --ecu-run")
    args = parser.parse_args()
    logging.basicConfig(level=logging.CRITICAL)
    injection = Injection(args.torn, args.damage)
    with tempfile.TemporaryDirectory(prefix="power-loss-") as scratch:
        directory = args.dir if args.dir is not None else Path(scratch)
        directory.mkdir(parents=True, exist_ok=True)
        if args.ecu_run:
            kills, victim = args.kills or 20, "an `ecu-runtime run` process taking XCP writes"
            report = process_campaign(
                args.calibration, kills, args.seed, directory, args.interface, args.channel, injection
            )
        else:
            kills, victim = args.kills or 200, "a writer process"
            report = power_loss_campaign(args.calibration, kills, args.seed, directory, injection, args.aimed)
    figures = summary(report, victim)
    if args.json:
        print(json.dumps(figures))
    else:
        print(f"{datetime.date.today()}: python bench/power_loss.py {' '.join(sys.argv[1:])}")
        print_summary(figures)
    return 1 if report.violations else 0


if __name__ == "__main__":
    limit_blas_threads()  # as the commands that design gains do
    sys.exit(main())
