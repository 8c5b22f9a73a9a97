"""TetMesh refuses tets it cannot index exactly: non-integral or non-numeric node
indices, ones beyond int64, ragged arrays, duplicate tets, and a volume_tol that would
turn the degeneracy check off."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nnwarp.errors import MeshError, ParameterError
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.tetmesh import TetMesh

X = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], dtype=float)
TETS = [[0, 1, 2, 3], [1, 4, 2, 3]]


def test_non_integral_float_indices_name_the_tet() -> None:
    with pytest.raises(MeshError, match=r"^mesh: tet 1 has node indices \[1\.7, .*not integers"):
        TetMesh(X, [[0, 1, 2, 3], [1.7, 2.2, 3.1, 4.9]])
    with pytest.raises(MeshError, match=r"tet 1 has node indices \[nan, .*not integers"):
        TetMesh(X, [[0, 1, 2, 3], [math.nan, 4, 2, 3]])


def test_whole_float_indices_are_accepted() -> None:
    m = TetMesh(X, np.array(TETS, dtype=float))
    assert m.tets.dtype == np.int64 and m.tets.tolist() == TETS


@pytest.mark.parametrize(
    ("tets", "match"),
    [
        ([["a", "b", "c", "d"], [1, 4, 2, 3]], r"tet 0 has node indices \['a', .*not all numbers"),
        ([[0, 1, 2, 3], [None, 4, 2, 3]], r"tet 1 has node indices \[None, .*not all numbers"),
        (np.ones((2, 4), dtype=bool), r"tet 0 .*not all numbers \(bool values\)"),
    ],
)
def test_non_numeric_indices_are_refused(tets, match) -> None:
    with pytest.raises(MeshError, match=match):
        TetMesh(X, tets)


@pytest.mark.parametrize("big", [2**70, -(2**70), 2**2000, 2**64 - 1])
def test_indices_beyond_int64_are_out_of_range_not_an_overflow(big) -> None:
    tets = [[0, 1, 2, 3], [1, 4, 2, big]]
    if big == 2**64 - 1:
        tets = np.array(tets, dtype=np.uint64)
    with pytest.raises(MeshError, match=r"^mesh: tet 1 has node indices .* outside \[0, 4\]"):
        TetMesh(X, tets)


def test_ragged_positions_and_tets_are_mesh_errors() -> None:
    ragged = [list(p) for p in X]
    ragged[2] = [0.0, 1.0]
    with pytest.raises(MeshError, match=r"^mesh: positions must be an \(n,3\) array"):
        TetMesh(ragged, TETS)
    with pytest.raises(MeshError, match=r"^mesh: tets must be an \(m,4\) array"):
        TetMesh(X, [[0, 1, 2, 3], [1, 4, 2]])
    with pytest.raises(MeshError, match=r"^mesh: positions must be an \(n,3\) array"):
        TetMesh([["x", 0, 0]] + X[1:].tolist(), TETS)


def test_duplicate_tets_name_both_in_any_node_order() -> None:
    with pytest.raises(MeshError, match=r"^mesh: tets 0 and 2 are the same tet"):
        TetMesh(X, TETS + [[3, 2, 1, 0]])  # the first tet, inverted
    mesh = box_beam(resolution=(4, 2, 2))
    twice = np.vstack([mesh.tets, mesh.tets])
    m = mesh.n_tets
    with pytest.raises(MeshError, match=rf"tets 0 and {m} are the same tet .*{m} duplicate"):
        TetMesh(mesh.X, twice)
    shuffled = mesh.tets[:, [2, 0, 3, 1]]  # odd or even permutations alike
    with pytest.raises(MeshError, match=rf"tets 5 and {m} are the same tet .*1 duplicate"):
        TetMesh(mesh.X, np.vstack([mesh.tets, shuffled[5:6]]))


def test_distinct_tets_on_shared_faces_are_not_duplicates() -> None:
    mesh = box_beam(resolution=(4, 2, 2))
    assert TetMesh(mesh.X, mesh.tets).n_tets == mesh.n_tets


@pytest.mark.parametrize("tol", [-1.0, math.nan, math.inf, "1e-3", True, None])
def test_volume_tol_must_be_a_finite_number_at_least_zero(tol) -> None:
    with pytest.raises(ParameterError, match=r"volume_tol must be a finite number >= 0"):
        TetMesh(X, TETS, volume_tol=tol)


def test_volume_tol_zero_still_refuses_a_flat_tet() -> None:
    flat = X.copy()
    flat[4] = [0.5, 0.5, 0.0]  # coplanar with nodes 0, 1, 2
    with pytest.raises(MeshError, match="zero volume"):
        TetMesh(flat, [[0, 1, 2, 3], [0, 1, 2, 4]], volume_tol=0)
    assert TetMesh(X, TETS, volume_tol=np.float32(1e-6)).n_tets == 2


def test_the_input_tets_are_not_modified_by_reorientation() -> None:
    tets = np.array([[0, 2, 1, 3], [1, 4, 2, 3]])
    with pytest.warns(UserWarning, match="inverted"):
        m = TetMesh(X, tets)
    assert tets.tolist() == [[0, 2, 1, 3], [1, 4, 2, 3]]
    assert (m.volumes > 0).all()
