"""Surfaces no mesher can fill are refused by `check_surface` before TetGen or fTetWild
is called: fTetWild segfaults on a flat surface (all vertices in one plane, or a tet
whose two vertices coincide), which killed ``nnwarp mesh tetrahedralize`` (exit 139)."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import nnwarp.mesh.tetrahedralize as tz
from nnwarp.errors import MeshError, MeshFileError
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.tetrahedralize import check_surface, tetrahedralize, tetrahedralize_surface

TET_FACES = "f 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
COPLANAR = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\n" + TET_FACES
COINCIDENT = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 0\n" + TET_FACES  # vertex 4 on vertex 1
GOOD_TET = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n" + TET_FACES

needs_ftetwild = pytest.mark.skipif(
    __import__("importlib").util.find_spec("pytetwild") is None, reason="the 'mesh' extra"
)


@pytest.fixture
def no_mesher(monkeypatch):
    """Make any call of either mesher fail the test (instead of crashing the process)."""

    def called(*args, **kwargs):
        raise AssertionError("a mesher was called on a surface the check should refuse")

    monkeypatch.setattr(tz, "_tetgen", called)
    monkeypatch.setattr(tz, "_ftetwild", called)


def obj(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def tet_surface() -> tuple[np.ndarray, np.ndarray]:
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return V, F


FLAT = r"all 4 vertices lie in one plane .*encloses no volume"
COINCIDE = r"triangle 1 \(vertices \[0, 2, 0\]\) repeats vertex 0 at \[0\.0, 0\.0, 0\.0\]"


@pytest.mark.parametrize("mesher", ["auto", "ftetwild", "tetgen"])
@pytest.mark.parametrize(
    ("text", "message"), [(COPLANAR, FLAT), (COINCIDENT, COINCIDE + r".*coincident vertices")]
)
def test_a_flat_surface_file_is_refused_before_any_mesher(
    tmp_path, no_mesher, mesher, text, message
) -> None:
    p = obj(tmp_path, "bad.obj", text)
    with pytest.raises(MeshFileError, match=rf"^{re.escape(str(p))}: {message}"):
        tetrahedralize(p, mesher=mesher)
    with pytest.raises(MeshFileError, match=message):
        tetrahedralize_surface(p)


def test_the_cli_says_what_is_wrong_instead_of_crashing(tmp_path, no_mesher, capsys) -> None:
    from nnwarp.cli import main

    for text, message in ((COPLANAR, "lie in one plane"), (COINCIDENT, "repeats vertex 0")):
        p = obj(tmp_path, "bad.obj", text)
        for mesher in ("auto", "ftetwild"):
            args = ["mesh", "tetrahedralize", str(p), str(tmp_path / "out.vtu"), "--quiet"]
            assert main([*args, "--mesher", mesher]) == 2
            err = capsys.readouterr().err
            assert str(p) in err and message in err
    assert not (tmp_path / "out.vtu").exists()


@needs_ftetwild
def test_the_real_cli_on_a_coplanar_surface_exits_2_not_139(tmp_path) -> None:
    """The command as a user runs it, with the real fTetWild installed."""
    p = obj(tmp_path, "coplanar.obj", COPLANAR)
    cmd = [sys.executable, "-m", "nnwarp", "mesh", "tetrahedralize", str(p)]
    run = subprocess.run(
        [*cmd, str(tmp_path / "out.vtu"), "--mesher", "ftetwild", "--quiet"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 2, (run.returncode, run.stderr[-2000:])
    assert "coplanar.obj: all 4 vertices lie in one plane" in run.stderr


@pytest.mark.parametrize(
    ("change", "message"),
    [
        # two vertices at one position, used by one triangle: named, before merging
        (
            lambda V, F: (np.r_[V[:3], V[:1]], F),
            r"triangle 1 \(vertices \[0, 1, 3\]\) uses vertices 0 and 3, which coincide at"
            r" \[0\.0, 0\.0, 0\.0\]",
        ),
        (lambda V, F: (V, np.r_[F, [[0, 0, 1]]]), r"triangle 4 \(vertices \[0, 0, 1\]\) repeats"),
        (
            lambda V, F: (np.r_[V, [[0.5, 0, 0]]], np.r_[F, [[0, 4, 1]]]),
            r"triangle 4 \(vertices \[0, 4, 1\]\) has collinear corners",
        ),
        (lambda V, F: (V, np.where(F == 3, 7, F)), r"triangle 1 has vertex indices \[0, 1, 7\]"),
        (
            lambda V, F: (V, np.where(F == 3, -1, F)),
            r"triangle 1 has vertex indices \[0, 1, -1\] outside \[0, 3\]",
        ),
        (lambda V, F: (np.where(V == 1, np.inf, V), F), r"vertex 1 has a non-finite position"),
        (lambda V, F: (np.where(V == 1, np.nan, V), F), r"vertex 1 has a non-finite position"),
        (lambda V, F: (np.r_[V[:3], [[1, 1, 0]]], F), FLAT),
        (lambda V, F: (V * [1, 1, 1e-9], F), FLAT),  # fTetWild segfaults from about 1e-8
        (
            lambda V, F: (V[:3], np.array([[0, 1, 2], [0, 2, 1]])),
            r"the triangles use only 3 distinct vertex position",
        ),
        (lambda V, F: (V, F[:0]), r"no triangles"),
    ],
)
def test_bad_surface_tuples_are_named(no_mesher, change, message) -> None:
    V, F = change(*tet_surface())
    with pytest.raises(MeshError, match=rf"^tet: {message}"):
        tetrahedralize((np.asarray(V, dtype=float), np.asarray(F)), name="tet")


def test_coincident_vertices_in_different_triangles_are_merged_not_refused() -> None:
    """Exported OBJs repeat a vertex per face; that is not a degenerate surface."""
    V, F = tet_surface()
    V2, F2 = V[F.ravel()], np.arange(12).reshape(4, 3)  # each triangle its own vertices
    check_surface(V2, F2, "tet")
    assert tetrahedralize_surface((V2, F2), min_ratio=None).volume == pytest.approx(1 / 6)


def test_a_thin_but_not_flat_surface_passes_the_check() -> None:
    surf = box_beam(size=(1, 1, 1), resolution=(1, 1, 1))
    V, F = np.array(surf.X) * [1, 1, 1e-4], np.array(surf.boundary_faces)
    check_surface(V, F, "plate")
    assert tetrahedralize_surface((V, F), min_ratio=None).volume == pytest.approx(1e-4)


def test_a_good_tet_and_cube_still_mesh(tmp_path) -> None:
    mesh, report = tetrahedralize(obj(tmp_path, "tet.obj", GOOD_TET), min_ratio=None)
    assert report.mesher == "tetgen" and mesh.volume == pytest.approx(1 / 6)
    surf = box_beam(size=(1, 1, 1), resolution=(1, 1, 1))
    mesh, report = tetrahedralize((surf.X, surf.boundary_faces), target_tets=200)
    assert report.mesher == "tetgen" and mesh.volume == pytest.approx(1.0)


@needs_ftetwild
def test_a_good_tet_still_meshes_with_ftetwild(tmp_path) -> None:
    mesh, report = tetrahedralize(obj(tmp_path, "tet.obj", GOOD_TET), mesher="ftetwild")
    assert report.mesher == "ftetwild" and (mesh.volumes > 0).all()
    assert mesh.volume == pytest.approx(1 / 6, rel=0.02)
