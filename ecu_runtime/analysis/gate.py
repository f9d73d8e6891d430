"""The robust-stability gate on calibration writes: the fuel-gain LMI test at every speed breakpoint.

The runtime schedules its gains over speed, so the loop that runs at a breakpoint is that
breakpoint's plant with that breakpoint's Kf, Kx, Ke. The gate proves each of them robust to the
fuel-gain error δ, the polytope {A_CL(δ_min), A_CL(δ_max)} of (3.41)–(3.42), at the calibration's
rate bound b = adaptation.rate_bound, with the LMIs (3.55)–(3.56) of `lmi`. The speed itself is
frozen at each breakpoint: the speed-varying polytope (`analyze --speed-varying`) takes ~7 s per
test, more than a write may wait.

δ range: δ = α/α̂ − 1 (3.39, exact air flow). The fuel's α lies between 1 (the base fuel) and
σ_BD/σ_DS (the heaviest blend), and the adaptive law keeps α̂ inside [alpha_min, alpha_max], so
δ_min = α_lo/alpha_max − 1 and δ_max = α_hi/alpha_min − 1: wider α limits widen the polytope.
(3.40) is the special case α̂ ∈ [α_lo, α_hi].

Speed: compiling the problem once (`LmiProblem`) and judging each breakpoint first with the
certificate found at the previous one (a numpy eigenvalue check, milliseconds; the gains vary
smoothly with speed) leaves a few Clarabel solves for a 50-breakpoint table. Every breakpoint is
still decided by `lmi.verify` on its own vertices, so carrying a certificate never passes a loop
that its own certificate would not.

The light part (what the gate reads, its parameters and verdict) imports no cvxpy: the calibration
service uses it in the ECU's process; only `certify` (run in the design child process) needs the
[analysis] extra.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ecu_runtime.analysis.closed_loop import closed_loop
from ecu_runtime.analysis.rate_polytope import rate_polytope
from ecu_runtime.calibration import Calibration
from ecu_runtime.control.from_calibration import speed_design_parameters
from ecu_runtime.control.gain_table import GainTable, ScheduledGains, SpeedDesignParameters
from ecu_runtime.control.plant import DiscretePlant

if TYPE_CHECKING:
    from ecu_runtime.analysis.lmi import LmiProblem

GATE_PATHS: tuple[str, ...] = (
    "plant.tau1_s",
    "plant.tau2_s",
    "plant.tau3_s",
    "plant.reference_speed_rpm",
    "plant.sample_time_s",
    "plant.speed_min_rpm",
    "plant.speed_max_rpm",
    "plant.speed_table_step_rpm",
    "plant.stoich_afr_base",
    "plant.stoich_afr_blend",
    "lqg.Q",
    "lqg.R",
    "lqg.W",
    "lqg.V",
    "adaptation.alpha_min",
    "adaptation.alpha_max",
    "adaptation.rate_bound",
)
"""Every calibration parameter `gate_parameters` reads (tested against it): a write that changes
none of them keeps the running calibration's certificate. The adaptation gains appear in no
A_CL(δ): how fast they let α̂, and so δ, move must stay within rate_bound (`adaptation_rate`)."""

RATE_PATHS: tuple[str, ...] = (
    "plant.stoich_afr_base",
    "plant.stoich_afr_blend",
    "lqg.u_max",
    "references.open_loop_lambda",
    "adaptation.scheme",
    "adaptation.gain_regular",
    "adaptation.gain_open_loop",
    "adaptation.gain_regen",
    "adaptation.schedule_gain",
    "adaptation.normalisation",
    "adaptation.alpha_min",
    "adaptation.alpha_max",
    "adaptation.rate_bound",
)
"""Every calibration parameter `adaptation_rate` reads (tested against it): where the adaptation
gains enter the certificate. Checked in the ECU's own process: it needs no solver."""

ANALYSIS_MODULES = ("cvxpy", "clarabel")
"""What `certify` imports: the [analysis] extra."""


@dataclass(frozen=True)
class GateParameters:
    """Everything the certificate depends on; `key` is hashable, for caching verdicts."""

    design: SpeedDesignParameters
    delta_min: float
    delta_max: float
    rate_bound: float

    @property
    def key(self) -> tuple[object, ...]:
        design = tuple(
            tuple(np.asarray(value, dtype=float).ravel()) if isinstance(value, np.ndarray) else value
            for value in (getattr(self.design, f.name) for f in dataclasses.fields(self.design))
        )
        return (design, self.delta_min, self.delta_max, self.rate_bound)


@dataclass(frozen=True)
class GateVerdict:
    """The gate's answer: passed, or the first breakpoint whose loop could not be certified."""

    passed: bool
    rate_bound: float
    speed_rpm: float  # the failed breakpoint; when passed, the one with the smallest margin
    weakest: str  # `lmi.block_name` of the block that sets the margin there
    margin: float  # verified margin there (the smallest of all breakpoints when passed)
    breakpoints: int  # breakpoints decided (all of them when passed)
    solves: int  # Clarabel solves among them (the others took the previous certificate)
    elapsed_s: float

    @property
    def reason(self) -> str:
        """One line for the audit log and the XCP "last refusal"."""
        verdict = "feasible" if self.passed else "infeasible"
        return (
            f"robust-stability certificate {verdict} at b = {self.rate_bound:g}: {self.weakest} "
            f"(speed {self.speed_rpm:.0f} rpm) margin {self.margin:.1e}"
        )


def alpha_delta_range(
    stoich_base: float, stoich_blend: float, alpha_min: float, alpha_max: float
) -> tuple[float, float]:
    """[δ_min, δ_max] of δ = α/α̂ − 1 for a fuel between base and blend and α̂ in [alpha_min, alpha_max]."""
    if min(stoich_base, stoich_blend, alpha_min) <= 0 or alpha_max < alpha_min:
        raise ValueError(
            f"need σ's > 0 and 0 < alpha_min <= alpha_max, got {stoich_base}, {stoich_blend}, "
            f"{alpha_min}, {alpha_max}"
        )
    ratio = stoich_blend / stoich_base
    return min(ratio, 1.0) / alpha_max - 1.0, max(ratio, 1.0) / alpha_min - 1.0


def gate_parameters(cal: Calibration) -> GateParameters:
    """What the gate reads from a calibration (exactly the `GATE_PATHS`)."""
    p, a = cal.plant, cal.adaptation
    delta_min, delta_max = alpha_delta_range(p.stoich_afr_base, p.stoich_afr_blend, a.alpha_min, a.alpha_max)
    return GateParameters(speed_design_parameters(cal), delta_min, delta_max, a.rate_bound)


@dataclass(frozen=True)
class AdaptationRate:
    """How fast the adaptive law (3.15)–(3.16) can move δ: what `rate_bound` must cover."""

    gain: float
    """The largest Γ the scheme uses (in the schedule, the largest entry)."""
    alpha_step: float
    """A bound on |α̂(k) − α̂(k−1)|."""
    rate: float
    """A bound on |δ(k) − δ(k−1)| as a fraction of δ's range: the b the gains need."""

    def refusal(self, rate_bound: float) -> str | None:
        """Why a calibration with these gains fails at `rate_bound` (one line), or None. At b = 1
        the certificate holds for any variation of δ within its range, whatever the gains."""
        if self.rate <= rate_bound or rate_bound >= 1.0:
            return None
        return (
            f"adaptation too fast for the robust-stability certificate: Γ = {self.gain:g} moves δ by up to "
            f"{self.rate:.3g} of its range per sample, more than adaptation.rate_bound = {rate_bound:g}"
        )


def adaptation_rate(cal: Calibration) -> AdaptationRate:
    """The largest change of δ = α/α̂ − 1 between two samples that the adaptive law allows.

    One step moves α̂ by Γ ε z = Γ (x3 − α̂ z) z / (1 + N z²) (3.15)–(3.16). In the regression
    (3.13) x3 = α z, so |Δα̂| = Γ |α − α̂| z² / (1 + N z²), which grows with z. The regressor is
    σ_DS times the commanded fuel/air ratio through unit-gain lags, and the command is Φ/(α̂ σ_DS)
    (3.3), so z ≤ Φ_max/alpha_min, with Φ_max the larger of lqg.u_max (the tracker's limit) and the
    open-loop reference's Φ; |α − α̂| is at most the distance between the fuels' α and the α̂
    limits, and the projection keeps |Δα̂| ≤ alpha_max − alpha_min. Then |Δδ| = α |Δα̂| /(α̂ α̂') ≤
    α_hi |Δα̂| / alpha_min². Sensor noise on x3 is not in this bound (it adds Γ |n| z/(1 + N z²)).
    """
    p, a = cal.plant, cal.adaptation
    ratio = p.stoich_afr_blend / p.stoich_afr_base
    alpha_lo, alpha_hi = min(ratio, 1.0), max(ratio, 1.0)
    gains = {
        "regular": (a.gain_regular,),
        "semi-active": (a.gain_regen,),
        "dual-gain": (a.gain_open_loop, a.gain_regen),
        "scheduled": tuple(a.schedule_gain),
    }[str(a.scheme)]
    gain = max(gains)
    alpha_error = max(alpha_hi - a.alpha_min, a.alpha_max - alpha_lo)
    z_max = max(cal.lqg.u_max, 1.0 / cal.references.open_loop_lambda) / a.alpha_min
    step = min(gain * alpha_error * z_max**2 / (1.0 + a.normalisation * z_max**2), a.alpha_max - a.alpha_min)
    delta_min, delta_max = alpha_delta_range(p.stoich_afr_base, p.stoich_afr_blend, a.alpha_min, a.alpha_max)
    return AdaptationRate(gain, step, alpha_hi * step / a.alpha_min**2 / (delta_max - delta_min))


def missing_analysis_extra() -> str | None:
    """Why `certify` cannot run here (one line), or None; looks the modules up without importing them."""
    missing = [name for name in ANALYSIS_MODULES if importlib.util.find_spec(name) is None]
    if not missing:
        return None
    return f"needs {', '.join(missing)}: pip install 'ecu-runtime[analysis]'"


OUTPUT = np.array([[0.0, 0.0, 1.0]])
"""C of eq (3.10): the sensor measures the third lag (the table rows hold A and B only)."""


_PROBLEMS: dict[float | None, LmiProblem] = {}
"""Compiled problems by rate bound (None: the common quadratic one), kept for the life of the
(design) process."""


def _problem(rate_bound: float | None) -> LmiProblem:
    from ecu_runtime.analysis.lmi import LmiProblem  # noqa: PLC0415 - cvxpy: see module docstring

    if rate_bound not in _PROBLEMS:
        polytope = None if rate_bound is None else rate_polytope(2, rate_bound)
        _PROBLEMS[rate_bound] = LmiProblem(7, 2, polytope)
    return _PROBLEMS[rate_bound]


REACH = 1.2
"""A certificate found at speed N typically also holds from about N/1.25 to 1.3 N (measured on the
shipped calibration: 1600 rpm's covers 1200–2100 rpm), so the search for the lowest breakpoint not
yet certified solves at the breakpoint nearest REACH times its speed first."""


class BreakpointVertices:
    """The polytope {A_CL(δ_min), A_CL(δ_max)} of each breakpoint of a table, built when first asked."""

    def __init__(self, params: GateParameters, table: GainTable) -> None:
        self.params = params
        self.sample_time_s = table.sample_time_s
        self._rows = table.rows
        self._vertices: dict[int, list[np.ndarray]] = {}

    def at(self, index: int) -> list[np.ndarray]:
        """The two vertices at breakpoint `index` (the table's row `index`: its plant and gains)."""
        if index not in self._vertices:
            gains = ScheduledGains.of_row(self._rows[index].tolist())
            plant = DiscretePlant(
                np.array(gains.A), np.array(gains.B).reshape(3, 1), OUTPUT, self.sample_time_s
            )
            loop = closed_loop(plant, gains.Kf, gains.Kx, gains.Ke)
            self._vertices[index] = [loop.at(self.params.delta_min), loop.at(self.params.delta_max)]
        return self._vertices[index]


def certify(params: GateParameters, table: GainTable | None = None) -> GateVerdict:
    """The LMI test at b at every breakpoint of `table` (designed from `params` when not given).

    Breakpoints are certified from the lowest speed up. For the lowest one not yet certified, a
    certificate is sought at the breakpoint nearest REACH times its speed (at that speed itself if
    the last search did not reach it): first a common quadratic Lyapunov function
    (`lmi.common_certificate`, a tenth of the time), else the full (3.55)–(3.56) search; the
    certificate is then tried on its neighbours on both sides until it fails. A breakpoint whose
    own full search finds no certificate fails the gate.
    """
    from ecu_runtime.analysis.lmi import check, common_certificate, verify  # noqa: PLC0415 - cvxpy

    started = time.perf_counter()
    table = GainTable(params.design) if table is None else table
    speeds = np.array([float(speed) for speed in table.speeds_rpm])
    polytope = rate_polytope(2, params.rate_bound)
    problem, common = _problem(params.rate_bound), _problem(None)
    cover = BreakpointVertices(params, table)
    margins: dict[int, tuple[float, str]] = {}
    first, reach, solves = 0, REACH, 0
    while first < len(speeds):
        target = max(first, int(np.argmin(np.abs(speeds - reach * speeds[first]))))
        vertices = cover.at(target)
        certificate = common_certificate(vertices, common)
        verdict = verify(vertices, polytope, *certificate) if certificate is not None else None
        if verdict is None or not verdict.feasible:
            result = check(vertices, params.rate_bound, problem=problem)
            solves += 1
            if not result.feasible or result.certificate is None:
                return GateVerdict(
                    False,
                    params.rate_bound,
                    float(speeds[target]),
                    result.weakest_block or "no certificate",
                    result.verified_margin,
                    len(margins) + 1,
                    solves,
                    time.perf_counter() - started,
                )
            certificate = result.certificate
            margins[target] = (result.verified_margin, result.weakest_block)
        else:
            margins[target] = (verdict.margin, verdict.weakest)
        for step in (1, -1):
            index = target + step
            while first <= index < len(speeds) and index not in margins:
                verdict = verify(cover.at(index), polytope, *certificate)
                if not verdict.feasible:
                    break
                margins[index] = (verdict.margin, verdict.weakest)
                index += step
        reached = first in margins
        while first in margins:
            first += 1
        reach = REACH if reached else 1.0
    weakest = min(margins, key=lambda index: margins[index][0])
    margin, block = margins[weakest]
    elapsed = time.perf_counter() - started
    return GateVerdict(
        True, params.rate_bound, float(speeds[weakest]), block, margin, len(speeds), solves, elapsed
    )
