"""Mesh and anchor files in the spellings users have (found by a defect hunt): Gmsh 4.0
ASCII, a ``.gz`` named beside its plain twin, a gzip-only anchor file, upper-case TetGen
extensions."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest

from nnwarp.errors import MeshFileError
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.io import read_mesh, write_mesh
from nnwarp.mesh.load import load_mesh

GMSH_40 = """$MeshFormat
4.0 0 8
$EndMeshFormat
$Nodes
1 5
1 3 0 5
1 0 0 0
2 1 0 0
3 0 1 0
4 0 0 1
5 1 1 1
$EndNodes
$Elements
1 2
1 3 4 2
1 1 2 3 4
2 2 3 4 5
$EndElements
"""


def test_gmsh_4_0_ascii_is_read_and_its_counts_checked(tmp_path: Path) -> None:
    """It was refused as truncated: the count check took a node for two lines (4.1's
    tags, then coordinates)."""
    path = tmp_path / "two.msh"
    path.write_text(GMSH_40)
    mesh = read_mesh(path)
    assert (mesh.n_nodes, mesh.n_tets) == (5, 2)
    np.testing.assert_array_equal(mesh.X[4], [1.0, 1.0, 1.0])
    path.write_text(GMSH_40.replace("5 1 1 1\n", ""))  # one node line short
    with pytest.raises(MeshFileError, match=r"\$Nodes holds 5 lines .* says 6"):
        read_mesh(path)


def test_a_gz_named_is_the_file_read_beside_its_plain_twin(tmp_path: Path) -> None:
    """``bar.vtu.gz`` read the plain ``bar.vtu`` beside it."""
    small, large = box_beam((3.0, 1.0, 1.0), (3, 1, 1)), box_beam((3.0, 1.0, 1.0), (6, 2, 2))
    write_mesh(small, tmp_path / "bar.vtu")
    write_mesh(large, tmp_path / "big.vtu")
    (tmp_path / "bar.vtu.gz").write_bytes(gzip.compress((tmp_path / "big.vtu").read_bytes()))
    assert read_mesh(tmp_path / "bar.vtu.gz").n_tets == large.n_tets
    assert read_mesh(tmp_path / "bar.vtu.gz").name == "bar"
    assert read_mesh(tmp_path / "bar.vtu").n_tets == small.n_tets


def test_an_anchor_file_compressed_alone_is_found(tmp_path: Path) -> None:
    """Mesh files are read from their .gz twin; the anchor file beside a mesh, or named
    by --anchors, was "no anchors given" / taken for a condition."""
    mesh = box_beam((3.0, 1.0, 1.0), (3, 1, 1))
    write_mesh(mesh, tmp_path / "bar.vtu")
    dofs = [3 * n + c for n in (0, 1) for c in range(3)]
    text = f"{len(dofs)}\n" + "".join(f"{d}\n" for d in dofs)
    (tmp_path / "bar.vtu.constraint.txt.gz").write_bytes(gzip.compress(text.encode()))
    _, anchors = load_mesh(str(tmp_path / "bar.vtu"))
    np.testing.assert_array_equal(anchors, [0, 1])
    named = str(tmp_path / "bar.vtu.constraint.txt")  # the twin's name without .gz
    _, anchors = load_mesh(str(tmp_path / "bar.vtu"), anchors=named)
    np.testing.assert_array_equal(anchors, [0, 1])


def test_upper_case_tetgen_extensions_are_read(tmp_path: Path) -> None:
    """``BAR.NODE`` was looked for as ``BAR.NODE.node``."""
    mesh = box_beam((3.0, 1.0, 1.0), (3, 1, 1))
    write_mesh(mesh, tmp_path / "bar.node")
    for ext in ("node", "ele"):
        (tmp_path / f"bar.{ext}").rename(tmp_path / f"BAR.{ext.upper()}")
    for spec in ("BAR.NODE", "BAR.ELE", "BAR"):
        read = read_mesh(tmp_path / spec)
        assert read.n_tets == mesh.n_tets and read.name == "BAR"
        np.testing.assert_allclose(read.X, mesh.X)
