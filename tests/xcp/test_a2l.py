"""The generated A2L, read back with an independent parser (pya2ldb): every parameter and signal with
its address, type, limits and unit, and IF_DATA XCP that the embedded A2ML grammar accepts."""

from __future__ import annotations

import pytest
from pya2l import model

from ecu_runtime.calibration import with_updates
from ecu_runtime.xcp.a2l import ascii_text, generate_a2l, object_names
from ecu_runtime.xcp.layout import CalibrationLayout
from ecu_runtime.xcp.memory import INFO_BASE
from ecu_runtime.xcp.protocol import slave_identity

from .conftest import ParsedA2l, parse_a2l
from .helpers import DB, measurement_registry
from .test_layout import KNOCK


@pytest.fixture(scope="module")
def generated(parsed_a2l: ParsedA2l):
    return parsed_a2l.layout, parsed_a2l.registry, parsed_a2l.identity, parsed_a2l.session


def test_every_parameter_is_a_characteristic_at_its_address(generated):
    """Every parameter but the axis of a curve, which is an AXIS_PTS (tests/xcp/test_a2l_curves.py)."""
    layout, _, _, session = generated
    found = {c.name: c for c in session.query(model.Characteristic).all()}
    axes = {a.name for a in session.query(model.AxisPts).all()}
    assert axes == {"adaptation.schedule_lambda_error"}
    assert set(found) == set(layout.by_path) - axes
    for p in layout.parameters:
        if p.path in axes:
            continue
        c = found[p.path]
        assert c.address == p.address
        assert c.deposit == f"RL_{p.dtype.a2l_name}"
        assert (c.lowerLimit, c.upperLimit) == (pytest.approx(p.lower), pytest.approx(p.upper))
        assert c.type == (
            "CURVE" if p.path == "adaptation.schedule_gain" else "VAL_BLK" if p.shape else "VALUE"
        )


def test_limits_and_units_of_named_parameters(generated):
    _, _, _, session = generated
    lam = session.query(model.Characteristic).filter_by(name="references.open_loop_lambda").one()
    assert (lam.lowerLimit, lam.upperLimit) == (0.5, 3.0)
    tau = session.query(model.Characteristic).filter_by(name="plant.tau1_s").one()
    assert tau.phys_unit.unit == "s"
    units = {m.name: m.unit for m in session.query(model.CompuMethod).all()}
    assert units[tau.conversion] == "s"
    gain = session.query(model.Characteristic).filter_by(name="adaptation.gain_regular").one()
    assert units[gain.conversion] == "-"


def test_matrices_and_lists_carry_their_dimensions(generated):
    _, _, _, session = generated
    q = session.query(model.Characteristic).filter_by(name="lqg.Q").one()
    assert list(q.matrix_dim.numbers) == [4, 4]
    gains = session.query(model.Characteristic).filter_by(name="adaptation.schedule_gain").one()
    assert gains.type == "CURVE" and gains.axis_descr[0].maxAxisPoints == 6


def test_string_choices_are_a_verbal_table(generated):
    _, _, _, session = generated
    scheme = session.query(model.Characteristic).filter_by(name="adaptation.scheme").one()
    method = session.query(model.CompuMethod).filter_by(name=scheme.conversion).one()
    assert method.conversionType == "TAB_VERB"
    table = session.query(model.CompuVtab).filter_by(name="VT_adaptation.scheme").one()
    assert [(p.inVal, p.outVal) for p in table.pairs] == [
        (0.0, "regular"), (1.0, "semi-active"), (2.0, "dual-gain"), (3.0, "scheduled")]  # fmt: skip


def test_the_executive_period_is_read_only(generated):
    _, _, _, session = generated
    assert session.query(model.Characteristic).filter_by(name="plant.sample_time_s").one().read_only
    assert not session.query(model.Characteristic).filter_by(name="plant.tau1_s").one().read_only


def test_every_measurement_signal_is_a_measurement(generated):
    _, registry, _, session = generated
    found = {m.name: m for m in session.query(model.Measurement).all()}
    assert set(found) == {m.name for m in registry.measurements}
    alpha = found["afr.alpha_hat"]
    assert alpha.ecu_address.address == registry.measurements[0].address
    assert alpha.datatype == "FLOAT32_IEEE"
    assert (alpha.lowerLimit, alpha.upperLimit) == (0.0, pytest.approx(1.6))
    assert found["afr.mode"].datatype == "UBYTE"


def test_epk_and_names_identify_the_image(generated):
    layout, _, identity, session = generated
    mod_par = session.query(model.ModPar).one()
    assert mod_par.epk.identifier == identity.epk
    assert mod_par.addr_epk[0].address == INFO_BASE
    segment = {s.name: s for s in mod_par.memory_segment}["calibration"]
    assert (segment.address, segment.size) == (layout.base, layout.size)


def test_if_data_xcp_parses_against_the_embedded_grammar(generated):
    _, _, _, session = generated
    module = session.query(model.Module).one()
    (parsed,) = session.parse_ifdata(module.if_data)
    common, transport = parsed["XCP"]
    protocol = common["PROTOCOL_LAYER"]
    assert protocol[8:12] == [8, 8, "BYTE_ORDER_MSB_LAST", "ADDRESS_GRANULARITY_BYTE"]
    assert protocol[12]["COMMUNICATION_MODE_SUPPORTED"] == {"BLOCK": {"SLAVE": True, "MASTER": [43, 0]}}
    daq = common["DAQ"]
    assert daq[0] == "DYNAMIC"
    events = daq[10]["EVENT"]
    assert [e[0] for e in events] == ["task_25ms", "knock_cycle"]
    assert events[0][5:7] == [25, 6]  # 25 × 1 ms
    assert transport["XCP_ON_CAN"][1] == {"CAN_ID_MASTER": 0x7E0, "CAN_ID_SLAVE": 0x7E1, "BAUDRATE": 500000}


def test_segment_if_data_declares_two_pages_and_crc32(generated):
    _, _, _, session = generated
    segment = {s.name: s for s in session.query(model.ModPar).one().memory_segment}["calibration"]
    (parsed,) = session.parse_ifdata(segment.if_data)
    number, pages, *_, details = parsed["XCP"][0]["SEGMENT"]
    assert (number, pages) == (0, 2)
    assert details["CHECKSUM"][0] == "XCP_CRC_32"
    assert details["PAGE"][1][3] == "XCP_WRITE_ACCESS_NOT_ALLOWED"


def test_text_is_ascii_with_greek_spelled_out():
    assert ascii_text('α̂ and τ² for "Φ"') == 'alpha_hat and tau^2 for \\"Phi\\"'


def test_nested_parameter_names_parse(calibration, tmp_path):
    cal = with_updates(calibration, {"knock": KNOCK})
    layout = CalibrationLayout.from_calibration(cal)
    registry = measurement_registry(layout, DB)
    identity = slave_identity(layout, registry)
    path = tmp_path / "knock.a2l"
    path.write_text(generate_a2l(layout, registry, identity), encoding="ascii")
    session = parse_a2l(path)
    names = {c.name for c in session.query(model.Characteristic).all()}
    names |= {a.name for a in session.query(model.AxisPts).all()}
    assert names == set(object_names(layout))
    knock_int = session.query(model.Characteristic).filter_by(name="knock.blend_map.points.knock_int").one()
    assert knock_int.type == "MAP"
    assert knock_int.address == layout.by_path["knock.blend_map.points[0].knock_int"].address
    assert layout.by_path["knock.blend_map.points[1].knock_int"].address == knock_int.address + 3 * 8
