"""Node ids a user gives for a mesh (anchor DOF files, a scene's point-force and
constraint nodes) are in the mesh file's numbering, whatever its index base: for a TetGen
file numbered from 1, id 28 is its 28th node and id 0 does not exist."""

import re
from pathlib import Path

import numpy as np
import pytest

from nnwarp.errors import ParameterError
from nnwarp.mesh.anchors import anchors_from_file, constraints_from_file
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.io import anchor_nodes_from_dofs, read_mesh
from nnwarp.mesh.load import load_constrained, load_mesh
from nnwarp.mesh.tetmesh import TetMesh


def write_tetgen(folder: Path, name: str, base: int, extra_node: bool = False) -> Path:
    """The 28-node beam [-3,3] x [-0.5,0.5]^2 as ``name.node/.ele`` numbered from
    ``base``; ``extra_node`` adds a 29th node that no tet uses."""
    beam = box_beam(size=(6, 1, 1), resolution=(6, 1, 1))
    X = np.array(beam.X)
    if extra_node:
        X = np.r_[X, [[9.0, 9.0, 9.0]]]
    rows = [f"{i + base} {x:.17g} {y:.17g} {z:.17g}" for i, (x, y, z) in enumerate(X)]
    (folder / f"{name}.node").write_text(f"{len(X)} 3 0 0\n" + "\n".join(rows) + "\n")
    tets = np.array(beam.tets) + base
    rows = [f"{i + base} " + " ".join(map(str, t)) for i, t in enumerate(tets)]
    (folder / f"{name}.ele").write_text(f"{len(tets)} 4 0\n" + "\n".join(rows) + "\n")
    return folder / name


@pytest.fixture
def one_based(tmp_path: Path) -> Path:
    return write_tetgen(tmp_path, "one", 1)


def test_a_one_based_file_keeps_its_base(one_based) -> None:
    mesh = read_mesh(one_based)
    assert (mesh.n_nodes, mesh.index_base) == (28, 1)
    assert mesh.from_file_nodes([28, 1]).tolist() == [27, 0]
    assert mesh.file_node_rows(np.array([2, 28])).tolist() == [1, 27]
    with pytest.raises(
        ParameterError,
        match=re.escape(
            "point nodes: node 0 is outside [1, 28] (28 nodes in one's file, numbered from 1,"
            " so it has no node 0)"
        ),
    ):
        mesh.from_file_nodes([0], "point nodes")
    with pytest.raises(ParameterError, match=r"node 29 is outside \[1, 28\]"):
        mesh.from_file_nodes([29], "point nodes")
    # the base survives a change of positions
    assert mesh.with_positions(mesh.X * 2).index_base == 1
    assert mesh.scaled_to_unit_sphere().from_file_nodes([28]).tolist() == [27]


def test_a_zero_based_file_is_unchanged(tmp_path) -> None:
    mesh = read_mesh(write_tetgen(tmp_path, "zero", 0))
    assert mesh.index_base == 0
    assert mesh.from_file_nodes([0, 27]).tolist() == [0, 27]
    with pytest.raises(ParameterError, match=r"node 28 is outside \[0, 27\]"):
        mesh.from_file_nodes([28])


def test_node_ids_must_be_integers(one_based) -> None:
    mesh = read_mesh(one_based)
    assert mesh.from_file_nodes(np.array([28.0])).tolist() == [27]
    with pytest.raises(ParameterError, match="node id 2.5 is not an integer"):
        mesh.from_file_nodes([2.5], "point nodes")
    with pytest.raises(ParameterError, match="must be integers"):
        mesh.from_file_nodes(["a"], "point nodes")


def test_anchor_files_use_the_files_numbering(one_based, tmp_path) -> None:
    mesh = read_mesh(one_based)
    dofs = tmp_path / "last.txt"
    dofs.write_text("3\n84\n85\n86\n")  # node 28's x, y, z
    assert anchors_from_file(dofs, mesh).tolist() == [27]
    assert anchor_nodes_from_dofs(np.array([84, 85, 86]), 28, index_base=1).tolist() == [28]
    bad = tmp_path / "zero.txt"
    bad.write_text("3\n0\n1\n2\n")  # node 0, which the file lacks
    message = r"DOF (index )?0 .*outside \[3, 86\] for a mesh of 28 nodes, numbered from 1"
    with pytest.raises(ParameterError, match=rf"anchor file {re.escape(str(bad))}: {message}"):
        anchors_from_file(bad, mesh)
    with pytest.raises(ParameterError, match=rf"anchor file {re.escape(str(bad))}: {message}"):
        constraints_from_file(bad, mesh)


def test_per_component_constraints_use_the_files_numbering(one_based, tmp_path) -> None:
    mesh = read_mesh(one_based)
    dofs = tmp_path / "mixed.txt"
    dofs.write_text("4\n84\n85\n86\n3\n")  # node 28 whole, node 1 in x only
    anchors, fixed = constraints_from_file(dofs, mesh)
    assert anchors.tolist() == [27] and fixed.tolist() == [0]


def test_load_mesh_reads_the_anchor_file_beside_a_one_based_mesh(one_based) -> None:
    Path(str(one_based) + ".constraint.txt").write_text("4\n84\n85\n86\n3\n")
    with pytest.warns(UserWarning, match="only some of their 3 DOFs listed, first is node 1"):
        mesh, anchors = load_mesh(str(one_based))
    assert mesh.index_base == 1 and anchors.tolist() == [0, 27]
    mesh, anchors, fixed = load_constrained(str(one_based))
    assert anchors.tolist() == [27] and fixed.tolist() == [0]


def test_dropped_nodes_and_the_base_together(tmp_path) -> None:
    with pytest.warns(UserWarning, match=r"first is node 29 in the file's numbering, from 1"):
        mesh = read_mesh(write_tetgen(tmp_path, "spare", 1, extra_node=True))
    assert (mesh.n_nodes, mesh.n_file_nodes, mesh.index_base) == (28, 29, 1)
    assert mesh.from_file_nodes([28, 1]).tolist() == [27, 0]
    with pytest.warns(UserWarning, match="first is the file's node 29"):
        assert mesh.from_file_nodes([29, 28]).tolist() == [27]
    with pytest.raises(ParameterError, match=r"node 30 is outside \[1, 29\]"):
        mesh.from_file_nodes([30])


def test_a_vega_file_is_numbered_from_1(tmp_path) -> None:
    p = tmp_path / "s.veg"
    p.write_text(
        "*VERTICES\n4 3 0 0\n1 0 0 0\n2 1 0 0\n3 0 1 0\n4 0 0 1\n*ELEMENTS\nTET\n1 4 0\n1 1 2 3 4\n"
    )
    mesh = read_mesh(p)
    assert mesh.index_base == 1 and mesh.from_file_nodes([4]).tolist() == [3]


def test_index_base_is_checked() -> None:
    beam = box_beam(size=(1, 1, 1), resolution=(1, 1, 1))
    assert TetMesh(beam.X, beam.tets).index_base == 0
    for bad in (-1, 1.5, True):
        with pytest.raises(Exception, match="index_base must be"):
            TetMesh(beam.X, beam.tets, index_base=bad)


def test_a_scene_on_a_one_based_mesh_takes_its_node_ids(one_based) -> None:
    """The audit's case: ``nodes = [28]`` was refused as outside [0, 27]."""
    from nnwarp.fem.loads import PointForces
    from nnwarp.scene import Scene, scene_setup

    scene = one_based.parent / "s.toml"
    scene.write_text(
        f'[mesh]\npath = "{one_based.name}"\nanchors = "x < -2.9"\n'
        '[[forces]]\ntype = "point"\nnodes = [28]\nforce = [0, -1, 0]\n'
        '[[constraints]]\nnodes = [5]\ncomponents = "z"\n'
    )
    setup = scene_setup(Scene.from_toml(scene))
    point = next(f for f in setup.loads if isinstance(f, PointForces))
    assert np.asarray(point.nodes).tolist() == [27]  # the file's node 28, at x = 3
    assert setup.mesh.X[27].tolist() == [3.0, 0.5, 0.5]
    assert 3 * 4 + 2 in np.asarray(setup.body.fixed_dofs).tolist()  # node 5, z
    scene.write_text(scene.read_text().replace("nodes = [28]", "nodes = [0]"))
    with pytest.raises(
        ParameterError,
        match=r"s.toml: \[\[forces\]\] #1 \(point\) nodes: node 0 is outside \[1, 28\]",
    ):
        scene_setup(Scene.from_toml(scene))
    # a point load by near and k names its entry and the file too (it said "k must be
    # in [1, 27], got 100")
    scene.write_text(scene.read_text().replace("nodes = [0]", "near = [3, 0.5, 0.5]\nk = 100"))
    with pytest.raises(
        ParameterError, match=r"s.toml: \[\[forces\]\] #1 \(point\) k must be in \[1, 27\]"
    ):
        scene_setup(Scene.from_toml(scene))
