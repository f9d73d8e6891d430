"""The progress bar draws only on a terminal, and the replay reports its progress."""

from __future__ import annotations

import io

from ecu_runtime.calibration import Calibration
from ecu_runtime.replay.log_reader import read_log
from ecu_runtime.replay.offline import replay_offline
from ecu_runtime.replay.progress import ProgressBar
from ecu_runtime.simulation.capture import Capture


def test_nothing_is_drawn_when_not_a_terminal():
    stream = io.StringIO()
    bar = ProgressBar("replay", stream)
    bar(0.5)
    bar.close()
    assert stream.getvalue() == ""


def test_the_bar_redraws_in_place_once_per_percent():
    stream = io.StringIO()
    bar = ProgressBar("replay", stream, enabled=True)
    for fraction in (0.5, 0.501, 1.0):
        bar(fraction)
    bar.close()
    frames = stream.getvalue().split("\r")[1:]
    assert len(frames) == 2
    assert frames[0] == "replay [###############...............]  50%"
    assert frames[1].startswith("replay [" + "#" * 30 + "] 100%") and frames[1].endswith("\n")


def test_replay_reports_growing_fractions(calibration: Calibration, captured: Capture):
    seen: list[float] = []
    replay_offline(calibration, read_log(captured.path), progress=seen.append)
    assert len(seen) == 2  # every 400 releases, and at the end
    assert 0.0 < seen[0] < 1.0 and seen[-1] == 1.0
