"""Tests of Newton's method with line search on sparse nonlinear energies."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

import nnwarp.solvers.newton as newton_module
from nnwarp.errors import ConvergenceError, ParameterError
from nnwarp.solvers.cholesky import Cholesky
from nnwarp.solvers.linesearch import LineSearchResult
from nnwarp.solvers.newton import NewtonOptions, NewtonResult, newton_minimize


def path_laplacian(n: int) -> sp.csr_matrix:
    """Graph Laplacian of the path 0-1-...-(n-1) plus a few long-range edges."""
    edges = [(i, i + 1) for i in range(n - 1)] + [(i, (7 * i + 3) % n) for i in range(0, n, 5)]
    edges = [(i, j) for i, j in edges if i != j]
    i, j = np.array(edges).T
    W = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    W = ((W + W.T) > 0).astype(float)
    return (sp.diags(np.asarray(W.sum(axis=1)).ravel()) - W).tocsr()


class CoshProblem:
    """E(x) = sum_i cosh(x_i) + x^T K x / 2 - f . x, K = L + I, minimized at x_star.

    f = sinh(x_star) + K x_star makes x_star the minimizer. The Hessian is
    diag(cosh x) + K >= 2 I, and its third derivative is diag(sinh x).
    """

    def __init__(self, n: int = 200, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self.K = (path_laplacian(n) + sp.identity(n)).tocsr()
        self.x_star = rng.uniform(-1.5, 1.5, size=n)
        self.f = np.sinh(self.x_star) + self.K @ self.x_star

    def energy(self, x: np.ndarray) -> float:
        return float(np.sum(np.cosh(x)) + 0.5 * x @ (self.K @ x) - self.f @ x)

    def gradient(self, x: np.ndarray) -> np.ndarray:
        return np.sinh(x) + self.K @ x - self.f

    def energy_gradient(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        return self.energy(x), self.gradient(x)

    def hessian(self, x: np.ndarray) -> sp.csr_matrix:
        return (self.K + sp.diags(np.cosh(x))).tocsr()


class SpringChain:
    """n nonlinear springs in a chain, node 0 anchored, force F on the last node.

    Spring energy s^4/4 + s^2/2 for stretch s; every spring carries tension F, so each
    stretch solves s^3 + s = F and node i sits at i * s.
    """

    def __init__(self, n: int = 50, force: float = 3.0) -> None:
        self.n, self.force = n, force
        D = sp.diags([np.ones(n), -np.ones(n - 1)], [0, -1], shape=(n, n))
        self.D = D.tocsr()  # stretches of the n springs from the n free nodes
        self.f = np.zeros(n)
        self.f[-1] = force
        roots = np.roots([1.0, 0.0, 1.0, -force])
        self.stretch = float(roots[np.argmin(np.abs(roots.imag))].real)
        self.x_star = self.stretch * np.arange(1, n + 1)

    def energy(self, x: np.ndarray) -> float:
        s = self.D @ x
        return float(np.sum(s**4 / 4.0 + s**2 / 2.0) - self.f @ x)

    def gradient(self, x: np.ndarray) -> np.ndarray:
        s = self.D @ x
        return self.D.T @ (s**3 + s) - self.f

    def energy_gradient(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        return self.energy(x), self.gradient(x)

    def hessian(self, x: np.ndarray) -> sp.csr_matrix:
        s = self.D @ x
        return (self.D.T @ sp.diags(3.0 * s**2 + 1.0) @ self.D).tocsr()


class DoubleWell:
    """E(x) = sum (x_i^2 - 1)^2 / 4 + 0.05 x^T L x - t . x: indefinite Hessian near 0."""

    def __init__(self, n: int = 40) -> None:
        self.L = path_laplacian(n)
        self.t = np.full(n, 0.2)

    def energy(self, x: np.ndarray) -> float:
        return float(np.sum((x * x - 1.0) ** 2) / 4.0 + 0.05 * x @ (self.L @ x) - self.t @ x)

    def gradient(self, x: np.ndarray) -> np.ndarray:
        return x * (x * x - 1.0) + 0.1 * (self.L @ x) - self.t

    def energy_gradient(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        return self.energy(x), self.gradient(x)

    def hessian(self, x: np.ndarray) -> sp.csr_matrix:
        return (sp.diags(3.0 * x * x - 1.0) + 0.1 * self.L).tocsr()


class CountingCholesky(Cholesky):
    """Cholesky that counts symbolic analyses (constructions) and refactorizations."""

    constructed = 0
    refactored = 0
    failures = 0

    def __init__(self, A, backend=None) -> None:
        type(self).constructed += 1
        try:
            super().__init__(A, backend)
        except Exception:
            type(self).failures += 1
            raise

    def refactor(self, A) -> None:
        type(self).refactored += 1
        try:
            super().refactor(A)
        except Exception:
            type(self).failures += 1
            raise


@pytest.fixture
def counting(monkeypatch: pytest.MonkeyPatch) -> type[CountingCholesky]:
    class Counter(CountingCholesky):
        pass

    monkeypatch.setattr(newton_module, "Cholesky", Counter)
    return Counter


def test_cosh_problem_converges_quadratically() -> None:
    prob = CoshProblem()
    scale = float(np.linalg.norm(prob.f))
    res = newton_minimize(prob, np.zeros_like(prob.f), scale, NewtonOptions(rtol=1e-11))
    assert isinstance(res, NewtonResult)
    assert res.converged
    np.testing.assert_allclose(res.x, prob.x_star, atol=1e-10)
    assert res.history[-1] <= 1e-11 * scale
    assert len(res.history) == res.iterations + 1
    assert res.iterations <= 12

    # ||g_{k+1}|| <= (M / 2) ||H^-1||^2 ||g_k||^2 with M = max|sinh| bounding the third
    # derivative and ||H^-1|| <= 1/2; allow a factor 10 over that bound. Steps that end
    # at round-off level are left out.
    bound = 0.5 * np.max(np.abs(np.sinh(prob.x_star))) * 1.1 * 0.25
    floor = 1e3 * np.finfo(float).eps * scale
    r = np.array(res.history)
    pairs = [(a, b) for a, b in zip(r[:-1], r[1:], strict=True) if a < 1e-2 and b > floor]
    assert pairs, f"no iterates in the quadratic regime: {r}"
    for a, b in pairs:
        assert b / a**2 < 10.0 * bound, f"not quadratic: {a:.3e} -> {b:.3e}"
    assert r[-1] / r[-2] < 1e-3
    assert res.step_lengths[-1] == 1.0  # full Newton steps near the solution


def test_spring_chain_known_solution() -> None:
    chain = SpringChain()
    res = newton_minimize(chain, np.zeros(chain.n), chain.force, NewtonOptions(rtol=1e-10))
    np.testing.assert_allclose(res.x, chain.x_star, rtol=1e-9)
    assert set(res.timings) >= {
        "assembly",
        "hessian",
        "energy",
        "factorization",
        "solve",
        "linesearch",
        "total",
    }
    assert all(t >= 0.0 for t in res.timings.values())
    t = res.timings
    assert t["assembly"] == pytest.approx(t["hessian"] + t["energy"], rel=1e-9, abs=1e-12)
    assert res.shifts == [0.0] * res.iterations


def test_symbolic_analysis_once_per_call(counting: type[CountingCholesky]) -> None:
    chain = SpringChain()
    res = newton_minimize(chain, np.zeros(chain.n), chain.force)
    assert res.iterations >= 3
    assert counting.constructed == 1
    assert counting.refactored == res.iterations - 1

    # Reusing the analysis: a second solve (another "time step") analyzes nothing.
    chain.f[-1] = chain.force = 3.5
    res2 = newton_minimize(chain, res.x, chain.force, factor=res.factor)
    assert counting.constructed == 1
    assert counting.refactored == res.iterations - 1 + res2.iterations
    assert res2.factor is res.factor


def test_already_converged_does_no_work(counting: type[CountingCholesky]) -> None:
    chain = SpringChain()
    res = newton_minimize(chain, chain.x_star, chain.force)
    assert res.iterations == 0
    assert res.factor is None
    assert counting.constructed == 0


def test_max_iter_raises_with_history() -> None:
    chain = SpringChain(force=20.0)
    with pytest.raises(ConvergenceError, match="2 iterations") as info:
        newton_minimize(chain, np.zeros(chain.n), chain.force, NewtonOptions(max_iter=2))
    history = info.value.history
    assert len(history) == 3
    assert history[0] == pytest.approx(20.0)
    assert history[-1] > 1e-6 * 20.0
    assert "tolerance" in str(info.value)


def test_indefinite_hessian_regularized(counting: type[CountingCholesky]) -> None:
    prob = DoubleWell()
    x0 = np.zeros(prob.t.size)
    assert np.linalg.eigvalsh(prob.hessian(x0).toarray()).min() < 0.0
    res = newton_minimize(prob, x0, float(np.linalg.norm(prob.t)), NewtonOptions(rtol=1e-10))
    assert res.shifts[0] > 0.0
    assert counting.failures > 0
    assert res.history[-1] <= 1e-10 * np.linalg.norm(prob.t)
    # A minimizer, not a saddle: the Hessian is positive definite there.
    assert np.linalg.eigvalsh(prob.hessian(res.x).toarray()).min() > 0.0
    assert res.shifts[-1] == 0.0


def test_wolfe_failure_falls_back_to_backtracking(monkeypatch: pytest.MonkeyPatch) -> None:
    def failing_search(phi_and_dphi, phi0, dphi0, **kwargs) -> LineSearchResult:
        return LineSearchResult(0.0, phi0, dphi0, 0, False, "forced failure")

    monkeypatch.setattr(newton_module, "wolfe_line_search", failing_search)
    chain = SpringChain()
    res = newton_minimize(chain, np.zeros(chain.n), chain.force, NewtonOptions(rtol=1e-10))
    np.testing.assert_allclose(res.x, chain.x_star, rtol=1e-9)


def test_no_decrease_raises() -> None:
    class Cliff(SpringChain):
        """Energy undefined anywhere but at the start point."""

        def energy(self, x: np.ndarray) -> float:
            return 0.0 if not np.any(x) else np.inf

    chain = Cliff()
    with pytest.raises(ConvergenceError, match="backtracking") as info:
        newton_minimize(chain, np.zeros(chain.n), chain.force)
    assert len(info.value.history) == 1


def test_bad_arguments() -> None:
    chain = SpringChain()
    with pytest.raises(ParameterError, match="force_scale"):
        newton_minimize(chain, np.zeros(chain.n), -1.0)
    with pytest.raises(ParameterError, match="x0"):
        newton_minimize(chain, np.zeros((chain.n, 1)), 1.0)
    with pytest.raises(ParameterError, match="c1"):
        NewtonOptions(c1=0.95)
    with pytest.raises(ParameterError, match="regularization"):
        NewtonOptions(regularization=0.0)


def test_shifted_matrix_keeps_pattern_and_explicit_zeros() -> None:
    # Off-diagonal explicit zero and a missing diagonal entry in row 1.
    H = sp.csr_matrix(
        (np.array([2.0, 0.0, 0.0, 3.0]), (np.array([0, 0, 1, 2]), np.array([0, 1, 0, 2]))),
        shape=(3, 3),
    )
    A = newton_module._with_diagonal(H, 0.5)
    np.testing.assert_array_equal(A.toarray(), H.toarray() + 0.5 * np.eye(3))
    assert A.nnz == 5  # explicit zeros kept, diagonal (1,1) added
    B = newton_module._with_diagonal(H, 0.0)
    np.testing.assert_array_equal(B.indptr, A.indptr)
    np.testing.assert_array_equal(B.indices, A.indices)


def test_shifted_csr_is_taken_as_csc_without_conversion() -> None:
    """A symmetric CSR Hessian's arrays are its CSC arrays: same matrix, same pattern as
    converting it, and the caller's data are left alone."""
    R = sp.random(30, 30, density=0.2, random_state=1, format="csr")
    H = (R + R.T + 4.0 * sp.eye(30)).tocsr()
    H.sort_indices()
    before = H.data.copy()
    A = newton_module._with_diagonal(H, 0.25)
    ref = newton_module._with_diagonal(H.tocsc(), 0.25)
    assert A.format == "csc"
    np.testing.assert_array_equal(A.indptr, ref.indptr)
    np.testing.assert_array_equal(A.indices, ref.indices)
    np.testing.assert_allclose(A.toarray(), H.toarray() + 0.25 * np.eye(30), atol=1e-15)
    np.testing.assert_array_equal(H.data, before)


def test_an_unsorted_csr_hessian_is_left_as_the_caller_gave_it() -> None:
    """A valid CSR Hessian whose rows list their columns in descending order shared its
    pattern with the shifted copy, whose sum_duplicates sorted it in place under the
    caller's values: [[4,1,0],[1,5,2],[0,2,6]] became [[1,4,0],[2,5,1],[0,6,2]]."""
    data = np.array([1.0, 4.0, 2.0, 5.0, 1.0, 6.0, 2.0])
    indices = np.array([1, 0, 2, 1, 0, 2, 1])
    H = sp.csr_matrix((data, indices, np.array([0, 2, 5, 7])), shape=(3, 3))
    dense = np.array([[4.0, 1.0, 0.0], [1.0, 5.0, 2.0], [0.0, 2.0, 6.0]])
    np.testing.assert_array_equal(H.toarray(), dense)
    A = newton_module._with_diagonal(H, 0.5)
    np.testing.assert_array_equal(H.toarray(), dense)
    np.testing.assert_array_equal(H.indices, indices)
    np.testing.assert_array_equal(A.toarray(), dense + 0.5 * np.eye(3))


class UphillCubic:
    """E = -x + x^2/2 + 12 (x^3/3 - x^4/4): from x = 0 the Newton step lands on the
    local maximum x = 1 (g = 0, E = 0.5, H = -11); the minimum is x = 0.2887."""

    def energy(self, x):
        y = x[0]
        return -y + y * y / 2 + 12.0 * (y**3 / 3 - y**4 / 4)

    def gradient(self, x):
        y = x[0]
        return np.array([-1.0 + y + 12.0 * y * y * (1.0 - y)])

    def energy_gradient(self, x):
        return self.energy(x), self.gradient(x)

    def hessian(self, x):
        y = x[0]
        return sp.csr_matrix(np.array([[1.0 + 12.0 * (2.0 * y - 3.0 * y * y)]]))


def test_a_full_step_that_cuts_the_residual_but_climbs_is_not_taken() -> None:
    """The fallback took a full step that cut the residual tenfold whatever its energy:
    from x = 0 it stopped on the maximum x = 1 (E 0 -> 0.5) and called it converged."""
    problem = UphillCubic()
    result = newton_minimize(problem, np.zeros(1), force_scale=1.0, options=NewtonOptions(1e-8))
    assert result.converged and result.energy < 0.0
    assert abs(result.x[0] - 0.288675) < 1e-5
    assert float(problem.hessian(result.x).toarray()[0, 0]) > 0.0  # a minimum
