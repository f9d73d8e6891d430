"""`ecu-runtime replay` and `ecu-runtime record` from the command line."""

from __future__ import annotations

import json
import signal
import struct
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import numpy as np
import pytest

from ecu_runtime.can.e2e import e2e_checksum, protect
from ecu_runtime.cli import replay_cmd
from ecu_runtime.cli.main import main
from ecu_runtime.replay.log_reader import read_log
from ecu_runtime.replay.log_writer import write_log
from ecu_runtime.simulation.capture import Capture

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
    assert main([*base, "--set", "adaptation.gain_regular=0.0025", "--scheme", "dual-gain"]) == 3
    out, err = capsys.readouterr()
    changed = json.loads(out)
    assert "does not reproduce the logged live ECU" in err and len(err.splitlines()) == 1
    assert changed["reproduces_live"] is False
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


def replay_json(argv: list[str], capsys) -> tuple[int, dict, str]:
    code = main([*argv, "--json"])
    out, err = capsys.readouterr()
    return code, json.loads(out), err


def test_a_log_of_an_ecu_without_the_latch_replays_by_arrival_by_default(captured_arrival: Capture, capsys):
    """`ecu-runtime run` off SocketCAN takes its inputs as they arrive: replayed latched, its log
    gives other commands and another α̂, which the replay must not report as an answer."""
    code, summary, err = replay_json(["replay", str(captured_arrival.path)], capsys)
    assert code == 0 and err == ""
    choice = summary["live_inputs_choice"]
    assert summary["live_inputs"] == "arrival" and choice["chosen"] == "arrival"
    assert choice["scores"]["arrival"] == 1.0 and choice["scores"]["latched"] < 0.5
    assert summary["live"]["command_agreement"] == 1.0 and summary["live"]["alpha_hat_max_abs_diff"] == 0.0
    assert summary["reproduces_live"] is True


def test_a_replay_that_does_not_reproduce_its_live_ecu_says_so_and_exits_3(
    captured_arrival: Capture, tmp_path: Path, capsys
):
    out = tmp_path / "out"
    code, summary, err = replay_json(
        ["replay", str(captured_arrival.path), "--live-inputs", "latched", "--out", str(out)], capsys
    )
    assert code == 3
    assert len(err.strip().splitlines()) == 1
    assert "does not reproduce the logged live ECU (--live-inputs latched): commands equal" in err
    assert summary["reproduces_live"] is False and summary["not_reproduced"] in err
    assert json.loads((out / "metrics.json").read_text())["reproduces_live"] is False  # still written


def test_a_latched_log_replays_latched_by_default(captured: Capture, capsys):
    code, summary, _ = replay_json(["replay", str(captured.path)], capsys)
    assert code == 0 and summary["live_inputs"] == "latched"
    assert summary["live_inputs_choice"]["scores"]["latched"] == 1.0


def test_frames_on_the_ecus_ids_that_fail_e2e_never_shape_the_replay(
    captured: Capture, tmp_path: Path, capsys
):
    """A hostile node on the rig: random payloads on the ECU's own ids (some with a checksum made
    to pass), on foreign ids, and bad-checksum frames on the sensor ids, all over the log and
    beyond its ends. The replay's origin, length and result are those of the clean log."""
    rng = np.random.default_rng(11)
    frames = read_log(captured.path).frames
    start, end = frames[0].timestamp, frames[-1].timestamp
    hostile = []
    for k in range(2000):
        frame_id = int(rng.choice([0x100, 0x200, 0x0C0, 0x0C2, 0x123, 0x7FF]))
        data = bytearray(rng.integers(0, 256, 8, dtype=np.uint8))
        if frame_id in (0x0C0, 0x0C2):  # the live ECU saw these too; they fail its checksum
            data[0] = e2e_checksum(frame_id, bytes(data)) ^ 1
        elif k % 97 == 0:  # the checksum passes, the counter comes from nowhere
            protect(frame_id, data, int(rng.integers(16)))
        stamp = float(rng.uniform(start - 3.0, end + 3.0))
        hostile.append(can.Message(timestamp=stamp, arbitration_id=frame_id, data=data, is_extended_id=False))
    mixed = tmp_path / "hostile.log"
    write_log(mixed, sorted(frames + hostile, key=lambda m: m.timestamp))
    _, clean, _ = replay_json(["replay", str(captured.path)], capsys)
    code, attacked, _ = replay_json(["replay", str(mixed)], capsys)
    assert code == 0
    for key in ("origin_s", "replayed_s", "live_inputs", "runtime", "live"):
        assert attacked[key] == clean[key], key
    assert sum(attacked["live_rejected_by_id"].values()) > 600


@pytest.mark.parametrize(
    ("name", "content", "problem"),
    [
        ("garbage.blf", bytes(range(256)) * 8, "not a BLF file"),
        ("empty.log", b"", "empty file"),
        ("notes.log", b"hello world\n", "not a candump log"),
        ("notes.asc", b"hello world\n", "not a Vector ASC log"),
        ("garbage.log.gz", b"hello world\n", "not a gzip file"),
        ("x.xyz", b"hello\n", "unknown log format .xyz"),
    ],
)
def test_a_bad_log_file_is_one_line_naming_it_and_status_2(
    tmp_path: Path, name: str, content: bytes, problem: str, capsys
):
    path = tmp_path / name
    path.write_bytes(content)
    assert main(["replay", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"ecu-runtime replay: error: {path}: {problem}") and len(err.splitlines()) == 1


def test_a_log_of_no_consumed_id_is_refused_naming_the_ids(tmp_path: Path, capsys):
    path = tmp_path / "other.log"
    path.write_text("(1.000000) vcan0 123#00112233\n(1.010000) vcan0 124#00\n")
    assert main(["replay", str(path)]) == 2
    err = capsys.readouterr().err
    assert "2 frames, none of an id the runtime consumes (ENGINE_SPEED 0x0C0" in err
    assert len(err.splitlines()) == 1


def test_a_truncated_log_is_replayed_up_to_the_cut_with_a_warning(captured: Capture, tmp_path: Path, capsys):
    data = captured.path.read_bytes()
    cut = tmp_path / "cut.log"
    cut.write_bytes(data[: len(data) // 2 + 7])  # inside a line
    lines = data[: len(data) // 2 + 7].count(b"\n")
    code, summary, err = replay_json(["replay", str(cut)], capsys)
    assert code in (0, 3)  # the replay of what was read; the live comparison covers that part
    assert summary["truncated"] == {
        "at_line": lines + 1,
        "frames": lines,
        "reason": "the last line is incomplete",
    }
    assert summary["frames_read"] == lines
    assert f"warning: {cut}: truncated at line {lines + 1}" in err.splitlines()[0]


def test_replay_refuses_to_write_over_its_input_log(captured: Capture, tmp_path: Path, capsys):
    """`ecu-runtime replay out/replay.log --out out` once turned a 10 506-line log into the
    replay's 1 402 lines; with or without --force the input is never an output."""
    out = tmp_path / "out"
    out.mkdir()
    log = out / "replay.log"
    log.write_bytes(captured.path.read_bytes())
    before = log.read_bytes()
    for force in ([], ["--force"]):
        assert main(["replay", str(log), "--out", str(out), *force]) == 2
        err = capsys.readouterr().err
        assert "is this command's input" in err and len(err.splitlines()) == 1
    assert log.read_bytes() == before and sorted(p.name for p in out.iterdir()) == ["replay.log"]


def test_replay_out_must_be_new_or_empty_unless_force_then_nothing_stale_is_left(
    captured: Capture, tmp_path: Path, capsys
):
    out = tmp_path / "out"
    assert main(["replay", str(captured.path), "--out", str(out), "--frames-format", "blf"]) == 0
    (out / "notes.txt").write_text("mine")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert main(["replay", str(captured.path), "--out", str(out)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert main(["replay", str(captured.path), "--out", str(out), "--force"]) == 0
    names = {p.name for p in out.iterdir()}
    assert names == {
        "replay.log",
        "afr.png",
        "trace.mf4",
        "metrics.json",
        "notes.txt",
        ".ecu-runtime-outputs.json",
    }


def test_a_replay_that_fails_while_writing_leaves_the_earlier_outputs(
    captured: Capture, tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch
):
    out = tmp_path / "out"
    assert main(["replay", str(captured.path), "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def full_disk(*args: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(replay_cmd, "plot_run", full_disk)
    assert main(["replay", str(captured.path), "--out", str(out), "--force"]) == 2
    assert "No space left on device" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_record_never_overwrites_an_existing_log_unless_forced(tmp_path: Path, capsys):
    """`record -o rig.log` on an existing file once truncated a 10 506-frame log to nothing."""
    path = tmp_path / "rig.log"
    path.write_text("(1.000000) vcan0 0C0#00\n")
    argv = ["record", "--interface", "virtual", "--channel", "x", "-o", str(path), "--duration", "0.2"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"{path}: exists; choose another name or pass --force" in err and len(err.splitlines()) == 1
    assert path.read_text() == "(1.000000) vcan0 0C0#00\n"
    assert main([*argv, "--force"]) == 0
    assert path.read_text() == "" and not (tmp_path / "rig.partial.log").exists()


RECORDER = """
import struct, sys, threading, time
from pathlib import Path
import can
from ecu_runtime.cli.main import main

channel, output = sys.argv[1], Path(sys.argv[2])
partial = output.with_name(output.stem + ".partial" + output.suffix)

def send():
    while not partial.exists():  # the recorder listens once it has opened its log
        time.sleep(0.01)
    bus = can.Bus(interface="virtual", channel=channel)
    start = time.time()
    print(repr(start), flush=True)
    for n in range(10**6):
        time.sleep(max(0.0, start + 0.04 * n - time.time()))
        sent_ms = round((time.time() - start) * 1000)
        bus.send(can.Message(arbitration_id=0x1C0, data=struct.pack("<II", n, sent_ms), is_extended_id=False))

threading.Thread(target=send, daemon=True).start()
sys.exit(main(["record", "--interface", "virtual", "--channel", channel, "-o", str(output)]))
"""


def start_recorder(path: Path) -> tuple[subprocess.Popen[str], float]:
    """`ecu-runtime record` in a process of its own, a sender thread beside it putting a frame on
    the bus every 40 ms (its number and when it was sent: a rate at which a second of frames
    fits in the writers' buffers); returns the process and the sender's start."""
    channel = f"kill-{uuid.uuid4().hex}-bus"
    recorder = subprocess.Popen(
        [sys.executable, "-c", RECORDER, channel, str(path)], stdout=subprocess.PIPE, text=True
    )
    return recorder, float(recorder.stdout.readline())


def sent_in(path: Path) -> list[tuple[int, int]]:
    return sorted(struct.unpack("<II", bytes(m.data)) for m in read_log(path).frames)


@pytest.mark.parametrize("suffix", [".log", ".blf"])
def test_a_recorder_killed_outright_leaves_a_log_of_every_frame_older_than_a_second(
    tmp_path: Path, suffix: str
):
    path = tmp_path / f"rig{suffix}"
    recorder, start = start_recorder(path)
    time.sleep(2.5)
    killed_at = time.time()
    recorder.kill()  # SIGKILL: no handler, no flush, no rename
    recorder.wait()
    partial = tmp_path / f"rig.partial{suffix}"
    assert not path.exists() and partial.exists()
    frames = sent_in(partial)  # it parses
    numbers = [n for n, _ in frames]
    assert numbers == list(range(len(numbers))), "a frame older than the last one in the log is missing"
    newest_ms = frames[-1][1]
    assert start + newest_ms / 1000 > killed_at - 1.0, "frames older than a second are missing"


def test_a_recorder_stopped_by_sigterm_writes_its_log_under_the_name_asked_for(tmp_path: Path):
    path = tmp_path / "rig.log"
    recorder, _ = start_recorder(path)
    time.sleep(1.0)
    recorder.send_signal(signal.SIGTERM)
    assert recorder.wait(timeout=30) == 0
    assert not (tmp_path / "rig.partial.log").exists()
    numbers = [n for n, _ in sent_in(path)]
    assert len(numbers) > 10 and numbers == list(range(len(numbers)))


def test_a_log_of_relative_times_is_followed_by_arrival_by_default(captured: Capture, tmp_path: Path, capsys):
    """python-can's .asc keeps times from the first frame: no bus-clock grid can be placed on
    them, so auto follows the arrival order (latched would be refused with a reason)."""
    asc = tmp_path / "run.asc"
    write_log(asc, read_log(captured.path).frames)
    code, summary, _ = replay_json(["replay", str(asc)], capsys)
    assert code == 0 and summary["live_inputs"] == "arrival"
    assert list(summary["live_inputs_choice"]["scores"]) == ["arrival"]
    assert ".asc" in summary["live_inputs_choice"]["reason"] and summary["reproduces_live"] is True
