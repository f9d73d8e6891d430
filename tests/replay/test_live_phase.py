"""The replayed status task on the live one's releases, whatever release the replay starts on."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ecu_runtime.cli.main import main
from ecu_runtime.replay.live_phase import OnPhase, live_phase
from ecu_runtime.simulation.capture import Capture

PERIOD_S = 0.025


def test_a_frame_belongs_to_the_release_of_the_last_command_before_it():
    """Commands of releases 7..40 sent 1-24 ms late (so neither rounding nor flooring their times
    finds the release), the status frames right after the commands of releases 2 mod 4."""
    releases = np.arange(7, 41)
    late = 0.001 + 0.023 * ((releases * 37) % 11) / 10
    commands = releases * PERIOD_S + late
    status = commands[releases % 4 == 2] + 1e-5
    assert live_phase(status, commands, releases, 4) == 2
    unknown = np.full(len(releases), -1)
    assert live_phase(status, commands, unknown, 4) == 0  # nothing to tell by: the executive's own


def test_on_phase_runs_the_task_on_its_phase_only():
    ran: list[int] = []

    class Task:
        period_steps = 4

        def on_step(self, now_s: float) -> None:
            ran.append(round(now_s / PERIOD_S))

    task = OnPhase(Task(), 3, PERIOD_S)
    for k in range(12):
        task.on_step(k * PERIOD_S)
    assert ran == [3, 7, 11]


def test_a_log_that_lost_the_first_command_still_compares_each_status_with_its_release(
    captured: Capture, tmp_path: Path, capsys
):
    """The replay starts at the live ECU's second release, so its own status releases would lie
    one release off the live ones; α̂ during the fuel step would then differ by a step's
    adaptation. On the live phase, it is the live α̂ to the last digit."""
    lines = captured.path.read_text().splitlines(keepends=True)
    first = next(i for i, line in enumerate(lines) if " 100#" in line)
    log = tmp_path / "first-command-lost.log"
    log.write_text("".join(lines[:first] + lines[first + 1 :]))
    assert main(["replay", str(log), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["live"]["alpha_hat_max_abs_diff"] == 0.0
    assert summary["live"]["command_agreement"] > 0.99
