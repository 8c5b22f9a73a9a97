"""Input checks found by an adversarial audit of mesh, anchor and domain input.

Overlapping tets that share no face (TetMesh used to see only two tets on one shared
face, and only when some tet was inverted), and the messages and checks of the mesh,
anchor and domain files as a user gives them (API and command line).
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from nnwarp.cli import main
from nnwarp.errors import MeshError, MeshFileError
from nnwarp.mesh.anchors import anchors_from_file
from nnwarp.mesh.generate import beam_shape, box_beam, voxel_mesh
from nnwarp.mesh.io import read_domains, read_mesh
from nnwarp.mesh.shipped import mesh_path
from nnwarp.mesh.surface import read_surface
from nnwarp.mesh.tetmesh import TetMesh

AUTHORS = mesh_path("nnwarp-authors")

CORNER = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)


# --------------------------------------------------------------------------------------
# overlapping tets
# --------------------------------------------------------------------------------------


def test_two_tets_on_one_side_of_their_shared_face_are_refused_without_inversion() -> None:
    """Both positively oriented, the second inside the first: the fold check ran only
    when some tet had been inverted, so this passed and its shared face was dropped from
    the boundary."""
    X = np.r_[CORNER, [[0.2, 0.2, 0.5]]]
    with pytest.raises(MeshError, match=r"^mesh: tets 0 and 1 overlap across their shared face"):
        TetMesh(X, [[0, 1, 2, 3], [0, 1, 2, 4]])


def test_crossing_tets_that_share_no_node_are_refused() -> None:
    X = np.r_[CORNER, CORNER + 0.1]
    with pytest.raises(MeshError, match=r"node 4 \(of tet 1\) lies inside tet 0.*parts overlap"):
        TetMesh(X, [[0, 1, 2, 3], [4, 5, 6, 7]])


def test_a_region_given_twice_and_shifted_is_refused() -> None:
    beam = box_beam(resolution=(6, 2, 2))
    part = beam.tets[: beam.n_tets // 3]
    nodes, local = np.unique(part, return_inverse=True)
    X = np.r_[beam.X, beam.X[nodes] + [0.013, 0.007, 0.0]]  # a shifted copy on new nodes
    tets = np.r_[beam.tets, local.reshape(-1, 4) + beam.n_nodes]
    with pytest.raises(MeshError, match=r"lies inside tet \d+, .* the mesh's parts overlap"):
        TetMesh(X, tets, name="twice")


def test_a_region_given_twice_on_duplicate_nodes_is_refused() -> None:
    """Nodes at exactly the same positions lie on the copy's corners, not inside its
    tets; taken as one node, they make the copy's faces the original's."""
    beam = box_beam(resolution=(4, 2, 2))
    part = beam.tets[:10]
    nodes, local = np.unique(part, return_inverse=True)
    X = np.r_[beam.X, beam.X[nodes]]
    tets = np.r_[beam.tets, local.reshape(-1, 4) + beam.n_nodes]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the duplicate-node warning
        with pytest.raises(MeshError, match=r"shared by 4 tets .*nodes at one position"):
            TetMesh(X, tets)


def test_tets_winding_twice_around_a_node_are_refused() -> None:
    """Two stars of tets about one node, sharing only that node: their solid angles at
    it sum to 8 pi."""
    octa = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1.0]])
    star = [[0, a, b, c] for a in (1, 2) for b in (3, 4) for c in (5, 6)]
    turn = np.array([[0.8, -0.6, 0], [0.6, 0.8, 0], [0, 0, 1.0]])
    X = np.r_[[[0, 0, 0]], octa, octa @ turn.T * 1.3]
    tets = np.r_[star, np.array(star) + np.r_[0, 6, 6, 6]]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the stars' tets are listed in either order
        with pytest.raises(MeshError, match=r"the 16 tets at node 0 .* overlap: .* 2 times"):
            TetMesh(X, tets)


def test_meshes_with_cavities_touching_and_separate_parts_still_load() -> None:
    hollow = np.ones((4, 4, 4), dtype=bool)
    hollow[1:3, 1:3, 1:3] = False  # an inner cavity
    assert TetMesh(voxel_mesh(hollow).X, voxel_mesh(hollow).tets).n_tets == 6 * 56
    L = beam_shape("L", resolution=(6, 2, 2))
    inner = box_beam(resolution=(1, 1, 1), size=(0.2, 0.2, 0.2))  # in the L's bay:
    X = np.r_[L.X, inner.X + [1.5, 1.5, 0.0]]  # inside its box, outside its tets
    both = TetMesh(X, np.r_[L.tets, inner.tets + L.n_nodes])
    assert both.n_tets == L.n_tets + inner.n_tets
    touching = np.r_[CORNER, CORNER * [-1, 1, 1]]  # two tets meeting on a face, nodes twice
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert TetMesh(touching, [[0, 1, 2, 3], [4, 6, 5, 7]]).n_tets == 2


@pytest.mark.parametrize(
    "name",
    ["nnwarp-authors/dragon.1", "nnwarp-authors/armadillo.1", "classic/Armadillo13K.msh"],
)
def test_shipped_meshes_still_load(name: str) -> None:
    mesh = read_mesh(mesh_path(name))
    assert mesh.n_tets > 50_000


# --------------------------------------------------------------------------------------
# mesh files: node and tet named as the file numbers them, with the line
# --------------------------------------------------------------------------------------


def tetgen(folder: Path, name: str, nodes: list[str], tets: list[str]) -> Path:
    """A TetGen pair from its lines (without the headers)."""
    (folder / f"{name}.node").write_text(f"{len(nodes)} 3 0 0\n" + "\n".join(nodes) + "\n")
    (folder / f"{name}.ele").write_text(f"{len(tets)} 4 0\n" + "\n".join(tets) + "\n")
    return folder / name


NODES_1 = ["1 0 0 0", "2 9 9 9", "3 1 0 0", "4 0 1 0", "5 0 0 1", "6 1 1 1"]  # 2 unused


def test_a_bad_node_is_named_by_its_id_in_the_file_and_its_line(tmp_path: Path) -> None:
    """It said "node 4" of the file's node 6 (1-based, node 2 dropped as unused)."""
    nodes = [*NODES_1[:5], "6 1 1 nan"]
    base = tetgen(tmp_path, "m", nodes, ["1 1 3 4 5", "2 3 6 4 5"])
    node = re.escape(str(base) + ".node")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the dropped node
        with pytest.raises(MeshError, match=rf"^{node}, line 7: node 6 has a non-finite"):
            read_mesh(base)


def test_a_bad_tet_lists_the_files_node_ids_and_its_line(tmp_path: Path) -> None:
    """It listed the tet's nodes 0-based and after dropping: [2, 2, 3, 4] as [1, 1, 2, 3]."""
    base = tetgen(tmp_path, "m", NODES_1, ["1 1 3 4 5", "2 3 3 4 5"])
    ele = re.escape(str(base) + ".ele")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(
            MeshError, match=rf"^{ele}, line 3: tet 1 repeats a node: \[3, 3, 4, 5\]"
        ):
            read_mesh(base)


# --------------------------------------------------------------------------------------
# huge values and long tokens
# --------------------------------------------------------------------------------------

HUGE = "99999999999999999999999"


def test_integers_beyond_int64_are_named_not_an_overflow_traceback(tmp_path: Path) -> None:
    nodes = ["0 0 0 0", "1 1 0 0", "2 0 1 0", "3 0 0 1", "4 1 1 1"]
    base = tetgen(tmp_path, "m", nodes, ["0 0 1 2 3", f"1 1 4 2 {HUGE}"])
    with pytest.raises(MeshFileError, match=r"m\.ele, line 3: tet value '9+' is beyond the 64"):
        read_mesh(base)
    mesh = box_beam(resolution=(2, 1, 1))
    (tmp_path / "a.txt").write_text(f"1\n{HUGE}\n")
    with pytest.raises(MeshFileError, match=r"a\.txt, line 2: DOF index value '9+' is beyond"):
        anchors_from_file(tmp_path / "a.txt", mesh)
    (tmp_path / "d.txt").write_text(f"2\n2\n0\n{HUGE}\n")
    with pytest.raises(MeshFileError, match=r"d\.txt, line 4: domain label value '9+' is beyond"):
        read_domains(tmp_path / "d.txt")


def test_more_domains_than_tets_is_refused_by_the_reader(tmp_path: Path) -> None:
    """A count of 3 for 2 tets was read; one beyond int64 overflowed in the label check."""
    for d in ("3", HUGE):
        (tmp_path / "d.txt").write_text(f"{d}\n2\n0\n1\n")
        with pytest.raises(MeshFileError, match=rf"line 1: {d} domains for 2 tets"):
            read_domains(tmp_path / "d.txt")


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # trimesh, on the OBJ
def test_a_megabyte_token_is_quoted_in_forty_characters(tmp_path: Path) -> None:
    nodes = ["0 0 0 0", "1 1 0 0", "2 " + "x" * 2_000_000 + " 1 0", "3 0 0 1", "4 1 1 1"]
    base = tetgen(tmp_path, "m", nodes, ["0 0 1 2 3", "1 1 4 2 3"])
    with pytest.raises(
        MeshFileError, match=r"line 4: node value 'x{40}'\.\.\. \(2000000 char"
    ) as e:
        read_mesh(base)
    assert len(str(e.value)) < 300
    (tmp_path / "a.txt").write_text("y" * 1_000_000 + "\n")
    with pytest.raises(MeshFileError) as e:
        anchors_from_file(tmp_path / "a.txt", box_beam(resolution=(2, 1, 1)))
    assert "DOF count 'yyyy" in str(e.value) and len(str(e.value)) < 300
    (tmp_path / "s.obj").write_text("v 0 0 " + "z" * 1_000_000 + "\nf 1 1 1\n")
    with pytest.raises(MeshFileError, match="non-numeric coordinate") as e:
        read_surface(tmp_path / "s.obj")
    assert len(str(e.value)) < 300


def test_meshio_messages_that_quote_the_file_are_cut(tmp_path: Path) -> None:
    (tmp_path / "m.msh").write_text("$MeshFormat\n" + "x" * 1_000_000 + " 0 8\n$EndMeshFormat\n")
    with pytest.raises(MeshFileError, match=r"m\.msh: meshio cannot read it") as e:
        read_mesh(tmp_path / "m.msh")
    assert len(str(e.value)) < 400


# --------------------------------------------------------------------------------------
# odd paths and encodings
# --------------------------------------------------------------------------------------


def test_a_byte_order_mark_is_not_part_of_the_first_token(tmp_path: Path) -> None:
    """A file saved with a UTF-8 byte-order mark: "node count '\\ufeff5' is not an integer"."""
    base = tetgen(tmp_path, "m", ["0 0 0 0", "1 1 0 0", "2 0 1 0", "3 0 0 1"], ["0 0 1 2 3"])
    node = base.with_name("m.node")
    node.write_bytes(b"\xef\xbb\xbf" + node.read_bytes())
    assert read_mesh(base).n_tets == 1
    (tmp_path / "a.txt").write_bytes(b"\xef\xbb\xbf3\n0\n1\n2\n")
    assert anchors_from_file(tmp_path / "a.txt", box_beam(resolution=(2, 1, 1))).tolist() == [0]


def test_a_folder_or_an_unknown_file_is_named_as_such(tmp_path: Path, monkeypatch) -> None:
    """ "." raised ValueError ("PosixPath('.') has an empty name"); a folder or an existing
    .txt was "unknown mesh format or file not found"."""
    monkeypatch.chdir(tmp_path)
    for folder in (".", str(tmp_path)):
        with pytest.raises(MeshFileError, match=r"is a folder; give a mesh file"):
            read_mesh(folder)
    (tmp_path / "notes.txt").write_text("hi\n")
    with pytest.raises(MeshFileError, match=r"notes\.txt: unknown mesh format \('\.txt'\)"):
        read_mesh(tmp_path / "notes.txt")


def test_the_tetrahedralize_hint_quotes_a_path_with_spaces(tmp_path: Path) -> None:
    folder = tmp_path / "my meshes"
    folder.mkdir()
    (folder / "a b.obj").write_text("v 0 0 0\n")
    with pytest.raises(MeshFileError, match=r"tetrahedralize '.*/my meshes/a b\.obj' 'a b\.vtu'"):
        read_mesh(folder / "a b.obj")


# --------------------------------------------------------------------------------------
# the command line: missing input files name their option (or scene key) and path
# --------------------------------------------------------------------------------------


def run(capsys: pytest.CaptureFixture, *args: object) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["simulate", "--mesh", "nnwarp-authors/dummybar.1", "--domains", "d.txt"],
            "--domains: no domains file {cwd}/d.txt (a relative path is taken from the working"
            " directory), nor a shipped mesh's file, nor 'auto' or 'generator'",
        ),
        (
            ["compare", AUTHORS / "dummybar.1", "--domains", "d.txt", "--frames", "1"],
            "--domains: no domains file {cwd}/d.txt (a relative path is taken from the working"
            " directory), nor a shipped mesh's file, nor 'auto'",
        ),
        (
            ["mesh", "domains", AUTHORS / "dummybar.1", "--domains", "d.txt"],
            "--domains: no domains file {cwd}/d.txt (a relative path",
        ),
        (["compare", AUTHORS / "dummybar.1", "--anchors", "a.txt"], "--anchors: no anchor file"),
        (["compare", AUTHORS / "dummybar.1", "--anchors", "."], "--anchors: {cwd} is a folder"),
        (["compare", AUTHORS / "dummybar.1", "--net", "n.npz"], "--net: no network file {cwd}/n"),
        (["simulate", "--net", "n.npz"], "--net: no network file {cwd}/n.npz"),
        (["simulate", "--domains", "."], "--domains: {cwd} is a folder, not a domains file"),
        (["evaluate", "--net", "n.npz"], "--net: no network file {cwd}/n.npz"),
        (["isomorphism", "--t-net", "n.npz"], "--t-net: no network file {cwd}/n.npz"),
        (["data", "generate", "--out", "o", "--mesh", "m.vtu"], "--mesh: no mesh file {cwd}/m.v"),
        (["simulate", "--mesh", "."], "--mesh: {cwd} is a folder, not a mesh file"),
        (["mesh", "info", "."], ".: is a folder; give a mesh file"),
    ],
)
def test_a_missing_input_file_names_its_option_and_path(
    args, message, tmp_path: Path, monkeypatch, capsys
) -> None:
    """``--domains d.txt`` said "d.txt: file not found" (compare: after running the other
    methods), ``--net`` named no option, ``--anchors .`` was "not a regular file" without
    the option, ``mesh info .`` was a ValueError traceback."""
    monkeypatch.chdir(tmp_path)
    code, out, err = run(capsys, *args)
    assert code == 2 and not out, (out, err)
    assert message.format(cwd=tmp_path) in err, err


def test_a_scenes_missing_domains_file_names_the_key_before_the_mesh_is_read(
    tmp_path: Path, capsys
) -> None:
    scene = tmp_path / "s.toml"
    scene.write_text('[mesh]\npath = "nowhere.vtu"\ndomains = "d.txt"\n[output]\nframes = 1\n')
    code, _, err = run(capsys, "simulate", scene, "--quiet")
    assert code == 2
    assert (
        f"s.toml: [mesh] domains: no domains file {tmp_path}/d.txt (a relative path is taken"
        " from the scene's folder)" in err
    ), err
