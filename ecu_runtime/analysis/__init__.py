"""Robust stability of the adaptive LQG AFR loop, Section 3.4 (3.32)–(3.56); docs/robust-stability.md."""

from ecu_runtime.analysis.closed_loop import FORMS, ClosedLoop, ClosedLoopForm, closed_loop, delta_range
from ecu_runtime.analysis.lmi import (
    LmiResult,
    RateBoundSearch,
    balancing_transform,
    check,
    lmi_blocks,
    max_rate_bound,
    verified_margin,
)
from ecu_runtime.analysis.rate_polytope import RatePolytope, rate_polytope
from ecu_runtime.analysis.robust import (
    EstimatorPoleForm,
    PlacedGains,
    fuel_gain_polytope,
    pole_placement_gains,
    spectral_radii,
    speed_fuel_polytope,
)

__all__ = [
    "FORMS",
    "ClosedLoop",
    "ClosedLoopForm",
    "EstimatorPoleForm",
    "LmiResult",
    "PlacedGains",
    "RateBoundSearch",
    "RatePolytope",
    "balancing_transform",
    "check",
    "closed_loop",
    "delta_range",
    "fuel_gain_polytope",
    "lmi_blocks",
    "max_rate_bound",
    "pole_placement_gains",
    "rate_polytope",
    "spectral_radii",
    "speed_fuel_polytope",
    "verified_margin",
]
