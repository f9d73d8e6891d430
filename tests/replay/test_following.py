"""The pieces of `replay.following`: the live ECU's skips, what counts as the same command, and a
replay going back to a checkpoint."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import hil_sim
from ecu_runtime.calibration import Calibration, load_calibration
from ecu_runtime.can.contract import load_contract
from ecu_runtime.replay.following import ReplayWorld, same_command
from ecu_runtime.replay.frames import sort_frames
from ecu_runtime.replay.live_skips import LiveSkips
from ecu_runtime.replay.log_reader import read_log
from ecu_runtime.replay.offline import LiveInputs, _replay_world, release_schedule
from ecu_runtime.runtime.clock import SimulatedClock
from ecu_runtime.simulation.capture import Capture, capture_scenario

ROOT = Path(__file__).resolve().parents[2]


def test_commands_are_the_same_in_every_signal_but_checksum_and_counter():
    live = bytes([0x4B, 0x15, 0x31, 0x05, 0xD2, 0x04, 0x0C, 0x1E])  # mode 1, counter 5
    assert same_command(bytes([0x99, 0x1A]) + live[2:], live)  # other checksum and counter
    assert not same_command(bytes([0x4B, 0x25]) + live[2:], live)  # mode 2
    assert not same_command(live[:7] + b"\x1f", live)
    assert not same_command(None, live)
    assert not same_command(live, live[:1]) and not same_command(live[:4], live)


def test_a_command_read_as_a_stalled_release_moves_the_skips():
    ran = np.array([True, True, False, False, True, True])
    skips = LiveSkips(SimulatedClock(), ran, 0.025)
    assert skips.next_ran(1) == 4 and skips.next_ran(5) is None
    skips.take_for(2, 4)  # release 2 ran and stalled past 3 and 4
    assert skips.ran.tolist() == [True, True, True, False, False, True]
    assert skips.stalled_past == {3, 4}
    assert skips.next_ran(1) == 2 and skips.next_ran(2) == 5
    assert ran.tolist() == [True, True, False, False, True, True], "the schedule given is not changed"


def test_the_skips_let_time_pass_to_just_before_the_next_release_run():
    clock = SimulatedClock()
    skips = LiveSkips(clock, np.array([True, False, False, True]), 0.025)
    skips.on_step(0.0)
    assert 0.050 < clock.now() < 0.0501  # the executive then skips releases 1 and 2 as overrun
    skips.on_step(0.075)
    assert clock.now() < 0.0501, "no skip after the last release run"


def world_of(cal: Calibration, path: Path) -> ReplayWorld:
    """The world `replay_offline` follows a latched live ECU in, for the log at `path`."""
    db = load_contract()
    log = read_log(path)
    frames = sort_frames(log.table, db, cal)
    period = cal.plant.sample_time_s
    schedule = release_schedule(frames, float(log.table.timestamp[-1]), period, LiveInputs.LATCHED)
    return _replay_world(cal, db, frames, schedule, period, None, None)


def observed(world: ReplayWorld) -> dict[str, object]:
    """Everything a replay reports or goes on from: frames sent, the record, counts, states."""
    runtime = world.runtime
    timing = runtime.deadlines.summary()
    knock = runtime.knock
    return {
        "sent": (list(world.sent.times), list(world.sent.ids), list(world.sent.data)),
        "trace": {
            name: getattr(world.recorder.trace(), name).tolist() for name in ("t", "mode", "alpha_hat")
        },
        "release": runtime.executive.release_index,
        "timing": (timing.steps, timing.overruns, timing.skipped_releases),
        "rx": {name: dataclasses.asdict(m.counters) for name, m in runtime.monitors.items()},
        "dispatch": dataclasses.asdict(runtime.dispatcher.counters),
        "afr": (runtime.afr.controller.state(), runtime.afr.modes.state(), runtime.afr.status),
        "knock": None
        if knock is None
        else (dataclasses.asdict(knock.counters), knock.detector.smoother.value),
        "clock": world.clock.now(),
    }


@pytest.fixture(scope="module")
def diesel_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Calibration, Path]:
    cal = load_calibration(ROOT / "calibrations" / "diesel_biodiesel.toml")
    scenario = hil_sim.load_scenario(str(ROOT / "hil_sim" / "scenarios" / "diesel-blend-switch.toml"))
    path = tmp_path_factory.mktemp("diesel") / "knock.log"
    capture_scenario(cal, scenario.model_copy(update={"duration_s": 2.0}), path)
    return cal, path


@pytest.mark.parametrize("engine", ["gasoline", "diesel"])
def test_a_world_back_at_a_checkpoint_runs_on_as_one_that_never_left_it(
    engine: str, calibration: Calibration, captured: Capture, diesel_log: tuple[Calibration, Path]
):
    """Gone back to a checkpoint (twice), a world sends, records and counts what a world run
    straight on does, to the last bit: every state a step changes is in the checkpoint (the
    controller's, the modes', the RX monitors', the E2E counters', the knock task's ...)."""
    cal, path = (calibration, captured.path) if engine == "gasoline" else diesel_log
    straight, rewound = world_of(cal, path), world_of(cal, path)
    end = len(straight.skips.ran) if straight.skips is not None else 0
    middle = end // 3
    straight.run_before(end)
    rewound.run_before(middle)
    saved = rewound.save()
    at_checkpoint = observed(rewound)
    for detour in (2 * middle, middle + 7):
        rewound.run_before(detour)
        rewound.restore(saved)
        assert observed(rewound) == at_checkpoint
    rewound.run_before(end)
    assert observed(rewound) == observed(straight)
    assert observed(straight)["trace"] != at_checkpoint["trace"], "the detours ran steps"
