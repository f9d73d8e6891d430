"""Same scenario, seed and commands: the same frames, bit for bit."""

from __future__ import annotations

from hil_sim import load_scenario
from tests.hil_sim.conftest import Rig


def frames_of(make_rig, seed: int | None) -> list[tuple[float, int, bytes]]:
    rig: Rig = make_rig(load_scenario("fuel-switch-step"), seed=seed)
    for k in range(1, 601):
        rig.run_to(k * 0.025)
        if k % 4 == 0:
            rig.command(1.3 + 0.1 * (k % 3))
    return [(f.timestamp, f.arbitration_id, bytes(f.data)) for f in rig.frames]


def test_the_same_seed_gives_identical_frames(make_rig) -> None:
    assert frames_of(make_rig, None) == frames_of(make_rig, None)


def test_another_seed_gives_other_noise(make_rig) -> None:
    assert frames_of(make_rig, 1234) != frames_of(make_rig, None)
