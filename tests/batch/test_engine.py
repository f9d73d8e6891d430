"""run_batch on real Dask clusters: rows in task order, a raising task's row, a worker process
killed in the middle of the batch, resume after a torn or lost row, and an --out of another batch."""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from distributed import Client

from ecu_runtime.batch.engine import (
    ALLOWED_WORKER_DEATHS,
    MANIFEST,
    ROWS,
    BatchError,
    Progress,
    RowStore,
    Task,
    execute,
    run_batch,
)
from tests.batch.tasks import executions

ROOT = Path(__file__).resolve().parents[2]
TASKS = "tests.batch.tasks"


def double(n: int, markers: Path, sleep: float = 0.05) -> Task:
    return Task(f"run-{n}", f"{TASKS}:double", {"n": n, "markers": str(markers), "sleep": sleep})


def mixed_batch(markers: Path) -> list[Task]:
    """Eight runs, one that raises and one that kills its worker's process, in the middle."""
    tasks = [double(n, markers) for n in range(8)]
    tasks.insert(3, Task("fails", f"{TASKS}:fail", {"n": 90, "markers": str(markers)}))
    tasks.insert(6, Task("kills", f"{TASKS}:kill_worker_once", {"n": 91, "markers": str(markers)}))
    return tasks


def stored_rows(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / ROWS).read_text().splitlines()]


def assert_mixed_batch_done(
    rows: list[dict], tasks: list[Task], out: Path, markers: Path, extra: int = 0
) -> None:
    assert [row["key"] for row in rows] == [task.key for task in tasks]
    by_key = {row["key"]: row for row in rows}
    assert by_key["fails"]["error"] == "ValueError: run 90 fails on two lines"
    assert by_key["fails"]["worker"].startswith("tcp://127.0.0.1:")
    assert by_key["kills"]["error"] is None and by_key["kills"]["double"] == 182
    assert executions(markers, 91) >= 2  # killed, then run again (Dask may recompute a lost result)
    for n in range(8):
        assert by_key[f"run-{n}"]["error"] is None and by_key[f"run-{n}"]["double"] == 2 * n
    lines = stored_rows(out)  # `extra`: rows of other tasks of the batch
    assert len(lines) == len(tasks) + extra and len({row["key"] for row in lines}) == len(tasks) + extra


def test_embedded_cluster_survives_a_killed_worker_and_a_raising_task(tmp_path, capfd):
    markers = tmp_path / "markers"
    markers.mkdir()
    tasks = mixed_batch(markers)
    always = Task("kills-always", f"{TASKS}:kill_worker", {"n": 92, "markers": str(markers)})
    rows = run_batch([*tasks, always], tmp_path / "out", workers=2, progress=False)
    assert rows[-1]["error"].startswith("KilledWorker: ")  # given up after the allowed deaths
    assert executions(markers, 92) == ALLOWED_WORKER_DEATHS + 1
    assert_mixed_batch_done(rows[:-1], tasks, tmp_path / "out", markers, extra=1)
    assert len({row["worker"] for row in rows[:-1]}) >= 2
    err = capfd.readouterr().err
    assert "dask: 2 workers at tcp://127.0.0.1:" in err
    assert "batch: 11/11 runs (100 %)" in err and "batch: 2/11 runs (18 %)" in err


def test_progress_is_a_bar_on_a_terminal_and_a_line_per_tenth_otherwise():
    lines, bar = io.StringIO(), io.StringIO()
    for meter in (Progress(20, 0, False, lines), Progress(4, 2, True, bar)):
        while meter.done < meter.total:
            meter.advance()
    assert lines.getvalue().splitlines() == [f"batch: {2 * n}/20 runs ({10 * n} %)" for n in range(1, 11)]
    assert bar.getvalue() == f"\r[{'#' * 22}{'.' * 8}] 3/4\r[{'#' * 30}] 4/4\n"


def test_resume_runs_only_what_is_missing_or_failed(tmp_path, shared_cluster):
    markers, out = tmp_path / "markers", tmp_path / "out"
    markers.mkdir()
    tasks = [double(n, markers, 0.0) for n in range(6)]
    tasks.append(Task("fails", f"{TASKS}:fail", {"n": 90, "markers": str(markers)}))
    run_batch(tasks, out, scheduler=shared_cluster, progress=False)
    kept = [row for row in stored_rows(out) if row["key"] not in ("run-4", "run-5")]
    torn = json.dumps({"key": "run-5", "error": None})[:17]  # killed in the middle of a write
    (out / ROWS).write_text("".join(json.dumps(row) + "\n" for row in kept) + torn)
    extended = [*tasks, double(6, markers, 0.0)]

    rows = run_batch(extended, out, scheduler=shared_cluster, progress=False)

    assert [executions(markers, n) for n in range(7)] == [1, 1, 1, 1, 2, 2, 1]
    assert executions(markers, 90) == 2  # an errored run is run again
    assert [row["key"] for row in rows] == [task.key for task in extended]
    assert [row["double"] for row in rows[:6]] == [0, 2, 4, 6, 8, 10]
    assert all(line.endswith("}") for line in (out / ROWS).read_text().splitlines())
    # all done but the failing run: only it runs; with nothing to run, no cluster is needed
    run_batch(tasks[:6], out, scheduler="tcp://127.0.0.1:9", progress=False)
    assert [executions(markers, n) for n in range(7)] == [1, 1, 1, 1, 2, 2, 1]


def test_no_resume_runs_everything_again(tmp_path, shared_cluster):
    markers, out = tmp_path / "markers", tmp_path / "out"
    markers.mkdir()
    tasks = [double(n, markers, 0.0) for n in range(3)]
    run_batch(tasks, out, scheduler=shared_cluster, progress=False)
    rows = run_batch(tasks, out, scheduler=shared_cluster, resume=False, progress=False)
    assert [executions(markers, n) for n in range(3)] == [2, 2, 2]
    assert len(stored_rows(out)) == 3 and [row["double"] for row in rows] == [0, 2, 4]


def test_an_out_of_another_batch_or_with_other_files_is_refused(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / MANIFEST).write_text(json.dumps({"tasks": {"run-1": {"function": "m:f", "args_sha256": "0"}}}))
    with pytest.raises(
        BatchError, match=r"out: holds another batch \(1 run\(s\) with other parameters, e.g. run-1\)"
    ):
        run_batch([double(1, tmp_path)], out, scheduler="tcp://127.0.0.1:9")
    with pytest.raises(BatchError, match=r"out: holds another batch \(none of its 1 runs is one of these\)"):
        run_batch([double(2, tmp_path)], out, scheduler="tcp://127.0.0.1:9")
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(BatchError, match="is not empty and holds no batch"):
        run_batch([double(1, tmp_path)], other, scheduler="tcp://127.0.0.1:9")
    with pytest.raises(BatchError, match="'run-1' appears more than once"):
        run_batch([double(1, tmp_path), double(1, tmp_path)], tmp_path / "new")
    with pytest.raises(BatchError, match="args are not plain JSON data"):
        run_batch([Task("x", "m:f", {"path": tmp_path})], tmp_path / "new")
    with pytest.raises(BatchError, match="--workers sizes the embedded cluster"):
        run_batch([double(1, tmp_path)], tmp_path / "new", scheduler="tcp://127.0.0.1:9", workers=2)
    with pytest.raises(BatchError, match="--workers 0: needs at least one worker"):
        run_batch([double(1, tmp_path)], tmp_path / "new", workers=0)
    assert not (tmp_path / "new").exists()  # refused before the batch's directory is made


@pytest.mark.parametrize(
    ("line", "why"),
    [(b"{not json", "not a row (Expecting property name"), (b'{"n": 1}', "not a row (no key and error)")],
)
def test_a_rows_file_with_a_line_that_is_no_row_is_refused_in_one_line(tmp_path, line, why):
    out = tmp_path / "out"
    RowStore(out, [double(1, tmp_path)], resume=False).close()  # the batch's manifest, as a run leaves it
    (out / ROWS).write_bytes(line + b"\n" + b'{"key": "run-1", "error": "OSError: x"}\n')
    with pytest.raises(BatchError, match=rf"rows\.jsonl:1: {re.escape(why)}.*; remove the line"):
        run_batch([double(1, tmp_path)], out, scheduler="tcp://127.0.0.1:9")


def test_a_task_result_that_is_not_a_plain_dict_is_its_rows_error(tmp_path):
    row = execute(f"{TASKS}:double", {"n": 1, "markers": str(tmp_path)})
    assert row["error"] is None and row["double"] == 2 and row["seconds"] >= 0
    assert execute("no_colon", {})["error"] == "ValueError: 'no_colon': expected module:function"
    assert execute("tests.batch.missing:f", {})["error"].startswith("ModuleNotFoundError: ")
    assert execute(f"{TASKS}:executions", {})["error"].startswith("TypeError: ")


def start(command: list[str], log: Path) -> subprocess.Popen:
    """A process in a session of its own, so that its children go down with it."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    with log.open("w") as stderr:
        return subprocess.Popen(
            command, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=stderr, start_new_session=True
        )


def stop(processes: list[subprocess.Popen], address: str | None) -> None:
    """Shut the cluster down through its scheduler; what is left after a few seconds is killed
    with its children (a nanny whose worker was killed can linger)."""
    if address is not None:
        with contextlib.suppress(OSError), Client(address, timeout="5s") as client:
            client.shutdown()
    for process in processes:
        try:
            process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


def test_an_existing_cluster_of_a_dask_scheduler_and_two_dask_workers(tmp_path):
    """The commands docs/batch.md gives for N machines, all on 127.0.0.1."""
    dask = str(Path(sys.executable).with_name("dask"))
    scheduler_file = tmp_path / "scheduler.json"
    scheduler = [
        dask,
        "scheduler",
        "--host",
        "127.0.0.1",
        "--port",
        "0",
        "--dashboard-address",
        "127.0.0.1:0",
    ]
    processes = [start([*scheduler, "--scheduler-file", str(scheduler_file)], tmp_path / "scheduler.err")]
    address = None
    try:
        deadline = time.monotonic() + 60
        while not scheduler_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(scheduler_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = [dask, "worker", address, "--host", "127.0.0.1", "--nthreads", "1", "--no-dashboard"]
        processes += [start(worker, tmp_path / f"worker-{n}.err") for n in (1, 2)]
        with Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=60)
        markers = tmp_path / "markers"
        markers.mkdir()
        tasks = mixed_batch(markers)
        rows = run_batch(tasks, tmp_path / "out", scheduler=address, progress=False)
        assert_mixed_batch_done(rows, tasks, tmp_path / "out", markers)
    finally:
        stop(processes, address)
