"""Anchor selection: predicates, planes, nearest nodes, the authors' constraint file."""

from pathlib import Path

import numpy as np
import pytest

from nnwarp.errors import ParameterError
from nnwarp.mesh.anchors import (
    anchors_from_file,
    anchors_in_plane,
    anchors_nearest,
    anchors_where,
    parse_predicate,
)
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.io import read_mesh

AUTHORS = Path(__file__).resolve().parents[2].parent / "shared" / "meshes" / "nnwarp-authors"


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
