"""Automatic domains: hull assignment, splitting, merging, and CoACD on generated shapes."""

import time
from importlib.util import find_spec

import numpy as np
import pytest

from conftest import AUTHORS
from nnwarp.errors import ParameterError
from nnwarp.mesh.anchors import anchors_where
from nnwarp.mesh.generate import beam_shape, beam_shape_domains, box_beam
from nnwarp.substructure.decompose import (
    boundary_surface,
    decompose,
    labels_from_hulls,
    merge_small,
    relabel,
    split_branches,
    split_components,
)
from nnwarp.substructure.domains import Domains, is_isomorphic
from nnwarp.substructure.graph import domain_graph

needs_coacd = pytest.mark.skipif(find_spec("coacd") is None, reason="the 'domains' extra")


def _box(lo, hi) -> np.ndarray:
    """(8,3) corners of an axis-aligned box."""
    return np.array([[(hi if (c >> a) & 1 else lo)[a] for a in range(3)] for c in range(8)])


def test_boundary_surface_is_compact() -> None:
    mesh = box_beam(resolution=(3, 2, 2))
    V, F = boundary_surface(mesh)
    assert len(V) == 4 * 3 * 3 - 2 and F.max() == len(V) - 1  # all but 2 interior nodes
    assert np.array_equal(V[F], mesh.X[mesh.boundary_faces])


def test_labels_from_hulls() -> None:
    mesh = box_beam(size=(4.0, 1.0, 1.0), resolution=(8, 2, 2))
    c = mesh.X[mesh.tets].mean(axis=1)
    # Two hulls covering x < 0 and x > 1 only: the centroids in between go to the
    # nearer one by plane distance; a flat "hull" (a square) is ignored.
    hulls = [
        _box((-2.0, -0.5, -0.5), (0.0, 0.5, 0.5)),
        np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.0]]),
        _box((1.0, -0.5, -0.5), (2.0, 0.5, 0.5)),
    ]
    labels = labels_from_hulls(mesh, hulls)
    assert set(labels.tolist()) == {0, 2}
    assert np.array_equal(labels == 2, c[:, 0] > 0.5)
    # Overlapping hulls x in [-2.5, 1] and [0, 2.5]: the deeper one wins, hull 1 from
    # x = 0.5 on, where -x < x - 1.
    wide = [_box((-2.5, -5, -5), (1.0, 5, 5)), _box((0.0, -5, -5), (2.5, 5, 5))]
    assert np.array_equal(labels_from_hulls(mesh, wide) == 1, c[:, 0] > 0.5)
    with pytest.raises(ParameterError, match="none of the 1 hulls"):
        labels_from_hulls(mesh, [np.zeros((3, 3))])


def test_split_merge_relabel() -> None:
    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(6, 1, 1))
    cell = np.arange(mesh.n_tets) // 6
    labels = np.array([5, 5, 7, 5, 7, 7])[cell]
    split = split_components(mesh, labels)
    assert np.array_equal(split, np.array([0, 0, 1, 2, 3, 3])[cell])
    # Below 0.2 of 36 tets: the single cells 2 (label 1) and 3 (label 2) merge, smallest
    # id first, into the neighbour with most shared faces (ties: the lower id), so 1
    # joins 0 and then 2, now between 0 and 3, joins 0 too.
    merged = merge_small(mesh, split, 0.2)
    assert np.array_equal(merged, np.array([0, 0, 0, 0, 1, 1])[cell])
    assert np.array_equal(merge_small(mesh, split, 0.0), split)
    assert np.array_equal(merge_small(mesh, split, 0.5), np.zeros(mesh.n_tets))
    assert relabel(np.array([4, 4, 9, 1, 9])).tolist() == [0, 0, 1, 2, 1]
    with pytest.raises(ParameterError, match="min_fraction"):
        merge_small(mesh, split, 1.0)


def _auto(kind: str) -> tuple[Domains, Domains]:
    mesh = beam_shape(kind, resolution=(12, 2, 2))
    anchors = anchors_where(mesh, "x < -2.99")
    auto = Domains.from_labels(mesh, decompose(mesh), anchors, max_stray=0)
    given = beam_shape_domains(kind, resolution=(12, 2, 2))
    return auto, Domains.from_labels(mesh, given, anchors, max_stray=0)


@needs_coacd
def test_arrow_decomposes_into_its_three_parts() -> None:
    auto, gen = _auto("arrow")
    # CoACD cuts the swept arms off at the stem: the generator's domains exactly.
    assert auto.n_domains == 3 and is_isomorphic(auto, gen, rooted=True)
    assert np.array_equal(auto.labels, gen.labels)
    assert auto.strays.size == 0  # max_stray=0: every domain face-connected


@needs_coacd
def test_l_decomposes_into_two_parts() -> None:
    auto, gen = _auto("L")
    assert auto.n_domains == 2 and is_isomorphic(auto, gen, rooted=True)
    # CoACD cuts at the bar's underside, so the joint block goes with the arm.
    assert np.bincount(auto.labels).tolist() == [240, 144]


@needs_coacd
def test_t_decomposes_into_bar_and_stem() -> None:
    # A T is two convex boxes; CoACD returns those (crossbar, stem), not the generator's
    # stem-and-two-arms, so its graph is a single edge, not the 3-path.
    auto, gen = _auto("T")
    assert auto.n_domains == 2 and not is_isomorphic(auto, gen)
    c = auto.mesh.X[auto.mesh.tets].mean(axis=1)
    bar = auto.labels != auto.root
    assert np.array_equal(bar, c[:, 0] > 2.0)


@needs_coacd
def test_t_with_anchors_splits_the_bar_into_its_two_arms() -> None:
    # With the anchors, the bar hanging off the stem in its middle is split at the
    # junction: the generator's three domains exactly, the T's three-domain graph.
    mesh = beam_shape("T", resolution=(12, 2, 2))
    anchors = anchors_where(mesh, "x < -2.99")
    auto = Domains.from_labels(mesh, decompose(mesh, anchors=anchors), anchors, max_stray=0)
    gen = Domains.from_labels(
        mesh, beam_shape_domains("T", resolution=(12, 2, 2)), anchors, max_stray=0
    )
    assert auto.n_domains == 3 and is_isomorphic(auto, gen, rooted=True)
    assert np.array_equal(auto.labels, gen.labels)
    # A part attached at its end is left alone (the arrow's arms, the L's arm).
    for kind in ("arrow", "L"):
        m = beam_shape(kind, resolution=(12, 2, 2))
        a = anchors_where(m, "x < -2.99")
        assert len(domain_graph(m, decompose(m, anchors=a))) == (3 if kind == "arrow" else 2)


@needs_coacd
def test_decompose_is_deterministic_and_checks_parameters() -> None:
    mesh = beam_shape("L", resolution=(6, 1, 1))
    a, b = decompose(mesh, seed=3), decompose(mesh, seed=3)
    assert np.array_equal(a, b)
    assert len(domain_graph(mesh, a)) == 2
    with pytest.raises(ParameterError, match="threshold"):
        decompose(mesh, threshold=0.0)
    with pytest.raises(ParameterError, match="min_fraction"):
        decompose(mesh, min_fraction=-0.1)


@pytest.mark.slow
@needs_coacd
@pytest.mark.parametrize(
    ("model", "anchor_file"),
    [("dragon", "dragon3.1.constraint.txt"), ("armadillo", "armadillo.1.constraint.txt")],
)
def test_authors_models_decompose(model: str, anchor_file: str) -> None:
    from nnwarp.mesh.io import anchor_nodes_from_dofs, read_anchor_dofs, read_mesh

    mesh = read_mesh(AUTHORS / f"{model}.1")
    anchors = anchor_nodes_from_dofs(read_anchor_dofs(AUTHORS / anchor_file), mesh.n_nodes)
    t = time.perf_counter()
    labels = decompose(mesh)
    seconds = time.perf_counter() - t
    d = Domains.from_labels(mesh, labels, None, max_stray=0)
    print(f"{model}: {d.n_domains} domains in {seconds:.1f} s; edges {sorted(d.graph.edges)}")
    assert 5 <= d.n_domains <= 100
    assert np.bincount(labels).min() >= 0.01 * mesh.n_tets
    assert len(anchors) > 0


def test_branches_are_split_in_the_numbering_of_the_merged_domains() -> None:
    """The stem given as two halves that both hold anchors is merged into the root and the
    domains renumbered; the split read the input's labels with the merged numbering (the
    crossbar, now domain 1, was looked for as the stem's upper half) and left it whole."""
    mesh = beam_shape("T", resolution=(12, 2, 2))
    anchors = anchors_where(mesh, "x < -2.99")
    c = mesh.X[mesh.tets].mean(axis=1)
    labels = np.where(c[:, 0] > 2.0, 2, np.where(c[:, 2] < 0, 0, 1))
    with pytest.warns(UserWarning, match="anchors lie in 2 domains"):
        out = split_branches(mesh, labels, anchors)
    np.testing.assert_array_equal(out, beam_shape_domains("T", resolution=(12, 2, 2)))
