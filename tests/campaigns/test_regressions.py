"""Saved inputs of the frame-fuzzing campaign, replayed: each once broke an invariant, none may now.

A case file that `python bench/fuzz_frames.py --out PATH` wrote for a violation becomes a test
here when copied into `regressions/` (its name says what it found); the replay runs the same rig,
hostile frames and checker, so the test fails with the same invariant until the fault is fixed.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from campaigns.frames import load_case, replay

CASES = sorted((Path(__file__).parent / "regressions").glob("*.json"))


def test_the_regressions_are_there() -> None:
    assert CASES, "no case files in tests/campaigns/regressions"


@pytest.mark.parametrize("path", CASES, ids=[path.stem for path in CASES])
def test_a_saved_input_breaks_no_invariant(path: Path) -> None:
    case = load_case(path)
    result = replay(case)
    assert result.releases == case.config.steps
    once = case.violation
    assert result.violations.first is None, f"{path.name} (once: {once}): {result.violations.first}"
