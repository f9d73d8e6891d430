"""The LMI test (3.55)–(3.56) and the bisection on b, on small synthetic polytopes."""

from __future__ import annotations

import numpy as np
import pytest

from ecu_runtime.analysis.lmi import DEFAULT_MIN_MARGIN, RateBoundSearch, check, lmi_blocks, max_rate_bound
from ecu_runtime.analysis.rate_polytope import rate_polytope

# Each vertex is stable (eigenvalues 0.5) and so is every frozen mix (max |eig| = 0.5 + 0.9/2 < 1),
# but switching every step is not: ρ(A1 A2) ≈ 1.26 > 1. So b = 0 must pass and b = 1 must fail.
SWITCHING_UNSTABLE = (np.array([[0.5, 0.9], [0.0, 0.5]]), np.array([[0.5, 0.0], [0.9, 0.5]]))
TOL = 1e-3


@pytest.fixture(scope="module")
def search() -> RateBoundSearch:
    return max_rate_bound(SWITCHING_UNSTABLE, TOL)


def test_switching_pair_is_stable_frozen_but_not_under_arbitrary_switching() -> None:
    A1, A2 = SWITCHING_UNSTABLE
    assert max(abs(np.linalg.eigvals(A1 @ A2))) > 1.0
    assert check(SWITCHING_UNSTABLE, 0.0).feasible
    result = check(SWITCHING_UNSTABLE, 1.0)
    assert not result.feasible and result.P is None


def test_bisection_brackets_the_boundary(search: RateBoundSearch) -> None:
    assert search.b_max is not None and search.b_infeasible is not None
    assert 0.0 < search.b_max < search.b_infeasible <= search.b_max + TOL
    assert search.result.feasible and search.result.rate_bound == search.b_max


def test_bisection_is_monotone_consistent(search: RateBoundSearch) -> None:
    assert check(SWITCHING_UNSTABLE, search.b_max - TOL).feasible
    assert check(SWITCHING_UNSTABLE, search.b_max).feasible
    assert not check(SWITCHING_UNSTABLE, search.b_infeasible).feasible
    assert not check(SWITCHING_UNSTABLE, search.b_max + TOL).feasible


def test_feasible_at_one_short_cut() -> None:
    stable = (np.diag([0.5, 0.2]), np.diag([0.3, 0.6]))  # common Lyapunov function I
    search = max_rate_bound(stable)
    assert search.b_max == 1.0 and search.b_infeasible is None and search.evaluations == 1


def test_unstable_vertex_fails_even_frozen() -> None:
    vertices = (np.diag([0.5, 0.2]), np.diag([1.01, 0.2]))
    search = max_rate_bound(vertices)
    assert search.b_max is None and search.b_infeasible == 0.0
    assert not search.result.feasible and search.result.verified_margin <= DEFAULT_MIN_MARGIN


@pytest.mark.parametrize("balance", [False, True])
def test_returned_certificate_verifies_with_numpy(balance: bool) -> None:
    result = check(SWITCHING_UNSTABLE, 0.2, balance=balance)
    assert result.feasible and result.status.startswith("optimal")  # inaccurate is judged by numpy
    T = result.transform
    T_inv = np.linalg.inv(T)
    scaled = [T @ A @ T_inv for A in SWITCHING_UNSTABLE]  # the search coordinates
    P = [T @ p @ T.T for p in result.P]
    Omega = [T @ o @ T.T for o in result.Omega]
    blocks = lmi_blocks(scaled, rate_polytope(2, 0.2), P, Omega, np.block)
    assert len(blocks) == result.n_lmis == 6 + 15
    smallest = min(np.linalg.eigvalsh((X + X.T) / 2).min() for X in [*blocks, *P])
    assert smallest / max(np.linalg.eigvalsh(p).max() for p in P) == pytest.approx(result.verified_margin)
    assert result.verified_margin == pytest.approx(result.margin, rel=1e-3)


def test_balancing_does_not_change_the_decision() -> None:
    for b in (0.2, 1.0):
        assert check(SWITCHING_UNSTABLE, b).feasible == check(SWITCHING_UNSTABLE, b, balance=False).feasible


def test_mismatched_vertices_are_rejected() -> None:
    with pytest.raises(ValueError, match="square and of equal size"):
        check((np.eye(2), np.eye(3)), 0.5)
