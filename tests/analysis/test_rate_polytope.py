"""Vertices of the bounded-rate set Ψ_b, eqs (3.44)–(3.51)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from ecu_runtime.analysis.rate_polytope import RatePolytope, rate_polytope


def _columns_3_50(b: float) -> set[tuple[float, ...]]:
    """The M = 6 columns (f1, f2, h1, h2) of eq (3.50), as printed."""
    cols = [(1, 0, 0, 0), (1, 0, -b, b), (0, 1, 0, 0), (0, 1, b, -b), (b, 1 - b, -b, b), (1 - b, b, b, -b)]
    return {tuple(round(float(v), 9) for v in col) for col in cols}


def _as_set(polytope: RatePolytope) -> set[tuple[float, ...]]:
    return {tuple(round(float(v), 9) for v in row) for row in np.hstack([polytope.f, polytope.h])}


@pytest.mark.parametrize("b", [0.3, 0.72])
def test_two_vertex_set_has_the_six_vertices_of_eq_3_50(b: float) -> None:
    polytope = rate_polytope(2, b)
    assert polytope.n_vertices == 6
    assert _as_set(polytope) == _columns_3_50(b)


def test_at_b_one_columns_of_eq_3_50_coincide_pairwise() -> None:
    # (b, 1−b, −b, b) = (1, 0, −1, 1) and (1−b, b, b, −b) = (0, 1, 1, −1): 4 distinct vertices.
    polytope = rate_polytope(2, 1.0)
    assert _as_set(polytope) == _columns_3_50(1.0)
    assert polytope.n_vertices == 4


def test_b_zero_is_the_frozen_lti_case() -> None:
    polytope = rate_polytope(3, 0.0)
    np.testing.assert_array_equal(np.sort(polytope.f, axis=0), np.sort(np.eye(3), axis=0))
    np.testing.assert_array_equal(polytope.h, 0.0)


def test_b_one_is_the_product_of_two_simplices() -> None:
    polytope = rate_polytope(4, 1.0)
    eye = np.eye(4)
    expected = {tuple(np.r_[eye[i], eye[j] - eye[i]]) for i, j in itertools.product(range(4), repeat=2)}
    assert _as_set(polytope) == expected


@pytest.mark.parametrize(("n", "b"), [(2, 0.3), (3, 0.4), (4, 0.5), (4, 0.72), (4, 1.0)])
def test_every_vertex_is_feasible_and_extreme(n: int, b: float) -> None:
    polytope = rate_polytope(n, b)
    f, h = polytope.f, polytope.h
    tol = 1e-9
    assert np.all(f >= -tol) and np.all(f + h >= -tol) and np.all(np.abs(h) <= b + tol)
    np.testing.assert_allclose(f.sum(axis=1), 1.0)
    np.testing.assert_allclose(h.sum(axis=1), 0.0, atol=tol)
    eye = np.eye(n)
    normals = np.vstack([np.hstack([eye, 0 * eye]), np.hstack([0 * eye, eye]), np.hstack([-eye, eye])])
    for beta, step in zip(f, h, strict=True):
        z = np.r_[beta, beta + step]
        slack = np.r_[z, b - np.abs(step)]
        active = normals[np.abs(slack) < tol]
        sums = np.vstack([np.r_[np.ones(n), np.zeros(n)], np.r_[np.zeros(n), np.ones(n)]])
        assert np.linalg.matrix_rank(np.vstack([sums, active])) == 2 * n  # a vertex, not an edge point
    assert len(_as_set(polytope)) == polytope.n_vertices


@pytest.mark.parametrize("b", [-0.1, 1.1])
def test_rate_bound_outside_unit_interval_is_rejected(b: float) -> None:
    with pytest.raises(ValueError, match="rate bound"):
        rate_polytope(2, b)
