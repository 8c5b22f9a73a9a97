"""Tests of the per-node features and the rotation alignment."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nnwarp.errors import ParameterError
from nnwarp.fem.loads import CircularField, DirectionalField, Gravity, PointForces
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.features import (
    ANCHOR_DIGRESSION,
    FEATURE_NAMES,
    MeshFeatureCache,
    alignment_rotations,
    from_aligned,
    kinematic_features,
    node_features,
    static_features,
    to_aligned,
)
from nnwarp.nn.rotation import GradientOperator

Y = np.array([0.0, 1.0, 0.0])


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
        if sum(p[i] > p[j] for i in range(3) for j in range(i + 1, 3)) % 2:
            tet = tet[:, [0, 1, 3, 2]]
        tets.append(tet)
    return TetMesh(X, np.concatenate(tets), name=f"grid{nx}x{ny}x{nz}")


@pytest.fixture(scope="module")
def beam() -> tuple[TetMesh, np.ndarray]:
    mesh = grid_mesh(6, 2, 2, (3.0, 0.5, 0.5))
    anchors = np.flatnonzero(mesh.X[:, 0] == 0.0)
    return mesh, anchors


def random_pairs(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)), rng.normal(size=(n, 3))


def assert_rotations(Q: np.ndarray) -> None:
    assert np.all(np.isfinite(Q))
    eye = np.broadcast_to(np.eye(3), Q.shape)
    np.testing.assert_allclose(Q @ Q.transpose(0, 2, 1), eye, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(Q), 1.0, atol=1e-12)


def test_feature_names() -> None:
    assert FEATURE_NAMES == (
        "disp_norm",
        "curl_norm",
        "disp_curl_angle",
        "geodesic",
        "potential",
        "digression",
        "poisson",
    )


def test_alignment_puts_a_on_y_and_w_in_xy_with_negative_x() -> None:
    a, w = random_pairs(200, 0)
    a[:5] = [[0, 1, 0], [0, -1, 0], [0, -1 + 1e-9, 1e-9], [1e-9, -1, 0], [0, 0, 2]]
    Q = alignment_rotations(a, w)
    assert_rotations(Q)
    qa = to_aligned(Q, a)
    qw = to_aligned(Q, w)
    np.testing.assert_allclose(qa[:, [0, 2]], 0.0, atol=1e-12)
    np.testing.assert_allclose(qa[:, 1], np.linalg.norm(a, axis=1), rtol=1e-12)
    np.testing.assert_allclose(qw[:, 2], 0.0, atol=1e-12)
    assert np.all(qw[:, 0] <= 0.0)
    # w's component perpendicular to a has length -x and a's direction y.
    ahat = a / np.linalg.norm(a, axis=1, keepdims=True)
    along = np.einsum("ni,ni->n", w, ahat)
    np.testing.assert_allclose(qw[:, 1], along, atol=1e-12)
    perp = np.linalg.norm(w - along[:, None] * ahat, axis=1)
    np.testing.assert_allclose(qw[:, 0], -perp, atol=1e-12)


def test_alignment_degenerate_cases() -> None:
    a = np.array(
        [
            [0.0, 0.0, 0.0],  # a = 0, w = 0
            [0.0, 0.0, 0.0],  # a = 0: w takes a's place
            [1e-14, 0.0, 0.0],  # a below tolerance
            [0.3, -0.2, 0.5],  # w parallel to a
            [0.3, -0.2, 0.5],  # w = 0
            [0.0, 2.0, 0.0],  # a on +y, w along y
            [0.0, -2.0, 0.0],  # a on -y, w = 0
        ]
    )
    w = np.array(
        [
            [0.0, 0.0, 0.0],
            [0.1, 0.7, -0.3],
            [0.0, 0.0, 0.4],
            [-0.6, 0.4, -1.0],
            [0.0, 0.0, 0.0],
            [0.0, 3.0, 0.0],
            [0.0, 0.0, 0.0],
        ]
    )
    Q = alignment_rotations(a, w)
    assert_rotations(Q)
    np.testing.assert_allclose(Q[0], np.eye(3))
    for k in (1, 2):
        np.testing.assert_allclose(
            to_aligned(Q[k : k + 1], w[k : k + 1])[0], np.linalg.norm(w[k]) * Y, atol=1e-14
        )
    # Parallel w: the second rotation is the identity, so Q equals the w = 0 result.
    np.testing.assert_allclose(Q[3], Q[4], atol=1e-14)
    np.testing.assert_allclose(to_aligned(Q[3:4], w[3:4])[0], -np.linalg.norm(w[3]) * Y, atol=1e-14)
    np.testing.assert_allclose(Q[5], np.eye(3))
    np.testing.assert_allclose(to_aligned(Q[6:7], a[6:7])[0], 2.0 * Y, atol=1e-14)


def test_aligned_round_trip_and_equivariance() -> None:
    a, w = random_pairs(100, 1)
    v = np.random.default_rng(2).normal(size=(100, 3))
    Q = alignment_rotations(a, w)
    np.testing.assert_allclose(from_aligned(Q, to_aligned(Q, v)), v, atol=1e-14)
    np.testing.assert_allclose(to_aligned(Q, from_aligned(Q, v)), v, atol=1e-14)
    # Rotating a and w by R rotates the frame: Q' = Q R^T, so outputs come back as R dx.
    R = Rotation.from_rotvec([0.3, 2.0, -1.2]).as_matrix()
    Qr = alignment_rotations(a @ R.T, w @ R.T)
    np.testing.assert_allclose(Qr, Q @ R.T, atol=1e-12)
    np.testing.assert_allclose(from_aligned(Qr, v), from_aligned(Q, v) @ R.T, atol=1e-12)


def test_kinematic_features_values() -> None:
    a = np.array([[2.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0], [0.0, 0, 0], [1.0, 1.0, 0]])
    w = np.array([[0.0, 3, 0], [-4.0, 0, 0], [5.0, 0, 0], [0.0, 1, 0], [0.0, 0, 0]])
    k = kinematic_features(a, w)
    np.testing.assert_allclose(k[:, 0], [2, 1, 1, 0, np.sqrt(2)])
    np.testing.assert_allclose(k[:, 1], [3, 4, 5, 1, 0])
    np.testing.assert_allclose(k[:, 2], [np.pi / 2, np.pi, 0, 0, 0], atol=1e-15)


def test_static_feature_ranges(beam: tuple[TetMesh, np.ndarray]) -> None:
    mesh, anchors = beam
    field = DirectionalField.from_angles(0.4, 1.1)
    s = static_features(mesh, anchors, field, 0.3)
    assert s.geodesic.shape == s.potential.shape == s.digression.shape == (mesh.n_nodes,)
    assert s.geodesic.min() == 0.0 and s.geodesic.max() == 1.0
    np.testing.assert_array_equal(s.geodesic[anchors], 0.0)
    assert np.all(s.geodesic[np.setdiff1d(np.arange(mesh.n_nodes), anchors)] > 0)
    assert s.potential.min() == 0.0 and s.potential.max() == 1.0
    assert np.all((s.digression >= 0) & (s.digression <= 1))
    np.testing.assert_array_equal(s.digression[anchors], ANCHOR_DIGRESSION)
    np.testing.assert_array_equal(s.poisson, 0.3)
    circ = static_features(mesh, anchors, CircularField((0, 0.2, 0.2), (1, 0, 0)), 0.45)
    np.testing.assert_array_equal(circ.digression, -1.0)
    assert circ.potential.min() >= 0.0 and circ.potential.max() == 1.0
    np.testing.assert_array_equal(circ.geodesic, s.geodesic)


def test_geodesic_of_box_is_distance_from_anchored_face(beam: tuple[TetMesh, np.ndarray]) -> None:
    # Axis-aligned grid edges give a straight path, so the geodesic is x / L exactly.
    mesh, anchors = beam
    cache = MeshFeatureCache.from_mesh(mesh, anchors)
    np.testing.assert_allclose(cache.geodesic, mesh.X[:, 0] / 3.0, atol=1e-14)


def test_potential_and_digression_values(beam: tuple[TetMesh, np.ndarray]) -> None:
    mesh, anchors = beam
    X = mesh.X
    s = static_features(mesh, anchors, DirectionalField((1.0, 0.0, 0.0)), 0.3)
    np.testing.assert_allclose(s.potential, X[:, 0] / 3.0, atol=1e-14)
    # Node straight along +x from its nearest anchor: digression 0; -x field: 1.
    on_axis = np.flatnonzero((X[:, 0] > 0) & (X[:, 1] == 0) & (X[:, 2] == 0))
    np.testing.assert_allclose(s.digression[on_axis], 0.0, atol=1e-8)
    s2 = static_features(mesh, anchors, DirectionalField((-1.0, 0.0, 0.0)), 0.3)
    np.testing.assert_allclose(s2.digression[on_axis], 1.0, atol=1e-8)
    np.testing.assert_allclose(s2.potential, 1.0 - X[:, 0] / 3.0, atol=1e-14)
    c = static_features(mesh, anchors, CircularField((0, 0, 0), (1, 0, 0)), 0.3)
    r = np.hypot(X[:, 1], X[:, 2])
    np.testing.assert_allclose(c.potential, r / r.max(), atol=1e-14)


def test_gravity_is_a_directional_field(beam: tuple[TetMesh, np.ndarray]) -> None:
    mesh, anchors = beam
    cache = MeshFeatureCache.from_mesh(mesh, anchors)
    g = cache.static(Gravity(), 0.3)
    d = cache.static(DirectionalField((0.0, -1.0, 0.0)), 0.3)
    np.testing.assert_allclose(g.as_array(), d.as_array())


def test_a_negative_magnitude_turns_the_features_direction(beam) -> None:
    """``DirectionalField(d, -M)`` and ``(-d, M)`` give the same forces; the features
    took d's direction for both, so NNWarp's poses of one load were 8-137 % apart."""
    mesh, anchors = beam
    cache = MeshFeatureCache.from_mesh(mesh, anchors)
    d = (1.0, -1.0, 0.0)
    minus, flipped = DirectionalField(d, -15.0), DirectionalField((-1.0, 1.0, 0.0), 15.0)
    X, V = mesh.X, mesh.node_volumes
    np.testing.assert_array_equal(minus.nodal_forces(X, V), flipped.nodal_forces(X, V))
    np.testing.assert_array_equal(
        cache.static(minus, 0.3).as_array(), cache.static(flipped, 0.3).as_array()
    )
    assert not np.allclose(
        cache.static(DirectionalField(d, 15.0), 0.3).as_array(), cache.static(minus, 0.3).as_array()
    )


def test_a_huge_gravity_has_a_direction(beam: tuple[TetMesh, np.ndarray]) -> None:
    """g = [0, -1e308, 0] is finite: its direction is -y (its norm overflowed to inf, and
    it was refused as "must be a finite non-zero vector")."""
    mesh, anchors = beam
    cache = MeshFeatureCache.from_mesh(mesh, anchors)
    huge = cache.static(Gravity((0.0, -1e308, 0.0)), 0.3)
    np.testing.assert_array_equal(huge.as_array(), cache.static(Gravity(), 0.3).as_array())
    np.testing.assert_allclose(Gravity((1e308, 1e308, 0.0)).unit_direction, [0.5**0.5] * 2 + [0])
    with pytest.raises(ParameterError, match=r"gravity g must be a finite non-zero 3-vector"):
        cache.static(Gravity((0.0, 0.0, 0.0)), 0.3)


def test_cache_reuse_and_geodesic_nearest(beam: tuple[TetMesh, np.ndarray]) -> None:
    mesh, anchors = beam
    field = DirectionalField((0.2, -1.0, 0.3))
    cache = MeshFeatureCache.from_mesh(mesh, anchors)
    np.testing.assert_allclose(
        cache.static(field, 0.3).as_array(), static_features(mesh, anchors, field, 0.3).as_array()
    )
    mask = np.zeros(mesh.n_nodes, dtype=bool)
    mask[anchors] = True
    geo = MeshFeatureCache.from_mesh(mesh, mask, nearest="geodesic")
    np.testing.assert_array_equal(geo.anchors, anchors)
    assert np.all(np.isin(geo.nearest_anchor, anchors))
    d = geo.static(field, 0.3).digression
    assert np.all((d >= 0) & (d <= 1))


def test_features_invariant_under_rigid_motion(beam: tuple[TetMesh, np.ndarray]) -> None:
    mesh, anchors = beam
    rng = np.random.default_rng(7)
    R = Rotation.random(random_state=8).as_matrix()
    t = np.array([3.0, -1.5, 0.7])
    moved = mesh.with_positions(mesh.X @ R.T + t)
    A = 0.3 * rng.normal(size=(3, 3))
    a = mesh.X @ A.T + 0.1 * np.sin(3 * mesh.X)  # a non-affine linear pose
    a_moved = a @ R.T
    op, op_moved = GradientOperator.from_mesh(mesh), GradientOperator.from_mesh(moved)
    w, w_moved = op.curl(a), op_moved.curl(a_moved)
    np.testing.assert_allclose(w_moved, w @ R.T, atol=1e-10)
    e = np.array([0.3, -0.8, 0.5])
    center, axis = np.array([0.0, 0.25, 0.1]), np.array([1.0, 0.2, -0.1])
    fields = [
        (DirectionalField(tuple(e)), DirectionalField(tuple(R @ e))),
        (
            CircularField(tuple(center), tuple(axis)),
            CircularField(tuple(R @ center + t), tuple(R @ axis)),
        ),
    ]
    for f, f_moved in fields:
        s = static_features(mesh, anchors, f, 0.35)
        s_moved = static_features(moved, anchors, f_moved, 0.35)
        F, Q = node_features(a, w, s)
        F_moved, Q_moved = node_features(a_moved, w_moved, s_moved)
        assert F.shape == (mesh.n_nodes, len(FEATURE_NAMES))
        np.testing.assert_allclose(F_moved, F, atol=1e-10)
        # Where a = 0 (anchors at the origin) the turn about y is a free choice, so the
        # frame is only equivariant at generic nodes.
        generic = np.linalg.norm(a, axis=1) > 1e-8
        dx = rng.normal(size=(mesh.n_nodes, 3))
        np.testing.assert_allclose(
            from_aligned(Q_moved, dx)[generic], (from_aligned(Q, dx) @ R.T)[generic], atol=1e-10
        )


def test_node_features_columns(beam: tuple[TetMesh, np.ndarray]) -> None:
    mesh, anchors = beam
    s = static_features(mesh, anchors, DirectionalField((0, -1, 0)), 0.2)
    a, w = random_pairs(mesh.n_nodes, 9)
    F, Q = node_features(a, w, s)
    np.testing.assert_allclose(F[:, :3], kinematic_features(a, w))
    np.testing.assert_allclose(F[:, 3:], s.as_array())
    np.testing.assert_allclose(Q, alignment_rotations(a, w))


def test_errors(beam: tuple[TetMesh, np.ndarray]) -> None:
    mesh, anchors = beam
    cache = MeshFeatureCache.from_mesh(mesh, anchors)
    with pytest.raises(ParameterError, match="empty"):
        MeshFeatureCache.from_mesh(mesh, np.array([], dtype=int))
    with pytest.raises(ParameterError, match="anchor node .* is out of range"):
        MeshFeatureCache.from_mesh(mesh, np.array([mesh.n_nodes]))
    with pytest.raises(ParameterError, match="Poisson"):
        cache.static(DirectionalField((0, 1, 0)), 0.5)
    with pytest.raises(ParameterError, match="PointForces"):
        cache.static(PointForces(np.array([0])), 0.3)  # type: ignore[arg-type]
    s = cache.static(DirectionalField((0, 1, 0)), 0.3)
    with pytest.raises(ParameterError, match="static features are for"):
        node_features(np.zeros((3, 3)), np.zeros((3, 3)), s)
    with pytest.raises(ParameterError, match="shape"):
        alignment_rotations(np.zeros((3, 3)), np.zeros((4, 3)))


def test_anchors_out_of_range_or_not_integers_are_named(beam) -> None:
    """It was "anchor indices must lie in [0, n - 1]", naming no anchor; 1.5 was node 1."""
    mesh, anchors = beam
    n = mesh.n_nodes
    with pytest.raises(ParameterError, match=rf"anchor node {n} is out of range \[0, {n - 1}\]"):
        MeshFeatureCache.from_mesh(mesh, np.r_[anchors, n])
    with pytest.raises(ParameterError, match=r"anchor node -1 is out of range"):
        MeshFeatureCache.from_mesh(mesh, np.r_[-1, anchors])
    with pytest.raises(ParameterError, match=r"anchor node indices must be integers"):
        MeshFeatureCache.from_mesh(mesh, anchors + 0.5)
    mask = np.zeros(n, dtype=bool)
    mask[anchors] = True  # a mask of the right length is taken here
    assert MeshFeatureCache.from_mesh(mesh, mask).anchors.tolist() == anchors.tolist()
