"""`ecu-runtime replay` and `ecu-runtime record` from the command line."""

from __future__ import annotations

import json
import threading
import time
import uuid
from pathlib import Path

import can
import pytest

from ecu_runtime.cli.main import main
from ecu_runtime.replay.capture import Capture
from ecu_runtime.replay.log_reader import read_log
from ecu_runtime.replay.log_writer import write_log

ECU_IDS = (0x100, 0x200)


def payloads(frames: list[can.Message], frame_id: int) -> list[bytes]:
    return [bytes(m.data) for m in frames if m.arbitration_id == frame_id]


def test_offline_replay_writes_the_same_ecu_frames_plots_and_metrics(
    captured: Capture, tmp_path: Path, capsys
):
    assert main(["replay", str(captured.path), "--out", str(tmp_path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["live"]["same_mode_sequence"] and summary["live"]["alpha_hat_max_abs_diff"] == 0.0
    assert summary["metrics"]["regenerations"] == 1
    assert summary["skipped_records"] == 0 and summary["replay_speed_x"] > 1.0
    live = read_log(captured.path).frames
    replayed = read_log(tmp_path / "replay.log").frames
    for frame_id in ECU_IDS:  # bit for bit what the live runtime sent
        assert payloads(replayed, frame_id) == payloads(live, frame_id)
    assert json.loads((tmp_path / "metrics.json").read_text())["outputs"]["frames"].endswith("replay.log")
    assert (tmp_path / "afr.png").stat().st_size > 10_000


def test_a_calibration_change_is_replayed_on_the_recorded_data(captured: Capture, capsys):
    base = ["replay", str(captured.path), "--json"]
    assert main(base) == 0
    recorded = json.loads(capsys.readouterr().out)
    assert main([*base, "--set", "adaptation.gain_regular=0.0025", "--scheme", "dual-gain"]) == 0
    changed = json.loads(capsys.readouterr().out)
    assert changed["scheme"] == "dual-gain"
    assert changed["runtime"]["alpha_hat_final"] != recorded["runtime"]["alpha_hat_final"]
    assert changed["live"]["alpha_hat_max_abs_diff"] > 0.0  # no longer the live ECU's trajectory


def test_frames_can_be_written_as_blf(captured: Capture, tmp_path: Path, capsys):
    assert main(["replay", str(captured.path), "--out", str(tmp_path), "--frames-format", "blf"]) == 0
    table = capsys.readouterr().out
    assert "same mode sequence as live" in table and "yes" in table
    assert len(payloads(read_log(tmp_path / "replay.blf").frames, 0x100)) == 800


@pytest.mark.parametrize(
    "argv, message",
    [
        (["replay", "missing.log"], "no such log file"),
        (["replay", "x.log", "--realtime"], "--realtime needs --interface and --channel"),
        (["replay", "x.log", "--interface", "virtual"], "only go with --realtime"),
    ],
)
def test_usage_errors_are_one_line_and_status_2(argv: list[str], message: str, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_realtime_replay_plays_the_sensor_frames_onto_the_bus(captured: Capture, tmp_path: Path, capsys):
    first_second = [m for m in read_log(captured.path).frames if m.timestamp < 0.6]
    short = tmp_path / "short.log"
    write_log(short, first_second)
    channel = f"rig-{uuid.uuid4().hex}"
    ecu = can.Bus(interface="virtual", channel=channel)
    try:
        assert (
            main(
                ["replay", str(short), "--realtime", "--interface", "virtual", "--channel", channel, "--json"]
            )
            == 0
        )
        result = json.loads(capsys.readouterr().out)
        heard = []
        while (msg := ecu.recv(timeout=0.0)) is not None:
            heard.append(msg.arbitration_id)
    finally:
        ecu.shutdown()
    expected = [m.arbitration_id for m in first_second if m.arbitration_id not in ECU_IDS]
    assert heard == expected
    assert result["frames_played"] == len(expected) and result["send_errors"] == 0
    assert 0.5 < result["wall_s"] < 1.5


def test_record_writes_what_the_bus_carries(tmp_path: Path, capsys):
    channel = f"rec-{uuid.uuid4().hex}-bus"  # no trailing digits: .blf/.asc take them as the channel number

    def send() -> None:
        bus = can.Bus(interface="virtual", channel=channel)
        time.sleep(0.3)
        for i in range(30):
            bus.send(can.Message(arbitration_id=0x1C0, data=bytes([i]), is_extended_id=False))
            time.sleep(0.002)
        bus.shutdown()

    sender = threading.Thread(target=send, daemon=True)
    sender.start()
    path = tmp_path / "bus.asc"
    code = main(
        [
            "record",
            "--interface",
            "virtual",
            "--channel",
            channel,
            "-o",
            str(path),
            "--duration",
            "1.5",
            "--json",
        ]
    )
    sender.join()
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert result["frames"] == 30 and result["by_id"] == {"0x1C0": 30}
    assert [bytes(m.data) for m in read_log(path).frames] == [bytes([i]) for i in range(30)]


def test_record_refuses_an_unknown_format(tmp_path: Path, capsys):
    assert main(["record", "--interface", "virtual", "--channel", "x", "-o", str(tmp_path / "bus.xyz")]) == 2
    assert "xyz" in capsys.readouterr().err
