"""Domains: hierarchy, interfaces and validation, on generated shapes and the authors'
dragon and armadillo."""

import warnings

import numpy as np
import pytest

from conftest import AUTHORS
from nnwarp.errors import MeshError, MeshFileError, ParameterError
from nnwarp.mesh.anchors import anchors_where
from nnwarp.mesh.generate import beam_shape, beam_shape_domains, box_beam, box_union
from nnwarp.mesh.io import (
    anchor_nodes_from_dofs,
    read_anchor_dofs,
    read_domains,
    read_mesh,
    write_domains,
)
from nnwarp.substructure.domains import Domains, _check_interface
from nnwarp.substructure.graph import domain_cycles, domain_graph


@pytest.fixture(scope="module")
def tee():
    mesh = beam_shape("T")
    return mesh, beam_shape_domains("T"), anchors_where(mesh, "x < -2.99")


def test_t_shape_hierarchy(tee) -> None:
    mesh, labels, anchors = tee
    d = Domains.from_labels(mesh, labels, anchors)
    assert d.n_domains == 3 and d.root == 0
    assert d.parent.tolist() == [-1, 0, 0]
    assert d.order.tolist() == [0, 1, 2] and d.depth.tolist() == [0, 1, 1]
    assert d.strays.size == 0 and np.array_equal(d.anchors, anchors)
    assert [len(d.domain_tets(k)) for k in range(3)] == [972, 324, 324]
    # Stem: 19 x 4 x 4 grid nodes; an arm: 4 (x) x 7 (y) x 4 (z), its interface included.
    assert [len(d.domain_nodes(k)) for k in range(3)] == [304, 112, 112]
    assert d.interfaces[0].size == 0
    for k, side in ((1, -0.5), (2, 0.5)):
        face = d.interfaces[k]
        assert len(face) == 16 and np.all(np.diff(face) > 0)
        assert np.allclose(mesh.X[face, 1], side)
        assert np.allclose(np.unique(mesh.X[face, 0]), [2, 7 / 3, 8 / 3, 3])
        assert np.array_equal(face, np.intersect1d(d.domain_nodes(0), d.domain_nodes(k)))
    assert sorted(d.tree.edges) == [(0, 1), (0, 2)]
    assert d.tree.edges[0, 1] == {"n_faces": 18, "n_interface": 16}
    assert d.graph.graph["root"] == 0
    with pytest.raises(ParameterError, match="domain 3 is outside"):
        d.domain_nodes(3)
    with pytest.raises(ValueError, match="read-only"):
        d.labels[0] = 1


def test_root_follows_anchors(tee) -> None:
    mesh, labels, _ = tee
    tip = anchors_where(mesh, "y > 2.49")  # the +y arm's end face
    d = Domains.from_labels(mesh, labels, tip)
    assert d.root == 2
    assert d.parent.tolist() == [2, 0, -1]
    assert d.order.tolist() == [2, 0, 1] and d.depth.tolist() == [1, 2, 0]
    assert sorted(d.tree.edges) == [(0, 1), (2, 0)]
    assert len(d.interfaces[0]) == 16 and d.interfaces[2].size == 0


def test_free_floating_root_is_at_the_mass_centre(tee) -> None:
    mesh, labels, _ = tee
    # Mass centre (x = 1, y = 0) lies in the stem; relabelled, the stem is domain 2.
    swapped = np.array([2, 0, 1])[labels]
    assert Domains.from_labels(mesh, swapped, None).root == 2
    assert Domains.from_labels(mesh, swapped, np.zeros(0, dtype=int)).root == 2


def test_a_ring_of_domains_is_merged_into_one() -> None:
    """A 2x2 ring of domains 0-1-3-2-0 has no tree hierarchy (a spanning tree would cut
    one interface and the body would come apart there): the ring becomes one domain,
    with a warning; merge_loops=False makes it an error naming the cycle."""
    mesh = box_beam(size=(2.0, 2.0, 1.0), resolution=(2, 2, 1))
    c = mesh.X[mesh.tets].mean(axis=1)
    labels = (c[:, 0] > 0).astype(int) + 2 * (c[:, 1] > 0)
    anchors = anchors_where(mesh, "x < -0.99 and y < -0.99")
    with pytest.raises(MeshError, match="loop .cycle 0-1-3-2"):
        Domains.from_labels(mesh, labels, anchors, merge_loops=False)
    with pytest.warns(UserWarning, match=r"merged domains \[0, 1, 2, 3\] into one"):
        d = Domains.from_labels(mesh, labels, anchors)
    assert d.n_domains == 1 and d.root == 0 and domain_cycles(d.graph) == []


def test_only_the_loop_is_merged_and_the_tree_around_it_stays() -> None:
    """A ring 0-1-3-2 with a tail domain 4 hanging off domain 3: the ring merges into
    one domain, the tail keeps its own, with the merged ring as its parent."""
    mesh = box_union([((0, 0, 0), (2, 2, 1)), ((2, 1, 0), (3, 2, 1))], (1.0, 1.0, 1.0))
    c = mesh.X[mesh.tets].mean(axis=1)
    ring = (c[:, 0] > 1).astype(int) + 2 * (c[:, 1] > 1)
    labels = np.where(c[:, 0] > 2.0, 4, ring)  # the tail cell touches domain 3 only
    with pytest.warns(UserWarning, match="merged domains"):
        d = Domains.from_labels(mesh, labels, anchors_where(mesh, "x < 1e-9"))
    assert d.n_domains == 2 and d.parent.tolist() == [-1, 0]
    assert (d.labels == 1).sum() == (labels == 4).sum()


def test_label_errors(tee) -> None:
    mesh, labels, anchors = tee
    with pytest.raises(ParameterError, match="1620 tets"):
        Domains.from_labels(mesh, labels[:-1], anchors)
    with pytest.raises(MeshError, match="domain 1 has no tets"):
        Domains.from_labels(mesh, np.where(labels == 1, 0, labels), anchors)
    with pytest.raises(MeshError, match="domain 3 has no tets"):
        Domains.from_labels(mesh, labels, anchors, n_domains=4)
    with pytest.raises(ParameterError, match="anchor node 99999"):
        Domains.from_labels(mesh, labels, np.array([99999]))


def test_anchor_outside_root(tee) -> None:
    mesh, labels, anchors = tee
    tip = anchors_where(mesh, "y > 2.49")[:1]
    with pytest.raises(MeshError, match=r"anchor node \d+ lies in domain\(s\) \[2\], not in"):
        Domains.from_labels(mesh, labels, np.r_[anchors, tip], merge_anchored=False)


def test_anchors_in_several_domains_merge_into_the_root(tee) -> None:
    """A body held at its stem and at an arm's tip: the arm joins the root domain, which
    then holds every anchor; the rest of the hierarchy is unchanged."""
    mesh, labels, anchors = tee
    tip = anchors_where(mesh, "y > 2.49")
    both = np.r_[anchors, tip]
    with pytest.warns(UserWarning, match=r"anchors lie in 2 domains: merged domains \[2\]"):
        dom = Domains.from_labels(mesh, labels, both)
    assert dom.n_domains == 2
    root_nodes = np.unique(mesh.tets[dom.labels == dom.root])
    assert np.isin(both, root_nodes).all()
    # the merged root is the old root plus the anchored arm, tet for tet
    old = Domains.from_labels(mesh, labels, anchors)
    merged = (old.labels == old.root) | (labels == 2)
    np.testing.assert_array_equal(dom.labels == dom.root, merged)


def test_disconnected_graph() -> None:
    mesh = box_union([((0, 0, 0), (2, 1, 1)), ((3, 0, 0), (5, 1, 1))], (1.0, 1.0, 1.0))
    labels = (mesh.X[mesh.tets].mean(axis=1)[:, 0] > 2.5).astype(int)
    with pytest.raises(MeshError, match="domain 1 cannot be reached from the root domain 0"):
        Domains.from_labels(mesh, labels, anchors_where(mesh, "x < 0.01"))


def test_split_domain_is_an_error_beyond_strays() -> None:
    mesh = box_beam(size=(5.0, 1.0, 1.0), resolution=(5, 1, 1))
    cell = np.arange(mesh.n_tets) // 6
    anchors = anchors_where(mesh, "x < -2.49")
    labels = np.isin(cell, [1, 3]).astype(int)  # 0 1 0 1 0: both split in pieces of 6
    with pytest.raises(MeshError, match=r"domain 0 is not face-connected: .* 3 pieces"):
        Domains.from_labels(mesh, labels, anchors, max_stray=5)
    # Pieces of up to max_stray tets are moved to the domain they share most faces with.
    labels = (cell >= 2).astype(int)
    labels[cell == 3] = 0  # 0 0 1 0 1: cell 3 is a stray of domain 0 inside domain 1
    with pytest.warns(UserWarning, match=r"moved 6 stray tet.*6 tet\(s\) of domain 0 into"):
        d = Domains.from_labels(mesh, labels, anchors)
    assert np.array_equal(d.strays, np.arange(18, 24))
    assert (d.labels == (cell >= 2)).all()
    with pytest.raises(MeshError, match="domain 0 is not face-connected"):
        Domains.from_labels(mesh, labels, anchors, max_stray=0)


def test_stray_on_a_separate_body_is_an_error() -> None:
    mesh = box_union([((0, 0, 0), (3, 1, 1)), ((5, 0, 0), (6, 1, 1))], (1.0, 1.0, 1.0))
    x = mesh.X[mesh.tets].mean(axis=1)[:, 0]
    labels = ((x > 2) & (x < 3)).astype(int)  # cells 0 1 -> 0, cell 2 -> 1, far cell -> 0
    with pytest.raises(MeshError, match="a piece of 6 tets .* cut off from every domain"):
        Domains.from_labels(mesh, labels, anchors_where(mesh, "x < 0.01"))


def test_interface_checks() -> None:
    X = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0.0]])
    with pytest.raises(MeshError, match="domain 4 with its parent 1 has 2 node"):
        _check_interface(X, np.array([0, 1]), 1, 4, "m")
    with pytest.raises(MeshError, match="3 interface nodes of domain 4 .* collinear"):
        _check_interface(X, np.array([0, 1, 2]), 1, 4, "m")
    _check_interface(X, np.array([0, 1, 3]), 1, 4, "m")


def test_file_round_trip(tee, tmp_path) -> None:
    mesh, labels, anchors = tee
    path = tmp_path / "tee.domains.txt"
    write_domains(path, labels)
    text = path.read_text().split()
    assert text[:3] == ["3", "1620", "0"] and len(text) == 1622
    assert np.array_equal(read_domains(path, mesh.n_tets), labels)
    d = Domains.from_file(mesh, path, anchors)
    assert d.parent.tolist() == [-1, 0, 0]
    write_domains(path, labels, n_domains=5)
    with pytest.raises(MeshError, match=r"tee.domains.txt \(beam_T\): domain 3 has no tets"):
        Domains.from_file(mesh, path, anchors)
    with pytest.raises(MeshFileError, match="file is for 1620 tets but the mesh has 972"):
        Domains.from_file(beam_shape("box"), path, None)
    with pytest.raises(ParameterError, match="outside"):
        write_domains(path, labels, n_domains=2)
    assert path.read_text().split()[0] == "5"  # a failed write leaves the file alone
    assert [p.name for p in tmp_path.iterdir()] == ["tee.domains.txt"]


def test_a_domains_file_with_a_byte_order_mark_is_read(tee, tmp_path) -> None:
    """read_domains skipped the mark, but from_file re-read the domain count with it
    still in front of the first digit: a bare ValueError from int()."""
    mesh, labels, anchors = tee
    path = tmp_path / "tee.domains.txt"
    write_domains(path, labels)
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    assert Domains.from_file(mesh, path, anchors).n_domains == 3


AUTHORS_MODELS = {
    "dragon": (
        "dragon.1",
        "dragon3.1.constraint.txt",
        "dragon4.domains.txt",
        [(0, 1), (0, 2), (1, 6), (1, 13), (2, 3), (2, 5), (3, 4)]
        + [(7, 8), (7, 10), (7, 11), (7, 13), (8, 9), (11, 12)],
        12,
    ),
    "armadillo": (
        "armadillo.1",
        "armadillo.1.constraint.txt",
        "armadilo4.domains.txt",
        [(0, k) for k in range(1, 7)]
        + [(1, 9), (2, 10), (3, 11), (4, 12), (6, 7), (6, 8), (11, 14), (12, 13)],
        6,
    ),
}


@pytest.fixture(scope="module", params=sorted(AUTHORS_MODELS))
def authors_model(request):
    mesh_file, anchor_file, domain_file, edges, strays = AUTHORS_MODELS[request.param]
    mesh = read_mesh(AUTHORS / mesh_file)
    anchors = anchor_nodes_from_dofs(read_anchor_dofs(AUTHORS / anchor_file), mesh.n_nodes)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        d = Domains.from_file(mesh, AUTHORS / domain_file, anchors)
    return request.param, d, caught, edges, strays


def test_authors_domains(authors_model) -> None:
    name, d, caught, edges, strays = authors_model
    assert d.n_domains == {"dragon": 14, "armadillo": 15}[name] and d.root == 0
    assert sorted(d.graph.edges) == edges
    assert domain_cycles(d.graph) == []  # a tree once the strays are moved
    # Their files leave a few 1-3 tet pieces cut off from their domains.
    assert d.strays.size == strays
    assert [str(w.message).count("stray") for w in caught] == [1]
    assert np.isin(d.anchors, d.domain_nodes(0)).all()
    assert sorted(d.tree.edges) == sorted((int(d.parent[k]), k) for k in range(1, d.n_domains))
    assert min(len(f) for f in d.interfaces[1:]) >= 14
    assert set(d.order.tolist()) == set(range(d.n_domains))
    assert all(d.depth[k] == d.depth[d.parent[k]] + 1 for k in range(1, d.n_domains))


@pytest.mark.parametrize("authors_model", ["dragon"], indirect=True)
def test_dragon_raw_labels_have_the_stray_cycle(authors_model) -> None:
    _, d, *_ = authors_model
    raw = read_domains(AUTHORS / "dragon4.domains.txt", d.mesh.n_tets)
    # The 8-10-7 cycle of the file's labels comes from one tet of domain 10 inside 8.
    g = domain_graph(d.mesh, raw)
    assert domain_cycles(g) == [[7, 8, 10]]
    assert g.edges[8, 10]["n_faces"] <= 4
    assert (raw != d.labels).sum() == 12


def test_anchored_regions_joined_in_a_loop_are_merged() -> None:
    """Five blocks in a row held at both ends: merging the ends makes the root-B-C-D-root
    loop, which the hierarchy would cut at one interface; the loop is merged too (here
    the whole bar, one domain), or with merge_loops=False refused, never a silently
    wrong body."""
    blocks = [((2 * x, 0, 0), (2 * x + 2, 2, 2)) for x in range(5)]  # in cells
    mesh = box_union(blocks, (0.5, 0.5, 0.5))  # five unit blocks along x
    labels = np.floor(mesh.X[mesh.tets].mean(axis=1)[:, 0]).astype(int)
    ends = np.r_[anchors_where(mesh, "x < 1e-9"), anchors_where(mesh, "x > 4.999")]
    with pytest.warns(UserWarning), pytest.raises(MeshError, match="loop .cycle .* merged root"):
        Domains.from_labels(mesh, labels, ends, merge_loops=False)
    with pytest.warns(UserWarning, match="loop"):
        assert Domains.from_labels(mesh, labels, ends).n_domains == 1
    # held at one end only it is a plain chain
    assert Domains.from_labels(mesh, labels, anchors_where(mesh, "x < 1e-9")).n_domains == 5
