"""Batch throughput on 1 and 2 Dask workers, in one run: the same sims of fuel-switch-step and
replays of a 10-minute log, runs per second on each cluster and their ratio (required: >= 1.7x on
2 cores), the scheduler's overhead per task against the task's own time, and what 10^5
ten-minute logs take on a cluster of K cores at the measured rate per core.

Each cluster is a `LocalCluster` of single-threaded worker processes on 127.0.0.1, started and
warmed (every worker imports the runtime once) before the clock starts, so the figures are of
the batch, not of interpreter start-up; the batches go through `run_batch` as `batch sim` and
`batch replay` send them. Run it on an otherwise idle machine: a second job on a 2-core machine
takes the second worker's core.

Run: python bench/batch_scaling.py [--sims 40] [--replays 40] [--workers 1,2]
"""

from __future__ import annotations

import argparse
import datetime
import os
import statistics
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from replay_speed import make_log

from ecu_runtime import limit_blas_threads
from ecu_runtime.batch.engine import Task, run_batch
from ecu_runtime.batch.replay_task import replay_args
from ecu_runtime.batch.sim_task import sim_tasks
from ecu_runtime.calibration import load_calibration
from ecu_runtime.cli.sim_cmd import DEFAULT_CALIBRATION

LOGS = 100_000
CLUSTER_CORES = (2, 16, 64, 256, 1024)


@dataclass(frozen=True)
class Measured:
    kind: str
    workers: int
    runs: int
    wall_s: float
    task_s: list[float]

    @property
    def per_s(self) -> float:
        return self.runs / self.wall_s

    @property
    def overhead_s(self) -> float:
        """Worker time per task not spent in the task: scheduling, transfer, the row's write."""
        return (self.workers * self.wall_s - sum(self.task_s)) / self.runs


def warm() -> None:
    """Run in every worker before the clock starts: the imports a first task would pay."""
    import ecu_runtime.batch.replay_task  # noqa: PLC0415
    import ecu_runtime.batch.sim_task  # noqa: PLC0415
    import ecu_runtime.simulation.lockstep  # noqa: F401, PLC0415


def measure(kind: str, tasks: list[Task], workers: int, scratch: Path) -> Measured:
    from distributed import Client, LocalCluster  # noqa: PLC0415

    with (
        LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",
        ) as cluster,
        Client(cluster) as client,
    ):
        client.run(warm)
        out = scratch / f"{kind}-{workers}"
        started = time.perf_counter()
        rows = run_batch(tasks, out, scheduler=cluster.scheduler_address, progress=False)
        wall = time.perf_counter() - started
    errors = [row["error"] for row in rows if row["error"] is not None]
    if errors:
        raise SystemExit(f"{kind}: {len(errors)} runs failed, e.g. {errors[0]}")
    return Measured(kind, workers, len(rows), wall, [float(row["seconds"]) for row in rows])


def report(results: list[Measured]) -> None:
    for m in results:
        q = statistics.quantiles(m.task_s, n=20)
        print(
            f"  {m.kind:7} {m.workers} worker{'s' if m.workers > 1 else ' '}  {m.runs} runs in "
            f"{m.wall_s:6.1f} s  {m.per_s:.3f} runs/s  task median {statistics.median(m.task_s):.2f} s "
            f"p95 {q[18]:.2f} s  overhead {m.overhead_s * 1e3:.0f} ms/task "
            f"({m.overhead_s / statistics.median(m.task_s) * 100:.1f} % of the task)"
        )
    for kind in dict.fromkeys(m.kind for m in results):
        by_workers = {m.workers: m for m in results if m.kind == kind}
        if 1 in by_workers and len(by_workers) > 1:
            most = max(by_workers)
            ratio = by_workers[most].per_s / by_workers[1].per_s
            print(f"  {kind}: {most} workers / 1 worker = {ratio:.2f}x (required >= 1.7x on 2 cores)")


def project(replays: list[Measured]) -> None:
    best = max(replays, key=lambda m: m.workers)
    per_core = best.per_s / best.workers
    print(
        f"  {LOGS:,} ten-minute logs at {per_core:.3f} logs/s per core (measured on {best.workers} workers):"
    )
    for cores in CLUSTER_CORES:
        hours = LOGS / (per_core * cores) / 3600
        print(f"    {cores:5} cores: {hours:8.1f} h")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sims", type=int, default=40, help="fuel-switch-step runs (seeds 1..N)")
    parser.add_argument("--replays", type=int, default=40, help="replays of one 10-minute log")
    parser.add_argument("--workers", default="1,2", help="cluster sizes, comma-separated")
    args = parser.parse_args()
    sizes = [int(w) for w in args.workers.split(",")]
    print(
        f"{datetime.date.today()}: python bench/batch_scaling.py --sims {args.sims} --replays {args.replays}"
        f" --workers {args.workers} ({os.cpu_count()} cores)"
    )
    cal_path = Path(DEFAULT_CALIBRATION)
    cal = load_calibration(cal_path)
    sims, _ = sim_tasks(["fuel-switch-step"], cal_path, [], list(range(1, args.sims + 1)))
    with tempfile.TemporaryDirectory(prefix="batch-scaling-") as tmp:
        scratch = Path(tmp)
        log = make_log(cal, scratch)
        replays = [
            Task(f"replay {i}", "ecu_runtime.batch.replay_task:replay_row", replay_args(log, cal))
            for i in range(args.replays)
        ]
        results = [measure(kind, tasks, w, scratch) for kind, tasks in (("sim", sims), ("replay", replays))
                   for w in sizes if tasks]  # fmt: skip
    report(results)
    project([m for m in results if m.kind == "replay"])


if __name__ == "__main__":
    limit_blas_threads()
    main()
