"""The meshes shipped in the package: found without ../shared, NNWARP_MESHES first, .gz
read transparently, a missing file loud."""

from __future__ import annotations

import gzip
import shutil
import tomllib
from fnmatch import fnmatch
from pathlib import Path

import numpy as np
import pytest

import nnwarp.mesh.shipped as shipped
from nnwarp.errors import MeshFileError
from nnwarp.mesh.io import on_disk, read_anchor_dofs, read_domains, read_mesh
from nnwarp.mesh.shipped import SHIPPED, find_mesh, mesh_path, mesh_roots
from nnwarp.mesh.tetrahedralize import read_surface

ROOT = Path(__file__).resolve().parents[2]


def test_shipped_meshes_are_found_with_no_environment_variable(monkeypatch) -> None:
    monkeypatch.delenv("NNWARP_MESHES", raising=False)
    assert mesh_roots() == [SHIPPED]
    beam = mesh_path("nnwarp-authors/dummybar.1")
    assert beam == SHIPPED / "nnwarp-authors" / "dummybar.1"
    assert on_disk(Path(f"{beam}.node")).name == "dummybar.1.node.gz"  # compressed copy
    mesh = read_mesh(beam)
    assert (mesh.n_nodes, mesh.n_tets) == (967, 2629)
    assert np.isclose(mesh.volume, 6.0)  # the box [-3,3] x [-0.5,0.5]^2
    dofs = read_anchor_dofs(mesh_path("nnwarp-authors/dummybar.1.constraint.txt"))
    assert len(dofs) == 147 and len(np.unique(dofs // 3)) == 49


def test_every_shipped_model_reads_with_the_counts_of_the_manifest(monkeypatch) -> None:
    monkeypatch.delenv("NNWARP_MESHES", raising=False)
    dragon = read_mesh(mesh_path("nnwarp-authors/dragon.1"))
    assert (dragon.n_nodes, dragon.n_tets) == (13749, 51850)
    labels = read_domains(mesh_path("nnwarp-authors/dragon4.domains.txt"), dragon.n_tets)
    assert labels.max() + 1 == 14
    arm = read_mesh(mesh_path("classic/Armadillo13K.msh"))  # Gmsh, through a .gz
    assert (arm.n_nodes, arm.n_tets) == (13230, 54985)
    assert read_mesh(mesh_path("classic/square_beam.mesh")).n_tets == 2886
    assert read_mesh(mesh_path("classic/beam3_tet.veg")).n_tets == 450
    V, F = read_surface(mesh_path("classic/bunny.off"))
    assert (len(V), len(F)) == (3485, 6966)


def test_a_fresh_install_elsewhere_finds_its_own_copy(tmp_path, monkeypatch) -> None:
    """A copy of the package's meshes in a folder with no ../shared anywhere near it."""
    from nnwarp.demo import demo_scenes

    copy = tmp_path / "site-packages" / "nnwarp" / "meshes"
    shutil.copytree(SHIPPED / "nnwarp-authors", copy / "nnwarp-authors")
    monkeypatch.delenv("NNWARP_MESHES", raising=False)
    monkeypatch.setattr(shipped, "SHIPPED", copy)
    assert mesh_path("nnwarp-authors/dummybar.1").is_relative_to(copy)
    (scene,) = demo_scenes(quick=True)
    assert scene.name == "beam" and scene.mesh.n_tets == 2629 and len(scene.anchors) == 49


def test_a_missing_mesh_is_loud_and_names_the_folders(tmp_path, monkeypatch) -> None:
    from nnwarp.demo import demo_scenes

    monkeypatch.setenv("NNWARP_MESHES", str(tmp_path / "mine"))
    monkeypatch.setattr(shipped, "SHIPPED", tmp_path / "empty")
    with pytest.warns(UserWarning, match=r"NNWARP_MESHES=.*mine: no such folder"):
        assert find_mesh("nnwarp-authors/dummybar.1") is None
        with pytest.raises(
            MeshFileError, match=r"dummybar\.1: no such mesh in .*mine.*NNWARP_MESHES"
        ):
            mesh_path("nnwarp-authors/dummybar.1")
        with pytest.raises(MeshFileError, match=r"empty \(shipped\)"):
            demo_scenes(quick=True)  # no silent swap for a generated beam


def test_environment_folder_overrides_file_by_file(tmp_path, monkeypatch) -> None:
    mine = tmp_path / "mine" / "nnwarp-authors"
    mine.mkdir(parents=True)
    (mine / "dummybar.1.constraint.txt").write_text("3\n0\n1\n2\n")
    monkeypatch.setenv("NNWARP_MESHES", str(tmp_path / "mine"))
    assert mesh_roots() == [tmp_path / "mine", SHIPPED]
    dofs = read_anchor_dofs(mesh_path("nnwarp-authors/dummybar.1.constraint.txt"))
    assert dofs.tolist() == [0, 1, 2]  # the override
    assert mesh_path("nnwarp-authors/dummybar.1").is_relative_to(SHIPPED)  # not overridden


def test_gzip_files_are_read_transparently_and_errors_name_the_file(tmp_path) -> None:
    src = on_disk(SHIPPED / "classic" / "bunny.off")
    named = tmp_path / "bunny.off.gz"
    shutil.copy(src, named)
    V, F = read_surface(named)  # the .gz given as such
    assert (len(V), len(F)) == (3485, 6966)
    bad = tmp_path / "box.1.node.gz"
    bad.write_bytes(gzip.compress(b"8 3 0 0\n0 0 0 0\n")[:-6])
    (tmp_path / "box.1.ele").write_text("1 4 0\n0 0 1 2 3\n")
    with pytest.raises(MeshFileError, match=r"box\.1\.node\.gz: corrupt gzip file"):
        read_mesh(tmp_path / "box.1")


def test_every_shipped_file_is_package_data() -> None:
    """pyproject's package-data globs cover every file under src/nnwarp/meshes/."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    globs = config["tool"]["setuptools"]["package-data"]["nnwarp"]
    files = [p.relative_to(SHIPPED.parent).as_posix() for p in SHIPPED.rglob("*") if p.is_file()]
    assert len(files) >= 18
    missed = [
        f for f in files if not any(fnmatch(f, g) and f.count("/") == g.count("/") for g in globs)
    ]
    assert missed == []
    size = sum((SHIPPED.parent / f).stat().st_size for f in files)
    assert size < 4e6  # the clone stays small
