"""Slider-crank geometry of the Chapter 4 engine (Table 4-1).

Bore 95 mm and stroke 105 mm give V_d = πB²S/4 = 0.744 L (the table's 0.75 L); CR 17:1 gives the
clearance volume V_c = V_d/(CR − 1) = 46.5 cm³. The paper does not give the connecting rod: 165 mm
(l/a = 3.14 with the crank radius a = S/2) is our choice, inside the 3–4 that Heywood (1988, §2.2)
gives for small and medium engines. Crank angle θ in degrees, 0 at firing TDC, negative before it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["EngineGeometry"]

_BOWL_AREA_FACTOR = 1.6  # a re-entrant bowl piston: crown + bowl area over the flat bore area


@dataclass(frozen=True)
class EngineGeometry:
    """Bore, stroke, compression ratio and rod length (m); Table 4-1 values by default."""

    bore_m: float = 0.095
    stroke_m: float = 0.105
    compression_ratio: float = 17.0
    connecting_rod_m: float = 0.165

    def __post_init__(self) -> None:
        for name in ("bore_m", "stroke_m", "connecting_rod_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"EngineGeometry.{name} = {value!r}: must be a finite length > 0")
        if not (math.isfinite(self.compression_ratio) and self.compression_ratio > 1.0):
            raise ValueError(f"EngineGeometry.compression_ratio = {self.compression_ratio!r}: must be > 1")
        if self.connecting_rod_m <= 1.5 * self.crank_radius_m:
            raise ValueError(
                f"EngineGeometry.connecting_rod_m = {self.connecting_rod_m!r}: must exceed 1.5 × the crank "
                f"radius ({1.5 * self.crank_radius_m:.4f} m) for a working slider-crank"
            )

    @property
    def crank_radius_m(self) -> float:
        return self.stroke_m / 2.0

    @property
    def piston_area_m2(self) -> float:
        return math.pi * self.bore_m**2 / 4.0

    @property
    def displacement_m3(self) -> float:
        return self.piston_area_m2 * self.stroke_m

    @property
    def clearance_volume_m3(self) -> float:
        return self.displacement_m3 / (self.compression_ratio - 1.0)

    def piston_travel_m(self, crank_deg: np.ndarray) -> np.ndarray:
        """Distance of the piston from its TDC position: a(1 − cos θ) + l − √(l² − a² sin² θ)."""
        theta = np.radians(crank_deg)
        a, rod = self.crank_radius_m, self.connecting_rod_m
        return a * (1.0 - np.cos(theta)) + rod - np.sqrt(rod * rod - (a * np.sin(theta)) ** 2)

    def volume_m3(self, crank_deg: np.ndarray) -> np.ndarray:
        """V(θ) = V_c + A_p · x(θ): V_c at TDC, V_c + V_d at BDC."""
        return self.clearance_volume_m3 + self.piston_area_m2 * self.piston_travel_m(crank_deg)

    def wall_area_m2(self, crank_deg: np.ndarray) -> np.ndarray:
        """Heat-transfer area: head, bowl piston crown and the liner above the piston (for Woschni)."""
        liner_height = self.volume_m3(crank_deg) / self.piston_area_m2
        return self.piston_area_m2 * (1.0 + _BOWL_AREA_FACTOR) + math.pi * self.bore_m * liner_height

    def mean_piston_speed_m_per_s(self, speed_rpm: float) -> float:
        """S̄_p = 2 S N / 60."""
        return 2.0 * self.stroke_m * speed_rpm / 60.0
