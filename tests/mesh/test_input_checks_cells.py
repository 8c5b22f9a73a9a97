"""Volume cells other than linear tets are refused, not silently dropped: a mesh of tets
for half the beam and hexahedra for the other half used to load as half the body."""

import re
import warnings
from pathlib import Path

import meshio
import numpy as np
import pytest

from nnwarp.errors import MeshFileError
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.io import read_mesh

TETRA10_EDGES = [(0, 1), (1, 2), (0, 2), (0, 3), (1, 3), (2, 3)]  # VTK / meshio order


@pytest.fixture(scope="module")
def beam():
    """The 28-node, 36-tet beam [-3,3] x [-0.5,0.5]^2 of 6 cells along x."""
    return box_beam(size=(6, 1, 1), resolution=(6, 1, 1))


def node_at(X: np.ndarray, p) -> int:
    return int(np.flatnonzero(np.linalg.norm(X - np.asarray(p, dtype=float), axis=1) < 1e-9)[0])


def hexes(X: np.ndarray, cells) -> np.ndarray:
    """(k,8) VTK-ordered hexahedra of the beam's grid cells (0 .. 5 along x)."""
    xs = np.unique(X[:, 0])
    out = []
    for c in cells:
        x0, x1 = xs[c], xs[c + 1]
        ring = [(x0, -0.5), (x1, -0.5), (x1, 0.5), (x0, 0.5)]
        out.append([node_at(X, (x, y, z)) for z in (-0.5, 0.5) for x, y in ring])
    return np.array(out)


def left_tets(X: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """The tets of the three cells at x < 0."""
    return tets[X[tets].mean(axis=1)[:, 0] < 0]


def write(tmp_path: Path, name: str, points, cells, **kw) -> Path:
    p = tmp_path / name
    meshio.Mesh(np.asarray(points, dtype=float), cells).write(p, **kw)
    return p


def no_warning_read(p: Path):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return read_mesh(p)


def test_tets_and_hexes_sharing_nodes_are_refused(tmp_path, beam) -> None:
    X = np.array(beam.X)
    cells = [("tetra", left_tets(X, beam.tets)), ("hexahedron", hexes(X, [3, 4, 5]))]
    p = write(tmp_path, "mixed.vtu", X, cells)
    with pytest.raises(MeshFileError) as info:
        no_warning_read(p)
    said = str(info.value)
    assert said.startswith(f"{p}: holds 3 hexahedron cell(s) beside 18 tet(s)")
    assert "convert the mesh to linear tets" in said


def test_hexes_with_their_own_nodes_are_refused_not_dropped(tmp_path, beam) -> None:
    """The audit's case: the hexes' nodes belong to no tet, so reading the tets alone
    loaded half the body with only a warning about dropped nodes."""
    X = np.array(beam.X)
    right = X[:, 0] >= 0
    extra = np.flatnonzero(right)
    renum = np.full(len(X), -1)
    renum[extra] = len(X) + np.arange(extra.size)
    points = np.r_[X, X[extra]]
    cells = [("tetra", left_tets(X, beam.tets)), ("hexahedron", renum[hexes(X, [3, 4, 5])])]
    p = write(tmp_path, "mixed.vtu", points, cells)
    with pytest.raises(MeshFileError, match=r"holds 3 hexahedron cell\(s\) beside 18 tet"):
        no_warning_read(p)


def test_hexes_alone_say_to_convert(tmp_path, beam) -> None:
    X = np.array(beam.X)
    p = write(tmp_path, "hex.vtu", X, [("hexahedron", hexes(X, range(6)))])
    with pytest.raises(MeshFileError, match=r"hex\.vtu: holds 6 hexahedron cell\(s\); .*linear"):
        read_mesh(p)


def test_every_other_volume_type_is_named_with_its_count(tmp_path, beam) -> None:
    X = np.array(beam.X)
    h = hexes(X, [3, 4, 5])
    cells = [
        ("tetra", left_tets(X, beam.tets)),
        ("wedge", h[:2, :6]),
        ("pyramid", h[:, :5]),
    ]
    p = write(tmp_path, "zoo.vtu", X, cells)
    with pytest.raises(
        MeshFileError, match=re.escape("holds 3 pyramid cell(s), 2 wedge cell(s) beside 18 tet(s)")
    ):
        read_mesh(p)


def test_a_gmsh_file_with_hexes_is_refused(tmp_path, beam) -> None:
    X = np.array(beam.X)
    cells = [("tetra", left_tets(X, beam.tets)), ("hexahedron", hexes(X, [3, 4, 5]))]
    tags = [np.ones(18, dtype=int), np.ones(3, dtype=int)]
    p = tmp_path / "mixed.msh"
    mesh = meshio.Mesh(X, cells, cell_data={"gmsh:physical": tags, "gmsh:geometrical": tags})
    mesh.write(p, file_format="gmsh22", binary=True)
    with pytest.raises(MeshFileError, match=r"mixed\.msh: holds 3 hexahedron cell\(s\)"):
        read_mesh(p)


def test_surface_line_and_vertex_cells_beside_tets_are_fine(tmp_path, beam) -> None:
    X = np.array(beam.X)
    faces = np.array(beam.boundary_faces)
    cells = [
        ("vertex", np.array([[0], [1]])),
        ("line", faces[:3, :2]),
        ("triangle", faces),
        ("tetra", np.array(beam.tets)),
    ]
    mesh = no_warning_read(write(tmp_path, "with_faces.vtu", X, cells))
    assert (mesh.n_nodes, mesh.n_tets) == (28, 36)
    assert mesh.volume == pytest.approx(6.0)


def tetra10(X: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points and (m,10) quadratic tets with a node at every edge's midpoint."""
    points, mid = list(X), {}
    cells = []
    for t in tets:
        row = list(t)
        for a, b in TETRA10_EDGES:
            key = tuple(sorted((int(t[a]), int(t[b]))))
            if key not in mid:
                mid[key] = len(points)
                points.append(0.5 * (X[key[0]] + X[key[1]]))
            row.append(mid[key])
        cells.append(row)
    return np.array(points), np.array(cells)


def test_tetra10_is_read_by_its_corners_with_a_clear_warning(tmp_path, beam) -> None:
    X, T = tetra10(np.array(beam.X), np.array(beam.tets))
    p = write(tmp_path, "quad.vtu", X, [("tetra10", T)])
    n_mid = len(X) - 28
    with pytest.warns(UserWarning) as said:
        mesh = read_mesh(p)
    text = " ".join(str(w.message) for w in said)
    assert "36 tetra10 (quadratic) cell(s), read as linear tets by their 4 corners" in text
    assert f"dropped {n_mid} node(s) that belong to no tet (the mid-edge nodes" in text
    assert (mesh.n_nodes, mesh.n_tets) == (28, 36)
    assert np.array_equal(mesh.tets, beam.tets) and mesh.volume == pytest.approx(6.0)


def test_a_10_node_tetgen_ele_is_read_by_its_corners_with_a_clear_warning(tmp_path, beam) -> None:
    X, T = tetra10(np.array(beam.X), np.array(beam.tets))
    rows = [f"{i} {x:.17g} {y:.17g} {z:.17g}" for i, (x, y, z) in enumerate(X)]
    (tmp_path / "q.node").write_text(f"{len(X)} 3 0 0\n" + "\n".join(rows) + "\n")
    rows = [f"{i} " + " ".join(map(str, t)) for i, t in enumerate(T)]
    (tmp_path / "q.ele").write_text(f"{len(T)} 10 0\n" + "\n".join(rows) + "\n")
    with pytest.warns(UserWarning, match=r"10-node \(quadratic\) tets, read as linear tets"):
        mesh = read_mesh(tmp_path / "q")
    assert (mesh.n_nodes, mesh.n_tets) == (28, 36) and mesh.volume == pytest.approx(6.0)
