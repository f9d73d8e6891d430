"""Crank-angle-synchronous knock processing of Chapter 4: MFB75 and the biodiesel blend.

window (frames → one cycle's samples) → bandpass (3-18 kHz, zero phase) → integrals (KnockIntCA
(4.6), KnockInt (4.5)) → MFB75 by the calibrated method: mfb75 (rule (4.7)-(4.9)) or cumulative
(crossings of the cumulative KnockIntCA, mapped over the operating point) → blend (KnockInt and
MFB75 together, smoothed), composed by :class:`~ecu_runtime.knock.detector.KnockDetector`; maps
holds the run-time map lookups. Pure computation: no CAN, no clock.
"""

from ecu_runtime.knock.blend import BlendMap, BlendSample, BlendSmoother, fit_blend_map
from ecu_runtime.knock.detector import KnockDetector, KnockResult, OperatingPoint
from ecu_runtime.knock.window import KnockWindow, WindowAssembler

__all__ = [
    "BlendMap",
    "BlendSample",
    "BlendSmoother",
    "KnockDetector",
    "KnockResult",
    "KnockWindow",
    "OperatingPoint",
    "WindowAssembler",
    "fit_blend_map",
]
