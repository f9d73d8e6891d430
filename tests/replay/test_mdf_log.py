"""Recording to ASAM MDF4 (`record -o x.mf4`) and replaying it: the same frames and the same replay
as the same bus recorded as a candump log, the contract attached so that asammdf decodes the bus."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import uuid
from pathlib import Path

import can
import numpy as np
import pytest

from ecu_runtime.calibration import Calibration
from ecu_runtime.can.contract import load_contract
from ecu_runtime.cli.main import main
from ecu_runtime.replay.log_reader import read_log
from ecu_runtime.replay.offline import LiveInputs, replay_offline
from ecu_runtime.simulation.capture import Capture
from tests.replay.test_stamps import recorded
from tests.simulation.test_mdf_trace import (
    assert_bus_decodes_as,
    assert_status_read_back,
    assert_trace_read_back,
)


@pytest.fixture(scope="module")
def recordings(captured: Capture, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The capture's bus recorded once as candump and once as MDF4."""
    frames = read_log(captured.path).frames
    folder = tmp_path_factory.mktemp("mdf")
    log, mf4 = folder / "bus.log", folder / "bus.mf4"
    return recorded(frames, log), recorded(frames, mf4)


def test_an_mf4_recording_reads_back_as_the_same_frames(recordings: tuple[Path, Path]):
    log, mf4 = (read_log(path).table for path in recordings)
    assert len(mf4) == len(log) > 1000
    np.testing.assert_array_equal(mf4.timestamp, log.timestamp)  # to the microsecond, as candump
    np.testing.assert_array_equal(mf4.arbitration_id, log.arbitration_id)
    assert list(mf4.data) == list(log.data)
    for flag in ("is_extended_id", "is_remote_frame", "is_error_frame", "is_fd"):
        np.testing.assert_array_equal(getattr(mf4, flag), getattr(log, flag))


def test_an_mf4_recording_replays_as_its_candump_twin(recordings: tuple[Path, Path], tmp_path: Path, capsys):
    summaries = []
    for path in recordings:
        out = tmp_path / path.suffix[1:]
        assert main(["replay", str(path), "--out", str(out), "--json"]) == 0
        summaries.append(json.loads(capsys.readouterr().out))
    from_log, from_mf4 = summaries
    assert from_mf4["metrics"] == from_log["metrics"]
    assert from_mf4["live"] == from_log["live"] and from_mf4["live"]["alpha_hat_max_abs_diff"] == 0.0
    replayed = [[bytes(m.data) for m in read_log(tmp_path / d / "replay.log").frames] for d in ("log", "mf4")]
    assert replayed[0] == replayed[1]


def test_asammdf_decodes_the_recorded_bus_with_the_attached_contract(recordings: tuple[Path, Path]):
    log, mf4 = recordings
    assert_bus_decodes_as(mf4, read_log(log).frames)


def test_replay_out_writes_the_replays_trace_and_the_logs_bus_to_mdf4(
    captured: Capture, calibration: Calibration, tmp_path: Path
):
    assert main(["replay", str(captured.path), "--out", str(tmp_path), "--live-inputs", "latched"]) == 0
    result = replay_offline(calibration, read_log(captured.path), load_contract(), live=LiveInputs.LATCHED)
    assert_trace_read_back(tmp_path / "trace.mf4", result.trace, str(calibration.adaptation.scheme))
    assert_status_read_back(tmp_path / "trace.mf4", result.output_frames.messages())  # the replay's own
    assert_bus_decodes_as(tmp_path / "trace.mf4", read_log(captured.path).frames)


def test_record_to_mf4_from_the_command_line(tmp_path: Path, capsys):
    channel = f"mdf-{uuid.uuid4().hex}-bus"
    output = tmp_path / "run.mf4"
    sender = can.Bus(interface="virtual", channel=channel)
    args = ["record", "--interface", "virtual", "--channel", channel, "-o", str(output), "--duration", "0.6"]

    def send() -> None:
        for i in range(30):
            sender.send(can.Message(arbitration_id=0x300 + i % 2, data=bytes([i] * 8), is_extended_id=False))

    threading.Timer(0.2, send).start()
    assert main([*args, "--json"]) == 0
    sender.shutdown()
    assert json.loads(capsys.readouterr().out)["frames"] == 30
    assert not list(tmp_path.glob("*.partial.*"))
    assert [m.data[0] for m in read_log(output).frames] == list(range(30))


def test_without_asammdf_record_to_mf4_names_the_extra(tmp_path: Path):
    code = (
        "import sys; sys.modules['asammdf'] = None; from ecu_runtime.cli.main import main;"
        f" sys.exit(main(['record', '--interface', 'virtual', '--channel', 'x', '-o', '{tmp_path}/r.mf4']))"
    )
    run = subprocess.run(
        [sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=60
    )
    assert run.returncode == 2
    assert run.stderr.splitlines() == [
        "ecu-runtime record: error: needs asammdf: pip install 'ecu-runtime[mdf]'"
    ]
    assert not list(tmp_path.iterdir())
