"""The speed-scheduled gain table: exact at breakpoints, close in between, clamped outside."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from ecu_runtime.control.from_calibration import speed_design_parameters
from ecu_runtime.control.gain_table import GainTable, design_row


@pytest.fixture(scope="module")
def params(calibration):
    return speed_design_parameters(calibration)


@pytest.fixture(scope="module")
def table(params):
    return GainTable(params)


def test_table_spans_calibrated_speed_range(table):
    assert table.speeds_rpm[0] == 600.0
    assert table.speeds_rpm[-1] == 5500.0
    assert len(table.speeds_rpm) == 50


def test_lookup_at_breakpoint_is_the_exact_design(table, params):
    np.testing.assert_allclose(table.lookup(1500.0).row, design_row(params, 1500.0), rtol=1e-12)


def test_interpolation_within_one_percent_of_exact_design_at_midpoints(table, params):
    worst = 0.0
    for speed in np.arange(650.0, 5500.0, 100.0):
        exact = design_row(params, speed)
        error = np.abs(table.lookup(speed).row - exact) / np.maximum(np.abs(exact), 1e-3)
        worst = max(worst, float(np.max(error)))
    assert worst < 0.01


def test_interpolation_is_continuous_across_a_breakpoint(table):
    below, above = table.lookup(1499.999).row, table.lookup(1500.001).row
    assert np.max(np.abs(np.subtract(below, above))) < 1e-5


def test_speeds_outside_table_are_clamped(table):
    np.testing.assert_array_equal(table.lookup(100.0).row, table.lookup(600.0).row)
    np.testing.assert_array_equal(table.lookup(9000.0).row, table.lookup(5500.0).row)


def test_lookup_gives_the_gains_as_plain_floats_sliced_from_the_row(table):
    gains = table.lookup(2000.0)
    row = np.asarray(gains.row)
    np.testing.assert_array_equal(np.array(gains.A), row[0:9].reshape(3, 3))
    assert (gains.B, gains.Kf, gains.Kx) == (tuple(row[9:12]), tuple(row[12:15]), tuple(row[15:18]))
    assert gains.Ke == row[18]
    assert all(type(v) is float for v in gains.row)


def test_a_table_designed_on_first_use_gives_the_eager_tables_numbers(table, params):
    lazy = GainTable(params, eager=False)
    assert lazy.designed_speeds_rpm == []
    speeds = [1523.7, 1550.0, 1599.9, 100.0, 5800.0]
    assert [lazy.lookup(s).row for s in speeds] == [table.lookup(s).row for s in speeds]
    assert lazy.designed_speeds_rpm == [600.0, 700.0, 1500.0, 1600.0, 5400.0, 5500.0]  # three cells
    assert np.array_equal(lazy.rows, table.rows)
    assert len(lazy.designed_speeds_rpm) == len(table.designed_speeds_rpm) == 50


def test_a_table_and_its_parameters_pickle_as_the_designer_process_sends_them(table, params):
    """A calibration write's table is designed in a child process: the parameters go there and
    the table comes back pickled, compiled or not, with the same numbers."""
    redesigned = GainTable(pickle.loads(pickle.dumps(params)))
    back = pickle.loads(pickle.dumps(redesigned))
    np.testing.assert_array_equal(back.rows, table.rows)
    for speed in (600.0, 1234.5, 5500.0):
        assert back.lookup(speed).row == table.lookup(speed).row
