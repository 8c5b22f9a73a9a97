"""The mesh API's own arguments: refused by name where the command line and scenes
already refused them (each was taken wrongly or failed deep in numpy or Python)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from nnwarp.errors import MeshError, ParameterError
from nnwarp.mesh.anchors import anchors_in_plane, anchors_nearest, anchors_where
from nnwarp.mesh.generate import beam_shape, box_beam, voxel_mesh
from nnwarp.mesh.load import load_mesh
from nnwarp.mesh.tetmesh import TetMesh


def test_a_fractional_resolution_is_refused_by_load_mesh_as_by_beam_shape():
    """load_mesh cast (24.7, 4, 4) to ints first: a 24-cell beam, unsaid."""
    with pytest.raises(ParameterError, match="resolution must be 3 positive ints"):
        load_mesh("beam", resolution=(24.7, 4, 4))
    assert load_mesh("beam", resolution=(6.0, 1, 1))[0].n_tets == 6 * 6


@pytest.mark.parametrize(
    ("build", "text"),
    [
        (lambda: beam_shape("T", arm_length=math.inf), "arm_length must be finite"),
        (lambda: box_beam(center=(0.0, 0.0)), "center must be 3 finite numbers"),
        (lambda: beam_shape("T", center=(0.0, math.nan, 0.0)), "center must be 3 finite"),
        (lambda: voxel_mesh(np.ones((1, 1, 1)), (1, math.inf, 1)), "spacing must be 3 finite"),
        (lambda: voxel_mesh(np.ones((1, 1, 1)), origin=(0, 0)), "origin must be 3 finite"),
    ],
)
def test_generator_arguments_are_named(build, text):
    """An infinite arm was an OverflowError, a 2-vector centre numpy's broadcast error,
    an infinite spacing a NaN node position."""
    with pytest.raises(ParameterError, match=text):
        build()


def test_anchor_selections_refuse_what_would_select_the_wrong_nodes():
    """A NaN point gave nodes 0..k-1; axis True (== 1) indexed X by a mask and gave node
    ids past the mesh (911 of 304); a Path or a number as a predicate was called."""
    mesh = box_beam()
    with pytest.raises(ParameterError, match="3 finite numbers"):
        anchors_nearest(mesh, [math.nan, 0.0, 0.0], k=3)
    with pytest.raises(ParameterError, match="axis must be"):
        anchors_in_plane(mesh, True, 0.5)
    with pytest.raises(ParameterError, match="condition like 'x < -2.9' or a callable"):
        anchors_where(mesh, 3)
    with pytest.raises(ParameterError, match="missing.constraint.txt"):
        load_mesh("beam", Path("missing.constraint.txt"))


def test_complex_positions_are_refused():
    """The cast kept the real parts with numpy's ComplexWarning only."""
    mesh = box_beam(resolution=(1, 1, 1))
    with pytest.raises(MeshError, match="real numbers"):
        TetMesh(mesh.X + 1j, mesh.tets)
