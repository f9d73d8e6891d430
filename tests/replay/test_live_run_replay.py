"""The replay of logs of real `ecu-runtime run`s: off SocketCAN it takes its inputs as they arrive
(`input_latch=off`), on SocketCAN it latches them; the default `--live-inputs auto` must see
which and follow it.

The run is the real one (`ecu-runtime run --interface virtual`), in real time, against the
virtual engine under hil-sim's real-time loop in a thread, with `record`'s recorder in another
thread listening to the bus, as `candump -l` would beside the ECU. (python-can's `virtual` bus
connects the buses of one process; this host has no kernel CAN.) The latched case is a log the VM
suite's guest recorded, kept here, and the VM suite's replay of the run it records.
"""

from __future__ import annotations

import json
import threading
import uuid
from pathlib import Path
from types import SimpleNamespace

import can
import pytest

import hil_sim
from ecu_runtime.cli.main import main
from ecu_runtime.replay.log_writer import open_log_writer
from ecu_runtime.replay.recording import record
from hil_sim.cli import run as run_engine

from .conftest import SCENARIO

ROOT = Path(__file__).resolve().parents[2]
RUN_S = 12.0


@pytest.mark.slow
def test_a_log_of_a_live_run_without_the_latch_is_replayed_by_arrival_and_reproduced(tmp_path: Path, capsys):
    channel = f"live-{uuid.uuid4().hex}-bus"
    engine_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    recorder_bus = can.Bus(interface="virtual", channel=channel)
    engine = hil_sim.VirtualEngine(engine_bus, hil_sim.load_scenario(str(SCENARIO)))
    stop = SimpleNamespace(stop=False)
    log = tmp_path / "live.log"
    writer = open_log_writer(log)
    threads = [
        threading.Thread(target=run_engine, args=(engine, RUN_S + 5.0, 1.0, stop), daemon=True),
        threading.Thread(
            target=record, args=(recorder_bus, writer, lambda: stop.stop), kwargs={"stamp_arrival": True}
        ),
    ]
    for thread in threads:
        thread.start()
    try:
        calibration = ROOT / "calibrations" / "lean_burn_e85.toml"
        argv = ["run", "--interface", "virtual", "--channel", channel, "--calibration", str(calibration)]
        assert main([*argv, "--duration", str(RUN_S), "--log-format", "text"]) == 0
    finally:
        stop.stop = True
        for thread in threads:
            thread.join()
        writer.stop()
        engine_bus.shutdown()
        recorder_bus.shutdown()
    assert "input_latch=off" in capsys.readouterr().err
    code = main(["replay", str(log), "--json"])
    out, err = capsys.readouterr()
    summary = json.loads(out)
    assert summary["live_inputs"] == "arrival"
    assert summary["live_inputs_choice"]["scores"]["latched"] < 0.5
    live = summary["live"]
    assert live["commands_compared"] > 0.9 * RUN_S / 0.025 and live["alpha_hat_max_abs_diff"] <= 1e-3
    # Exact but for a frame that arrives while the live step runs (the log shows it before the
    # command, the live ECU took it a release later): 99.6 % here on a quiet machine.
    assert live["command_agreement"] > 0.97
    assert code == (0 if summary["reproduces_live"] else 3) and (code == 0) == (err == "")


RECORDED = Path(__file__).parent / "logs" / "vcan-run-engine-late.log.gz"
"""`candump -l vcan0` of the VM suite's guest: `ecu-runtime run` on SocketCAN (latched), started
12 s before `hil-sim` (its INIT phase, with no sensor frame), then a regeneration; 24 s."""


def test_a_log_of_a_live_run_on_socketcan_is_replayed_latched_and_reproduced(capsys):
    """The live ECU commanded for 12 s before any sensor frame: the log's start on which the way
    of taking inputs is judged must be where both send, not the first 10 s of commands."""
    assert main(["replay", str(RECORDED), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    choice = summary["live_inputs_choice"]
    assert choice["chosen"] == "latched" and choice["scores"]["latched"] == 1.0
    assert choice["scores"]["arrival"] < 0.9
    live = summary["live"]
    assert live["command_agreement"] == 1.0 and live["alpha_hat_max_abs_diff"] == 0.0
    assert summary["runtime"]["regenerations"] == 1
