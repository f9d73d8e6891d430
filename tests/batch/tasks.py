"""Task functions the batch tests send to real Dask workers (importable there by name): each
execution leaves a marker file, so a test counts how often a run really ran."""

from __future__ import annotations

import os
import signal
import time
import uuid
from pathlib import Path


def _mark(args: dict) -> None:
    (Path(args["markers"]) / f"{args['n']}-{uuid.uuid4().hex}").touch()


def executions(markers: Path, n: int) -> int:
    return len(list(markers.glob(f"{n}-*")))


def double(args: dict) -> dict:
    """A run that takes `sleep` seconds and reports 2 n."""
    _mark(args)
    time.sleep(args.get("sleep", 0.0))
    return {"double": 2 * args["n"], "pid": os.getpid()}


def fail(args: dict) -> dict:
    _mark(args)
    raise ValueError(f"run {args['n']} fails\non two lines")


def kill_worker_once(args: dict) -> dict:
    """The first execution kills its own worker process, as an out-of-memory kill would; the run
    again elsewhere completes."""
    _mark(args)
    try:
        os.close(os.open(Path(args["markers"]) / "killed", os.O_CREAT | os.O_EXCL))
    except FileExistsError:
        return double(args)
    os.kill(os.getpid(), signal.SIGKILL)
    raise AssertionError("unreachable: the process is gone")


def kill_worker(args: dict) -> dict:
    """Kills every worker process that runs it."""
    _mark(args)
    os.kill(os.getpid(), signal.SIGKILL)
    raise AssertionError("unreachable: the process is gone")
