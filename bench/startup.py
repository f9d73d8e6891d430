"""How long the command line takes to start: fresh processes, as a user or systemd starts them.

Measures, in rounds that interleave the commands (so a load on the machine falls on all of them
alike), the wall time of fresh processes of
  * `ecu-runtime --help`, `ecu-runtime --version` and each sub-command's `--help`: spawn to exit;
  * `ecu-runtime run` on python-can's in-process `virtual` interface with the shipped calibration
    to its first release: spawn to the `running` log line on its stderr. The service writes that
    line once the runtime is built (calibration, contract, gain table, XCP slave, real-time
    options), and without the SocketCAN input latch the executive's first release is at once
    after it. Spawn to exit of the same process (`--duration 0.05`: two releases, the safe last
    command and the summary) is printed beside it as an upper bound;
and, in the same rounds, the bare interpreter (`python -c pass`), the floor of every figure.
Each is `python -m ecu_runtime.cli.main` with this checkout first on PYTHONPATH (what the
console script runs); with `--baseline DIR`, a source tree of another version (`git archive REV |
tar -x -C DIR`) is measured the same way in the same rounds, for before/after figures from one
machine under one load. Prints the median and the worst of each against the limits (0.3 s for
help, 1 s for the first release); it never fails on them: timings depend on the machine.

Run: python bench/startup.py [--runs 5] [--baseline DIR]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from ecu_runtime.console.commands import COMMANDS

ROOT = Path(__file__).resolve().parents[1]
HELP_LIMIT_S = 0.3
RUN_LIMIT_S = 1.0
RUN_ARGS = (
    "run",
    "--interface",
    "virtual",
    "--channel",
    "startup-bench",
    "--calibration",
    str(ROOT / "calibrations" / "lean_burn_e85.toml"),
    "--duration",
    "0.05",
)
FIRST_RELEASE_LINE = '"event": "running"'


COMMAND = [sys.executable, "-m", "ecu_runtime.cli.main"]


def environment(tree: Path) -> dict[str, str]:
    """This process's environment with `tree` first on PYTHONPATH: its ecu_runtime is the one run."""
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(tree), os.environ.get("PYTHONPATH", "")])}


def time_to_exit(argv: list[str], env: dict[str, str] | None = None, cwd: Path = ROOT) -> float:
    """Spawn to exit; run in `cwd`, the tree measured (`-m` puts the working directory first)."""
    started = time.perf_counter()
    subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True, env=env, cwd=cwd)
    return time.perf_counter() - started


def time_to_first_release(argv: list[str], tree: Path) -> tuple[float, float]:
    """Spawn to the `running` line, and spawn to exit, of one `run` process of `tree`."""
    started = time.perf_counter()
    process = subprocess.Popen(
        argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=environment(tree), cwd=tree
    )
    assert process.stderr is not None
    running = None
    for line in process.stderr:
        if running is None and FIRST_RELEASE_LINE in line:
            running = time.perf_counter() - started
    status = process.wait()
    ended = time.perf_counter() - started
    if status != 0 or running is None:
        raise SystemExit(f"{' '.join(argv)}: exit status {status}, running line seen: {running is not None}")
    return running, ended


def report(name: str, samples: list[float], limit: float | None) -> None:
    median, worst = statistics.median(samples), max(samples)
    verdict = "" if limit is None else f"   limit {limit:.1f} s: " + ("met" if median <= limit else "NOT MET")
    print(f"{name:<50} median {median:6.3f} s   worst {worst:6.3f} s{verdict}")


Measure = tuple[Callable[[], float], float | None]
"""One fresh process's wall time, and its limit (None: context, not judged)."""


def measurements(tree: Path, label: str, with_version: bool) -> dict[str, Measure]:
    """Each help command of the checkout at `tree`, by name, with its limit."""
    env = environment(tree)
    argvs = [["--help"], *([["--version"]] if with_version else []), *[[c.name, "--help"] for c in COMMANDS]]
    return {
        f"{label}ecu-runtime {' '.join(a)}": (
            (lambda a=a: time_to_exit([*COMMAND, *a], env, tree)),
            HELP_LIMIT_S,
        )
        for a in argvs
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="fresh processes per command (5)")
    parser.add_argument("--baseline", type=Path, help="source tree of another version, measured alike")
    args = parser.parse_args()
    trees = {"": ROOT, **({"baseline: ": args.baseline.resolve()} if args.baseline else {})}
    measured: dict[str, Measure] = {
        "python -c pass (interpreter start)": (lambda: time_to_exit([sys.executable, "-c", "pass"]), None)
    }
    for label, tree in trees.items():
        measured |= measurements(tree, label, with_version=not label)
    samples: dict[str, list[float]] = {name: [] for name in measured}
    first_release: dict[str, list[float]] = {label: [] for label in trees}
    whole_run: dict[str, list[float]] = {label: [] for label in trees}
    for _ in range(args.runs):
        for name, (measure, _limit) in measured.items():
            samples[name].append(measure())
        for label, tree in trees.items():
            running, ended = time_to_first_release([*COMMAND, *RUN_ARGS], tree)
            first_release[label].append(running)
            whole_run[label].append(ended)
    print(f"{args.runs} fresh processes each, {' '.join(COMMAND)}; this checkout {ROOT}")
    if args.baseline:
        print(f"baseline: the tree at {args.baseline}")
    for name, (_measure, limit) in measured.items():
        report(name, samples[name], limit)
    for label in trees:
        report(f"{label}ecu-runtime run: first release (running line)", first_release[label], RUN_LIMIT_S)
        report(f"{label}ecu-runtime run --duration 0.05: exit", whole_run[label], None)


if __name__ == "__main__":
    main()
