"""Shared fixtures: paths to the shared meshes (never copied into the repo)."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED_MESHES = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"
AUTHORS = SHARED_MESHES / "nnwarp-authors"


@pytest.fixture(scope="session")
def authors_beam():
    """The authors' 2,629-tet training beam and its anchor nodes."""
    from nnwarp.mesh.io import anchor_nodes_from_dofs, read_anchor_dofs, read_mesh

    mesh = read_mesh(AUTHORS / "dummybar.1")
    anchors = anchor_nodes_from_dofs(
        read_anchor_dofs(AUTHORS / "dummybar.1.constraint.txt"), mesh.n_nodes
    )
    return mesh, anchors
