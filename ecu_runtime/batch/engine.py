"""Run a batch of independent tasks on Dask and keep each task's row as it arrives.

A task is plain data (a stable key, a "module:function" name, a dict of arguments): the function
is resolved and the runtime built inside the worker, because the compiled classes do not pickle
and a remote worker shares no objects with the client. Its row goes to `out/rows.jsonl` the
moment it arrives, one fsynced line, so a batch that is interrupted or loses its client keeps
every finished run, and the same call again runs only what is missing. A task that raises gives
a row with the error and the batch goes on; a worker process that dies has its tasks run again
on another worker (distributed's allowed failures), and as rows are keyed, none is doubled.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib
import json
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path
from typing import IO, Any

ROWS = "rows.jsonl"
MANIFEST = "batch.json"
ALLOWED_WORKER_DEATHS = 3
"""How many worker processes one task may take down before its row gets a KilledWorker error
(distributed.scheduler.allowed-failures of the embedded cluster; an existing cluster's own
setting applies there)."""
RESERVED = ("key", "error", "worker", "seconds")
"""The row's own columns: a task function's result may not use these names."""
CONNECT_TIMEOUT = "10s"


class BatchError(ValueError):
    """A batch that cannot start (duplicate keys, an --out of another batch); one line."""


@dataclass(frozen=True)
class Task:
    key: str
    """Stable id of the run, unique in the batch: what resume recognises a finished run by."""
    function: str
    """"module:function", resolved in the worker; takes `args`, returns a dict of plain data."""
    args: dict[str, Any] = field(default_factory=dict)


def one_line(exc: BaseException) -> str:
    """`ValueError: message` on one line, however many lines the message had."""
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def resolve(function: str) -> Callable[[dict[str, Any]], dict[str, Any]]:
    module, sep, name = function.partition(":")
    if not sep or not module or not name:
        raise ValueError(f"{function!r}: expected module:function")
    return getattr(importlib.import_module(module), name)


@functools.cache
def _limit_blas_once() -> None:
    """One BLAS thread per worker: each worker process is one core's share (at task start,
    because a worker of an existing cluster runs no code of ours before it)."""
    from ecu_runtime import limit_blas_threads  # noqa: PLC0415 - numpy and scipy, in the worker

    limit_blas_threads()


def _worker_address() -> str:
    from distributed import get_worker  # noqa: PLC0415 - only where a worker runs the task

    try:
        return get_worker().address
    except ValueError:  # called outside a worker
        return f"pid {os.getpid()}"


def execute(function: str, args: dict[str, Any]) -> dict[str, Any]:
    """Run one task in the worker: its row without the key; never raises for the task's errors."""
    started = time.perf_counter()
    try:
        _limit_blas_once()
        result = json.loads(json.dumps(resolve(function)(args)))  # plain data, or say so here
        if not isinstance(result, dict):
            raise TypeError(f"{function} returned {type(result).__name__}, not a dict")
        clash = sorted(set(result) & set(RESERVED))
        if clash:
            raise ValueError(f"{function} returned the row's own column(s) {', '.join(clash)}")
        error = None
    except Exception as exc:
        result, error = {}, one_line(exc)
    return {"error": error, "worker": _worker_address(), "seconds": time.perf_counter() - started, **result}


def installed_version() -> str:
    return version("ecu-runtime")


def args_digest(task: Task) -> str:
    try:
        text = json.dumps(task.args, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise BatchError(f"task {task.key}: its args are not plain JSON data ({exc})") from None
    return hashlib.sha256(text.encode()).hexdigest()


def write_atomically(path: Path, text: str) -> None:
    """Write `text` under a temporary name beside `path`, then rename it into place."""
    partial = path.with_name(f".partial-{path.name}")
    partial.write_text(text, encoding="utf-8")
    partial.replace(path)


class RowStore:
    """`out/rows.jsonl` and the manifest `out/batch.json` of the tasks that ran there.

    The last row of a key wins, so a retried run's row supersedes its earlier error. A torn last
    line (the process killed in the middle of a write) is cut off before anything is appended."""

    def __init__(self, out: Path, tasks: Sequence[Task], resume: bool) -> None:
        self.out = out
        self._claim(tasks)
        self.path = out / ROWS
        self.rows: dict[str, dict[str, Any]] = self._read() if resume else {}
        self._file: IO[str] = self.path.open("a" if resume else "w", encoding="utf-8")

    def _claim(self, tasks: Sequence[Task]) -> None:
        """Refuse an --out that holds another batch, then record these tasks in its manifest.

        The same batch is one that shares runs with it, each with the same function and args:
        more seeds or values extend it; another scenario, calibration or grid is another batch."""
        wanted = {t.key: {"function": t.function, "args_sha256": args_digest(t)} for t in tasks}
        manifest = self.out / MANIFEST
        if self.out.exists() and not self.out.is_dir():
            raise BatchError(f"{self.out}: is not a directory")
        recorded: dict[str, Any] = {}
        if manifest.is_file():
            recorded = json.loads(manifest.read_text(encoding="utf-8"))["tasks"]
            if not recorded.keys() & wanted.keys():
                raise BatchError(
                    f"{self.out}: holds another batch (none of its {len(recorded)} runs is one of "
                    "these); choose a new --out"
                )
            differ = [key for key in wanted if key in recorded and recorded[key] != wanted[key]]
            if differ:
                raise BatchError(
                    f"{self.out}: holds another batch ({len(differ)} run(s) with other parameters, "
                    f"e.g. {differ[0]}); choose a new --out"
                )
        elif self.out.is_dir() and any(self.out.iterdir()):
            raise BatchError(f"{self.out}: is not empty and holds no batch; choose a new or empty --out")
        self.out.mkdir(parents=True, exist_ok=True)
        write_atomically(manifest, json.dumps({"tasks": {**recorded, **wanted}}, indent=1))

    def _read(self) -> dict[str, dict[str, Any]]:
        if not self.path.is_file():
            return {}
        data = self.path.read_bytes()
        complete = data.rfind(b"\n") + 1
        if complete < len(data):
            with self.path.open("r+b") as file:
                file.truncate(complete)
        rows: dict[str, dict[str, Any]] = {}
        for number, line in enumerate(data[:complete].decode("utf-8").splitlines(), 1):
            try:
                row = json.loads(line)
            except json.JSONDecodeError as exc:
                raise BatchError(f"{self.path}:{number}: not a row ({exc.msg}); remove the line") from None
            if not isinstance(row, dict) or not isinstance(row.get("key"), str) or "error" not in row:
                raise BatchError(f"{self.path}:{number}: not a row (no key and error); remove the line")
            rows[row["key"]] = row
        return rows

    def done(self, key: str) -> bool:
        row = self.rows.get(key)
        return row is not None and row["error"] is None

    def append(self, row: dict[str, Any]) -> None:
        self._file.write(json.dumps(row) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())
        self.rows[row["key"]] = row

    def close(self) -> None:
        self._file.close()


class Progress:
    """A bar on a terminal; otherwise a line at each tenth, which a log keeps readable."""

    def __init__(self, total: int, done: int, bar: bool, stream: IO[str]) -> None:
        self.total, self.done, self.bar, self.stream = total, done, bar, stream
        self._tenths = self._tenth()

    def _tenth(self) -> int:
        return 10 * self.done // self.total if self.total else 10

    def advance(self) -> None:
        self.done += 1
        if self.bar:
            filled = 30 * self.done // self.total
            end = "\n" if self.done == self.total else ""
            self._say(f"\r[{'#' * filled}{'.' * (30 - filled)}] {self.done}/{self.total}{end}", "")
        elif self._tenth() > self._tenths:
            self._tenths = self._tenth()
            self._say(f"batch: {self.done}/{self.total} runs ({100 * self.done // self.total} %)")

    def _say(self, text: str, end: str = "\n") -> None:
        print(text, end=end, file=self.stream, flush=True)


def check_cluster_arguments(scheduler: str | None, workers: int | None) -> None:
    """Refused before anything is written to the batch's directory."""
    if scheduler is not None and workers is not None:
        raise BatchError("--workers sizes the embedded cluster; an existing cluster has its own workers")
    if workers is not None and workers < 1:
        raise BatchError(f"--workers {workers}: needs at least one worker")


@contextlib.contextmanager
def connected(scheduler: str | None, workers: int | None) -> Iterator[Any]:
    """A client of the cluster at `scheduler`, or of an embedded LocalCluster on 127.0.0.1 with
    one single-threaded worker process per core (or `workers`): processes, not threads, because
    a run holds the GIL for its whole loop."""
    from distributed import Client, LocalCluster  # noqa: PLC0415 - the [batch] extra, when a batch runs

    check_cluster_arguments(scheduler, workers)
    if scheduler is not None:
        with Client(scheduler, timeout=CONNECT_TIMEOUT) as client:
            yield client
        return
    import dask  # noqa: PLC0415

    with dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_WORKER_DEATHS}):
        cluster = LocalCluster(
            n_workers=workers or os.cpu_count() or 1,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",
        )
    with cluster, Client(cluster) as client:
        yield client


def check_workers(client: Any, stream: IO[str]) -> None:
    """Refuse workers with another ecu-runtime than this client's; say where the dashboard is."""
    mine = installed_version()
    theirs: dict[str, str] = client.run(installed_version)
    wrong = [f"{address} has {v}" for address, v in sorted(theirs.items()) if v != mine]
    if wrong:
        raise BatchError(f"workers run another ecu-runtime than this client's {mine}: {', '.join(wrong)}")
    services = client.scheduler_info().get("services", {})
    dashboard = client.dashboard_link if "dashboard" in services else "none (the scheduler has no bokeh)"
    print(f"dask: {len(theirs)} workers at {client.scheduler.address}, dashboard {dashboard}", file=stream)


def run_batch(
    tasks: Sequence[Task],
    out: Path,
    scheduler: str | None = None,
    workers: int | None = None,
    resume: bool = True,
    progress: bool | None = None,
) -> list[dict[str, Any]]:
    """Run every task not yet done in `out` and return all rows in task order.

    A row is {"key", "error" (None or one line), "worker" (address), "seconds" (in the worker),
    **the function's result}; the task's args are not repeated in it. With `resume`, keys whose
    row in `out/rows.jsonl` has no error are skipped and errored ones run again; without it, the
    rows of earlier runs are discarded. `progress`: a bar (True), a line per 10 % (False), or a
    bar only on a terminal (None); progress goes to stderr."""
    keys = [task.key for task in tasks]
    if len(set(keys)) != len(keys):
        twice = next(key for key in keys if keys.count(key) > 1)
        raise BatchError(f"task key {twice!r} appears more than once; keys must be unique")
    check_cluster_arguments(scheduler, workers)
    stream = sys.stderr
    store = RowStore(out, tasks, resume)
    try:
        pending = [task for task in tasks if not store.done(task.key)]
        if len(pending) < len(tasks):
            print(f"batch: {len(tasks) - len(pending)} of {len(tasks)} runs already in {out}", file=stream)
        if pending:
            _run(pending, store, scheduler, workers, stream, len(tasks), progress)
    finally:
        store.close()
    return [store.rows[key] for key in keys]


def _run(
    pending: Sequence[Task],
    store: RowStore,
    scheduler: str | None,
    workers: int | None,
    stream: IO[str],
    total: int,
    progress: bool | None,
) -> None:
    from distributed import as_completed  # noqa: PLC0415

    with connected(scheduler, workers) as client:
        check_workers(client, stream)
        bar = stream.isatty() if progress is None else progress
        meter = Progress(total, total - len(pending), bar, stream)
        futures = {client.submit(execute, t.function, t.args, pure=False): t.key for t in pending}
        for future in as_completed(futures):
            try:
                outcome = future.result()
            except Exception as exc:  # the task's worker deaths exceeded the allowed failures
                outcome = {"error": one_line(exc), "worker": None, "seconds": None}
            store.append({"key": futures[future], **outcome})
            future.release()
            meter.advance()
