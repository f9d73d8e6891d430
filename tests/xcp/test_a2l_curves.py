"""Curves and maps, read by pya2ldb and tuned by pyxcp at the A2L's addresses on a running slave: the
Table 3-3 schedule as a CURVE over an AXIS_PTS of |λ error| (its first point, the implied 0, is memory
that reads 0 and takes no other value), the knock maps' fields as CURVEs and MAPs over the reference
point and the blend classes or cumulative fractions; every axis as long as its data."""

from __future__ import annotations

import itertools
import math
import re
import struct
from contextlib import contextmanager
from pathlib import Path

import pytest
from pya2l import model
from pyxcp.types import XcpResponseError

from ecu_runtime.calibration import load_calibration, with_updates

from .helpers import make_stack, master, served, unique_channel
from .test_a2l_tool import a2l_of
from .test_layout import KNOCK

DIESEL = Path(__file__).resolve().parents[2] / "calibrations" / "diesel_biodiesel.toml"
KNOCK_INT = "knock.blend_map.points.knock_int"

GAIN = "adaptation.schedule_gain"
AXIS = "adaptation.schedule_lambda_error"


@pytest.fixture(scope="module")
def curve(parsed_a2l):
    session = parsed_a2l.session
    values = session.query(model.Characteristic).filter_by(name=GAIN).one()
    axes = {a.name: a for a in session.query(model.AxisPts).all()}
    return values, axes


def test_every_curve_has_an_axis_as_long_as_its_values(parsed_a2l, curve):
    layout = parsed_a2l.layout
    values, axes = curve
    (descr,) = values.axis_descr
    axis = axes[descr.axis_pts_ref.axisPoints]
    assert (values.type, descr.attribute) == ("CURVE", "COM_AXIS")
    assert descr.maxAxisPoints == axis.maxAxisPoints == layout.by_path[GAIN].count == 6
    assert axis.address + 8 * axis.maxAxisPoints == layout.by_path[AXIS].end
    assert (axis.lowerLimit, axis.upperLimit) == (0.0, 3.0)
    deposits = {r.name: r for r in parsed_a2l.session.query(model.RecordLayout).all()}
    assert deposits["RL_AXIS_FLOAT64_IEEE"].axis_pts_x.datatype == "FLOAT64_IEEE"


@contextmanager
def unlocked_master(slave):
    """pyxcp connected to ``slave`` over an in-process virtual bus, calibration unlocked."""
    channel = unique_channel()
    with served(slave, channel), master(channel) as x:
        x.connect()
        x.getCommModeInfo()
        x.cond_unlock()
        yield x


def _read(x, address: int, count: int) -> tuple[float, ...]:
    x.setMta(address)
    return struct.unpack(f"<{count}d", x.upload(8 * count))


def test_pyxcp_tunes_one_point_of_the_schedule_at_the_a2l_addresses(stack, curve):
    values, axes = curve
    axis = axes[AXIS]
    with unlocked_master(stack.slave) as x:
        assert _read(x, axis.address, 6) == (0.0, 0.01, 0.02, 0.03, 0.04, 0.05)
        assert _read(x, values.address, 6) == (1e-4, 2.5e-4, 5e-4, 6.2e-3, 0.0125, 0.0125)

        x.push(values.address + 3 * 8, 0, struct.pack("<d", 4e-3))
        assert stack.mailbox.take_pending().calibration.adaptation.schedule_gain[3] == 4e-3
        x.push(axis.address + 2 * 8, 0, struct.pack("<d", 0.025))
        tuned = stack.mailbox.take_pending().calibration.adaptation
        assert tuned.schedule_lambda_error == (0.01, 0.025, 0.03, 0.04, 0.05)
        assert tuned.schedule_gain[3] == 4e-3
        assert _read(x, axis.address, 6) == (0.0, 0.01, 0.025, 0.03, 0.04, 0.05)

        # Validated as any write: an axis out of order, or the implied 0 moved, is refused.
        for address, value in ((axis.address + 2 * 8, 0.035), (axis.address, 0.005)):
            with pytest.raises(XcpResponseError):
                x.push(address, 0, struct.pack("<d", value))
        assert _read(x, axis.address, 6) == (0.0, 0.01, 0.025, 0.03, 0.04, 0.05)
        assert stack.mailbox.take_pending() is None


@pytest.fixture(scope="module")
def diesel(tmp_path_factory):
    return a2l_of(load_calibration(DIESEL), tmp_path_factory.mktemp("a2l"))


def test_every_axis_of_the_diesel_a2l_is_as_long_as_its_data(diesel):
    _, layout, session = diesel
    assert _shaped_objects_match_memory(layout, session) == {"CURVE", "MAP"}


def test_a_speed_load_table_is_a_map_over_its_two_breakpoint_axes(calibration, tmp_path):
    _, layout, session = a2l_of(with_updates(calibration, {"knock": KNOCK}), tmp_path)
    assert _shaped_objects_match_memory(layout, session) == {"CURVE", "MAP"}
    threshold = session.query(model.Characteristic).filter_by(name="knock.threshold.values").one()
    x, y = threshold.axis_descr
    assert (threshold.type, x.axis_pts_ref.axisPoints, y.axis_pts_ref.axisPoints) == (
        "MAP", "knock.threshold.load_imep_bar", "knock.threshold.speed_rpm")  # fmt: skip
    assert (x.maxAxisPoints, y.maxAxisPoints) == (3, 2)


def _shaped_objects_match_memory(layout, session) -> set[str]:
    """Every CURVE and MAP: its axes as long as their AXIS_PTS, its data that long and contiguous at
    its address; the kinds of objects found."""
    axes = {a.name: a for a in session.query(model.AxisPts).all()}
    shaped = [c for c in session.query(model.Characteristic).all() if c.type in ("CURVE", "MAP")]
    for c in shaped:
        lengths = []
        for descr in c.axis_descr:
            if descr.attribute == "COM_AXIS":
                assert axes[descr.axis_pts_ref.axisPoints].maxAxisPoints == descr.maxAxisPoints, c.name
            lengths.append(descr.maxAxisPoints)
        assert len(lengths) == (1 if c.type == "CURVE" else 2), c.name
        data = [p for p in layout.parameters if re.sub(r"\[\d+\]", "", p.path) == c.name]
        assert data[0].address == c.address, c.name
        assert all(b.address == a.end for a, b in itertools.pairwise(data)), c.name
        assert sum(p.count for p in data) == math.prod(lengths), c.name
    return {c.type for c in shaped}


def test_pyxcp_tunes_one_element_of_the_blend_map_at_the_a2l_address(diesel, tmp_path):
    cal, _, session = diesel
    knock_int = session.query(model.Characteristic).filter_by(name=KNOCK_INT).one()
    classes = len(cal.knock.blend_map.classes)
    point, blend = 2, 1  # y: the reference point, x: the class (stored fastest)
    address = knock_int.address + 8 * (point * classes + blend)
    shipped = cal.knock.blend_map.points[point].knock_int
    stack = make_stack(cal, tmp_path)
    try:
        with unlocked_master(stack.slave) as x:
            assert _read(x, address, 1) == (shipped[blend],)
            x.push(address, 0, struct.pack("<d", 14.25))
            tuned = stack.mailbox.take_pending().calibration.knock.blend_map.points[point].knock_int
            assert tuned == (shipped[0], 14.25, shipped[2])
            with pytest.raises(XcpResponseError):  # validated as any write: KnockInt is >= 0
                x.push(address, 0, struct.pack("<d", -1.0))
            assert _read(x, address, 1) == (14.25,)
    finally:
        stack.service.close()
