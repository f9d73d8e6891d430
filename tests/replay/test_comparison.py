"""Mode sequences and α̂ pairs between a live ECU and its replay."""

from __future__ import annotations

import numpy as np
import pytest

from ecu_runtime.replay.comparison import compare_live, mode_runs, pair_nearest
from ecu_runtime.replay.frames import Columns


def columns(t: list[float], **values: list[float]) -> Columns:
    return Columns(np.array(t), {k: np.array(v, dtype=float) for k, v in values.items()}, 0)


def test_mode_runs_collapse_repeats():
    names, starts = mode_runs(np.array([0.0, 0.1, 0.2, 0.3, 0.4]), np.array([0, 1, 1, 3, 1]))
    assert names == ["INIT", "OPEN_LOOP", "LIMP", "OPEN_LOOP"]
    np.testing.assert_array_equal(starts, [0.0, 0.1, 0.3, 0.4])


def test_pairs_are_nearest_within_the_gap():
    live, replay = pair_nearest(np.array([0.0, 0.026, 0.2]), np.array([0.001, 0.025, 0.05]), 0.0125)
    np.testing.assert_array_equal(live, [0, 1])
    np.testing.assert_array_equal(replay, [0, 1])


def test_a_replay_that_differs_is_reported():
    t = [0.0, 0.025, 0.05, 0.075]
    live_cmd = columns(t, Mode=[0, 1, 2, 2])
    replay_cmd = columns([x + 0.001 for x in t], Mode=[0, 1, 1, 2])
    live_status = columns([0.0, 0.1], AlphaHat=[1.0, 0.9])
    replay_status = columns([0.0005, 0.1005], AlphaHat=[1.0, 0.93])
    result = compare_live(live_cmd, replay_cmd, live_status, replay_status, 0.025, 0.1)
    assert result.same_mode_sequence  # same order of modes, one step later
    assert result.transition_time_max_diff_s == pytest.approx(0.026)
    assert result.mode_agreement == 0.75
    assert result.first_difference_s == 0.05, "the live time of the first command that differs"
    assert result.alpha_hat_max_abs_diff == pytest.approx(0.03)
    assert result.alpha_hat_final_replay == 0.93


def test_different_mode_order_is_not_the_same_sequence():
    live = columns([0.0, 0.025], Mode=[1, 2])
    replay = columns([0.0, 0.025], Mode=[1, 3])
    status = columns([], AlphaHat=[])
    result = compare_live(live, replay, status, status, 0.025, 0.1)
    assert not result.same_mode_sequence and result.transition_time_max_diff_s is None
    assert compare_live(live, live, status, status, 0.025, 0.1).first_difference_s is None
    assert result.alpha_hat_compared == 0 and result.alpha_hat_max_abs_diff is None


def test_status_frames_pair_within_half_the_status_period():
    """The replay's 100 ms status task can sit on another 25 ms release than the live one's."""
    cmd = columns([0.0, 0.025], Mode=[1, 1])
    live_status = columns([0.0, 0.1, 0.2], AlphaHat=[1.0, 0.9, 0.8])
    replay_status = columns([0.025, 0.125, 0.225], AlphaHat=[1.0, 0.91, 0.8])
    result = compare_live(cmd, cmd, live_status, replay_status, 0.025, 0.1)
    assert result.alpha_hat_compared == 3
    assert result.alpha_hat_max_abs_diff == pytest.approx(0.01)
