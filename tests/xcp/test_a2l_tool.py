"""What a calibration tool checks in the A2L of both shipped calibrations, read back by pya2ldb:
finite limits that the calibration model enforces, ``%w.p`` display formats, one COMPU_METHOD per
unit and verbal tables for the string choices."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
from pya2l import model

from ecu_runtime.calibration import Calibration, CalibrationError, load_calibration, with_updates
from ecu_runtime.xcp.a2l import generate_a2l, object_names
from ecu_runtime.xcp.layout import FLOAT64, CalibrationLayout, Parameter
from ecu_runtime.xcp.protocol import slave_identity

from .conftest import parse_a2l
from .helpers import DB, measurement_registry

CALIBRATIONS = sorted((Path(__file__).resolve().parents[2] / "calibrations").glob("*.toml"))
FORMAT = re.compile(r"%\d+\.\d+")


def a2l_of(cal: Calibration, directory: Path):
    """The calibration, its layout and its A2L as pya2ldb reads it."""
    layout = CalibrationLayout.from_calibration(cal)
    registry = measurement_registry(layout, DB)
    path = directory / "ecu.a2l"
    path.write_text(generate_a2l(layout, registry, slave_identity(layout, registry)), encoding="ascii")
    return cal, layout, parse_a2l(path)


@pytest.fixture(scope="module", params=CALIBRATIONS, ids=lambda path: path.stem)
def shipped(request, tmp_path_factory):
    return a2l_of(load_calibration(request.param), tmp_path_factory.mktemp("a2l"))


def _objects(session):
    return [*session.query(model.Characteristic).all(), *session.query(model.AxisPts).all()]


def test_every_limit_is_finite_and_holds_the_shipped_value(shipped):
    cal, layout, session = shipped
    objects = _objects(session)
    assert sorted(o.name for o in objects) == sorted(object_names(layout))
    for o in objects:
        assert math.isfinite(o.lowerLimit) and math.isfinite(o.upperLimit), o.name
        assert abs(o.lowerLimit) <= 1e7 and abs(o.upperLimit) <= 1e7, (o.name, o.lowerLimit, o.upperLimit)
    for p in layout.parameters:
        values = _elements(p.value_in(cal))
        assert all(p.lower <= layout_value(p, v) <= p.upper for v in values), (p.path, values)


def _elements(value):
    if isinstance(value, tuple):
        return [e for v in value for e in _elements(v)]
    return [value]


def layout_value(p: Parameter, value):
    return p.choices.index(value) if p.choices else value


def test_the_model_refuses_a_value_past_either_limit(shipped):
    """The A2L's limits are the schema's own: just past one, the calibration model refuses the value."""
    cal, layout, _ = shipped
    image = layout.encode(cal)
    for p in layout.parameters:
        if p.dtype is not FLOAT64 or p.read_only_reason:
            continue
        for past in (math.nextafter(p.lower, -math.inf), math.nextafter(p.upper, math.inf)):
            changed = bytearray(image)
            start = p.address - layout.base
            changed[start : start + 8] = FLOAT64.pack(past)
            with pytest.raises(CalibrationError, match=re.escape(p.path.rsplit(".", 1)[-1].split("[")[0])):
                with_updates(cal, layout.updates(cal, [p], bytes(changed)))


def test_formats_are_width_and_precision(shipped):
    _, _, session = shipped
    methods = session.query(model.CompuMethod).all()
    assert methods
    for method in methods:
        assert FORMAT.fullmatch(method.format), (method.name, method.format)


def test_one_conversion_per_unit_and_verbal_tables_for_scheme_and_mode(shipped):
    _, layout, session = shipped
    methods = {m.name: m for m in session.query(model.CompuMethod).all()}
    numeric = [m for m in methods.values() if m.conversionType in ("IDENTICAL", "RAT_FUNC")]
    units = [m.unit for m in numeric]
    assert len(units) == len(set(units))
    assert {p.unit for p in layout.parameters if not p.choices} <= set(units)
    for o in session.query(model.Characteristic).all():
        assert o.conversion in methods, o.name
    tables = {t.name: [(p.inVal, p.outVal) for p in t.pairs] for t in session.query(model.CompuVtab).all()}
    assert tables["VT_adaptation.scheme"][3] == (3.0, "scheduled")
    assert tables["VT_afr.mode"], tables.keys()
    assert methods["CM_afr.mode"].conversionType == "TAB_VERB"
