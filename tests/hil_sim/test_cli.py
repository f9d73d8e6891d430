"""hil-sim in process on a virtual bus: runs a short scenario, answers commands, stops on SIGTERM."""

from __future__ import annotations

import os
import signal
import threading

import can
import pytest

from hil_sim.cli import main
from tests.hil_sim.conftest import DB, reference_checksum


@pytest.fixture
def listener() -> can.BusABC:
    bus = can.Bus(interface="virtual", channel="hil-cli-test", preserve_timestamps=True)
    yield bus
    bus.shutdown()


def drain(bus: can.BusABC) -> list[can.Message]:
    frames = []
    while (msg := bus.recv(0.0)) is not None:
        frames.append(msg)
    return frames


def test_runs_a_short_scenario_and_prints_a_summary(
    listener: can.BusABC, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--interface", "virtual", "--channel", "hil-cli-test", "--scenario", "steady-gasoline"]
    assert main([*argv, "--duration", "1.0", "--time-scale", "20"]) == 0
    frames = drain(listener)
    assert len(frames) == 3 * 101 + 11 + 41
    assert all(f.data[0] == reference_checksum(f.data, f.arbitration_id) for f in frames)
    out = capsys.readouterr().out
    assert out.startswith("hil-sim steady-gasoline: 1.000 s simulated in ")
    assert "355 frames sent" in out


def test_applies_commands_received_while_running(
    listener: can.BusABC, capsys: pytest.CaptureFixture[str]
) -> None:
    message = DB.get_message_by_name("INJECTOR_CMD")
    data = bytearray(
        message.encode(
            {
                "Checksum": 0,
                "Counter": 1,
                "Mode": 1,
                "InjectorPulse": 1.5,
                "FuelMass": 14.4,
                "PhiCommand": 0.9,
            }
        )
    )
    data[0] = reference_checksum(data, message.frame_id)
    command = can.Message(arbitration_id=message.frame_id, is_extended_id=False, data=data)
    timer = threading.Timer(0.2, listener.send, (command,))  # once the engine's bus exists (0.5 s run)
    timer.start()
    argv = ["--interface", "virtual", "--channel", "hil-cli-test", "--scenario", "steady-gasoline"]
    try:
        assert main([*argv, "--duration", "1.0", "--time-scale", "2"]) == 0
    finally:
        timer.cancel()
    assert "1 commands applied" in capsys.readouterr().out


def test_sigterm_ends_the_run_cleanly(listener: can.BusABC, capsys: pytest.CaptureFixture[str]) -> None:
    timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGTERM))
    timer.start()
    argv = ["--interface", "virtual", "--channel", "hil-cli-test", "--scenario", "steady-gasoline"]
    try:
        assert main(argv) == 0  # 10 s scenario in real time, stopped after ~0.3 s
    finally:
        timer.cancel()
    assert "(interrupted)" in capsys.readouterr().out
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def test_an_unknown_scenario_exits_with_status_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--interface", "virtual", "--channel", "x", "--scenario", "nope"]) == 2
    assert "no scenario named 'nope'" in capsys.readouterr().err


@pytest.mark.parametrize("content", [None, "not a dbc", 'VERSION ""\n'])
def test_an_unusable_dbc_exits_with_status_2_and_one_line(
    tmp_path, capsys: pytest.CaptureFixture[str], content: str | None
) -> None:
    """Missing, unreadable, or without INJECTOR_CMD: one line naming the file, no traceback."""
    dbc = tmp_path / "engine.dbc"
    if content is not None:
        dbc.write_text(content)
    argv = ["--interface", "virtual", "--channel", "x", "--scenario", "steady-gasoline", "--dbc", str(dbc)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"hil-sim: DBC {dbc}: ") and err.count("\n") == 1
