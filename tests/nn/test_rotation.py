"""Tests of the Eq. 6 gradient/curl operator and the Rodrigues rotations."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.transform import Rotation

from conftest import AUTHORS  # noqa: E402
from nnwarp.errors import ParameterError
from nnwarp.mesh.io import on_disk
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.rotation import (
    GradientOperator,
    _pinv_sym3,
    rotate_nodal,
    rotations_from_curl,
    skew,
)


def grid_mesh(nx: int, ny: int, nz: int, size: tuple[float, float, float]) -> TetMesh:
    """A box split into nx*ny*nz hexes, each into 6 Kuhn tets (conforming)."""
    xs = [np.linspace(0.0, s, k + 1) for s, k in zip(size, (nx, ny, nz), strict=True)]
    X = np.stack(np.meshgrid(*xs, indexing="ij"), axis=-1).reshape(-1, 3)
    idx = np.arange(X.shape[0]).reshape(nx + 1, ny + 1, nz + 1)
    base = idx[:-1, :-1, :-1].ravel()
    stride = np.array([(ny + 1) * (nz + 1), nz + 1, 1])
    tets = []
    for p in itertools.permutations(range(3)):
        steps = np.cumsum(stride[list(p)])
        tet = np.column_stack([base, base + steps[0], base + steps[1], base + steps[2]])
        odd = sum(p[i] > p[j] for i in range(3) for j in range(i + 1, 3)) % 2
        if odd:
            tet = tet[:, [0, 1, 3, 2]]
        tets.append(tet)
    return TetMesh(X, np.concatenate(tets), name=f"grid{nx}x{ny}x{nz}")


def read_tetgen(stem: Path) -> TetMesh:
    """Read a 0-based TetGen .node/.ele pair."""
    # np.loadtxt opens the shipped .gz twins itself
    node = np.loadtxt(on_disk(Path(f"{stem}.node")), skiprows=1, comments="#")
    ele = np.loadtxt(on_disk(Path(f"{stem}.ele")), skiprows=1, comments="#", dtype=np.int64)
    return TetMesh(node[:, 1:4], ele[:, 1:5], name=stem.name)


@pytest.fixture(scope="module")
def box() -> TetMesh:
    return grid_mesh(4, 2, 2, (2.0, 0.5, 0.5))


@pytest.fixture(scope="module")
def meshes(box: TetMesh) -> list[TetMesh]:
    out = [box]
    out.append(read_tetgen(AUTHORS / "dummybar.1"))
    return out


def test_affine_field_gives_exact_gradient(meshes: list[TetMesh]) -> None:
    rng = np.random.default_rng(0)
    for mesh in meshes:
        op = GradientOperator.from_mesh(mesh)
        assert op.G.shape == (9 * mesh.n_nodes, 3 * mesh.n_nodes)
        assert op.W.shape == (3 * mesh.n_nodes, 3 * mesh.n_nodes)
        assert np.all(op.rank == 3)
        A = rng.normal(size=(3, 3))
        c = rng.normal(size=3)
        G = op.gradients(mesh.X @ A.T + c)
        np.testing.assert_allclose(G, np.broadcast_to(A, G.shape), atol=1e-10)


def test_finite_rigid_rotation_gradient_is_R_minus_I(meshes: list[TetMesh]) -> None:
    R0 = Rotation.from_rotvec([0.4, -1.1, 0.7]).as_matrix()
    for mesh in meshes:
        op = GradientOperator.from_mesh(mesh)
        G = op.gradients(mesh.X @ (R0 - np.eye(3)).T)
        np.testing.assert_allclose(G, np.broadcast_to(R0 - np.eye(3), G.shape), atol=1e-10)


def test_infinitesimal_rotation_curl_and_exponential(meshes: list[TetMesh]) -> None:
    w0 = np.array([0.03, -0.02, 0.05])
    for mesh in meshes:
        op = GradientOperator.from_mesh(mesh)
        w = op.curl(np.cross(w0, mesh.X) + np.array([1.0, 2.0, 3.0]))
        np.testing.assert_allclose(w, np.broadcast_to(w0, w.shape), atol=1e-12)
        R = rotations_from_curl(w)
        np.testing.assert_allclose(
            R, np.broadcast_to(scipy.linalg.expm(skew(w0[None])[0]), R.shape), atol=1e-12
        )


def test_curl_is_axial_vector_of_skew_gradient(box: TetMesh) -> None:
    op = GradientOperator.from_mesh(box)
    u = np.random.default_rng(1).normal(size=(box.n_nodes, 3))
    G = op.gradients(u)
    np.testing.assert_allclose(skew(op.curl(u)), 0.5 * (G - G.transpose(0, 2, 1)), atol=1e-12)


def test_operator_matches_dense_per_node_loop() -> None:
    mesh = grid_mesh(2, 1, 1, (1.0, 0.6, 0.4))
    n = mesh.n_nodes
    op = GradientOperator.from_mesh(mesh)
    dense = np.zeros((9 * n, 3 * n))
    adj = mesh.adjacency.tolil().rows
    for i in range(n):
        nbr = np.array(adj[i])
        P = (mesh.X[nbr] - mesh.X[i]).T
        C = P.T @ np.linalg.inv(P @ P.T)  # (deg,3): G_i = U_i C
        for a in range(3):
            for b in range(3):
                row = 9 * i + 3 * a + b
                dense[row, 3 * nbr + a] += C[:, b]
                dense[row, 3 * i + a] -= C[:, b].sum()
    np.testing.assert_allclose(op.G.toarray(), dense, atol=1e-12)
    u = np.random.default_rng(2).normal(size=(n, 3))
    np.testing.assert_allclose(op.gradients(u).ravel(), dense @ u.ravel(), atol=1e-12)


def test_pseudo_inverse_of_degenerate_neighbourhood() -> None:
    rng = np.random.default_rng(3)
    P = np.zeros((2, 3, 5))
    P[0] = rng.normal(size=(3, 5))
    P[1, :2] = rng.normal(size=(2, 5))  # coplanar neighbours
    PPt = P @ P.transpose(0, 2, 1)
    inv, rank = _pinv_sym3(PPt, 1e-10)
    np.testing.assert_array_equal(rank, [3, 2])
    np.testing.assert_allclose(inv, np.linalg.pinv(PPt), atol=1e-10)
    assert np.all(np.isfinite(inv))


@pytest.mark.parametrize("scale", [0.0, 1e-12, 1e-10, 3e-5, 1e-4, 2e-4, 0.1, 1.0, 3.0, 10.0])
def test_rodrigues_matches_expm(scale: float) -> None:
    rng = np.random.default_rng(4)
    d = rng.normal(size=(20, 3))
    w = scale * d / np.linalg.norm(d, axis=1, keepdims=True)
    R = rotations_from_curl(w)
    ref = np.stack([scipy.linalg.expm(K) for K in skew(w)])
    np.testing.assert_allclose(R, ref, atol=1e-13)
    np.testing.assert_allclose(
        R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-13
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-13)


def test_rotate_nodal_round_trip() -> None:
    rng = np.random.default_rng(5)
    R = rotations_from_curl(rng.normal(size=(30, 3)))
    f = rng.normal(size=(30, 3))
    g = rotate_nodal(R, f)
    np.testing.assert_allclose(g, np.einsum("nij,nj->ni", R, f))
    np.testing.assert_allclose(rotate_nodal(R, g, transpose=True), f, atol=1e-14)


def test_shape_errors(box: TetMesh) -> None:
    op = GradientOperator.from_mesh(box)
    with pytest.raises(ParameterError, match="displacement"):
        op.curl(np.zeros((box.n_nodes + 1, 3)))
    with pytest.raises(ParameterError, match="rotation vectors"):
        rotations_from_curl(np.zeros(3))
    with pytest.raises(ParameterError, match="rotate_nodal"):
        rotate_nodal(np.zeros((2, 3, 3)), np.zeros((3, 3)))
