"""Robust stability of the adaptive LQG AFR loop, Section 3.4 (3.32)–(3.56); docs/robust-stability.md.

The names below are loaded on first use (PEP 562): `closed_loop` is light, `lmi` imports cvxpy
(0.4 s), which `ecu-runtime analyze --help`, listing the closed-loop forms, should not pay for.
"""

from __future__ import annotations

import importlib
from typing import Any

_MODULE_OF = {
    "ClosedLoop": "closed_loop",
    "ClosedLoopForm": "closed_loop",
    "FORMS": "closed_loop",
    "closed_loop": "closed_loop",
    "delta_range": "closed_loop",
    "GATE_PATHS": "gate",
    "GateParameters": "gate",
    "GateVerdict": "gate",
    "certify": "gate",
    "gate_parameters": "gate",
    "LmiProblem": "lmi",
    "LmiResult": "lmi",
    "RateBoundSearch": "lmi",
    "Verdict": "lmi",
    "balancing_transform": "lmi",
    "block_name": "lmi",
    "check": "lmi",
    "common_certificate": "lmi",
    "lmi_blocks": "lmi",
    "max_rate_bound": "lmi",
    "verified_margin": "lmi",
    "verify": "lmi",
    "RatePolytope": "rate_polytope",
    "rate_polytope": "rate_polytope",
    "EstimatorPoleForm": "robust",
    "PlacedGains": "robust",
    "fuel_gain_polytope": "robust",
    "pole_placement_gains": "robust",
    "spectral_radii": "robust",
    "speed_fuel_polytope": "robust",
}
__all__ = list(_MODULE_OF)


def __getattr__(name: str) -> Any:
    if name not in _MODULE_OF:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_MODULE_OF[name]}"), name)
