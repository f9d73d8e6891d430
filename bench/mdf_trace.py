"""What trace.mf4 adds to the offline replay of a 10-minute log: the replay (read the log, run
`replay_offline`) timed without and with writing the MDF4 trace (the step record, the truth and the
log's bus as bus logging), alternating, in the same run. Prints figures, never gates.

The log is bench/replay_speed.py's: fuel-switch-step in lockstep stretched to 10 minutes. The
target is a trace.mf4 that adds at most 20 % to the replay's time (median against median).
Run: python bench/mdf_trace.py [--log FILE] [--runs N]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from replay_speed import make_log

from ecu_runtime import limit_blas_threads
from ecu_runtime.calibration import load_calibration
from ecu_runtime.cli.replay_cmd import write_trace
from ecu_runtime.cli.sim_cmd import DEFAULT_CALIBRATION
from ecu_runtime.replay.log_reader import read_with_contract
from ecu_runtime.replay.offline import replay_offline


def timed_replay(cal_path: Path, log_path: Path, mdf: Path | None) -> tuple[float, float]:
    """Wall seconds of one replay, and of its trace.mf4 within it (0 without `mdf`)."""
    started = time.perf_counter()
    cal = load_calibration(cal_path)
    log, db = read_with_contract(log_path)
    result = replay_offline(cal, log, db)
    mdf_s = 0.0
    if mdf is not None:
        mdf_started = time.perf_counter()
        write_trace(mdf, result, str(cal.adaptation.scheme), log, db)  # what `replay --out` writes
        mdf_s = time.perf_counter() - mdf_started
    return time.perf_counter() - started, mdf_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--log", type=Path, help="an existing log to use instead of generating one")
    parser.add_argument("--runs", type=int, default=5, help="replays of each kind (median and max printed)")
    args = parser.parse_args()
    cal_path = Path(DEFAULT_CALIBRATION)
    with tempfile.TemporaryDirectory() as tmp:
        log_path = args.log if args.log is not None else make_log(load_calibration(cal_path), Path(tmp))
        mdf = Path(tmp) / "trace.mf4"
        without, with_mdf, mdf_only = [], [], []
        for _ in range(args.runs):  # alternating, so a slower spell of the machine hits both
            without.append(timed_replay(cal_path, log_path, None)[0])
            whole, part = timed_replay(cal_path, log_path, mdf)
            with_mdf.append(whole)
            mdf_only.append(part)
        size_mb = mdf.stat().st_size / 1e6
    for name, samples in (
        ("replay without trace.mf4", without),
        ("replay with trace.mf4", with_mdf),
        ("  of which trace.mf4", mdf_only),
    ):
        median, worst = np.median(samples), max(samples)
        print(f"{name:<26} median {median:6.2f} s   max {worst:6.2f} s   (n={len(samples)})")
    ratio = float(np.median(with_mdf) / np.median(without))
    print(f"trace.mf4 ({size_mb:.1f} MB) adds {100 * (ratio - 1):.1f} % to the replay (target <= 20 %)")
    share = float(np.median(mdf_only) / np.median(without))  # steadier on a shared machine
    print(f"writing trace.mf4 alone takes {100 * share:.1f} % of the replay's median without it")


if __name__ == "__main__":
    limit_blas_threads()  # as the commands that design gains do
    main()
