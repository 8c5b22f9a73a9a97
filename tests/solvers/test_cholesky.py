"""Tests of the factor-once, solve-many sparse Cholesky against scipy's sparse LU."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from nnwarp.errors import FactorizationError
from nnwarp.solvers.cholesky import Cholesky, available_backends, default_backend

BACKENDS = available_backends()


def random_spd(n: int, seed: int, density: float = 0.05) -> sp.csc_matrix:
    """Sparse SPD matrix M M^T + I with a random pattern."""
    rng = np.random.default_rng(seed)
    M = sp.random(n, n, density=density, random_state=rng)
    return (M @ M.T + sp.identity(n)).tocsc()


def test_some_backend_available() -> None:
    assert BACKENDS
    assert default_backend() == BACKENDS[0]


@pytest.mark.parametrize("backend", BACKENDS)
def test_solve_matches_spsolve(backend: str) -> None:
    A = random_spd(120, seed=1)
    b = np.random.default_rng(2).standard_normal(120)
    chol = Cholesky(A, backend=backend)
    assert chol.backend == backend
    x = chol.solve(b)
    assert x.shape == (120,)
    np.testing.assert_allclose(x, spla.spsolve(A, b), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(chol(b), x)


@pytest.mark.parametrize("backend", BACKENDS)
def test_multiple_right_hand_sides(backend: str) -> None:
    A = random_spd(80, seed=3)
    B = np.random.default_rng(4).standard_normal((80, 5))
    X = Cholesky(A, backend=backend).solve(B)
    assert X.shape == (80, 5)
    np.testing.assert_allclose(X, spla.spsolve(A, B), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_refactor_same_pattern(backend: str) -> None:
    A = random_spd(100, seed=5)
    chol = Cholesky(A, backend=backend)
    A2 = A.copy()
    A2.data = A2.data * np.random.default_rng(6).uniform(0.5, 1.5, size=A2.nnz)
    A2 = (0.5 * (A2 + A2.T) + 5.0 * sp.identity(100)).tocsc()  # same pattern as A
    chol.refactor(A2)
    b = np.random.default_rng(7).standard_normal(100)
    np.testing.assert_allclose(chol.solve(b), spla.spsolve(A2, b), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_refactor_other_pattern_raises(backend: str) -> None:
    chol = Cholesky(random_spd(60, seed=8), backend=backend)
    with pytest.raises(FactorizationError, match="sparsity pattern"):
        chol.refactor(random_spd(60, seed=9))
    with pytest.raises(FactorizationError):
        chol.refactor(random_spd(61, seed=8))


@pytest.mark.parametrize("backend", BACKENDS)
def test_not_positive_definite_raises(backend: str) -> None:
    A = random_spd(50, seed=10)
    indefinite = (A - 10.0 * sp.identity(50)).tocsc()
    with pytest.raises(FactorizationError, match="positive definite"):
        Cholesky(indefinite, backend=backend)
    chol = Cholesky(A, backend=backend)
    with pytest.raises(FactorizationError, match="positive definite"):
        chol.refactor(indefinite)


def test_wrong_rhs_length_raises() -> None:
    chol = Cholesky(random_spd(30, seed=11))
    with pytest.raises(FactorizationError, match="rows"):
        chol.solve(np.ones(31))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("mode", ["simplicial", "supernodal"])
@pytest.mark.parametrize("case", ["one entry", "upper triangle", "lower triangle"])
def test_a_matrix_that_is_not_symmetric_is_refused(backend, mode, case) -> None:
    """Every backend reads one triangle: a non-symmetric matrix or one triangle alone was
    factorized and solved as another symmetric matrix (residuals 0.26 / 0.57 / 0.88 of
    the right-hand side), unsaid; it is refused naming an entry and its twin."""
    S = random_spd(50, seed=1, density=0.1)
    A = {"one entry": S + sp.csc_matrix(([3.0], ([0], [5])), S.shape), "upper triangle": sp.triu(S)}
    A["lower triangle"] = sp.tril(S)
    with pytest.raises(FactorizationError, match=r"not symmetric: A\[\d+,\d+\] = .* but A\["):
        Cholesky(A[case], backend=backend, mode=mode)
    factor = Cholesky(S, backend=backend, mode=mode)
    bad = S.copy()
    bad.data[np.flatnonzero(bad.indices != np.repeat(np.arange(50), np.diff(bad.indptr)))[0]] += 1
    with pytest.raises(FactorizationError, match="not symmetric"):  # same pattern, refactor
        factor.refactor(bad)
    round_off = S.copy()
    round_off.data *= 1 + 1e-14 * np.random.default_rng(0).standard_normal(S.nnz)
    factor.refactor(round_off)  # a few ulps apart, as an assembled matrix: accepted
    x = factor.solve(np.ones(50))
    assert np.linalg.norm(round_off @ x - 1) < 1e-10 * np.sqrt(50)


def test_an_empty_matrix_and_a_three_dimensional_right_hand_side_are_named() -> None:
    """A 0 x 0 matrix raised numpy's 'zero-size array to reduction operation' and an
    (n,2,2) right-hand side the backend's own error: both are FactorizationErrors."""
    with pytest.raises(FactorizationError, match="empty"):
        Cholesky(sp.csc_matrix((0, 0)), mode="simplicial")
    with pytest.raises(FactorizationError, match=r"must be \(n,\) or \(n,k\)"):
        Cholesky(random_spd(50, seed=1, density=0.1)).solve(np.ones((50, 2, 2)))
