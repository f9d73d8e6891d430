"""A knock calibration's log replays its knock results: the knock task's frames (CRANK_SYNC and
the CAN FD KNOCK_SAMPLES) reach it as Messages, not as the RX monitors' id and payload."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import hil_sim
from ecu_runtime.calibration import load_calibration
from ecu_runtime.can.contract import load_contract
from ecu_runtime.replay.frames import sort_frames
from ecu_runtime.replay.log_reader import read_log
from ecu_runtime.replay.offline import replay_offline
from ecu_runtime.runtime.app import Runtime
from ecu_runtime.simulation.capture import capture_scenario

ROOT = Path(__file__).resolve().parents[2]


def test_the_knock_results_of_a_log_replay_exactly(tmp_path: Path):
    cal = load_calibration(ROOT / "calibrations" / "diesel_biodiesel.toml")
    scenario = hil_sim.load_scenario(str(ROOT / "hil_sim" / "scenarios" / "diesel-blend-switch.toml"))
    path = tmp_path / "knock.log"
    capture_scenario(cal, scenario.model_copy(update={"duration_s": 3.0}), path)
    log = read_log(path)
    runtimes: list[Runtime] = []
    result = replay_offline(cal, log, on_runtime=runtimes.append)
    knock = runtimes[-1].knock
    assert knock is not None and knock.counters.results > 10 and knock.counters.invalid_results == 0
    db = load_contract()
    knock_id = db.get_message_by_name("ECU_KNOCK").frame_id
    live = sort_frames(log.table, db).ecu["ECU_KNOCK"]
    sent = result.output_frames
    replayed = sent.take(sent.arbitration_id == knock_id)
    assert replayed.data.tolist() == live.data.tolist()
    assert np.allclose(replayed.timestamp, live.timestamp, atol=0.03)
