"""Parameter-dependent Lyapunov LMIs (3.52)–(3.56) for a polytope {A_i} with bounded rate b.

With P(β) = Σ β_i P_i, Ω(β) = Σ β_i Ω_i (3.52)–(3.53) and the vertices g^j = (f^j, h^j) of Ψ_b
(`rate_polytope`), the LMIs are, for A_j = Σ f^j_i A_i, P_j = Σ f^j_i P_i, Ω_j = Σ f^j_i Ω_i (3.54):

    (3.55)  [[Σ (f^j_i + h^j_i) P_i, A_j Ω_j], [Ω_jᵀ A_jᵀ, Ω_j + Ω_jᵀ − P_j]] ≻ 0,        j = 1..M
    (3.56)  [[Σ (f^j_i + f^l_i + h^j_i + h^l_i) P_i, A_j Ω_l + A_l Ω_j], [(·)ᵀ, Θ_jl]] ≻ 0,   j < l
            Θ_jl = Ω_j + Ω_jᵀ + Ω_l + Ω_lᵀ − P_j − P_l,          and P_i ≻ 0.

Why they suffice: (3.55) at γ ∈ Λ_M expanded in γ is Σ_j γ_j² (3.55)_j + Σ_{j<l} γ_j γ_l (3.56)_jl,
and since Ω + Ωᵀ − P ⪯ Ωᵀ P⁻¹ Ω its Schur complement gives A(β) P(β) A(β)ᵀ ≺ P(β + Δβ), i.e.
V_k = xᵀ P(β(k))⁻¹ x decreases along every trajectory whose parameter rate stays in Ψ_b.

Strictness: the LMIs are homogeneous in (P, Ω), so the search maximises a margin t with every
block ⪰ t I, P_i ⪰ t I and the normalisation P_i ⪯ I. P = Ω = 0 makes t = 0 attainable, so the
problem always has an optimum t* ∈ [0, 1] (no infeasibility certificate is needed). The solver is
only the search: "feasible" is decided on the returned P_i, Ω_i, by recomputing every block's
eigenvalues with numpy; the verified margin (smallest eigenvalue over blocks and P_i, divided by
max λ_max(P_i), so scale-free) must exceed `min_margin`, well above the solver's feasibility and
gap tolerances (1e-8), so solver noise at an infeasible b cannot pass.

Coordinates: the test is invariant under x → T x (A_i → T A_i T⁻¹, P_i → T P_i Tᵀ, Ω_i → T Ω_i Tᵀ,
every block congruent to the original), the margin is not. In (x, x̂, e) the states x and x̂ are
nearly collinear and cond(P_i) reaches 1e4–1e5, which pushes feasible margins towards the noise.
So the search runs in balanced coordinates (`balancing_transform`) and the P_i, Ω_i are mapped
back and re-verified (all eigenvalues > 0) in the original ones.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from itertools import combinations
from typing import Any

import cvxpy as cp
import numpy as np
from scipy.linalg import solve_discrete_lyapunov

from ecu_runtime.analysis.rate_polytope import RatePolytope, rate_polytope

DEFAULT_MIN_MARGIN = 1e-7
DEFAULT_TOLERANCE = 1e-3


@dataclass(frozen=True)
class LmiResult:
    """Outcome of one LMI test at rate bound b."""

    feasible: bool
    status: str  # cvxpy status; "optimal_inaccurate" can still be feasible if it verifies
    margin: float  # solver's t*; nan when it returned no point
    verified_margin: float  # numpy, balanced coordinates: min eig(blocks, P_i) / max λ_max(P_i)
    weakest_block: str  # `block_name` of the block that sets verified_margin ("" when no point)
    rate_bound: float
    n_lmis: int  # M of (3.55) plus M(M−1)/2 of (3.56)
    P: tuple[np.ndarray, ...] | None  # P_i in the caller's coordinates, when feasible
    Omega: tuple[np.ndarray, ...] | None  # Ω_i in the caller's coordinates, when feasible
    certificate: tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]] | None  # (P_i, Ω_i) found, any verdict
    transform: np.ndarray  # T of the balanced coordinates x → T x used for the search
    solve_time_s: float


@dataclass(frozen=True)
class RateBoundSearch:
    """Bisection on b: b_max is proven feasible, b_infeasible (if any) was refuted, gap ≤ tolerance."""

    b_max: float | None  # None when even the frozen case b = 0 is not proven stable
    b_infeasible: float | None  # None when b = 1 (arbitrarily fast variation) is feasible
    result: LmiResult  # the test at b_max (at b = 0 when b_max is None)
    evaluations: int


def lmi_blocks(
    vertices: Sequence[np.ndarray],
    polytope: RatePolytope,
    P: Sequence[Any],
    Omega: Sequence[Any],
    bmat: Callable[[list[list[Any]]], Any],
) -> list[Any]:
    """The M blocks (3.55) then the M(M−1)/2 blocks (3.56), for numpy arrays or cvxpy expressions.

    `bmat` is `np.block` or `cp.bmat`; the same code builds the constraints and re-checks them.
    """

    def combine(weights: np.ndarray, items: Sequence[Any]) -> Any:
        return sum(float(w) * item for w, item in zip(weights, items, strict=True) if w != 0.0)

    A = [combine(f, vertices) for f in polytope.f]
    Pj = [combine(f, P) for f in polytope.f]
    Oj = [combine(f, Omega) for f in polytope.f]
    Pnext = [combine(f + h, P) for f, h in zip(polytope.f, polytope.h, strict=True)]
    blocks = [
        bmat([[Pnext[j], A[j] @ Oj[j]], [(A[j] @ Oj[j]).T, Oj[j] + Oj[j].T - Pj[j]]])
        for j in range(polytope.n_vertices)
    ]
    for j, k in combinations(range(polytope.n_vertices), 2):  # (j, l) of (3.56)
        cross = A[j] @ Oj[k] + A[k] @ Oj[j]
        theta = Oj[j] + Oj[j].T + Oj[k] + Oj[k].T - Pj[j] - Pj[k]
        blocks.append(bmat([[Pnext[j] + Pnext[k], cross], [cross.T, theta]]))
    return blocks


def block_margins(
    vertices: Sequence[np.ndarray],
    polytope: RatePolytope,
    P: Sequence[np.ndarray],
    Omega: Sequence[np.ndarray],
) -> np.ndarray:
    """Smallest eigenvalue of each (3.55)/(3.56) block, then of each P_i, over max λ_max(P_i), by numpy.

    In the order of `lmi_blocks` then P_1..P_N, so `block_name` says which one an index is.
    """
    blocks = lmi_blocks(vertices, polytope, P, Omega, np.block) + list(P)
    smallest = np.array([float(np.linalg.eigvalsh((X + X.T) / 2).min()) for X in blocks])
    scale = max(float(np.linalg.eigvalsh(p).max()) for p in P)
    return smallest / scale if scale > 0.0 else np.full(len(blocks), np.nan)


def verified_margin(
    vertices: Sequence[np.ndarray],
    polytope: RatePolytope,
    P: Sequence[np.ndarray],
    Omega: Sequence[np.ndarray],
) -> float:
    """Smallest eigenvalue over all (3.55)/(3.56) blocks and the P_i over max λ_max(P_i), by numpy."""
    return float(block_margins(vertices, polytope, P, Omega).min())


def block_name(polytope: RatePolytope, index: int) -> str:
    """Which LMI the `block_margins` entry `index` is, with the Ψ_b vertices g^j numbered from 1."""
    m = polytope.n_vertices
    if index < m:
        return f"LMI (3.55) of vertex {index + 1}"
    pairs = list(combinations(range(m), 2))
    if index < m + len(pairs):
        j, k = pairs[index - m]
        return f"LMI (3.56) of vertices {j + 1},{k + 1}"
    return f"P_{index - m - len(pairs) + 1} > 0"


def _validated(vertices: Sequence[np.ndarray]) -> list[np.ndarray]:
    mats = [np.asarray(A, dtype=float) for A in vertices]
    if not mats:
        raise ValueError("need at least one vertex matrix")
    n = mats[0].shape[0]
    if any(A.shape != (n, n) for A in mats) or not all(np.isfinite(A).all() for A in mats):
        raise ValueError("vertex matrices must be finite, square and of equal size")
    return mats


def balancing_transform(vertices: Sequence[np.ndarray]) -> np.ndarray:
    """T with T P̄ Tᵀ = I, P̄ the mean over vertices of the Lyapunov solution of A P Aᵀ − P + I = 0.

    P̄ is a cheap guess of the shape of the P_i the LMIs look for; with a non-Schur vertex the test
    must fail anyway, and T = I.
    """
    n = vertices[0].shape[0]
    if max(float(np.max(np.abs(np.linalg.eigvals(A)))) for A in vertices) >= 1.0:
        return np.eye(n)
    mean = sum(solve_discrete_lyapunov(A, np.eye(n)) for A in vertices) / len(vertices)
    eigenvalues, vectors = np.linalg.eigh((mean + mean.T) / 2)
    return (vectors / np.sqrt(eigenvalues)).T


class LmiProblem:
    """A margin search for N vertices of size n, compiled once by cvxpy: (3.55)–(3.56) at the Ψ_b of
    `polytope`, or with `polytope` None the common quadratic Lyapunov function of `common_certificate`.

    The vertices are cvxpy Parameters (the problem is DPP: every product is a vertex times a
    variable), so a series of tests on the same polytope shape, such as one per speed breakpoint,
    pays cvxpy's compilation once and then only Clarabel's solve.
    """

    def __init__(self, n_states: int, n_vertices: int, polytope: RatePolytope | None) -> None:
        n = n_states
        self.n_states = n
        self.polytope = polytope
        self._A = [cp.Parameter((n, n)) for _ in range(n_vertices)]
        self._t = cp.Variable()
        if polytope is None:
            common = cp.Variable((n, n), symmetric=True)
            self._P = self._Omega = [common] * n_vertices
            blocks = [cp.bmat([[common, A @ common], [(A @ common).T, common]]) for A in self._A]
            distinct = [common]
        else:
            self._P = [cp.Variable((n, n), symmetric=True) for _ in self._A]
            self._Omega = [cp.Variable((n, n)) for _ in self._A]
            blocks = lmi_blocks(self._A, polytope, self._P, self._Omega, cp.bmat)
            distinct = self._P
        eye_n, eye_2n = np.eye(n), np.eye(2 * n)
        constraints = [(X + X.T) / 2 >> self._t * eye_2n for X in blocks]
        constraints += [p >> self._t * eye_n for p in distinct] + [p << eye_n for p in distinct]
        self._problem = cp.Problem(cp.Maximize(self._t), constraints)

    def fits(self, vertices: Sequence[np.ndarray], polytope: RatePolytope | None) -> bool:
        """Whether this problem is the one for these vertices' size and count (and this Ψ_b)."""
        same_kind = (self.polytope is None) == (polytope is None)
        return (
            same_kind
            and len(vertices) == len(self._A)
            and vertices[0].shape[0] == self.n_states
            and (polytope is None or self.polytope is None or self.polytope.rate_bound == polytope.rate_bound)
        )

    def search(
        self, vertices: Sequence[np.ndarray]
    ) -> tuple[str, float, list[np.ndarray] | None, list[np.ndarray] | None]:
        """Maximise the margin t subject to P_i ⪯ I with Clarabel: (status, t*, P_i, Ω_i), the last three
        nan/None when the solver returned no point."""
        for parameter, A in zip(self._A, vertices, strict=True):
            parameter.value = A
        with warnings.catch_warnings():  # an inaccurate solve is judged by the verification instead
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            self._problem.solve(solver=cp.CLARABEL)
        status = str(self._problem.status)
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or self._t.value is None:
            return status, float("nan"), None, None
        return status, float(self._t.value), [p.value for p in self._P], [o.value for o in self._Omega]


@dataclass(frozen=True)
class Verdict:
    """The numpy decision on one certificate (P_i, Ω_i, caller's coordinates) for one polytope."""

    feasible: bool
    margin: float  # verified margin in the balanced coordinates of `transform`
    weakest: str  # `block_name` of the block with the smallest margin
    transform: np.ndarray


def verify(
    vertices: Sequence[np.ndarray],
    polytope: RatePolytope,
    P: Sequence[np.ndarray],
    Omega: Sequence[np.ndarray],
    min_margin: float = DEFAULT_MIN_MARGIN,
    transform: np.ndarray | None = None,
) -> Verdict:
    """Feasible iff the verified margin in balanced coordinates exceeds `min_margin` and every block is
    positive definite in the caller's coordinates too (module docstring); `transform` defaults to
    `balancing_transform` of the vertices. Any certificate can be judged, also one found for other
    vertices (a neighbouring speed's)."""
    mats = _validated(vertices)
    T = balancing_transform(mats) if transform is None else transform
    T_inv = np.linalg.inv(T)
    scaled = [T @ A @ T_inv for A in mats]
    margins = block_margins(scaled, polytope, [T @ p @ T.T for p in P], [T @ o @ T.T for o in Omega])
    weakest = int(np.nanargmin(margins)) if np.isfinite(margins).any() else 0
    checked = float(margins[weakest])
    feasible = checked > min_margin and verified_margin(mats, polytope, P, Omega) > 0.0
    return Verdict(bool(feasible), checked, block_name(polytope, weakest), T)


def check(
    vertices: Sequence[np.ndarray],
    rate_bound: float,
    min_margin: float = DEFAULT_MIN_MARGIN,
    balance: bool = True,
    problem: LmiProblem | None = None,
) -> LmiResult:
    """The LMI test (3.55)–(3.56), P_i ≻ 0 at rate bound b; see module docstring.

    `problem` reuses a compiled `LmiProblem` of the same shape and b (see `LmiProblem.fits`).
    """
    mats = _validated(vertices)
    polytope = rate_polytope(len(mats), rate_bound)
    if problem is None or not problem.fits(mats, polytope):
        problem = LmiProblem(mats[0].shape[0], len(mats), polytope)
    T = balancing_transform(mats) if balance else np.eye(mats[0].shape[0])
    T_inv = np.linalg.inv(T)
    start = time.perf_counter()
    status, t, P, Omega = problem.search([T @ A @ T_inv for A in mats])
    elapsed = time.perf_counter() - start
    verdict = Verdict(False, float("nan"), "", T)
    P_back: tuple[np.ndarray, ...] = ()
    O_back: tuple[np.ndarray, ...] = ()
    if P is not None and Omega is not None:
        P_back = tuple(T_inv @ p @ T_inv.T for p in P)
        O_back = tuple(T_inv @ o @ T_inv.T for o in Omega)
        verdict = verify(mats, polytope, P_back, O_back, min_margin, T)
    return LmiResult(
        feasible=verdict.feasible,
        status=status,
        margin=t,
        verified_margin=verdict.margin,
        weakest_block=verdict.weakest,
        rate_bound=float(rate_bound),
        n_lmis=polytope.n_vertices * (polytope.n_vertices + 1) // 2,
        P=P_back if verdict.feasible else None,
        Omega=O_back if verdict.feasible else None,
        certificate=(P_back, O_back) if P is not None else None,
        transform=T,
        solve_time_s=elapsed,
    )


def common_certificate(
    vertices: Sequence[np.ndarray], problem: LmiProblem | None = None
) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]] | None:
    """(P_i, Ω_i) = (P, P) for one P with A_i P A_iᵀ ≺ P at every vertex, or None if none was found.

    Such a quadratic Lyapunov function satisfies (3.55)–(3.56) at every b: with P_i = Ω_i = P each
    (3.55) block is [[P, A_j P], [P A_jᵀ, P]], affine in A_j, so a convex combination of the
    vertices' blocks, and each (3.56) block is the sum of two of them. It takes N LMIs of size 2n
    instead of 10–21 and a fraction of the time, so it is worth trying first; like any certificate it
    is judged by `verify`, and it is more conservative than (3.55)–(3.56). `problem` reuses a
    compiled common problem (`LmiProblem` with no polytope) of the same shape.
    """
    mats = _validated(vertices)
    if problem is None or not problem.fits(mats, None):
        problem = LmiProblem(mats[0].shape[0], len(mats), None)
    T = balancing_transform(mats)
    T_inv = np.linalg.inv(T)
    _, t, P, _ = problem.search([T @ A @ T_inv for A in mats])
    if P is None or not t > 0.0:
        return None
    back = T_inv @ P[0] @ T_inv.T
    return (back,) * len(mats), (back,) * len(mats)


def max_rate_bound(
    vertices: Sequence[np.ndarray],
    tol: float = DEFAULT_TOLERANCE,
    min_margin: float = DEFAULT_MIN_MARGIN,
    balance: bool = True,
) -> RateBoundSearch:
    """Largest b ∈ [0, 1] for which (3.55)–(3.56) are feasible, by bisection to `tol`.

    b = 1 is tried first (the paper's "arbitrarily fast" case), then b = 0 (frozen, LTI). The
    bracket always holds a tested feasible b (returned) and a tested infeasible one.
    """
    if not 0.0 < tol < 1.0:
        raise ValueError(f"tolerance must be in (0, 1), got {tol}")
    top = check(vertices, 1.0, min_margin, balance)
    if top.feasible:
        return RateBoundSearch(b_max=1.0, b_infeasible=None, result=top, evaluations=1)
    low = check(vertices, 0.0, min_margin, balance)
    if not low.feasible:
        return RateBoundSearch(b_max=None, b_infeasible=0.0, result=low, evaluations=2)
    lo, hi, evaluations = low, top, 2
    while hi.rate_bound - lo.rate_bound > tol:
        mid = check(vertices, 0.5 * (lo.rate_bound + hi.rate_bound), min_margin, balance)
        evaluations += 1
        lo, hi = (mid, hi) if mid.feasible else (lo, mid)
    return RateBoundSearch(
        b_max=lo.rate_bound, b_infeasible=hi.rate_bound, result=lo, evaluations=evaluations
    )
