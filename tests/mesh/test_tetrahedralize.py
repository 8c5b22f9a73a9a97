"""Surface tetrahedralization with TetGen."""

from pathlib import Path

import numpy as np
import pytest

from conftest import CLASSIC  # noqa: E402
from nnwarp.errors import MeshError, MeshFileError
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.tetrahedralize import read_surface, tetrahedralize_surface


def enclosed_volume(V: np.ndarray, F: np.ndarray) -> float:
    """Divergence theorem: sum over triangles of det(v0, v1, v2) / 6."""
    return float(
        np.abs(np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum()) / 6
    )


@pytest.fixture(scope="module")
def bunny():
    return read_surface(CLASSIC / "bunny.off")


def test_bunny_coarse(bunny) -> None:
    V, F = bunny
    assert (len(V), len(F)) == (3485, 6966)
    m = tetrahedralize_surface(CLASSIC / "bunny.off", min_ratio=None)
    assert m.name == "bunny"
    assert (m.volumes > 0).all()
    assert m.n_tets < 15000
    assert m.volume == pytest.approx(enclosed_volume(V, F), rel=0.02)


def test_box_with_quality_and_max_volume() -> None:
    surf = box_beam(size=(2, 1, 1), resolution=(2, 1, 1))
    V, F = np.array(surf.X), np.array(surf.boundary_faces)
    coarse = tetrahedralize_surface((V, F), min_ratio=None)
    fine = tetrahedralize_surface((V, F), max_volume=0.01, min_ratio=1.5)
    assert coarse.volume == pytest.approx(2.0, rel=1e-12)
    assert fine.volume == pytest.approx(2.0, rel=1e-12)
    # TetGen treats -a as a target, not a hard bound: a few tets end slightly above it.
    assert fine.volumes.mean() < 0.01
    assert fine.volumes.max() < 0.015
    assert fine.n_tets > coarse.n_tets


def test_open_surface_raises(bunny) -> None:
    V, F = bunny
    with pytest.raises(MeshError, match="not closed"):
        tetrahedralize_surface((V, F[1:]))


def test_non_manifold_edge_raises() -> None:
    surf = box_beam(size=(1, 1, 1), resolution=(1, 1, 1))
    V, F = np.array(surf.X), np.array(surf.boundary_faces)
    F = np.r_[F, F[:1]]  # one triangle twice: its edges are in 3 triangles
    with pytest.raises(MeshError, match=r"edge \(\d+, \d+\).*shared by 3"):
        tetrahedralize_surface((V, F))


def test_self_intersecting_raises() -> None:
    surf = box_beam(size=(1, 1, 1), resolution=(1, 1, 1))
    V, F = np.array(surf.X), np.array(surf.boundary_faces)
    V2 = np.r_[V, V + 0.3]  # two overlapping closed cubes
    F2 = np.r_[F, F + len(V)]
    with pytest.raises(MeshError, match="TetGen failed"):
        tetrahedralize_surface((V2, F2), min_ratio=None)


def test_obj_duplicates_merged(tmp_path: Path) -> None:
    surf = box_beam(size=(1, 1, 1), resolution=(1, 1, 1))
    V, F = np.array(surf.X), np.array(surf.boundary_faces)
    # Write each triangle with its own three vertices, as texture-carrying OBJs do.
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in V[F.ravel()]]
    lines += [f"f {3 * i + 1} {3 * i + 2} {3 * i + 3}" for i in range(len(F))]
    p = tmp_path / "cube.obj"
    p.write_text("\n".join(lines) + "\n")
    V2, F2 = read_surface(p)
    assert len(V2) == 8 and len(F2) == 12
    assert tetrahedralize_surface(p, min_ratio=None).volume == pytest.approx(1.0)


def test_bad_surface_file(tmp_path: Path) -> None:
    with pytest.raises(MeshFileError, match="not found"):
        read_surface(tmp_path / "none.off")
    with pytest.raises(MeshFileError, match="unknown surface format"):
        read_surface(tmp_path / "none.txt")
