"""Slider-crank geometry of Table 4-1."""

from __future__ import annotations

import numpy as np
import pytest

from hil_sim.diesel import EngineGeometry


def test_table_4_1_engine_displaces_three_quarters_of_a_litre() -> None:
    geometry = EngineGeometry()
    assert geometry.displacement_m3 == pytest.approx(np.pi / 4 * 0.095**2 * 0.105)
    assert geometry.displacement_m3 == pytest.approx(0.75e-3, rel=0.01)


def test_volume_is_the_clearance_at_tdc_and_the_total_at_bdc() -> None:
    geometry = EngineGeometry()
    at_tdc, at_bdc, at_bdc_before = geometry.volume_m3(np.array([0.0, 180.0, -180.0]))
    assert at_tdc == pytest.approx(geometry.clearance_volume_m3, rel=1e-12)
    assert at_bdc == pytest.approx(geometry.clearance_volume_m3 + geometry.displacement_m3, rel=1e-12)
    assert at_bdc_before == pytest.approx(at_bdc, rel=1e-12)
    assert at_bdc / at_tdc == pytest.approx(17.0, rel=1e-12)


def test_volume_is_symmetric_about_tdc_and_grows_monotonically_to_bdc() -> None:
    geometry = EngineGeometry()
    theta = np.linspace(0.0, 180.0, 1801)
    volume = geometry.volume_m3(theta)
    assert np.allclose(volume, geometry.volume_m3(-theta), rtol=1e-13)
    assert np.all(np.diff(volume) > 0.0)


def test_finite_rod_makes_the_piston_pass_mid_stroke_before_90_degrees() -> None:
    # with l/a = 3.14 the piston is past half stroke at 90° (rod angularity), unlike a pure sinusoid
    geometry = EngineGeometry()
    travel = geometry.piston_travel_m(np.array([90.0]))[0]
    rod, crank = geometry.connecting_rod_m, geometry.crank_radius_m
    assert travel == pytest.approx(crank + rod - np.sqrt(rod**2 - crank**2))
    assert travel > geometry.stroke_m / 2


@pytest.mark.parametrize(
    ("field", "value"),
    [("bore_m", 0.0), ("stroke_m", -0.1), ("compression_ratio", 1.0), ("connecting_rod_m", 0.06)],
)
def test_impossible_geometry_is_refused_naming_the_field(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        EngineGeometry(**{field: value})
