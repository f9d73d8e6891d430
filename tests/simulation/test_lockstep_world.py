"""The lockstep world that `sim` and the capture both run in: the recorder is the runtime's last
task and reads the engine's truth of each release; leaving the world shuts every node on its
channel down, also when the run fails; a transport it does not know is refused in one line."""

from __future__ import annotations

from pathlib import Path

import can
import pytest

import hil_sim
from ecu_runtime.calibration import Calibration
from ecu_runtime.simulation.capture import capture_scenario
from ecu_runtime.simulation.lockstep import run_scenario
from ecu_runtime.simulation.lockstep_bus import LockstepBus
from ecu_runtime.simulation.lockstep_world import lockstep_world


def half_a_second() -> hil_sim.Scenario:
    return hil_sim.load_scenario("fuel-switch-step").model_copy(update={"duration_s": 0.5})


def test_the_recorder_keeps_every_release_with_the_engine_s_truth_of_it(calibration: Calibration) -> None:
    with lockstep_world(calibration, half_a_second()) as world:
        assert world.runtime.executive.tasks[-1] is world.recorder
        timing = world.run()
        truth_now = world.engine.step_truth()
    trace = world.recorder.trace()
    assert len(trace.t) == timing.steps == 20
    assert trace.t[-1] == pytest.approx(world.engine.now_s)
    last = (trace.alpha_true[-1], trace.lambda_true[-1], trace.speed_rpm[-1], bool(trace.regen_true[-1]))
    assert last == truth_now


def test_leaving_the_world_shuts_every_node_down_also_when_the_run_fails(calibration: Calibration) -> None:
    channels_before = set(LockstepBus._channels)
    with (
        pytest.raises(RuntimeError, match="stopped"),
        lockstep_world(calibration, half_a_second(), listeners=2) as world,
    ):
        channel = world.listeners[0].channel_id
        assert len(LockstepBus._channels[channel]) == 4  # engine, runtime, two listeners
        raise RuntimeError("stopped")
    assert set(LockstepBus._channels) == channels_before
    with pytest.raises(can.CanOperationError):
        world.listeners[1].send(can.Message(arbitration_id=0x100, is_extended_id=False))


def test_an_unknown_transport_is_refused_in_one_line(calibration: Calibration, tmp_path: Path) -> None:
    refused = r"^transport 'socketcan' is not one of lockstep, virtual$"
    with pytest.raises(ValueError, match=refused):
        run_scenario(calibration, half_a_second(), transport="socketcan")
    with pytest.raises(ValueError, match=refused):
        capture_scenario(calibration, half_a_second(), tmp_path / "run.log", transport="socketcan")
    assert not (tmp_path / "run.log").exists()
