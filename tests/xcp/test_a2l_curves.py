"""The Table 3-3 schedule as a CURVE over an AXIS_PTS of |λ error|, read by pya2ldb and tuned by pyxcp
at the A2L's addresses on a running slave: the axis has as many points as the curve has values (its
first, the implied 0, is memory that reads 0 and takes no other value)."""

from __future__ import annotations

import struct

import pytest
from pya2l import model
from pyxcp.types import XcpResponseError

from .helpers import master, served, unique_channel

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


def _read(x, address: int, count: int) -> tuple[float, ...]:
    x.setMta(address)
    return struct.unpack(f"<{count}d", x.upload(8 * count))


def test_pyxcp_tunes_one_point_of_the_schedule_at_the_a2l_addresses(stack, curve):
    values, axes = curve
    axis = axes[AXIS]
    channel = unique_channel()
    with served(stack.slave, channel), master(channel) as x:
        x.connect()
        x.getCommModeInfo()
        x.cond_unlock()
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
