"""Mesh readers and writers, the authors' anchor and domain files, and bad files."""

import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from conftest import AUTHORS, CLASSIC  # noqa: E402
from nnwarp.errors import MeshError, MeshFileError, ParameterError
from nnwarp.mesh.generate import beam_shape
from nnwarp.mesh.io import (
    anchor_nodes_from_dofs,
    read_anchor_dofs,
    read_domains,
    read_mesh,
    read_tet_arrays,
    write_mesh,
)


@pytest.fixture(scope="module")
def dragon():
    return read_mesh(AUTHORS / "dragon.1")


# -- the shipped meshes ----------------------------------------------------------------


@pytest.mark.parametrize("form", ["dummybar.1", "dummybar.1.node", "dummybar.1.ele"])
def test_authors_beam(form: str) -> None:
    m = read_mesh(AUTHORS / form)
    assert (m.n_nodes, m.n_tets) == (967, 2629)
    assert m.volume == pytest.approx(6.0, rel=1e-9)
    assert m.name == "dummybar.1"
    assert np.allclose(m.X.min(axis=0), [-3, -0.5, -0.5])


def test_authors_anchor_file() -> None:
    m = read_mesh(AUTHORS / "dummybar.1")
    dofs = read_anchor_dofs(AUTHORS / "dummybar.1.constraint.txt")
    assert dofs.dtype == np.int64 and len(dofs) == 147 and list(dofs[:3]) == [54, 55, 56]
    nodes = anchor_nodes_from_dofs(dofs, m.n_nodes)
    assert len(nodes) == 49
    # All 49 lie on one end face: x = +3 (the authors fix the max-x end of this beam).
    assert np.allclose(m.X[nodes, 0], 3.0)


def test_dragon_and_domains(dragon) -> None:
    assert (dragon.n_nodes, dragon.n_tets) == (13749, 51850)
    labels = read_domains(AUTHORS / "dragon4.domains.txt", n_tets=dragon.n_tets)
    assert labels.shape == (51850,) and labels.dtype == np.int64
    assert len(np.unique(labels)) == 14 and labels.min() == 0 and labels.max() == 13


def test_domains_wrong_tet_count() -> None:
    with pytest.raises(MeshFileError, match="line 2"):
        read_domains(AUTHORS / "dragon4.domains.txt", n_tets=100)


def test_vega_beam() -> None:
    m = read_mesh(CLASSIC / "beam3_tet.veg")
    assert (m.n_nodes, m.n_tets) == (208, 450)
    assert m.volume == pytest.approx(0.12 * 1.0 * 0.04, rel=1e-9)


def test_gmsh41_armadillo() -> None:
    m = read_mesh(CLASSIC / "Armadillo13K.msh")
    assert (m.n_nodes, m.n_tets) == (13230, 54985)


def test_medit_square_beam() -> None:
    m = read_mesh(CLASSIC / "square_beam.mesh")
    assert (m.n_nodes, m.n_tets) == (739, 2886)
    assert m.volume == pytest.approx(20 * 20 * 100, rel=1e-9)


# -- round trips -----------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".vtu", ".vtk", ".msh", ".node", ".ele"])
def test_round_trip(tmp_path: Path, suffix: str) -> None:
    mesh = beam_shape("twisted", resolution=(6, 2, 2))  # irrational coordinates
    out = tmp_path / f"beam{suffix}"
    write_mesh(mesh, out, point_data={"u": np.arange(mesh.n_nodes, dtype=float)})
    back = read_mesh(out)
    np.testing.assert_array_equal(back.tets, mesh.tets)
    np.testing.assert_allclose(back.X, mesh.X, rtol=0, atol=1e-15)
    # No temp files left next to the output.
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def test_tetgen_write_is_zero_based(tmp_path: Path) -> None:
    mesh = beam_shape("box", resolution=(2, 1, 1))
    write_mesh(mesh, tmp_path / "b.node")
    assert (tmp_path / "b.ele").exists()
    first = (tmp_path / "b.node").read_text().splitlines()[1].split()
    assert first[0] == "0"


def test_write_bad_extension_and_point_data(tmp_path: Path) -> None:
    mesh = beam_shape("box", resolution=(2, 1, 1))
    with pytest.raises(ParameterError, match="extension"):
        write_mesh(mesh, tmp_path / "b.xyz")
    with pytest.raises(ParameterError, match="point_data"):
        write_mesh(mesh, tmp_path / "b.vtu", point_data={"u": np.zeros(3)})


# -- hand-written files ----------------------------------------------------------------

NODE = """# a comment
5 3 1 1
1  0 0 0  7.0 1
2  1 0 0  7.0 1
3  0 1 0  7.0 1
4  0 0 1  7.0 1   # trailing comment
5  1 1 1  7.0 0
"""
ELE = """2 4 0
1  1 2 3 4
2  2 5 3 4
"""


def _pair(tmp_path: Path, node: str, ele: str) -> Path:
    (tmp_path / "t.node").write_text(node)
    (tmp_path / "t.ele").write_text(ele)
    return tmp_path / "t"


def test_one_based_with_attributes_and_markers(tmp_path: Path) -> None:
    m = read_mesh(_pair(tmp_path, NODE, ELE))
    assert (m.n_nodes, m.n_tets) == (5, 2)
    assert m.tets.min() == 0 and m.tets.max() == 4
    assert m.volume == pytest.approx(1 / 6 + 1 / 3)


def test_unused_node_dropped_with_warning(tmp_path: Path) -> None:
    node = NODE.replace("5 3 1 1", "6 3 1 1") + "6  9 9 9  7.0 0\n"
    with pytest.warns(UserWarning, match="dropped 1 node"):
        m = read_mesh(_pair(tmp_path, node, ELE))
    assert m.n_nodes == 5
    X, tets = read_tet_arrays(tmp_path / "t.node")
    assert len(X) == 6


@pytest.mark.parametrize(
    ("node", "ele", "match"),
    [
        # truncated .node: header says 5 nodes, file ends after 3
        (NODE.rsplit("4  0 0 1", 1)[0], ELE, r"t\.node, line 5: file ends after 3 of 5"),
        # non-numeric token in a node line
        (NODE.replace("0 1 0  7.0", "0 abc 0  7.0"), ELE, r"t\.node, line 5: .*'abc'"),
        # node line with too few columns
        (NODE.replace("2  1 0 0  7.0 1", "2  1 0"), ELE, r"line 4: node line has 3 values"),
        # node count smaller than the lines present
        (NODE.replace("5 3 1 1", "4 3 1 1"), ELE, r"line 7: more node lines"),
        # node ids out of sequence
        (NODE.replace("3  0 1 0", "7  0 1 0"), ELE, r"line 5: node id 7 out of sequence"),
        # a node id repeated
        (NODE.replace("3  0 1 0", "2  0 1 0"), ELE, r"line 5: node id 2 out of sequence"),
        # wrong tet count
        (NODE, ELE.replace("2 4 0", "3 4 0"), r"t\.ele, line 3: file ends after 2 of 3"),
        # out-of-range index
        (NODE, ELE.replace("2 5 3 4", "2 6 3 4"), r"t\.ele, line 3: .*outside \[1, 5\]"),
        # wrong index base: 1-based nodes, 0-based tets
        (NODE, ELE.replace("1  1 2 3 4", "1  0 1 2 3"), r"line 2: .*wrong index base"),
        # non-integer tet index
        (NODE, ELE.replace("2 5 3 4", "2 5.5 3 4"), r"t\.ele, line 3: .*'5\.5'"),
        # bad header
        (NODE.replace("5 3 1 1", "five 3 1 1"), ELE, r"line 2: node count 'five'"),
    ],
)
def test_bad_tetgen_files(tmp_path: Path, node: str, ele: str, match: str) -> None:
    with pytest.raises(MeshFileError, match=match) as info:
        read_mesh(_pair(tmp_path, node, ele))
    assert info.value.line is not None


@pytest.mark.parametrize(
    ("node", "ele", "match"),
    [
        # tet ids skip (1, 3): the rows were read in file order, the ids ignored
        (NODE, ELE.replace("2  2 5 3 4", "3  2 5 3 4"), r"t\.ele, line 3: tet id 3 out of"),
        # a tet id repeated
        (NODE, ELE.replace("2  2 5 3 4", "1  2 5 3 4"), r"t\.ele, line 3: tet id 1 out of"),
        # tet ids going back (1, 0)
        (NODE, ELE.replace("2  2 5 3 4", "0  2 5 3 4"), r"t\.ele, line 3: tet id 0 out of"),
        # tet ids from 5
        (NODE, ELE.replace("1  1", "5  1").replace("2  2", "6  2"), r"line 2: first tet id"),
    ],
)
def test_tetgen_ids_that_skip_repeat_or_go_back_are_refused(
    tmp_path: Path, node: str, ele: str, match: str
) -> None:
    """The .ele ids were not read at all, so a file listing tets 1, 3 or 1, 0 loaded as
    if numbered 1, 2 (domain labels and messages count tets by their row)."""
    with pytest.raises(MeshFileError, match=match):
        read_mesh(_pair(tmp_path, node, ele))


def test_veg_element_ids_out_of_sequence_are_refused(tmp_path: Path) -> None:
    p = tmp_path / "s.veg"
    p.write_text(VEG.replace("2 2 5 3 4", "3 2 5 3 4"))
    with pytest.raises(MeshFileError, match=r"line 14: element id 3 out of sequence"):
        read_mesh(p)


VEG = """# Vega mesh
*VERTICES
5 3 0 0
1 0 0 0
2 1 0 0
3 0 1 0
4 0 0 1
5 1 1 1

*ELEMENTS
TET
2 4 0
1 1 2 3 4
2 2 5 3 4

*MATERIAL BODY
ENU, 1000, 1e7, 0.45
"""


def test_veg_small_and_bad(tmp_path: Path) -> None:
    p = tmp_path / "s.veg"
    p.write_text(VEG)
    assert read_mesh(p).n_tets == 2
    p.write_text(VEG.replace("2 2 5 3 4", "2 2 6 3 4"))
    with pytest.raises(MeshFileError, match="line 14: .*outside"):
        read_mesh(p)
    p.write_text(VEG.replace("3 0 1 0\n", ""))  # 4 vertex lines for a count of 5
    with pytest.raises(MeshFileError, match="line 9: section starts"):
        read_mesh(p)
    p.write_text(VEG.replace("TET", "CUBIC"))
    with pytest.raises(MeshFileError, match="only TET"):
        read_mesh(p)


def test_a_veg_count_below_its_rows_is_refused(tmp_path: Path) -> None:
    """A count smaller than the section's rows silently dropped the rows past it (the
    Vega beam with 449 for its 450 tets read 449 tets, no word)."""
    p = tmp_path / "s.veg"
    p.write_text(VEG.replace("\n2 4 0\n", "\n1 4 0\n"))
    with pytest.raises(
        MeshFileError, match=r"line 14: more element lines than the 1 of the count on line 12"
    ):
        read_mesh(p)
    p.write_text(VEG.replace("\n5 3 0 0\n", "\n4 3 0 0\n"))
    with pytest.raises(
        MeshFileError, match=r"line 8: more vertex lines than the 4 of the count on line 3"
    ):
        read_mesh(p)


def test_missing_and_unknown(tmp_path: Path) -> None:
    with pytest.raises(MeshFileError, match="not found"):
        read_mesh(tmp_path / "none.msh")
    with pytest.raises(MeshFileError, match="unknown mesh format"):
        read_mesh(tmp_path / "none.1")


def test_a_surface_read_as_a_tet_mesh_points_to_tetrahedralize() -> None:
    """It said "unknown mesh format or file not found" of a surface file."""
    bunny = CLASSIC / "bunny.off.gz"
    with pytest.raises(MeshFileError, match=r"\.off is a triangle surface, not a tet mesh"):
        read_mesh(bunny)
    with pytest.raises(MeshFileError, match=f"nnwarp mesh tetrahedralize {re.escape(str(bunny))}"):
        read_mesh(bunny)


def test_a_folder_given_as_the_output_mesh_is_named_a_folder(tmp_path: Path) -> None:
    """It said "unknown extension ''"."""
    from nnwarp.mesh.io import check_mesh_output

    with pytest.raises(ParameterError, match="it is a folder; give a mesh file, e.g."):
        check_mesh_output(tmp_path)
    (tmp_path / "odd.vtu").mkdir()
    with pytest.raises(ParameterError, match="odd.vtu: it is a folder"):
        check_mesh_output(tmp_path / "odd.vtu")


def test_meshio_file_without_tets(tmp_path: Path) -> None:
    import meshio

    p = tmp_path / "tri.vtu"
    meshio.write(p, meshio.Mesh(np.eye(3), [("triangle", np.array([[0, 1, 2]]))]))
    with pytest.raises(MeshFileError, match="no tetrahedra"):
        read_mesh(p)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("3\n0\n1\n", "line 3: expected 3 DOF index lines, found 2"),
        ("2\n0\n1\n2\n", "line 4: more than the 2"),
        ("2\n0\nx1\n", "line 3: DOF index value 'x1'"),
        ("2\n0\n-4\n", "line 3: negative"),
        ("two\n0\n1\n", "line 1: DOF count"),
    ],
)
def test_bad_anchor_files(tmp_path: Path, text: str, match: str) -> None:
    p = tmp_path / "a.constraint.txt"
    p.write_text(text)
    with pytest.raises(MeshFileError, match=match):
        read_anchor_dofs(p)


def test_anchor_dofs_checks() -> None:
    with pytest.raises(ParameterError, match="outside"):
        anchor_nodes_from_dofs(np.array([0, 1, 2, 30]), n_nodes=10)
    with pytest.warns(UserWarning, match="only some"):
        nodes = anchor_nodes_from_dofs(np.array([0, 1, 2, 4]), n_nodes=10)
    assert list(nodes) == [0, 1]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert list(anchor_nodes_from_dofs(np.array([5, 3, 4]), 10)) == [1]


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("2\n3\n0\n1\n", "line 4: expected 3 domain label lines"),
        ("2\n3\n0\n1\n2\n", r"line 5: domain label 2 is outside \[0, 1\]"),
        ("2\n3\n0\n1\n1\n0\n", "line 6: more than the 3"),
        ("2\n3\n0\n1.5\n1\n", "line 4: domain label value '1.5'"),
        ("0\n3\n0\n0\n0\n", "line 1: .*positive domain count"),
    ],
)
def test_bad_domain_files(tmp_path: Path, text: str, match: str) -> None:
    p = tmp_path / "d.domains.txt"
    p.write_text(text)
    with pytest.raises(MeshFileError, match=match):
        read_domains(p)


def test_a_fifo_is_refused_not_waited_on(tmp_path) -> None:
    import os

    from timeouts import deadline

    fifo = tmp_path / "pipe.node"
    os.mkfifo(fifo)
    (tmp_path / "pipe.ele").write_text("1 4 0\n0 0 1 2 3\n")
    with deadline(), pytest.raises(MeshFileError, match=r"pipe\.node: is not a regular file"):
        read_mesh(fifo)
    os.mkfifo(tmp_path / "pipe.vtu")
    with deadline(), pytest.raises(MeshFileError, match=r"pipe\.vtu: is not a regular file"):
        read_mesh(tmp_path / "pipe.vtu")


def test_a_duplicated_tet_names_the_file_and_both_tets(tmp_path) -> None:
    (tmp_path / "d.node").write_text("5 3 0 0\n0 0 0 0\n1 1 0 0\n2 0 1 0\n3 0 0 1\n4 1 1 1\n")
    (tmp_path / "d.ele").write_text("3 4 0\n0 0 1 2 3\n1 1 2 3 4\n2 0 1 2 3\n")
    ele = re.escape(str(tmp_path / "d.ele"))
    with pytest.raises(MeshError, match=rf"^{ele}, line 2: tets 0 and 2 are the same tet"):
        read_mesh(tmp_path / "d.node")


def test_overflowing_coordinates_are_reported_as_such(tmp_path) -> None:
    (tmp_path / "e.node").write_text("5 3 0 0\n0 0 0 0\n1 1 0 0\n2 0 1 0\n3 0 0 1\n4 1 1 1e308\n")
    (tmp_path / "e.ele").write_text("2 4 0\n0 0 1 2 3\n1 1 2 3 4\n")
    node = re.escape(str(tmp_path / "e.node"))
    with pytest.raises(
        MeshError, match=rf"^{node}, line 6: node 4 has position .*1e\+308.*overflow"
    ):
        read_mesh(tmp_path / "e.node")
    # a huge but finite node: its own tet is the flat one, the unit tet is fine
    (tmp_path / "e.node").write_text("5 3 0 0\n0 0 0 0\n1 1 0 0\n2 0 1 0\n3 0 0 1\n4 1 1 1e50\n")
    with pytest.raises(
        MeshError, match=r"tet 1 \(nodes \[1, 2, 3, 4\]\) .*longest edge 1\.0+e\+50"
    ):
        read_mesh(tmp_path / "e.node")


@pytest.mark.parametrize("version", ["gmsh22", "gmsh"])
def test_an_ascii_gmsh_count_unlike_its_rows_is_refused(tmp_path: Path, version: str) -> None:
    """meshio reads as many elements as the count line says and drops the rest: a Gmsh
    2.2 file with 2628 for its 2629 tets read 2628, no word. Both ASCII versions (2.2 and
    4.1) are now checked, in $Nodes and $Elements."""
    import meshio

    X = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], dtype=float)
    tets = np.array([[0, 1, 2, 3], [1, 4, 2, 3]])
    p = tmp_path / "two.msh"
    meshio.write(p, meshio.Mesh(X, [("tetra", tets)]), file_format=version, binary=False)
    assert read_mesh(p).n_tets == 2
    lines = p.read_text().splitlines()
    for section in ("$Elements", "$Nodes"):
        i = lines.index(section) + 1  # the count line
        counts = lines[i].split()
        k = 0 if version == "gmsh22" else 1  # 4.1: "blocks items min max"
        counts[k] = str(int(counts[k]) - 1)
        changed = lines[:i] + [" ".join(counts)] + lines[i + 1 :]
        bad = tmp_path / f"bad{section[1:]}.msh"
        bad.write_text("\n".join(changed) + "\n")
        with pytest.raises(
            MeshFileError,
            match=rf"\{section} holds \d+ lines after its count line \(line {i + 1}\)",
        ):
            read_mesh(bad)


def test_a_malformed_legacy_vtk_is_called_malformed(tmp_path: Path) -> None:
    """meshio's legacy VTK reader fails an assert without a message on a bad token in
    CONNECTIVITY; the error said "AssertionError: no reader", as if the format were
    unsupported."""
    import meshio

    X = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    p = tmp_path / "one.vtk"
    meshio.write(p, meshio.Mesh(X, [("tetra", np.array([[0, 1, 2, 3]]))]), binary=False)
    lines = p.read_text().splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("CONNECTIVITY"))
    lines[i + 1] = "x" + lines[i + 1]
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(MeshFileError, match="malformed or truncated") as err:
        read_mesh(p)
    assert "no reader" not in str(err.value)
