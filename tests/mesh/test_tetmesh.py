"""TetMesh validation: bad indices, degenerate tets, unused nodes, inverted tets."""

import numpy as np
import pytest

from nnwarp.errors import MeshError
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.tetmesh import TetMesh

X = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], dtype=float)


def test_valid_two_tets() -> None:
    m = TetMesh(X, np.array([[0, 1, 2, 3], [1, 4, 2, 3]]))
    assert m.n_nodes == 5 and m.n_tets == 2
    assert (m.volumes > 0).all()


def test_out_of_range_index() -> None:
    with pytest.raises(MeshError, match="outside"):
        TetMesh(X, np.array([[0, 1, 2, 5], [1, 4, 2, 3]]))


def test_zero_volume_tet() -> None:
    flat = X.copy()
    flat[4] = [0.5, 0.5, 0.0]  # coplanar with nodes 0, 1, 2
    with pytest.raises(MeshError, match="zero volume"):
        TetMesh(flat, np.array([[0, 1, 2, 3], [0, 1, 2, 4]]))


def test_unused_node() -> None:
    with pytest.raises(MeshError, match="belong to no tet"):
        TetMesh(X, np.array([[0, 1, 2, 3]]))


def test_repeated_node() -> None:
    with pytest.raises(MeshError, match="repeats"):
        TetMesh(X[:4], np.array([[0, 1, 1, 3], [0, 1, 2, 3]]))


def test_inverted_tet_reoriented_with_warning() -> None:
    with pytest.warns(UserWarning, match="inverted"):
        m = TetMesh(X[:4], np.array([[0, 2, 1, 3]]))
    assert m.volumes[0] == pytest.approx(1 / 6)


def test_volumes_sum_to_box_volume() -> None:
    m = box_beam(size=(2.0, 3.0, 0.5), resolution=(4, 3, 2))
    assert m.volume == pytest.approx(3.0, rel=1e-12)
