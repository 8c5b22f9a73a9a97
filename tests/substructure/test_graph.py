"""Domain graphs: face pairs against a per-tet reference, edges, cycles, isomorphism."""

from itertools import combinations

import networkx as nx
import numpy as np
import pytest

from nnwarp.errors import MeshError, ParameterError
from nnwarp.mesh.generate import beam_shape, beam_shape_domains, box_beam
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.substructure.domains import is_isomorphic
from nnwarp.substructure.graph import (
    domain_cycles,
    domain_graph,
)


def _pairs_by_loop(tets: np.ndarray) -> set[tuple[int, int]]:
    """Slow reference: two tets are face neighbours when they share three nodes."""
    sets = [set(t) for t in tets.tolist()]
    return {(a, b) for a, b in combinations(range(len(sets)), 2) if len(sets[a] & sets[b]) == 3}


def test_face_pairs_match_loop_reference() -> None:
    mesh = beam_shape("L", resolution=(4, 2, 1), size=(2.0, 1.0, 0.5), arm_length=1.0)
    pairs, faces = mesh.face_pairs
    assert {tuple(p) for p in pairs.tolist()} == _pairs_by_loop(mesh.tets)
    assert len(pairs) == len(_pairs_by_loop(mesh.tets))
    for (a, b), f in zip(pairs, faces, strict=True):
        shared = sorted(set(mesh.tets[a]) & set(mesh.tets[b]))
        assert f.tolist() == shared
    # 4 faces a tet = 2 per interior face + 1 per boundary face.
    assert 4 * mesh.n_tets == 2 * len(pairs) + len(mesh.boundary_faces)


def test_non_manifold_face_is_an_error() -> None:
    """A triangle of three tets (all positively oriented) is refused with the mesh, so
    no face pairing of a substructured mesh meets one."""
    X = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1], [1, 1, 1.0]])
    tets = np.array([[0, 1, 2, 3], [0, 2, 1, 4], [0, 1, 2, 5]])
    with pytest.raises(MeshError, match=r"triangle \[0, 1, 2\] is shared by 3 tets \(0, 1, 2\)"):
        TetMesh(X, tets)


def test_t_shape_graph() -> None:
    mesh = beam_shape("T")
    g = domain_graph(mesh, beam_shape_domains("T"))
    assert sorted(g.edges) == [(0, 1), (0, 2)]
    assert [g.nodes[k]["n_tets"] for k in g] == [972, 324, 324]
    # Each arm meets the stem over a 3x3-cell square, two triangles a cell.
    assert g.edges[0, 1]["n_faces"] == g.edges[0, 2]["n_faces"] == 18
    assert domain_cycles(g) == []


def test_cross_and_ring_cycles() -> None:
    mesh = box_beam(size=(2.0, 2.0, 1.0), resolution=(2, 2, 1))
    c = mesh.X[mesh.tets].mean(axis=1)
    quadrant = (c[:, 0] > 0).astype(int) + 2 * (c[:, 1] > 0)  # 0 1 / 2 3
    ring = np.array([0, 1, 3, 2])[quadrant]  # 0-1-2-3 around
    g = domain_graph(mesh, ring)
    assert sorted(g.edges) == [(0, 1), (0, 3), (1, 2), (2, 3)]
    assert domain_cycles(g) == [[0, 1, 2, 3]]
    # One cell face (2 triangles) between side-by-side quadrants; the diagonal
    # quadrants touch along an edge only, which is not an edge of the graph.
    assert {g.edges[e]["n_faces"] for e in g.edges} == {2}


def test_unused_label_is_isolated_vertex() -> None:
    mesh = box_beam(resolution=(2, 1, 1))
    labels = np.where(np.arange(mesh.n_tets) < 6, 0, 2)
    g = domain_graph(mesh, labels)
    assert g.number_of_nodes() == 3 and g.nodes[1]["n_tets"] == 0
    assert sorted(g.edges) == [(0, 2)]


@pytest.mark.parametrize(
    "labels",
    [np.zeros(5, dtype=int), -np.ones(12, dtype=int), np.full(12, 0.5)],
)
def test_bad_labels(labels: np.ndarray) -> None:
    with pytest.raises(ParameterError, match="box_beam"):
        domain_graph(box_beam(resolution=(2, 1, 1)), labels)


def test_is_isomorphic() -> None:
    path3 = nx.path_graph(3)
    star = nx.Graph([(1, 0), (1, 2)])  # the same path, relabelled
    assert is_isomorphic(path3, star)
    assert not is_isomorphic(path3, nx.complete_graph(3))
    assert not is_isomorphic(path3, nx.path_graph(4))
    t = domain_graph(beam_shape("T"), beam_shape_domains("T"))  # arm - stem - arm
    assert is_isomorphic(t, path3)
    # Rooted: the root at the middle of the path (the T's stem) or at an end.
    a, b = nx.Graph(t), nx.path_graph(3)
    a.graph["root"], b.graph["root"] = 0, 1
    assert is_isomorphic(a, b, rooted=True)
    b.graph["root"] = 0
    assert not is_isomorphic(a, b, rooted=True)
    with pytest.raises(ParameterError, match="root"):
        is_isomorphic(path3, star, rooted=True)
    with pytest.raises(ParameterError, match="Domains or a networkx.Graph"):
        is_isomorphic(path3, [(0, 1)])
