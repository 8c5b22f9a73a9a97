"""The compiled supernodal solves against CHOLMOD's own, and the split of their tree."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import scipy.sparse as sp

pytest.importorskip("numba")
pytest.importorskip("sksparse")

from nnwarp.errors import FactorizationError  # noqa: E402
from nnwarp.solvers import cholesky, supernodal  # noqa: E402
from nnwarp.solvers.cholesky import Cholesky  # noqa: E402
from nnwarp.solvers.supernodal import SupernodalSolve, split_tree  # noqa: E402


def grid_matrix(n: int, blocks: int = 1, seed: int = 0) -> sp.csc_matrix:
    """SPD matrix of `blocks` disconnected n^3 grids: the 7-point Laplacian with a random
    positive diagonal shift and random positive couplings (3 DOFs coupled per node)."""
    rng = np.random.default_rng(seed)
    one = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(n, n))
    eye = sp.identity(n)
    lap = (
        sp.kron(sp.kron(one, eye), eye) + sp.kron(sp.kron(eye, one), eye)
        + sp.kron(sp.kron(eye, eye), one)
    )  # fmt: skip
    node = np.array([[3.0, 1.0, 0.5], [1.0, 3.0, 1.0], [0.5, 1.0, 3.0]])
    A = sp.kron(lap, node) + sp.diags(rng.uniform(0.1, 1.0, 3 * n**3))
    return sp.block_diag([A] * blocks).tocsc()


def factor(A: sp.csc_matrix) -> Cholesky:
    return Cholesky(A, backend="cholmod", mode="supernodal", compiled=False)


@pytest.fixture(scope="module")
def grid() -> tuple[sp.csc_matrix, Cholesky]:
    A = grid_matrix(11)
    return A, factor(A)


@pytest.mark.parametrize("parallel", [False, True, "auto"])
def test_solves_equal_cholmod(grid, parallel) -> None:  # noqa: ANN001
    A, chol = grid
    packed = SupernodalSolve(chol._factor.L(), chol._factor.P(), parallel=parallel)
    assert packed.n_supernodes > 50
    rng = np.random.default_rng(1)
    for _ in range(12):  # past KernelChoice's warm-up, so "auto" runs both kernels
        b = rng.standard_normal(A.shape[0])
        x = packed.solve(b)
        ref = chol.solve(b)
        assert np.linalg.norm(x - ref) <= 1e-13 * np.linalg.norm(ref)
        assert np.linalg.norm(A @ x - b) <= 1e-12 * np.linalg.norm(b)
    if parallel != "auto":
        assert packed.last_kernel == ("parallel" if parallel else "serial")
    B = rng.standard_normal((A.shape[0], 3))
    X = packed.solve(B)
    assert X.shape == B.shape
    np.testing.assert_allclose(A @ X, B, atol=1e-11)


def test_tree_split_covers_every_supernode_once(grid) -> None:  # noqa: ANN001
    _, chol = grid
    packed = SupernodalSolve(chol._factor.L(), chol._factor.P(), parallel=True)
    bins, top = split_tree(packed.starts, packed.rowptr, packed.rows)
    covered = np.concatenate([np.arange(a, b) for ranges in bins for a, b in ranges] + [top])
    assert np.array_equal(np.sort(covered), np.arange(packed.n_supernodes))
    nc = np.diff(packed.starts)
    work = nc * (nc + 1) // 2 + np.diff(packed.rowptr) * nc
    loads = [sum(work[a:b].sum() for a, b in ranges) for ranges in bins]
    # A nested-dissection grid: its separators a small share, the rest in two bins; the
    # top plus the larger bin is what two threads take (this grid: 0.23 + 0.43).
    assert work[top].sum() < 0.3 * work.sum()
    assert work[top].sum() + max(loads) < 0.7 * work.sum()
    assert packed.top_share == pytest.approx(work[top].sum() / work.sum())
    # Each subtree's off-diagonal rows lie in its own range or in the top.
    col_top = np.zeros(packed.starts[-1], dtype=bool)
    for s in top:
        col_top[packed.starts[s] : packed.starts[s + 1]] = True
    for ranges in bins:
        for a, b in ranges:
            rows = packed.rows[packed.rowptr[a] : packed.rowptr[b]]
            inside = (rows >= packed.starts[a]) & (rows < packed.starts[b])
            assert np.all(inside | col_top[rows])


def test_disconnected_blocks_split_without_a_top() -> None:
    A = grid_matrix(6, blocks=2)
    chol = factor(A)
    packed = SupernodalSolve(chol._factor.L(), chol._factor.P(), parallel=True)
    assert packed.top_share == 0.0
    b = np.random.default_rng(3).standard_normal(A.shape[0])
    np.testing.assert_allclose(packed.solve(b), chol.solve(b), rtol=1e-12, atol=1e-13)


def test_one_supernode_runs_serially() -> None:
    rng = np.random.default_rng(4)
    M = rng.standard_normal((40, 40))
    A = sp.csc_matrix(M @ M.T + 40 * np.eye(40))
    chol = factor(A)
    packed = SupernodalSolve(chol._factor.L(), chol._factor.P(), parallel=True)
    assert packed.n_supernodes == 1 and packed.parallel is False
    b = rng.standard_normal(40)
    np.testing.assert_allclose(A @ packed.solve(b), b, atol=1e-11)


def test_other_threads_solve_serially(grid) -> None:  # noqa: ANN001
    A, chol = grid
    packed = SupernodalSolve(chol._factor.L(), chol._factor.P(), parallel=True)
    b = np.ones(A.shape[0])
    out = {}
    worker = threading.Thread(target=lambda: out.update(x=packed.solve(b), k=packed.last_kernel))
    worker.start()
    worker.join()
    assert out["k"] == "serial"
    np.testing.assert_allclose(A @ out["x"], b, atol=1e-11)


def test_auto_times_the_fallback_too(grid) -> None:  # noqa: ANN001
    A, chol = grid
    calls = []

    def fallback(b: np.ndarray) -> np.ndarray:  # correct, and made the slowest
        calls.append(1)
        x = chol.solve(b)
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < 0.01:
            pass
        return x

    packed = SupernodalSolve(chol._factor.L(), chol._factor.P(), fallback=fallback)
    b = np.random.default_rng(6).standard_normal(A.shape[0])
    ran = set()
    for _ in range(3 * (packed.choice.warmup + packed.choice.trials)):
        np.testing.assert_allclose(A @ packed.solve(b), b, atol=1e-11)
        ran.add(packed.last_kernel)
    assert ran == {"serial", "parallel", "fallback"} and packed.choice.probes == 1
    assert len(calls) == packed.choice.warmup + packed.choice.trials
    packed.solve(b)
    assert packed.last_kernel != "fallback"  # the probe kept a faster compiled kernel


def test_cholesky_switches_to_compiled_after_repeated_solves(grid) -> None:  # noqa: ANN001
    A, _ = grid
    chol = Cholesky(A, backend="cholmod", mode="supernodal")
    b = np.random.default_rng(5).standard_normal(A.shape[0])
    for _ in range(cholesky.COMPILE_AFTER):
        chol.solve(b)
        assert chol.solver == "cholmod"
    x = chol.solve(b)
    assert chol.solver.startswith("compiled")
    np.testing.assert_allclose(A @ x, b, atol=1e-11)
    np.testing.assert_allclose(chol.solve_backend(b), x, rtol=1e-12, atol=1e-14)
    # A new numeric factorization drops the repacked factor: no stale values are solved.
    A2 = (A + sp.identity(A.shape[0])).tocsc()
    chol.refactor(A2)
    assert chol.solver == "cholmod"
    np.testing.assert_allclose(A2 @ chol.solve(b), b, atol=1e-11)
    never = Cholesky(A, backend="cholmod", mode="supernodal", compiled=False)
    for _ in range(cholesky.COMPILE_AFTER + 2):
        never.solve(b)
    assert never.solver == "cholmod"
    first = Cholesky(A, backend="cholmod", mode="supernodal", compiled=True)
    first.solve(b)
    assert first.solver.startswith("compiled")


def test_bad_arguments_raise(grid) -> None:  # noqa: ANN001
    A, chol = grid
    L, P = chol._factor.L(), chol._factor.P()
    with pytest.raises(FactorizationError, match="parallel"):
        SupernodalSolve(L, P, parallel="two")
    with pytest.raises(FactorizationError, match="permutation"):
        SupernodalSolve(L, P[:-1])
    with pytest.raises(FactorizationError, match="rows"):
        SupernodalSolve(L, P).solve(np.ones(3))
    with pytest.raises(FactorizationError, match="compiled"):
        Cholesky(A, compiled="yes")
    assert supernodal.available()


def test_float32_factor_halves_the_values_and_keeps_the_solution(grid) -> None:  # noqa: ANN001
    A, chol = grid
    L, P = chol._factor.L(), chol._factor.P()
    exact = SupernodalSolve(L, P, parallel=False)
    stored = SupernodalSolve(L, P, parallel="auto", dtype="float32", fallback=chol.solve)
    assert stored.vals.dtype == np.float32 and 2 * stored.vals.nbytes == exact.vals.nbytes
    rng = np.random.default_rng(7)
    # the bound of a factor rounded entrywise: |dx| / |x| <~ cond(A) * eps32 (cond of this
    # grid matrix is below 50); the rounding is real, so the error is not round-off only
    eigs = np.linalg.eigvalsh(A.toarray())
    bound = 4 * (eigs[-1] / eigs[0]) * np.finfo(np.float32).eps
    kernels = set()
    for _ in range(3 * (stored.choice.warmup + stored.choice.trials)):
        b = rng.standard_normal(A.shape[0])
        x, ref = stored.solve(b), exact.solve(b)
        error = np.linalg.norm(x - ref) / np.linalg.norm(ref)
        assert 1e-10 < error < bound
        kernels.add(stored.last_kernel)
    assert kernels == {"serial", "parallel"}  # a float64 solve is no candidate among them
    for parallel in (False, True):
        twin = SupernodalSolve(L, P, parallel=parallel, dtype=np.float32)
        for _ in range(6):
            np.testing.assert_allclose(twin.solve(b), x, rtol=1e-12, atol=1e-14)
    with pytest.raises(FactorizationError, match="float64 or float32"):
        SupernodalSolve(L, P, dtype=np.float16)


def test_cholesky_reports_its_float32_factor(grid) -> None:  # noqa: ANN001
    A, _ = grid
    chol = Cholesky(A, backend="cholmod", mode="supernodal", compiled=True, dtype="float32")
    b = np.ones(A.shape[0])
    x = chol.solve(b)
    assert chol.solver.endswith("float32 factor") and chol.dtype == np.float32
    assert np.linalg.norm(A @ x - b) < 1e-5 * np.linalg.norm(b)
