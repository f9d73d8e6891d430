"""Vertices g^j = (f^j, h^j) of the bounded-rate parameter set Ψ_b, eqs (3.44)–(3.51).

Ψ_b = {(β, Δβ): β ∈ Λ_N, β + Δβ ∈ Λ_N, |Δβ_i| ≤ b}, Λ_N the unit simplex (3.44)–(3.46), (3.48).
In z = (β, β + Δβ) ∈ R^{2N} it is {z ≥ 0, two sums = 1, |z'_i − z_i| ≤ b}: 2 equalities, 4N
inequalities, dimension 2N − 2. A vertex is a feasible point where 2N − 2 inequalities are active
and, with the equalities, linearly independent; all such active sets are tried (C(4N, 2N−2): 28
for N = 2, 8008 for N = 4), which also handles the degenerate b = 0 (frozen, LTI) case where
Ψ_0 = {(e_i, 0)} has no interior.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

_TOL = 1e-9


@dataclass(frozen=True)
class RatePolytope:
    """Rows f[j], h[j] are the vertex g^j = (f^j, h^j) of Ψ_b, sorted lexicographically."""

    f: np.ndarray  # (M, N): β at the vertex
    h: np.ndarray  # (M, N): Δβ at the vertex
    rate_bound: float

    @property
    def n_vertices(self) -> int:
        """M of eq (3.49)."""
        return self.f.shape[0]


def _constraints(n_params: int, rate_bound: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """E z = 1 (both simplices) and G z ≤ g (nonnegativity, ±rate bound) for z = (β, β + Δβ)."""
    eye = np.eye(n_params)
    zero = np.zeros((n_params, n_params))
    ones = np.ones((1, n_params))
    E = np.block([[ones, np.zeros((1, n_params))], [np.zeros((1, n_params)), ones]])
    G = np.block([[-eye, zero], [zero, -eye], [-eye, eye], [eye, -eye]])
    g = np.concatenate([np.zeros(2 * n_params), np.full(2 * n_params, rate_bound)])
    return E, G, g


def rate_polytope(n_params: int, rate_bound: float) -> RatePolytope:
    """All vertices of Ψ_b for N = `n_params` vertex matrices and rate bound b ∈ [0, 1], (3.49)–(3.50)."""
    if n_params < 1:
        raise ValueError(f"need at least one polytope vertex, got {n_params}")
    if not 0.0 <= rate_bound <= 1.0:
        raise ValueError(f"rate bound b must be in [0, 1] (3.46), got {rate_bound}")
    E, G, g = _constraints(n_params, rate_bound)
    rhs_eq = np.ones(2)
    found: dict[tuple[float, ...], np.ndarray] = {}
    for active in combinations(range(G.shape[0]), 2 * n_params - 2):
        M = np.vstack([E, G[list(active)]])
        if abs(np.linalg.det(M)) < _TOL:
            continue
        z = np.linalg.solve(M, np.concatenate([rhs_eq, g[list(active)]]))
        if np.all(G @ z <= g + _TOL):
            z = np.where(np.abs(z) < _TOL, 0.0, z)
            found.setdefault(tuple(np.round(z, 9)), z)
    vertices = np.array([found[key] for key in sorted(found)])
    beta, beta_next = vertices[:, :n_params], vertices[:, n_params:]
    return RatePolytope(f=beta, h=beta_next - beta, rate_bound=float(rate_bound))
