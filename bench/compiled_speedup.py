"""The replay of a 10-minute log, pure Python against the mypyc-compiled per-step path, in
alternating pairs of fresh processes (so that the machine's load moves both alike). Prints each
one's loop, whole `replay_offline`, the choice of the live inputs, and read + choice + replay
(what `ecu-runtime replay` reports as its time, `--live-inputs auto` being its default) wall
times (median, best and worst over the pairs), their ratio, the page faults of the command's
work (each child keeps freed memory as the command does, `replay.heap`), and checks that both
replay the same α̂ trajectory bit for bit. Prints figures, never gates.

The compiled modules are built with tools/build-compiled.sh into a temporary directory (about a
minute) unless --compiled DIR names an existing build. Each replay runs in `python -P` (no script
or working directory on sys.path), the compiled one with PYTHONPATH=DIR.
Run: python bench/compiled_speedup.py [--pairs 5] [--compiled DIR] [--log FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from replay_speed import make_log

from ecu_runtime import limit_blas_threads
from ecu_runtime.calibration import load_calibration
from ecu_runtime.cli.sim_cmd import DEFAULT_CALIBRATION

ROOT = Path(__file__).resolve().parents[1]
CHILD = """
import hashlib, json, resource, sys, time
from ecu_runtime.replay.heap import retain_freed_memory
retain_freed_memory()  # as `ecu-runtime replay` does
from ecu_runtime import limit_blas_threads
limit_blas_threads()  # as the command does
from ecu_runtime.calibration import load_calibration
from ecu_runtime.cli.sim_cmd import DEFAULT_CALIBRATION
from ecu_runtime.compiled import compiled_now
from ecu_runtime.replay.auto_inputs import choose_live_inputs
from ecu_runtime.replay.log_reader import read_with_contract
from ecu_runtime.replay.offline import replay_offline
from ecu_runtime.runtime.input_latch import DEFAULT_GUARD_S
cal = load_calibration(DEFAULT_CALIBRATION)
faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
started = time.perf_counter()
log, db = read_with_contract(sys.argv[1])
read = time.perf_counter() - started
choice = choose_live_inputs(cal, log, db, DEFAULT_GUARD_S)
chosen = time.perf_counter() - started - read
result = replay_offline(cal, log, db, live=choice.chosen)
whole = time.perf_counter() - started - read - chosen
faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults
digest = hashlib.sha256(result.trace.alpha_hat.tobytes()).hexdigest()
print(json.dumps({"loop_s": result.loop_wall_s, "replay_s": whole, "choice_s": chosen,
                  "command_s": read + chosen + whole,
                  "steps": len(result.trace.t), "compiled": len(compiled_now()), "alpha_hat": digest,
                  "page_faults": faults}))
"""


def replay_once(log: Path, compiled_dir: Path | None) -> dict[str, float | int | str]:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    if compiled_dir is not None:
        env["PYTHONPATH"] = str(compiled_dir)
    out = subprocess.run(
        [sys.executable, "-P", "-c", CHILD, str(log)], env=env, check=True, capture_output=True, text=True
    )
    return json.loads(out.stdout.splitlines()[-1])


def summary(name: str, runs: list[dict], key: str, span_s: float) -> float:
    walls = np.array([run[key] for run in runs])
    median = float(np.median(walls))
    steps = runs[0]["steps"]
    per_step_us = median / steps * 1e6
    print(
        f"  {name:<9} median {median:6.2f} s = {span_s / median:5.0f}x real time ({per_step_us:5.1f} µs/step)"
        f", best {walls.min():6.2f} s = {span_s / walls.min():5.0f}x, worst {walls.max():6.2f} s"
    )
    return median


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=5)
    parser.add_argument("--compiled", type=Path, help="an existing tools/build-compiled.sh build")
    parser.add_argument("--log", type=Path, help="an existing log to use instead of generating one")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        compiled_dir = args.compiled
        if compiled_dir is None:
            compiled_dir = Path(tmp) / "compiled"
            subprocess.run(["bash", str(ROOT / "tools" / "build-compiled.sh"), str(compiled_dir)], check=True)
        log = args.log if args.log is not None else make_log(load_calibration(DEFAULT_CALIBRATION), Path(tmp))
        pure, compiled = [], []
        for _ in range(args.pairs):
            pure.append(replay_once(log, None))
            compiled.append(replay_once(log, compiled_dir))
    assert all(run["compiled"] == 0 for run in pure), "the pure runs must not load compiled modules"
    assert all(run["compiled"] > 0 for run in compiled), "the compiled runs must load the compiled modules"
    same = {run["alpha_hat"] for run in pure + compiled}
    span_s = pure[0]["steps"] * load_calibration(DEFAULT_CALIBRATION).plant.sample_time_s
    print(
        f"{args.pairs} alternating pairs, {pure[0]['steps']} steps ({span_s:.0f} s) each, "
        f"{compiled[0]['compiled']} modules compiled; alpha-hat bit-identical: {len(same) == 1}"
    )
    for key, title in (
        ("loop_s", "replay loop"),
        ("replay_s", "replay_offline (schedule, loop, metrics, comparison)"),
        ("choice_s", "choice of the live inputs (the log's first 10 s replayed each way)"),
        ("command_s", "read the .log + choice + replay_offline (the time `ecu-runtime replay` reports)"),
    ):
        print(title)
        ratio = summary("pure", pure, key, span_s) / summary("compiled", compiled, key, span_s)
        print(f"  compiled is {ratio:.2f}x faster (ratio of the medians)")
    faults = [np.median([run["page_faults"] for run in runs]) for runs in (pure, compiled)]
    print(f"page faults of the command's work, median: pure {faults[0]:.0f}, compiled {faults[1]:.0f}")


if __name__ == "__main__":
    limit_blas_threads()  # as the commands that design gains do
    main()
