"""Frame fuzzing of the control loop: hostile CAN frames mixed into the virtual engine's traffic.

Runs episodes of the runtime (its real input stage and tasks) in lockstep with the virtual engine
and a hostile node until --frames frames have reached the ECU, checks the invariants at every
release (see campaigns/frames), and prints frames per second (median and tail over the episodes,
against the same rig's speed without hostile frames, measured in this run) and the violations per
invariant. The first violation is shrunk and written to --out as a case file; copied into
tests/campaigns/regressions/ it becomes a regression test. Exit status 1 on any violation.
Run: python bench/fuzz_frames.py --frames 1000000 [--seed S] [--out PATH]
"""

from __future__ import annotations

import argparse
import datetime
import logging
import sys
from pathlib import Path

from campaigns.frames.campaign import (
    DEFAULT_EPISODE_STEPS,
    CampaignReport,
    clean_rate,
    episode,
    fps_summary,
    run_campaign,
)
from ecu_runtime import limit_blas_threads

PROGRESS_EVERY = 10
"""Progress lines in a run (one per tenth of the frames)."""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1_000_000, help="frames to the ECU (default 10^6)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("frame-fuzz-violation.json"))
    parser.add_argument("--episode-steps", type=int, default=DEFAULT_EPISODE_STEPS, help="25 ms releases")
    parser.add_argument("--shrink-s", type=float, default=120.0, help="time for shrinking a violation")
    args = parser.parse_args()
    if args.frames < 1 or args.episode_steps < 1:
        parser.error("--frames and --episode-steps must be >= 1")
    logging.disable(logging.ERROR)  # the runtime logs each fault it survives; they are counted here
    print(f"{datetime.date.today()}  python bench/fuzz_frames.py --frames {args.frames} --seed {args.seed}")
    next_line = [args.frames // PROGRESS_EVERY]

    def progress(report: CampaignReport) -> None:
        if report.frames_to_ecu >= next_line[0]:
            next_line[0] += args.frames // PROGRESS_EVERY
            print(
                f"  {report.frames_to_ecu:>9} frames, {report.episodes} episodes, {report.wall_s:6.1f} s, "
                f"{report.violation_total} violations",
                flush=True,
            )

    baseline_config, _ = episode(args.seed, 0, args.episode_steps)
    clean = clean_rate(baseline_config)
    report = run_campaign(args.frames, args.seed, args.out, args.episode_steps, args.shrink_s, progress)
    print_report(report, clean, args.out)
    return 1 if report.violation_total else 0


def print_report(report: CampaignReport, clean_releases_per_s: float, out: Path) -> None:
    median, tenth, worst = fps_summary(report)
    simulated_s = report.releases * 0.025
    print(
        f"frames to the ECU {report.frames_to_ecu} ({report.hostile_frames} hostile, {report.bursts} "
        f"bursts of 1000) in {report.episodes} episodes, {report.releases} releases "
        f"({simulated_s:.0f} s simulated), {report.wall_s:.1f} s"
    )
    print(
        f"frames per second: overall {report.frames_to_ecu / report.wall_s:.0f}; per episode median "
        f"{median:.0f}, 10th percentile {tenth:.0f}, slowest {worst:.0f}"
    )
    fuzzed = report.releases / report.wall_s
    print(
        f"releases per second: fuzzed {fuzzed:.0f} (ECU and twin checked at each), the first episode's "
        f"rig without hostile frames {clean_releases_per_s:.0f}"
    )
    print("configurations: " + ", ".join(f"{name} {n}" for name, n in sorted(report.configurations.items())))
    print("releases per mode: " + ", ".join(f"{name} {n}" for name, n in sorted(report.modes.items())))
    print("hostile kinds: " + ", ".join(f"{name} {n}" for name, n in sorted(report.kinds.items())))
    print("timestamps: " + ", ".join(f"{name} {n}" for name, n in sorted(report.timings.items())))
    print("violations per invariant:")
    for name, count in report.violations.items():
        print(f"  {name:<22} {count}")
    print(f"violations: {report.violation_total} over {report.frames_to_ecu} frames")
    case = report.first_case
    if case is not None and case.violation is not None:
        v = case.violation
        print(
            f"first violation: {v.invariant} at release {v.release} (t = {v.t_s:.3f} s): {v.detail}\n"
            f"shrunk to {len(case.frames)} hostile frames over {case.config.steps} releases, written to {out}"
        )


if __name__ == "__main__":
    limit_blas_threads()  # as the commands that design gains do
    sys.exit(main())
