"""Lean-NOx trap: storage that fills while lean and empties when regenerated, and its request.

Storage s ∈ [0, 1] of the trap's capacity, with a = ṁ_air/ṁ_ref:

    ds/dt = k_store · a · g(λ) · (1 - s)  -  k_regen · a · r(λ) · s

g(λ): engine-out NOx (peaking near λ 1.1, Gaussian width 0.35) that a lean trap can store (gated
off below λ 1.0..1.05), normalised so g(1.3) = 1; the (1 - s) factor is the trap's falling
efficiency as it fills. r(λ): reductant excess, 0 above λ 1.03, 1 below λ 0.99. With the default
rates, s goes 10 % → 80 % in ~56 s at λ 1.3 and back in ~3 s at λ 1.0, so with the ECU's
transitions a request lasts ≈ 4 s every ≈ 60 s (Section 3.5.3). The request holds until s falls
below the low threshold or regeneration has been active for ``max_regen_s``; while the ECU
refuses (λ stays lean) it simply persists.
"""

from __future__ import annotations

import math

from hil_sim.scenario import LntSection

__all__ = ["LeanNoxTrap", "nox_storage_drive", "regeneration_drive"]

_NOX_PEAK_LAMBDA = 1.1
_NOX_WIDTH_LAMBDA = 0.35
_NOX_AT_REFERENCE = math.exp(-(((1.3 - _NOX_PEAK_LAMBDA) / _NOX_WIDTH_LAMBDA) ** 2))
_STORE_GATE = (1.0, 1.05)
_REGEN_GATE = (1.03, 0.99)
REGEN_ACTIVE_DRIVE = 0.5


def _smoothstep(edge0: float, edge1: float, x: float) -> float:
    """0 at edge0, 1 at edge1, C¹ in between (either edge order)."""
    u = min(max((x - edge0) / (edge1 - edge0), 0.0), 1.0)
    return u * u * (3.0 - 2.0 * u)


def nox_storage_drive(exhaust_lambda: float) -> float:
    """g(λ): relative NOx storage rate, 1 at λ 1.3."""
    low, high = _STORE_GATE
    if exhaust_lambda <= low:
        return 0.0
    deviation = (exhaust_lambda - _NOX_PEAK_LAMBDA) / _NOX_WIDTH_LAMBDA
    drive = math.exp(-deviation * deviation) / _NOX_AT_REFERENCE
    return drive if exhaust_lambda >= high else drive * _smoothstep(low, high, exhaust_lambda)


def regeneration_drive(exhaust_lambda: float) -> float:
    """r(λ): relative regeneration rate, 1 when rich enough."""
    lean, rich = _REGEN_GATE
    if exhaust_lambda >= lean:
        return 0.0
    return 1.0 if exhaust_lambda <= rich else _smoothstep(lean, rich, exhaust_lambda)


class LeanNoxTrap:
    """Storage state and request hysteresis, stepped at a fixed interval by the engine."""

    def __init__(self, config: LntSection) -> None:
        self.config = config
        self.storage = config.initial_storage_percent / 100.0
        self.request = False
        self.active = False
        self._per_air = 1.0 / config.reference_air_g_per_s
        self._store_rate, self._regen_rate = config.store_rate_per_s, config.regen_rate_per_s
        self._high = config.high_percent / 100.0
        self._low = config.low_percent / 100.0
        self._active_s = 0.0
        self._retry_in_s = 0.0

    @property
    def storage_percent(self) -> float:
        return 100.0 * self.storage

    def step(self, dt_s: float, exhaust_lambda: float, air_g_per_s: float) -> None:
        """Advance storage and request by ``dt_s`` with the exhaust λ and air flow at the trap."""
        air = air_g_per_s * self._per_air
        regen = regeneration_drive(exhaust_lambda)
        storage = self.storage
        rate = self._store_rate * air * nox_storage_drive(exhaust_lambda) * (1.0 - storage)
        if regen:
            rate -= self._regen_rate * air * regen * storage
        self.storage = min(max(storage + rate * dt_s, 0.0), 1.0)
        self.active = regen >= REGEN_ACTIVE_DRIVE
        self._update_request(dt_s)

    def _update_request(self, dt_s: float) -> None:
        if self.request:
            self._active_s += dt_s if self.active else 0.0
            if self.storage <= self._low:
                self.request = False
            elif self._active_s >= self.config.max_regen_s:
                self.request = False
                self._retry_in_s = self.config.retry_after_s
        else:
            self._retry_in_s = max(self._retry_in_s - dt_s, 0.0)
            if self.config.requests and self.storage >= self._high and self._retry_in_s == 0.0:
                self.request = True
                self._active_s = 0.0
