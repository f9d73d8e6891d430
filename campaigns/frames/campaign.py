"""The campaign: episodes of the rig, each from its own seed, until enough frames reached the ECU.

Episode i of seed s is reproducible alone: its configuration (calibration, ECU endpoint filtered
or not, inputs drained or latched, scenario, engine seed, engine fault windows, the NOx trap's
storage at the start, to have a regeneration early in half of them) and its hostile
node's generator come from `random.Random(f"frame-fuzz:{s}:{i}")`. The configurations cycle:
every five episodes cover the four endpoint/input combinations on the gasoline calibration and
one on the knock calibration, which goes through all four every twenty. The first violation found
is shrunk and written as a case file (`case`).
"""

from __future__ import annotations

import random
import statistics
import time
import typing
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import hil_sim
from campaigns.frames.case import Case, save_case
from campaigns.frames.checker import INVARIANTS
from campaigns.frames.hostile import BURST_FRAMES, HostileNode, ScriptedNode
from campaigns.frames.rig import Rig, RigConfig, RunResult
from campaigns.frames.shrink import shrink

GASOLINE = "lean_burn_e85.toml"
KNOCK = "diesel_biodiesel.toml"
SCENARIOS = {
    GASOLINE: (
        "fuel-switch-step",
        "steady-gasoline",
        "speed-sweep",
        "limp-faults",
        "aged-sensor",
        "e85-to-gasoline",
        "maf-bias-3pct",
        "slow-transition-e85",
    ),
    KNOCK: ("diesel-blend-switch",),
}
COMBINATIONS = ((True, False), (False, True), (True, True), (False, False))
"""(filtered, latched) of the ECU's endpoint and inputs."""
FAULT_KINDS = typing.get_args(hil_sim.scenario.FaultKind)
MAX_FAULTS = 3
FULL_TRAP_SHARE = 0.5
"""Of the gasoline episodes: start with the NOx trap nearly full, so the loop closes early on."""
DEFAULT_EPISODE_STEPS = 400


def episode(seed: int, index: int, steps: int) -> tuple[RigConfig, int]:
    """The configuration of episode `index` and the seed of its hostile node."""
    rng = random.Random(f"frame-fuzz:{seed}:{index}")
    position, cycle = index % 5, index // 5
    cal = GASOLINE if position < 4 else KNOCK
    filtered, latched = COMBINATIONS[position if position < 4 else cycle % 4]
    duration_s = steps * 0.025
    faults = []
    for _ in range(rng.randint(0, MAX_FAULTS)):
        start = round(rng.uniform(0.0, duration_s), 3)
        faults.append((rng.choice(FAULT_KINDS), start, round(start + rng.uniform(0.02, 1.5), 3)))
    full_trap = cal == GASOLINE and rng.random() < FULL_TRAP_SHARE
    config = RigConfig(
        calibration=cal,
        scenario=rng.choice(SCENARIOS[cal]),
        engine_seed=rng.randrange(1 << 31),
        filtered=filtered,
        latched=latched,
        steps=steps,
        faults=tuple(faults),
        lnt_storage_percent=round(rng.uniform(70.0, 95.0), 1) if full_trap else None,
    )
    return config, rng.getrandbits(64)


def run_episode(config: RigConfig, node_seed: int) -> RunResult:
    rig = Rig(config)
    node = HostileNode(random.Random(node_seed), rig.db, rig.judge, rig.period_ms, rig.spared_ids)
    return rig.run(node)


@dataclass
class CampaignReport:
    seed: int
    episodes: int = 0
    releases: int = 0
    frames_to_ecu: int = 0
    hostile_frames: int = 0
    bursts: int = 0
    wall_s: float = 0.0
    episode_fps: list[float] = field(default_factory=list)
    violations: dict[str, int] = field(default_factory=lambda: dict.fromkeys(INVARIANTS, 0))
    kinds: Counter[str] = field(default_factory=Counter)
    timings: Counter[str] = field(default_factory=Counter)
    configurations: Counter[str] = field(default_factory=Counter)
    modes: Counter[str] = field(default_factory=Counter)
    first_case: Case | None = None
    """The first violation, shrunk (written to the campaign's `out` path)."""

    @property
    def violation_total(self) -> int:
        return sum(self.violations.values())

    def add(self, config: RigConfig, result: RunResult) -> None:
        self.episodes += 1
        self.releases += result.releases
        self.frames_to_ecu += result.frames_to_ecu
        self.hostile_frames += len(result.frames)
        self.episode_fps.append(result.frames_to_ecu / result.wall_s)
        for name, count in result.violations.counts.items():
            self.violations[name] += count
        points = Counter((frame.step, frame.at_ms) for frame in result.frames)
        self.bursts += sum(1 for count in points.values() if count >= BURST_FRAMES)
        self.kinds.update(frame.kind for frame in result.frames)
        self.timings.update(frame.timing for frame in result.frames)
        self.configurations[describe(config)] += 1
        self.modes.update(result.modes)


def describe(config: RigConfig) -> str:
    endpoint = "filtered" if config.filtered else "unfiltered"
    inputs = "latched" if config.latched else "drained"
    return f"{Path(config.calibration).stem} {endpoint} {inputs}"


def run_campaign(
    frames: int,
    seed: int,
    out: Path | None = None,
    episode_steps: int = DEFAULT_EPISODE_STEPS,
    shrink_budget_s: float = 120.0,
    progress: Callable[[CampaignReport], None] | None = None,
) -> CampaignReport:
    """Episodes until `frames` frames reached the ECU; the first violation, shrunk, goes to `out`."""
    report = CampaignReport(seed)
    started = time.perf_counter()
    while report.frames_to_ecu < frames:
        config, node_seed = episode(seed, report.episodes, episode_steps)
        result = run_episode(config, node_seed)
        report.add(config, result)
        first = result.violations.first
        if first is not None and report.first_case is None:
            report.first_case = shrink(Case(config, tuple(result.frames), first), shrink_budget_s)
            if out is not None:
                save_case(report.first_case, out)
        report.wall_s = time.perf_counter() - started
        if progress is not None:
            progress(report)
    return report


def clean_rate(config: RigConfig) -> float:
    """Releases per second of the rig of `config` without a hostile frame: what the fuzzed
    episodes' rate compares with."""
    result = Rig(config).run(ScriptedNode(()))
    return result.releases / result.wall_s


def fps_summary(report: CampaignReport) -> tuple[float, float, float]:
    """Median, 10th percentile and minimum of the episodes' frames per second."""
    fps = sorted(report.episode_fps)
    tenth = fps[len(fps) // 10] if fps else 0.0
    return statistics.median(fps) if fps else 0.0, tenth, fps[0] if fps else 0.0
