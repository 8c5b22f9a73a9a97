"""Surface tetrahedralization with TetGen."""

from pathlib import Path

import numpy as np
import pytest

from conftest import CLASSIC  # noqa: E402
from nnwarp.errors import MeshError, MeshFileError, ParameterError
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.surface import enclosed_volume
from nnwarp.mesh.tetrahedralize import read_surface, tetrahedralize, tetrahedralize_surface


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


# -- tetrahedralize: TetGen, else fTetWild; target size; validation --------------------

needs_ftetwild = pytest.mark.skipif(
    __import__("importlib").util.find_spec("pytetwild") is None, reason="the 'mesh' extra"
)


def two_overlapping_cubes() -> tuple[np.ndarray, np.ndarray]:
    """Two unit cubes, the second moved by (0.3, 0.3, 0.3): self-intersecting, union
    volume 2 - 0.7^3."""
    surf = box_beam(size=(1, 1, 1), resolution=(1, 1, 1))
    V, F = np.array(surf.X), np.array(surf.boundary_faces)
    return np.r_[V, V + 0.3], np.r_[F, F + len(V)]


def test_target_size_on_the_bunny_with_tetgen(bunny) -> None:
    for target in (3000, 12000):
        mesh, report = tetrahedralize(CLASSIC / "bunny.off", target_tets=target)
        assert report.mesher == "tetgen" and report.fallback_reason is None
        assert 0.7 * target <= mesh.n_tets <= 1.3 * target, (target, mesh.n_tets)
        assert (mesh.volumes > 0).all()
        # decimated to about 200 (3,000 tets) or 1,200 triangles: 6.4 % of the volume is
        # lost at 3,000
        assert mesh.volume == pytest.approx(enclosed_volume(*bunny), rel=0.07)
        assert report.meshed_faces < report.input_faces == 6966  # decimated first


@pytest.mark.parametrize("scale", [1e-6, 1e-3, 1e6])
def test_a_target_size_does_not_depend_on_the_length_unit(scale) -> None:
    """The decimation's and fTetWild's tolerances are absolute: the bunny in mm gave 3.4 x
    the target from fTetWild in 148 s, in um crashed fTetWild, in km 15 x the target.
    Meshed at a diagonal of about 1 (a power-of-two scaling, exact both ways), every unit
    gives TetGen's mesh of the target."""
    V, F = read_surface(CLASSIC / "bunny.off")
    mesh, report = tetrahedralize((V * scale, F), target_tets=3000)
    assert report.mesher == "tetgen" and 0.8 * 3000 <= mesh.n_tets <= 1.2 * 3000
    assert mesh.volume == pytest.approx(enclosed_volume(V * scale, F), rel=0.07)
    assert report.edge_length == pytest.approx(scale * 0.012871, rel=1e-4)  # scale 1's


def test_an_open_surfaces_target_does_not_depend_on_its_position() -> None:
    """An open surface encloses no volume: the formula's value moved with the origin
    (an open box's target of 2,000 gave 1,762 to 47,678 tets, and a division by zero).
    Its convex hull's volume sizes the tets."""
    surf = box_beam(size=(1, 1, 1), resolution=(1, 1, 1))
    V, F = np.array(surf.X), np.array(surf.boundary_faces)
    top = np.flatnonzero(V[F][:, :, 1].min(axis=1) > 0.49)
    F = np.delete(F, top, axis=0)
    sizes = [
        tetrahedralize((V + [0.0, shift, 0.0], F), target_tets=2000)[1].edge_length
        for shift in (0.0, 1.9, 100.0)
    ]
    assert max(sizes) == pytest.approx(min(sizes), rel=1e-9)


def test_edge_length_sets_the_mean_edge() -> None:
    surf = box_beam(size=(2, 1, 1), resolution=(2, 1, 1))
    V, F = np.array(surf.X), np.array(surf.boundary_faces)
    mesh, report = tetrahedralize((V, F), edge_length=0.1)
    lengths = np.linalg.norm(mesh.X[mesh.edges[:, 0]] - mesh.X[mesh.edges[:, 1]], axis=1)
    assert report.mesher == "tetgen"
    assert 0.05 < lengths.mean() < 0.2
    assert mesh.volume == pytest.approx(2.0, rel=1e-12)


@needs_ftetwild
def test_self_intersecting_surface_falls_back_to_ftetwild(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    lines = []
    mesh, report = tetrahedralize(two_overlapping_cubes(), target_tets=1000, progress=lines.append)
    assert list(tmp_path.iterdir()) == []  # no scratch file of TetGen or fTetWild is left
    assert report.mesher == "ftetwild"
    assert "self-intersections" in report.fallback_reason
    assert (mesh.volumes > 0).all()
    assert mesh.volume == pytest.approx(2 - 0.7**3, rel=0.01)
    assert any(line.startswith("TetGen not used") for line in lines)
    assert set(report.log) <= set(lines)


@needs_ftetwild
def test_tetgen_slivers_are_caught_and_replaced(monkeypatch) -> None:
    """A TetGen result with a zero-volume tet is refused before anything is written."""
    import nnwarp.mesh.tetrahedralize as tz

    real = tz._tetgen

    def with_a_sliver(V, F, max_volume, min_ratio):
        nodes, elems = real(V, F, max_volume, min_ratio)
        a, b, c = elems[0, :3]
        flat = np.r_[nodes, [(nodes[a] + nodes[b] + nodes[c]) / 3.0]]  # in the face's plane
        return flat, np.r_[elems, [[a, b, c, len(nodes)]]]

    monkeypatch.setattr(tz, "_tetgen", with_a_sliver)
    surf = box_beam(size=(1, 1, 1), resolution=(1, 1, 1))
    with pytest.warns(UserWarning, match="ftetwild gave .* for a target of 500"):
        mesh, report = tetrahedralize((surf.X, surf.boundary_faces), target_tets=500, name="cube")
    assert report.mesher == "ftetwild"
    assert "1 zero-volume tet(s)" in report.fallback_reason
    assert (mesh.volumes > 0).all() and mesh.volume == pytest.approx(1.0, rel=1e-3)
    with pytest.raises(MeshError, match=r"cube: TetGen output has 1 zero-volume tet"):
        tetrahedralize((surf.X, surf.boundary_faces), mesher="tetgen", name="cube")


def test_no_mesher_left_names_every_failure(monkeypatch) -> None:
    import nnwarp.mesh.tetrahedralize as tz

    def missing(V, F, edge_length):
        raise MeshError("fTetWild is not installed: pip install 'nnwarp[mesh]'")

    monkeypatch.setattr(tz, "_ftetwild", missing)
    with pytest.raises(MeshError, match=r"TetGen: TetGen failed.*fTetWild: .*nnwarp\[mesh\]"):
        tetrahedralize(two_overlapping_cubes(), name="cubes")
    with pytest.raises(ParameterError, match="not both"):
        tetrahedralize(two_overlapping_cubes(), target_tets=10, edge_length=0.1)


def test_cli_tetrahedralize_reports_the_mesher(tmp_path) -> None:
    from nnwarp.cli import main
    from nnwarp.mesh.io import read_mesh

    out = tmp_path / "bunny.vtu"
    args = ["mesh", "tetrahedralize", str(CLASSIC / "bunny.off"), str(out), "--quiet"]
    assert main([*args, "--target-tets", "2000"]) == 0
    mesh = read_mesh(out)
    assert 1400 <= mesh.n_tets <= 2600 and (mesh.volumes > 0).all()


def test_a_decimation_that_pinches_the_surface_is_not_given_to_tetgen(monkeypatch) -> None:
    import nnwarp.mesh.tetrahedralize as tz

    real = tz.decimate_surface

    def pinched(V, F, target):
        V2, F2 = real(V, F, target)
        return V2, np.r_[F2, F2[:1]]  # one triangle twice: a non-manifold edge

    monkeypatch.setattr(tz, "decimate_surface", pinched)
    lines: list[str] = []
    with pytest.warns(UserWarning, match="tetgen gave .* for a target of 3000"):  # undecimated
        mesh, report = tetrahedralize(
            CLASSIC / "bunny.off",
            target_tets=3000,
            min_ratio=None,  # no quality refinement: fast, and enough to show the route
            mesher="tetgen",
            progress=lines.append,
        )
    assert "decimation did not keep the surface manifold; TetGen meshes the input" in lines
    assert report.meshed_faces == report.input_faces == 6966
    assert report.mesher == "tetgen" and (mesh.volumes > 0).all()


@needs_ftetwild
def test_a_count_far_from_the_target_is_warned_about() -> None:
    """fTetWild meshed a unit cube asked for 200 tets with 3,500-3,900, without a word;
    TetGen's count within the target's spread is not warned about."""
    import warnings

    surf = box_beam(size=(1, 1, 1), resolution=(1, 1, 1))
    V, F = np.array(surf.X), np.array(surf.boundary_faces)
    with pytest.warns(UserWarning, match=r"ftetwild gave \d+ tets for a target of 200 \(\d+ x\)"):
        mesh, report = tetrahedralize((V, F), target_tets=200, mesher="ftetwild")
    assert mesh.n_tets > 2 * 200 and report.mesher == "ftetwild"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mesh, report = tetrahedralize((V, F), target_tets=200, mesher="tetgen")
    assert 0.5 * 200 <= mesh.n_tets <= 2 * 200


def test_a_target_count_holds_for_a_surface_of_mixed_winding() -> None:
    """Half the cube's triangles reversed read an enclosed volume of 0: a target of 500
    tets gave 595,890 (46 s)."""
    import trimesh

    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0)).subdivide().subdivide()
    V, F = np.asarray(box.vertices), np.asarray(box.faces).copy()
    F[::2] = F[::2, ::-1]
    assert enclosed_volume(V, F) < 0.6
    mesh, _ = tetrahedralize((V, F), target_tets=500)
    assert 250 <= mesh.n_tets <= 1000
    assert mesh.volumes.sum() == pytest.approx(1.0)


def _hollow_box(reverse_inner: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """A unit cube with a cube hole [0.1, 0.9]^3: its outer shell facing out, its inner
    one facing into the hole (or out as well, ``reverse_inner=False``)."""
    cube = box_beam(size=(1, 1, 1), resolution=(1, 1, 1), center=(0.5, 0.5, 0.5))
    V, F = np.array(cube.X), np.array(cube.boundary_faces)
    inner = 0.5 + 0.8 * (V - 0.5)
    G = F[:, ::-1] + len(V) if reverse_inner else F + len(V)
    return np.vstack([V, inner]), np.vstack([F, G])


@pytest.mark.parametrize("mesher", ["tetgen", pytest.param("ftetwild", marks=needs_ftetwild)])
def test_a_hollow_surface_is_meshed_hollow(mesher) -> None:
    """Both meshers filled every region the surface bounds: the hollow box came out solid
    (volume 1.0 instead of 0.488), and its inner shell turned outward made the target's
    volume 1.512. The hole's shell faces into it whatever its winding in the file."""
    from nnwarp.mesh.surface import cavities, outward_faces

    for reverse in (True, False):
        V, F = _hollow_box(reverse)
        assert enclosed_volume(V, outward_faces(V, F)) == pytest.approx(0.488, rel=1e-12)
        assert [len(rows) for rows in cavities(V, F)] == [12]
    mesh, report = tetrahedralize(_hollow_box(), target_tets=2000, mesher=mesher)
    # fTetWild's surface lies within its envelope of the input's
    assert mesh.volume == pytest.approx(0.488, rel=1e-9 if mesher == "tetgen" else 1e-4)
    centroids = mesh.X[mesh.tets].mean(axis=1)
    assert not np.all((centroids > 0.1) & (centroids < 0.9), axis=1).any()
    assert any("hole" in line for line in report.log)
