"""Uniform 1:8 refinement: counts, volumes, orientation, conformity, labels, anchors."""

import numpy as np
import pytest

from nnwarp.errors import ParameterError
from nnwarp.mesh.generate import beam_shape, beam_shape_domains, box_beam
from nnwarp.mesh.refine import prolong, refine, refine_anchors
from nnwarp.mesh.tetmesh import TetMesh, signed_volumes


@pytest.fixture(scope="module")
def twisted() -> TetMesh:
    """A curved beam: tets of many shapes, so all three octahedron diagonals are used."""
    return beam_shape("twisted", resolution=(6, 2, 2), twist=1.5)


def test_counts_eight_children_and_a_node_an_edge(twisted: TetMesh) -> None:
    fine, labels = refine(twisted)
    assert labels is None
    assert fine.n_tets == 8 * twisted.n_tets
    assert fine.n_nodes == twisted.n_nodes + len(twisted.edges)
    np.testing.assert_array_equal(fine.X[: twisted.n_nodes], twisted.X)


def test_volume_preserved_each_child_an_eighth(twisted: TetMesh) -> None:
    fine, _ = refine(twisted)
    assert fine.volume == pytest.approx(twisted.volume, rel=1e-13)
    child = fine.volumes.reshape(-1, 8)
    np.testing.assert_allclose(child, np.repeat(twisted.volumes[:, None] / 8, 8, axis=1), rtol=1e-9)


def test_dyadic_box_volume_is_exact() -> None:
    coarse = box_beam(size=(4.0, 1.0, 2.0), resolution=(4, 2, 2))
    fine, _ = refine(coarse)
    assert fine.volume == 8.0  # midpoints of dyadic grid points are exact in binary
    twice = refine(fine)[0]
    assert twice.n_tets == 64 * coarse.n_tets
    assert twice.volume == pytest.approx(8.0, rel=1e-14)  # only the determinants round


def test_all_children_positive(twisted: TetMesh) -> None:
    fine, _ = refine(twisted)
    vol = signed_volumes(fine.X, fine.tets)
    assert (vol > 0).all()
    # TetMesh would have reoriented (and warned about) inverted tets; none were.
    np.testing.assert_allclose(vol, fine.volumes, rtol=0, atol=0)


def test_conforming_boundary_splits_into_four(twisted: TetMesh) -> None:
    fine, _ = refine(twisted)
    assert len(fine.boundary_faces) == 4 * len(twisted.boundary_faces)

    def area(m: TetMesh) -> float:
        f = m.X[m.boundary_faces]
        return 0.5 * float(
            np.linalg.norm(np.cross(f[:, 1] - f[:, 0], f[:, 2] - f[:, 0]), axis=1).sum()
        )

    assert area(fine) == pytest.approx(area(twisted), rel=1e-12)


def test_shortest_diagonal_keeps_quality(twisted: TetMesh) -> None:
    def worst_ratio(m: TetMesh) -> float:
        e = m.X[m.tets[:, [0, 0, 0, 1, 1, 2]]] - m.X[m.tets[:, [1, 2, 3, 2, 3, 3]]]
        longest = np.linalg.norm(e, axis=2).max(axis=1)
        return float((m.volumes / longest**3).min())

    # Volume / longest edge^3 of the worst tet, scaled by 8 (children are half size):
    # the shortest diagonal keeps the worst child as good as the worst parent here (8),
    # the longest one would drop it to about 1.5.
    ratio = worst_ratio(refine(twisted)[0]) * 8 / worst_ratio(twisted)
    assert ratio > 4.0


def test_linear_field_interpolates_exactly(twisted: TetMesh) -> None:
    rng = np.random.default_rng(3)
    A, b = rng.normal(size=(3, 3)), rng.normal(size=3)
    fine, _ = refine(twisted)
    coarse_values = twisted.X @ A.T + b
    np.testing.assert_allclose(prolong(twisted, coarse_values), fine.X @ A.T + b, atol=1e-13)
    scalar = twisted.X[:, 0] - 2 * twisted.X[:, 2]
    np.testing.assert_allclose(
        prolong(twisted, scalar), fine.X[:, 0] - 2 * fine.X[:, 2], atol=1e-13
    )


def test_labels_inherited_from_parent() -> None:
    coarse = beam_shape("T", resolution=(6, 2, 2))
    labels = beam_shape_domains("T", resolution=(6, 2, 2))
    fine, fine_labels = refine(coarse, labels)
    np.testing.assert_array_equal(fine_labels, np.repeat(labels, 8))
    np.testing.assert_array_equal(np.bincount(fine_labels), 8 * np.bincount(labels))
    # Children lie inside their parent: barycentric coordinates of the centroid >= 0.
    parent = np.repeat(np.arange(coarse.n_tets), 8)
    c = fine.X[fine.tets].mean(axis=1)
    P = coarse.X[coarse.tets[parent]]
    lam = np.linalg.solve(np.transpose(P[:, 1:] - P[:, :1], (0, 2, 1)), (c - P[:, 0])[:, :, None])[
        :, :, 0
    ]
    assert lam.min() > 0 and lam.sum(axis=1).max() < 1
    with pytest.raises(ParameterError, match="labels"):
        refine(coarse, labels[:-1])


def test_anchor_mapping_plane_stays_the_plane() -> None:
    coarse = box_beam(resolution=(6, 2, 2))
    anchors = np.flatnonzero(coarse.X[:, 0] < -2.999)
    fine, _ = refine(coarse)
    fine_anchors = refine_anchors(coarse, anchors)
    np.testing.assert_array_equal(fine_anchors, np.flatnonzero(fine.X[:, 0] < -2.999))
    assert len(anchors) == 3 * 3 and len(fine_anchors) == 5 * 5
    np.testing.assert_array_equal(fine_anchors[: len(anchors)], anchors)


def test_anchor_mapping_isolated_and_paired() -> None:
    coarse = box_beam(resolution=(2, 1, 1))
    e0, e1 = (int(v) for v in coarse.edges[0])
    far = next(
        v
        for v in range(coarse.n_nodes)
        if v not in (e0, e1)
        and not (
            (coarse.edges == [min(v, e0), max(v, e0)]).all(axis=1).any()
            or (coarse.edges == [min(v, e1), max(v, e1)]).all(axis=1).any()
        )
    )
    out = refine_anchors(coarse, np.array([far, e1, e0]))
    np.testing.assert_array_equal(out, sorted([e0, e1, far]) + [coarse.n_nodes + 0])
    assert refine_anchors(coarse, np.zeros(0, dtype=np.int64)).size == 0
    with pytest.raises(ParameterError, match="anchors"):
        refine_anchors(coarse, np.array([coarse.n_nodes]))
    with pytest.raises(ParameterError, match="anchors"):
        refine_anchors(coarse, np.array([0.5]))


def test_prolong_rejects_wrong_rows(twisted: TetMesh) -> None:
    with pytest.raises(ParameterError, match="values"):
        prolong(twisted, np.zeros((twisted.n_nodes + 1, 3)))
