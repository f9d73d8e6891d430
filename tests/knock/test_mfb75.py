"""Detection rule (4.7)-(4.9) against hand-built KnockIntCA sequences.

Sequences start at TDC (first_deg = 0) unless a test says otherwise: index k is KnockIntCA(k).
Values are binary fractions so that the equality cases are exact.
"""

from __future__ import annotations

import numpy as np
import pytest

from ecu_runtime.knock.mfb75 import detect_mfb75_degree, interpolate_crossing

T = 0.75  # threshold
R = 1.5  # ratio


def _ca(*values: float) -> np.ndarray:
    return np.array(values, dtype=float)


def test_sharp_rise_is_detected_at_its_first_degree() -> None:
    assert detect_mfb75_degree(_ca(0, 0.125, 0.125, 0.125, 1, 1, 1, 0.5), 0, T, R) == 4


# Degrees 1-2 are above the threshold but fail (4.9) at i = 1 and (4.7) at i = 2 and 3, so only
# i = 4 can be detected, and only if KnockIntCA(3) <= T.


def test_value_equal_to_threshold_before_the_rise_satisfies_4_7() -> None:
    assert detect_mfb75_degree(_ca(0, 1, 1, 0.75, 2, 2, 2), 0, T, R) == 4


def test_value_just_above_threshold_before_the_rise_violates_4_7() -> None:
    assert detect_mfb75_degree(_ca(0, 1, 1, 0.7500001, 2, 2, 2), 0, T, R) is None


def test_values_equal_to_threshold_after_the_rise_satisfy_4_8() -> None:
    assert detect_mfb75_degree(_ca(0, 0.125, 0.125, 0.125, 1, 0.75, 0.75), 0, T, R) == 4


@pytest.mark.parametrize("dip", [5, 6], ids=["i+1", "i+2"])
def test_value_just_below_threshold_within_three_degrees_rejects_the_rise(dip: int) -> None:
    ca = _ca(0, 0.125, 0.125, 0.125, 1, 1, 1, 0.125, 0.125, 0.125)
    ca[dip] = 0.7499999
    assert detect_mfb75_degree(ca, 0, T, R) is None


def test_ratio_met_with_equality_is_detected() -> None:
    # i = 3 with threshold 0.5: 3 · KnockIntCA(3) = 1.5 = 1.5 · (0.25 + 0.25 + 0.5).
    ca = _ca(0, 0.25, 0.25, 0.5, 0.5, 0.5)
    assert detect_mfb75_degree(ca, 0, 0.5, R) == 3


def test_ratio_missed_just_below_equality_rejects_the_degree() -> None:
    ca = _ca(0, 0.25, 0.25, 0.5, 0.5, 0.5)
    ca[3] = 0.4999999
    assert detect_mfb75_degree(ca, 0, 0.4999999, R) is None


def test_ratio_rejects_a_second_rise_after_sustained_activity() -> None:
    # A rise at 2 fails (4.9) (the mean over 1..2 is already high), the dip then a rise at 7 passes.
    ca = _ca(0, 0.625, 1, 1, 1, 0.5, 0.5, 1, 1, 1)
    assert detect_mfb75_degree(ca, 0, T, R) is None
    ca[7:] = 3.0
    assert detect_mfb75_degree(ca, 0, T, R) == 7


def test_first_degree_after_tdc_can_never_meet_the_ratio() -> None:
    # i = 1: the mean of KnockIntCA(1..1) is KnockIntCA(1) itself, and ratio > 1.
    ca = _ca(0, 2, 2, 2, 2)
    assert detect_mfb75_degree(ca, 0, T, R) is None
    assert detect_mfb75_degree(ca, 0, T, 1.0) == 1


def test_degree_zero_enters_4_7_but_not_the_running_mean() -> None:
    # KnockIntCA(0) is large: with it in the mean (4.9) would fail at i = 2; it only has to be <= T
    # for i = 1, which it is not, so i = 1 is rejected by (4.7) and i = 2 is found.
    ca = _ca(50, 0.125, 1, 1, 1)
    assert detect_mfb75_degree(ca, 0, T, R) == 2


def test_degrees_before_tdc_are_not_candidates() -> None:
    # first_deg = -3: a rise at -2 (index 1) is ignored; the one at 6 (index 9) is found.
    ca = _ca(0, 2, 2, 2, 0, 0, 0, 0, 0.125, 1, 1, 1)
    assert detect_mfb75_degree(ca, -3, T, R) == 6


def test_no_rise_gives_none() -> None:
    assert detect_mfb75_degree(np.full(30, 0.125), 0, T, R) is None


def test_rise_too_close_to_the_window_end_gives_none() -> None:
    # Degrees i .. i+2 must all be in the window: the rise at 5 has only 5 and 6.
    assert detect_mfb75_degree(_ca(0, 0.125, 0.125, 0.125, 0.125, 1, 1), 0, T, R) is None


def test_window_shorter_than_the_rule_gives_none() -> None:
    assert detect_mfb75_degree(_ca(0, 1, 1), 0, T, R) is None


def test_window_starting_after_tdc_is_refused() -> None:
    with pytest.raises(ValueError, match="first_deg <= 0"):
        detect_mfb75_degree(np.ones(10), 1, T, R)


@pytest.mark.parametrize(
    ("before", "at", "expected"),
    [(0.25, 1.25, 4.0), (0.75, 1.25, 3.5), (0.25, 0.75, 4.5), (0.75, 0.75, 4.0)],
    ids=["midway", "at-threshold-before", "at-threshold-at", "flat"],
)
def test_interpolated_crossing_between_bin_centres(before: float, at: float, expected: float) -> None:
    ca = _ca(0, 0, 0, before, at, 1, 1)
    assert interpolate_crossing(ca, 0, 4, T) == pytest.approx(expected)
