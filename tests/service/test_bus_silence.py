"""A bus that brings no consumed frame for a second is one warning, and its end another."""

from __future__ import annotations

import logging

import pytest

from ecu_runtime.service.bus_silence import SilenceWatch

STEP_S = 0.1  # the watch's period: every 4th 25 ms release


def run(watch: SilenceWatch, frames: list[int]) -> None:
    """One check per 100 ms; `frames[k]` is the consumed-frame count at the k-th."""
    counts = iter(frames)
    watch.frames = lambda: next(counts)
    for k in range(len(frames)):
        watch.on_step(k * STEP_S)


def events(caplog: pytest.LogCaptureFixture) -> list[tuple[str, int, dict]]:
    return [(r.event, r.levelno, r.fields) for r in caplog.records if hasattr(r, "event")]


def test_nothing_ever_received_is_one_warning_after_a_second(caplog):
    caplog.set_level(logging.INFO)
    run(SilenceWatch(lambda: 0), [0] * 10)  # checks at 0 .. 0.9 s
    assert events(caplog) == []
    watch = SilenceWatch(lambda: 0)
    run(watch, [0] * 40)
    assert [(name, level) for name, level, _ in events(caplog)] == [("bus_silent", logging.WARNING)]
    assert events(caplog)[0][2] == {"frames_so_far": 0}
    assert "(none yet)" in caplog.records[0].getMessage()
    assert watch.silent and watch.silences == 1


def test_frames_that_stop_and_come_back_are_a_warning_each_way(caplog):
    caplog.set_level(logging.INFO)
    watch = SilenceWatch(lambda: 0)
    flowing = list(range(0, 40, 4))  # 1 s of frames
    run(watch, [*flowing, *[flowing[-1]] * 15, flowing[-1] + 1, flowing[-1] + 5])
    assert [(name, level) for name, level, _ in events(caplog)] == [
        ("bus_silent", logging.WARNING),
        ("bus_frames_back", logging.WARNING),
    ]
    assert events(caplog)[0][2] == {"frames_so_far": flowing[-1]}
    assert events(caplog)[1][2]["silent_s"] == pytest.approx(1.6)  # last frame at 0.9 s, back at 2.5 s
    assert not watch.silent and watch.silences == 1


def test_a_gap_shorter_than_the_silence_is_not_reported(caplog):
    caplog.set_level(logging.INFO)
    run(SilenceWatch(lambda: 0), [1, 2, *[2] * 9, 3, 4])
    assert events(caplog) == []
