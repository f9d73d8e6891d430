"""The frame-fuzzing campaign: a short seeded run of it, and the checker, shrinker and case files.

The short run is the campaign of `python bench/fuzz_frames.py` cut to a few seconds: it must break
no invariant and throw everything the long one does (every kind of frame and stamp, bursts, every
endpoint and input configuration, the knock calibration, every mode of the table). The checker is
shown to catch a runtime whose debounce breaks the contract's rules, and the shrinker to cut such
a run down to the frame that shows it.
"""

from __future__ import annotations

import math
import random
from pathlib import Path

from campaigns.frames import INVARIANTS, Case, Rig, RigConfig, load_case, replay, run_campaign, save_case
from campaigns.frames.campaign import GASOLINE, KNOCK, describe
from campaigns.frames.hostile import HostileFrame, HostileNode, ScriptedNode
from campaigns.frames.shrink import ddmin, shrink
from ecu_runtime.can.validity import ValidityConfig

SEED = 20261224
TIMINGS = {"on_time", "backwards", "ahead", "far_ahead", "non_finite", "replayed_stamp"}


def test_a_short_seeded_campaign_breaks_no_invariant_and_throws_everything() -> None:
    report = run_campaign(frames=30_000, seed=SEED, episode_steps=160)
    assert report.violations == dict.fromkeys(INVARIANTS, 0)
    assert report.frames_to_ecu >= 30_000 and report.hostile_frames > report.frames_to_ecu / 2
    node = HostileNode(random.Random(0), *_node_parts())
    assert set(report.kinds) == set(node.kind_names)
    assert set(report.timings) == TIMINGS
    assert report.bursts >= 1
    for endpoint in ("filtered", "unfiltered"):
        for inputs in ("drained", "latched"):
            assert f"{Path(GASOLINE).stem} {endpoint} {inputs}" in report.configurations
    assert any(name.startswith(Path(KNOCK).stem) for name in report.configurations)
    assert {"INIT", "LIMP", "OPEN_LOOP", "REGEN", "alpha moved"} <= set(report.modes)


def _node_parts() -> tuple:
    rig = Rig(RigConfig(GASOLINE, "steady-gasoline", 1, True, False, 1))
    return rig.db, rig.judge, rig.period_ms, rig.spared_ids


def broken_debounce(case: Case) -> Rig:
    """A runtime that drops a signal at its first bad value (the contract says three)."""
    return Rig(case.config, validity=ValidityConfig(bad_frames_to_invalid=1))


def test_the_checker_catches_a_debounce_that_breaks_the_contract_and_shrinking_finds_the_frame(
    tmp_path: Path,
) -> None:
    config = RigConfig(GASOLINE, "steady-gasoline", 5, True, False, 120)
    run = broken_debounce(Case(config, ()))
    result = run.run(HostileNode(random.Random(7), run.db, run.judge, run.period_ms, run.spared_ids))
    first = result.violations.first
    assert first is not None and first.invariant == "rx_validity"

    def on_broken(case: Case):
        return broken_debounce(case).run(ScriptedNode(case.frames))

    small = shrink(Case(config, tuple(result.frames), first), budget_s=60.0, run=on_broken)
    assert len(small.frames) == 1
    assert small.frames[0].kind in {"sna", "out_of_range", "sensor_state"}, "a bad value passing E2E"
    assert small.violation is not None and small.violation.invariant == "rx_validity"
    assert small.config.steps == small.violation.release + 1
    path = tmp_path / "case.json"
    save_case(small, path)
    loaded = load_case(path)
    assert loaded == small
    assert on_broken(loaded).violations.first == small.violation
    assert replay(loaded).violations.total == 0, "the shipped runtime keeps the contract's debounce"


def test_without_a_hostile_frame_a_shorter_debounce_is_caught_at_once() -> None:
    config = RigConfig(GASOLINE, "steady-gasoline", 1, False, True, 20)
    result = Rig(config, validity=ValidityConfig(good_frames_to_valid=1)).run(ScriptedNode(()))
    first = result.violations.first
    assert first is not None and first.invariant == "rx_validity" and first.release <= 2


def test_ddmin_finds_a_one_minimal_failing_subsequence() -> None:
    calls = []

    def fails(items: list[int]) -> bool:
        calls.append(len(items))
        return {3, 17, 18} <= set(items)

    assert ddmin(list(range(40)), fails, deadline_s=math.inf) == [3, 17, 18]
    assert len(calls) < 150


def test_ddmin_returns_nothing_when_the_failure_needs_no_input() -> None:
    assert ddmin([1, 2, 3], lambda items: True, deadline_s=math.inf) == []


def test_a_case_file_keeps_every_field_of_every_frame(tmp_path: Path) -> None:
    frames = (
        HostileFrame(1, 5, "remote", "non_finite", 0xC2, b"", math.nan, is_remote=True, dlc=8),
        HostileFrame(2, 25, "foreign_ext", "far_ahead", 0x1ABCDEF, b"\x00\xff", 1e6, is_extended=True),
        HostileFrame(3, 1, "any_length", "backwards", 0xC1, bytes(range(64)), -math.inf, is_fd=True),
        HostileFrame(3, 1, "error", "on_time", 0x20000004, bytes(8), 0.051, is_error=True),
    )
    config = RigConfig(KNOCK, "diesel-blend-switch", 3, False, True, 4, (("maf_sna", 0.1, 0.2),), 88.5)
    path = tmp_path / "case.json"
    save_case(Case(config, frames), path)
    loaded = load_case(path)
    assert loaded.config == config and loaded.violation is None
    for saved, read in zip(frames, loaded.frames, strict=True):
        assert read.data == saved.data and read.dlc == saved.dlc
        assert read.stamp_s == saved.stamp_s or (math.isnan(read.stamp_s) and math.isnan(saved.stamp_s))
    assert describe(config) == "diesel_biodiesel unfiltered latched"


def test_a_file_that_is_not_a_case_is_named_in_a_one_line_error(tmp_path: Path) -> None:
    path = tmp_path / "broken.json"
    path.write_text('{"format": 1, "config": {}}')
    try:
        load_case(path)
    except ValueError as exc:
        assert str(exc).startswith(f"{path}: not a frame-fuzzing case") and "\n" not in str(exc)
    else:
        raise AssertionError("no error")
