"""The refinement's compiled node frames (`nnwarp.sim.fused_frames`) against the numpy
path: polar factors of random, near-singular and inverted F, the sparse averages, the
block rotations, and a refinement with either (without numba the kernels run as Python)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.spatial.transform import Rotation

from nnwarp.errors import ParameterError
from nnwarp.fem.assembly import ElasticBody
from nnwarp.sim import fused_frames
from nnwarp.sim.linear import LinearSimulator
from nnwarp.sim.refine import RefineOptions, Refiner, _NodeFrames, polar_newton
from nnwarp.sim.residual import PhysicsCheck

TOL = 1e-12


def random_F(rng: np.random.Generator, n: int) -> np.ndarray:
    """(5n,3,3): Q S with stretches in [0.3, 3]; the same inverted (a reflection);
    near-singular (smallest singular value 1e-4 .. 1e-10); sheared and tiny; nearly
    rank one (two singular values 1e-8)."""
    Q = Rotation.random(n, random_state=rng.integers(1 << 31)).as_matrix()
    V = Rotation.random(n, random_state=rng.integers(1 << 31)).as_matrix()
    s = rng.uniform(0.3, 3.0, size=(n, 3))
    usv = lambda s: Q @ (s[:, :, None] * np.swapaxes(V, 1, 2))  # noqa: E731
    inverted = s * np.array([1.0, 1.0, -1.0])
    singular = s.copy()
    singular[:, 2] = 10.0 ** rng.uniform(-10, -4, size=n)
    rank_one = s.copy()
    rank_one[:, 1:] = 1e-8
    sheared = np.eye(3) + rng.normal(scale=2.0, size=(n, 3, 3))
    return np.concatenate([usv(s), usv(inverted), usv(singular), 1e-3 * sheared, usv(rank_one)])


def assert_close_per_matrix(got: np.ndarray, want: np.ndarray, tol: float = TOL) -> None:
    """|got - want| <= tol max |want| entry-wise, matrix by matrix."""
    scale = np.abs(want).reshape(len(want), -1).max(axis=1)
    err = np.abs(got - want).reshape(len(want), -1).max(axis=1)
    assert np.all(err <= tol * scale), f"worst {np.max(err / scale):.3g}"


@pytest.mark.parametrize("iterations", [0, 1, 4, 8])
def test_polar_newton_equals_the_numpy_iteration(iterations: int) -> None:
    F = random_F(np.random.default_rng(iterations), 60)
    want = polar_newton(F, iterations)
    assert np.all(np.isfinite(want))
    got = fused_frames.polar_newton(F, iterations)
    assert got.shape == F.shape and got.dtype == np.float64
    assert_close_per_matrix(got, want)
    # the inverted ones come out improper, as in numpy
    if iterations >= 4:
        dets = np.linalg.det(got[60:120])
        assert np.all(dets < 0)


def test_polar_newton_of_degenerate_F_and_the_identity_where_not_rotated() -> None:
    """A zero and an exactly rank-one F (|det| at the floor) follow numpy; a node not
    rotated gets the identity whatever its F."""
    rng = np.random.default_rng(3)
    F = np.concatenate([np.zeros((1, 3, 3)), np.outer([1.0, 2.0, 0.5], [0.3, -1.0, 2.0])[None]])
    with np.errstate(all="ignore"):
        want = polar_newton(F)
        got = fused_frames.polar_newton(F)
    np.testing.assert_array_equal(np.isfinite(got), np.isfinite(want))
    finite = np.isfinite(want)
    np.testing.assert_allclose(got[finite], want[finite], rtol=TOL, atol=0)
    F = random_F(rng, 10)
    rotate = rng.random(len(F)) < 0.5
    got = fused_frames.polar_newton(F, rotate=rotate)
    np.testing.assert_array_equal(got[~rotate], np.broadcast_to(np.eye(3), got[~rotate].shape))
    assert_close_per_matrix(got[rotate], polar_newton(F[rotate]))
    # a broadcast (non-contiguous) F and an empty batch
    Q = Rotation.from_rotvec([0.2, 0.4, -0.1]).as_matrix()
    got = fused_frames.polar_newton(np.broadcast_to(2.0 * Q, (5, 3, 3)))
    np.testing.assert_allclose(got, np.broadcast_to(Q, (5, 3, 3)), atol=1e-12)
    assert fused_frames.polar_newton(np.empty((0, 3, 3))).shape == (0, 3, 3)


def test_polar_newton_checks_its_arguments() -> None:
    with pytest.raises(ParameterError, match="shape"):
        fused_frames.polar_newton(np.eye(3))
    with pytest.raises(ParameterError, match="iterations"):
        fused_frames.polar_newton(np.eye(3)[None], iterations=-1)
    with pytest.raises(ParameterError, match="iterations"):
        fused_frames.polar_newton(np.eye(3)[None], iterations=True)
    with pytest.raises(ParameterError, match="rotate"):
        fused_frames.polar_newton(np.eye(3)[None], rotate=np.ones(2, dtype=bool))


def test_sparse_times_matrices_equals_scipys_product() -> None:
    rng = np.random.default_rng(5)
    keep = np.ones(40)
    keep[7] = 0.0  # an empty row
    A = (sp.diags(keep) @ sp.random(40, 70, density=0.1, random_state=6)).tocsr()
    A.eliminate_zeros()
    # unsorted entries within the rows: the sums follow the stored order, as scipy's
    perm = rng.permutation(A.nnz)
    rows = np.repeat(np.arange(40), np.diff(A.indptr))
    order = np.lexsort((perm, rows))
    B = sp.csr_matrix((A.data[order], A.indices[order], A.indptr), shape=A.shape)
    F = rng.normal(size=(70, 3, 3))
    for M in (A, B):
        got = fused_frames.sparse_times_matrices(M, F)
        want = (M @ F.reshape(70, 9)).reshape(-1, 3, 3)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-14 * np.abs(want).max())
        assert np.all(got[7] == 0.0)
    flat = fused_frames.sparse_times_matrices(A, F.reshape(70, 9))
    np.testing.assert_array_equal(flat, fused_frames.sparse_times_matrices(A, F))
    rows = np.array([39, 7, 0, 7])
    np.testing.assert_array_equal(fused_frames.sparse_times_matrices(A, F, rows), flat[rows])
    with pytest.raises(ParameterError, match="rows"):
        fused_frames.sparse_times_matrices(A, F, np.array([40]))
    with pytest.raises(ParameterError, match="CSR"):
        fused_frames.sparse_times_matrices(A.tocsc(), F)
    with pytest.raises(ParameterError, match="cannot multiply"):
        fused_frames.sparse_times_matrices(A, F[:-1])


@pytest.mark.parametrize("transpose", [False, True])
def test_rotate_blocks_equals_the_einsum(transpose: bool) -> None:
    rng = np.random.default_rng(7)
    p, f = 30, 100
    R = Rotation.random(p, random_state=8).as_matrix()
    dofs = rng.permutation(f)[: 3 * p].reshape(p, 3)
    dofs[[2, 11, 29]] = -1  # blocks left as they are
    g = rng.normal(size=f)
    got = fused_frames.rotate_blocks(R, g, dofs, transpose)
    want = g.copy()
    keep = dofs[:, 0] >= 0
    sub = "nji,nj->ni" if transpose else "nij,nj->ni"
    want[dofs[keep]] = np.einsum(sub, R[keep], g[dofs[keep]])
    np.testing.assert_allclose(got, want, rtol=0, atol=TOL * np.abs(want).max())
    untouched = np.setdiff1d(np.arange(f), dofs[keep])
    np.testing.assert_array_equal(got[untouched], g[untouched])
    back = fused_frames.rotate_blocks(R, got, dofs, not transpose)
    np.testing.assert_allclose(back, g, rtol=0, atol=1e-14)
    bad = dofs.copy()
    bad[0, 1] = f
    before = g.copy()
    with pytest.raises(ParameterError, match="outside"):
        fused_frames.rotate_blocks(R, g, bad, transpose)
    np.testing.assert_array_equal(g, before)
    with pytest.raises(ParameterError, match="must be"):
        fused_frames.rotate_blocks(R[:-1], g, dofs, transpose)


def fixed_dofs(mesh) -> np.ndarray:  # noqa: ANN001
    """The y DOFs of the beam's free end (x = -3)."""
    return 3 * np.flatnonzero(mesh.X[:, 0] < -2.9) + 1


@pytest.fixture(scope="module")
def frames(soft_beam):  # noqa: ANN001, ANN201
    """(compiled, numpy) `_NodeFrames` of the soft beam and its check, with the y DOF of
    the free end's nodes fixed too (nodes that are not rotated) (`fixed_dofs`)."""
    mesh, anchors, material, f = soft_beam
    body = ElasticBody(mesh, material, anchors, fixed_dofs=fixed_dofs(mesh))
    check = PhysicsCheck.for_body(body)
    return _NodeFrames(check, compiled=True), _NodeFrames(check, compiled=False), check


def test_node_frames_compiled_equal_the_numpy_path(frames) -> None:  # noqa: ANN001
    fast, slow, check = frames
    assert _NodeFrames(check).compiled == fused_frames.available()
    assert (~fast.whole).any()  # the beam has nodes with some DOFs fixed
    rng = np.random.default_rng(9)
    Q = Rotation.from_rotvec([0.3, -0.5, 0.8]).as_matrix()
    F = Q + rng.normal(scale=0.6, size=(check.body.mesh.n_tets, 3, 3))
    assert (np.linalg.det(F) < 0).any()  # some tets inverted
    for smooth in (0, 1, 3):
        want = slow.rotations(F, smooth)
        assert_close_per_matrix(fast.rotations(F, smooth), want)
    R = fast.rotations(F, 1)
    g = rng.normal(size=check.body.assembler.free_dofs.size)
    for transpose in (False, True):
        want = slow.apply(R, g, transpose)
        np.testing.assert_allclose(
            fast.apply(R, g, transpose), want, rtol=0, atol=TOL * np.abs(want).max()
        )


def test_a_refinement_with_the_compiled_frames_follows_the_numpy_one(soft_beam, frames) -> None:  # noqa: ANN001
    """Eight static iterations on the beam (frames smoothed once, by default) from its
    linear pose, the frames compiled or numpy's, end within round-off of each other."""
    mesh, anchors, _, f = soft_beam
    _, _, check = frames
    lin = LinearSimulator(mesh, anchors, 300.0, 0.3, fixed_dofs=fixed_dofs(mesh))
    u_lin = lin.static_solve(f)
    solve = Refiner.static_solver(lin.K, lin.M, lin._static_factor.solve, 3.0)
    runs = []
    for compiled in (True, False):
        refiner = Refiner(check, solve, options=RefineOptions(8, tol=0.0))
        refiner.frames = _NodeFrames(check, compiled=compiled)
        runs.append(refiner.static({"linear": u_lin}, f))
    (u_fast, info_fast), (u_slow, info_slow) = runs
    assert info_fast.iterations == info_slow.iterations == 8
    np.testing.assert_allclose(u_fast, u_slow, rtol=0, atol=1e-9 * np.abs(u_slow).max())
    np.testing.assert_allclose(info_fast.residuals, info_slow.residuals, rtol=1e-6)
