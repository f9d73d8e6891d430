"""MFB75 location from KnockIntCA by the detection rule (4.7)-(4.9).

MFB75 is at crank degree i when

    KnockIntCA(i-1) <= Thresh                                   (4.7)
    KnockIntCA(j)   >= Thresh  for j = i, i+1, i+2              (4.8)
    KnockIntCA(i)   >= ratio · (1/i) Σ_{j=1..i} KnockIntCA(j)   (4.9)

Reading of the indices: i and j are crank degrees after firing TDC. The paper's KnockInt (4.5) is
referenced to TDC, its figures put MFB75 5-13° after TDC (Table 4-2), and with an absolute crank
angle (its plots put TDC at 180°) the mean in (4.9) would run over the whole compression stroke,
which carries no knock, and the rule would be vacuous. So the running mean covers the degrees
1..i after TDC, including i itself, exactly as printed (degree 0, [TDC, TDC+1°), enters (4.7) for
i = 1 but not the mean), and candidates are i >= 1. The first i in crank order that satisfies all
three conditions is the detection. Because the mean includes KnockIntCA(i), (4.9) with ratio >= 1
can never hold at i = 1: a detection is at 2° after TDC or later.

Equalities satisfy the rule, as the printed ≤ and ≥ say. (4.9) is evaluated as
i·KnockIntCA(i) >= ratio·Σ, which is the same inequality for i > 0 without the rounding of a
division, so a sequence built to meet it exactly is detected.
"""

from __future__ import annotations

import numpy as np

__all__ = ["detect_mfb75_degree", "interpolate_crossing"]


def detect_mfb75_degree(
    knock_int_ca: np.ndarray, first_deg: int, threshold: float, ratio: float
) -> int | None:
    """Crank degree i after TDC of MFB75 by (4.7)-(4.9), or None when no degree satisfies the rule.

    ``knock_int_ca[k]`` is KnockIntCA(first_deg + k); ``first_deg`` must be <= 0 so that degrees
    0 and 1 onward are present.
    """
    if first_deg > 0:
        raise ValueError(f"KnockIntCA must start at or before TDC (first_deg <= 0), got {first_deg!r}")
    last_candidate = first_deg + knock_int_ca.size - 3  # i + 2 must be present
    if last_candidate < 1:
        return None
    after_tdc = knock_int_ca[1 - first_deg :]  # KnockIntCA(1), KnockIntCA(2), ...
    candidates = after_tdc[:last_candidate]  # KnockIntCA(i), i = 1 .. last_candidate
    previous = knock_int_ca[-first_deg : -first_deg + last_candidate]  # KnockIntCA(i - 1)
    degrees = np.arange(1, last_candidate + 1)
    above = (
        (candidates >= threshold)
        & (after_tdc[1 : last_candidate + 1] >= threshold)
        & (after_tdc[2 : last_candidate + 2] >= threshold)
    )
    rising = (previous <= threshold) & above
    sharp = degrees * candidates >= ratio * np.cumsum(candidates)
    hits = np.flatnonzero(rising & sharp)
    return int(degrees[hits[0]]) if hits.size else None


def interpolate_crossing(knock_int_ca: np.ndarray, first_deg: int, degree: int, threshold: float) -> float:
    """Crank angle where KnockIntCA crosses ``threshold`` between degrees ``degree - 1`` and ``degree``.

    Each KnockIntCA value is placed at its degree's centre (i + 0.5), so the result lies in
    [degree - 0.5, degree + 0.5] and equals ``degree`` on average: a finer reading of the same rule,
    not a shift of it. Equal neighbours (both at the threshold) give ``degree``.
    """
    before = float(knock_int_ca[degree - 1 - first_deg])
    at = float(knock_int_ca[degree - first_deg])
    rise = at - before
    fraction = 0.5 if rise <= 0 else (threshold - before) / rise
    return degree - 0.5 + fraction
