"""Anchor selection: predicates, planes, nearest nodes, the authors' constraint file."""

from pathlib import Path

import numpy as np
import pytest

from conftest import AUTHORS  # noqa: E402
from nnwarp.errors import ParameterError
from nnwarp.mesh.anchors import (
    anchors_from_file,
    anchors_in_plane,
    anchors_nearest,
    anchors_where,
    constraints_from_file,
    parse_predicate,
)
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.io import read_mesh


@pytest.fixture(scope="module")
def beam():
    return box_beam()  # [-3,3] x [-0.5,0.5]^2, 19 x 4 x 4 nodes


def test_string_predicate_matches_callable(beam) -> None:
    a = anchors_where(beam, "x < -2.9")
    b = anchors_where(beam, lambda X: X[:, 0] < -2.9)
    assert a.dtype == np.int64 and np.array_equal(a, b)
    assert len(a) == 16 and np.allclose(beam.X[a, 0], -3.0)


def test_string_predicate_and(beam) -> None:
    a = anchors_where(beam, "x <= -3 and y >= 0.4")
    assert len(a) == 4
    assert np.array_equal(a, np.sort(a))


@pytest.mark.parametrize("bad", ["x << 1", "w < 1", "x < 1; import os", "__import__('os')", ""])
def test_bad_predicate_strings(bad: str) -> None:
    with pytest.raises(ParameterError, match="cannot parse"):
        parse_predicate(bad)


def test_empty_and_all_selections_raise(beam) -> None:
    with pytest.raises(ParameterError, match="no anchors"):
        anchors_where(beam, "x < -10")
    with pytest.raises(ParameterError, match="all"):
        anchors_where(beam, "x > -10")


def test_predicate_wrong_shape(beam) -> None:
    with pytest.raises(ParameterError, match="bool"):
        anchors_where(beam, lambda X: X[:, 0])


def test_in_plane(beam) -> None:
    a = anchors_in_plane(beam, "x", 3.0, 1e-9)
    assert len(a) == 16 and np.allclose(beam.X[a, 0], 3.0)
    assert np.array_equal(anchors_in_plane(beam, 0, 3.0, 1e-9), a)
    with pytest.raises(ParameterError):
        anchors_in_plane(beam, "w", 0.0, 1e-9)


def test_nearest(beam) -> None:
    a = anchors_nearest(beam, np.array([-3.0, -0.5, -0.5]), k=1)
    assert np.allclose(beam.X[a[0]], [-3.0, -0.5, -0.5])
    assert len(anchors_nearest(beam, np.zeros(3), k=5)) == 5
    with pytest.raises(ParameterError):
        anchors_nearest(beam, np.zeros(3), k=beam.n_nodes)


def test_from_authors_file() -> None:
    mesh = read_mesh(AUTHORS / "dummybar.1")
    a = anchors_from_file(AUTHORS / "dummybar.1.constraint.txt", mesh.n_nodes)
    # The authors' file fixes the face at max x (x = +3), 49 nodes.
    assert len(a) == 49
    assert np.allclose(mesh.X[a, 0], 3.0)
    assert np.array_equal(a, anchors_in_plane(mesh, "x", 3.0, 1e-9))


def _cube_with_unused_node(tmp_path: Path) -> tuple[Path, np.ndarray]:
    """A TetGen unit cube whose file starts with a node no tet uses, and a constraint file
    anchoring the x = 0 face in the file's numbering."""
    cube = box_beam(size=(1.0, 1.0, 1.0), resolution=(2, 2, 2), center=(0.5, 0.5, 0.5))
    X = np.vstack([[[5.0, 5.0, 5.0]], cube.X])  # file node 0: unused
    base = tmp_path / "cube"
    rows = [f"{len(X)} 3 0 0"]
    rows += [f"{i} {a:.17g} {b:.17g} {c:.17g}" for i, (a, b, c) in enumerate(X)]
    base.with_suffix(".node").write_text("\n".join(rows) + "\n")
    tets = cube.tets + 1
    rows = [f"{len(tets)} 4 0"] + [f"{i} " + " ".join(map(str, t)) for i, t in enumerate(tets)]
    base.with_suffix(".ele").write_text("\n".join(rows) + "\n")
    face = np.flatnonzero(X[:, 0] == 0.0)  # file numbering
    dofs = (3 * face[:, None] + np.arange(3)).ravel()
    constraint = tmp_path / "cube.constraint.txt"
    constraint.write_text(f"{len(dofs)}\n" + "\n".join(map(str, dofs)) + "\n")
    return base, constraint


def test_anchor_file_follows_the_renumbering_of_dropped_nodes(tmp_path) -> None:
    from nnwarp.mesh.load import load_mesh

    base, constraint = _cube_with_unused_node(tmp_path)
    with pytest.warns(UserWarning, match="dropped 1 node"):
        mesh, a = load_mesh(str(base))  # the constraint file beside the mesh
    assert len(a) == 9 and np.all(mesh.X[a, 0] == 0.0)  # the x = 0 face, not x = 1
    assert mesh.n_nodes == 27 and mesh.n_file_nodes == 28 and mesh.node_map[0] == -1
    assert np.array_equal(anchors_from_file(constraint, mesh), a)
    # a file anchoring the dropped node as well: it is ignored, with a warning
    constraint.write_text("6\n0\n1\n2\n3\n4\n5\n")
    with pytest.warns(UserWarning, match="belong to no tet"):
        c = anchors_from_file(constraint, mesh)
    assert np.array_equal(c, [0]) and mesh.X[0, 0] == 0.0  # the file's node 1
    # a file of the dropped node alone: refused, saying why (it said "lists no DOF")
    constraint.write_text("3\n0\n1\n2\n")
    with pytest.warns(UserWarning, match="belong to no tet"):
        with pytest.raises(ParameterError, match=r"every node .* lists \(1\) is of a node"):
            anchors_from_file(constraint, mesh)
    with pytest.warns(UserWarning, match="belong to no tet"):
        with pytest.raises(ParameterError, match=r"every DOF .* lists \(3\) is of a node"):
            constraints_from_file(constraint, mesh)


def test_scene_point_force_nodes_follow_the_renumbering(tmp_path) -> None:
    from nnwarp.scene import ForceSpec

    base, _ = _cube_with_unused_node(tmp_path)
    with pytest.warns(UserWarning, match="dropped 1 node"):
        mesh = read_mesh(base)
    field = ForceSpec("point", {"nodes": [1], "force": [0.0, 0.0, 1.0]}).to_field(mesh)
    assert np.array_equal(field.nodes, [0])  # the file's node 1 is the mesh's node 0


def test_a_missing_anchor_file_is_reported_as_missing(beam, tmp_path) -> None:
    for text in ("nosuch.constraint.txt", str(tmp_path / "nosuch")):
        with pytest.raises(ParameterError, match=r"anchor file .*nosuch.* does not exist"):
            anchors_where(beam, text)
    with pytest.raises(ParameterError, match="is not a regular file"):
        anchors_where(beam, str(tmp_path))
    with pytest.raises(ParameterError, match="cannot parse"):
        anchors_where(beam, "x >> 2")
