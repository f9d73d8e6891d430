"""Mass fraction burned from a cylinder pressure trace, the paper's reference method (4.2)–(4.4).

(4.4) ΔP_v,k = P_{k−1} [(V_{k−1}/V_k)^n − 1]: the change a polytropic process would give;
(4.3) ΔP_c,k = ΔP_k − ΔP_v,k: the rest, due to combustion;
(4.2) MFB_k = Σ_{start}^{k} ΔP_c / Σ_{start}^{end} ΔP_c over the combustion window.

As printed, (4.2) omits the Rassweiler–Withrow weighting by V_k/V_ref; it is implemented as
printed, since that is what the paper's reference measured. n is a single polytropic index; a
combustion analyser takes it from the compression, as ``fit_polytropic_index`` does (least-squares
slope of ln p against ln V).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "MfbCurve",
    "combustion_pressure_rise",
    "crossing_angle",
    "fit_polytropic_index",
    "mass_fraction_burned",
]

_NEGLIGIBLE = 1e-9  # relative to the trace's peak: below this Σ ΔP_c is rounding, not combustion


def combustion_pressure_rise(pressure: np.ndarray, volume: np.ndarray, polytropic_index: float) -> np.ndarray:
    """ΔP_c per step (4.3)–(4.4); one element fewer than the trace. Any pressure unit."""
    pressure = np.asarray(pressure, dtype=float)
    volume = np.asarray(volume, dtype=float)
    if pressure.shape != volume.shape or pressure.ndim != 1 or pressure.size < 2:
        raise ValueError("pressure and volume must be 1-D arrays of the same length (≥ 2)")
    change = np.diff(pressure)
    polytropic = pressure[:-1] * ((volume[:-1] / volume[1:]) ** polytropic_index - 1.0)
    return change - polytropic


@dataclass(frozen=True)
class MfbCurve:
    """MFB on the crank grid: 0 before the window, the (4.2) ratio inside, 1 after it."""

    crank_deg: np.ndarray
    mfb: np.ndarray
    start_deg: float
    end_deg: float
    polytropic_index: float


def mass_fraction_burned(
    crank_deg: np.ndarray,
    pressure: np.ndarray,
    volume: np.ndarray,
    polytropic_index: float,
    start_deg: float,
    end_deg: float,
) -> MfbCurve:
    """(4.2)–(4.4) over the window [start_deg, end_deg] of a trace on an increasing crank grid."""
    crank = np.asarray(crank_deg, dtype=float)
    if crank.shape != np.shape(pressure) or np.any(np.diff(crank) <= 0.0):
        raise ValueError("crank_deg must increase and match the pressure trace")
    if not crank[0] <= start_deg < end_deg <= crank[-1]:
        raise ValueError(
            f"window [{start_deg}, {end_deg}] must lie inside the trace [{crank[0]}, {crank[-1]}]"
        )
    rise = combustion_pressure_rise(pressure, volume, polytropic_index)
    first = int(np.searchsorted(crank, start_deg, side="left"))
    last = int(np.searchsorted(crank, end_deg, side="right")) - 1
    window = rise[first:last]  # steps first→first+1 … last−1→last
    total = float(np.sum(window))
    if not total > _NEGLIGIBLE * float(np.max(np.abs(pressure))):
        raise ValueError(f"no combustion pressure rise in [{start_deg}, {end_deg}] (Σ ΔP_c = {total:.3g})")
    mfb = np.zeros(crank.size)
    mfb[first + 1 : last + 1] = np.cumsum(window) / total
    mfb[last + 1 :] = 1.0
    return MfbCurve(crank, mfb, float(crank[first]), float(crank[last]), float(polytropic_index))


def crossing_angle(crank_deg: np.ndarray, values: np.ndarray, level: float) -> float:
    """First angle where ``values`` reaches ``level`` (linear interpolation); NaN if it never does."""
    above = np.flatnonzero(values >= level)
    if above.size == 0:
        return float("nan")
    index = int(above[0])
    if index == 0:
        return float(crank_deg[0])
    before, after = values[index - 1], values[index]
    fraction = (level - before) / (after - before)
    return float(crank_deg[index - 1] + fraction * (crank_deg[index] - crank_deg[index - 1]))


def fit_polytropic_index(pressure: np.ndarray, volume: np.ndarray) -> float:
    """Least-squares n of p V^n = const over a stretch of trace (compression, before injection)."""
    log_v = np.log(np.asarray(volume, dtype=float))
    log_p = np.log(np.asarray(pressure, dtype=float))
    centred_v = log_v - log_v.mean()
    return float(-np.dot(centred_v, log_p - log_p.mean()) / np.dot(centred_v, centred_v))
