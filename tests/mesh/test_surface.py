"""Reading any surface: OBJ with per-corner normals and texture coordinates, STL's
per-facet vertices, PLY, OFF; decimation of a dense surface."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import CLASSIC  # noqa: E402
from nnwarp.errors import MeshFileError
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.surface import (
    check_closed_manifold,
    decimate_surface,
    enclosed_volume,
    read_surface,
    surface_area,
)


def box_surface(resolution=(3, 2, 2)) -> tuple[np.ndarray, np.ndarray]:
    """Boundary of a 3 x 1 x 1 box beam: (V (p,3), F (q,3)) with outward triangles."""
    mesh = box_beam(size=(3.0, 1.0, 1.0), resolution=resolution)
    faces = mesh.boundary_faces
    used = np.unique(faces)
    remap = np.full(mesh.n_nodes, -1)
    remap[used] = np.arange(len(used))
    return mesh.X[used], remap[faces]


def write_obj_with_corner_normals(path: Path, V: np.ndarray, F: np.ndarray) -> None:
    """One ``vn`` and one ``vt`` per triangle corner (more vn than v), faces ``v/t/n``."""
    normals = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    lines = ["# exported with per-corner normals", "o box", "usemtl skin"]
    lines += [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in V]
    lines += [f"vt {0.1 * (k % 7):.3f} {0.1 * (k % 5):.3f}" for k in range(3 * len(F))]
    lines += [f"vn {a:.6f} {b:.6f} {c:.6f}" for a, b, c in np.repeat(normals, 3, axis=0)]
    lines += ["s 1"]
    for i, (a, b, c) in enumerate(F + 1):
        t = 3 * i + 1
        lines.append(f"f {a}/{t}/{t} {b}/{t + 1}/{t + 1} {c}/{t + 2}/{t + 2}")
    path.write_text("\n".join(lines) + "\n")


def test_obj_with_more_normals_than_vertices_reads(tmp_path) -> None:
    V, F = box_surface()
    p = tmp_path / "box.obj"
    write_obj_with_corner_normals(p, V, F)
    text = p.read_text()
    assert text.count("\nvn ") == 3 * len(F) > text.count("\nv ") == len(V)
    V2, F2 = read_surface(p)
    assert (len(V2), len(F2)) == (len(V), len(F)) == (34, 64)
    check_closed_manifold(V2, F2)  # the merged surface is closed again
    assert enclosed_volume(V2, F2) == pytest.approx(3.0, rel=1e-12)
    assert surface_area(V2, F2) == pytest.approx(14.0, rel=1e-12)


def test_stl_per_facet_vertices_are_merged_and_ply_off_read(tmp_path) -> None:
    import trimesh

    V, F = box_surface()
    tm = trimesh.Trimesh(V, F, process=False)
    for suffix in (".stl", ".ply", ".off"):
        p = tmp_path / f"box{suffix}"
        tm.export(p)
        V2, F2 = read_surface(p)
        assert (len(V2), len(F2)) == (34, 64), suffix
        assert enclosed_volume(V2, F2) == pytest.approx(3.0, rel=1e-6), suffix


def test_bad_obj_names_the_line(tmp_path) -> None:
    p = tmp_path / "bad.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 7//1\n")
    with pytest.raises(
        MeshFileError, match=r"bad\.obj: line 5: face vertex index 7 outside \[1, 3\]"
    ):
        read_surface(p)
    p.write_text("v 0 0 0\n")
    with pytest.raises(MeshFileError, match=r"bad\.obj: no triangles in file"):
        read_surface(p)


def test_decimation_reaches_the_target_and_keeps_the_shape() -> None:
    V, F = read_surface(CLASSIC / "bunny.off")
    V2, F2 = decimate_surface(V, F, 1500)
    assert 1300 <= len(F2) <= 1700
    assert enclosed_volume(V2, F2) == pytest.approx(enclosed_volume(V, F), rel=0.02)
    V3, F3 = decimate_surface(V, F, 10_000)  # already coarser: unchanged
    assert len(F3) == len(F)


def test_the_armadillo_scan_reads_when_it_is_there() -> None:
    """An optional, not shipped surface (NNWARP_MESHES/classic/armadillo.obj): skipped
    with the reason when absent."""
    from conftest import mesh_or_skip

    V, F = read_surface(mesh_or_skip("classic/armadillo.obj"))
    assert (len(V), len(F)) == (14587, 29170)
    check_closed_manifold(V, F)
