"""Bad input: every malformed file, parameter or force gets a specific nnwarp error.

The corpus under ``tests/fixtures/bad/`` holds small hand-written files (truncated or
garbled meshes, wrong index base, out-of-range indices, duplicate nodes, inverted and
zero-volume tets, open and non-manifold surfaces, bad anchor and domain files). Each is
read by the reader it is for and must raise the expected `NNWarpError` subclass with a
message naming the file and the line, element, node or parameter. The programmatic cases
cover what is not a file: anchors, forces, material parameters, net and shard files.
Every case runs under a deadline, so a reader that loops forever fails instead of hanging.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from nnwarp.data.dataset import encode_shard, read_shard
from nnwarp.errors import (
    DatasetError,
    MeshError,
    MeshFileError,
    NetFileError,
    NNWarpError,
    ParameterError,
)
from nnwarp.fem.assembly import ElasticBody
from nnwarp.fem.materials import LinearElastic, NeoHookean, lame_parameters
from nnwarp.mesh.anchors import anchors_in_plane, anchors_where
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.io import read_anchor_dofs, read_domains, read_mesh
from nnwarp.mesh.tetrahedralize import read_surface, tetrahedralize_surface
from nnwarp.nn.mlp import MLP
from nnwarp.nn.netfile import load_net, save_net
from nnwarp.sim.full import solve_static
from nnwarp.sim.linear import LinearSimulator
from nnwarp.sim.nnwarp import NNWarpSimulator
from timeouts import deadline

BAD = Path(__file__).parent / "fixtures" / "bad"


READERS: dict[str, Callable[[Path], object]] = {
    "mesh": read_mesh,
    "surface": read_surface,
    "tetrahedralize": tetrahedralize_surface,
    "anchors": read_anchor_dofs,
    "domains": read_domains,
}

# (file, reader, error type, regex the message must match). TetGen cases name the
# .node file; the .ele of the same stem belongs to the case.
FILE_CASES: list[tuple[str, str, type[NNWarpError], str]] = [
    # TetGen .node / .ele
    (
        "truncated_node.node",
        "mesh",
        MeshFileError,
        r"truncated_node\.node, line 5: file ends after 3 of 5 node",
    ),
    (
        "truncated_ele.node",
        "mesh",
        MeshFileError,
        r"truncated_ele\.ele, line 4: file ends after 2 of 3 tet",
    ),
    (
        "garbled.node",
        "mesh",
        MeshFileError,
        r"garbled\.node, line 4: node value '1\.0\.0' is not a number",
    ),
    ("flat.node", "mesh", MeshFileError, r"flat\.node, line 1: dimension is 2"),
    (
        "wrong_base.node",
        "mesh",
        MeshFileError,
        r"wrong_base\.ele, line 4: .* outside \[0, 4\].*wrong index base",
    ),
    (
        "out_of_range.node",
        "mesh",
        MeshFileError,
        r"out_of_range\.ele, line 3: tet node indices \[1, 4, 2, 17\] outside \[0, 4\]",
    ),
    (
        "duplicate_nodes.node",
        "mesh",
        MeshError,
        r"duplicate_nodes.*tet 1 .*uses nodes 3 and 5, which are duplicates at the same position",
    ),
    (
        "inverted.node",
        "mesh",
        MeshError,
        r"inverted.*tets 0 and 1 overlap across their shared face \[0, 1, 2\]",
    ),
    (
        "zero_volume.node",
        "mesh",
        MeshError,
        r"zero_volume.*tet 1 \(nodes \[0, 1, 2, 4\]\) has zero volume",
    ),
    (
        "repeated_node.node",
        "mesh",
        MeshError,
        r"repeated_node.*tet 1 repeats a node: \[1, 4, 4, 3\]",
    ),
    # Vega .veg
    (
        "truncated.veg",
        "mesh",
        MeshFileError,
        r"truncated\.veg, line 12: file ends after 1 of 2 element",
    ),
    ("no_elements.veg", "mesh", MeshFileError, r"no_elements\.veg: no \*ELEMENTS section"),
    (
        "out_of_range.veg",
        "mesh",
        MeshFileError,
        r"out_of_range\.veg, line 12: tet node indices \[2, 6, 3, 4\] outside \[1, 5\]",
    ),
    (
        "garbled.veg",
        "mesh",
        MeshFileError,
        r"garbled\.veg, line 4: vertex value 'zero' is not a number",
    ),
    # meshio formats
    ("truncated.msh", "mesh", MeshFileError, r"truncated\.msh: meshio cannot read it"),
    (
        "out_of_range.msh",
        "mesh",
        MeshFileError,
        r"out_of_range\.msh: meshio cannot read it.*index 8 is out of bounds",
    ),
    (
        "no_tets.msh",
        "mesh",
        MeshFileError,
        r"no_tets\.msh: no tetrahedra in file \(cell types: triangle\)",
    ),
    ("garbled.msh", "mesh", MeshFileError, r"garbled\.msh: meshio cannot read it"),
    ("garbled.mesh", "mesh", MeshFileError, r"garbled\.mesh: meshio cannot read it"),
    ("truncated.vtu", "mesh", MeshFileError, r"truncated\.vtu: meshio cannot read it"),
    # surfaces
    (
        "open.obj",
        "tetrahedralize",
        MeshError,
        r"open: edge \(\d, \d\) .* is a boundary edge \(the surface is not closed\)",
    ),
    (
        "nonmanifold.obj",
        "tetrahedralize",
        MeshError,
        r"nonmanifold: edge \(\d, \d\) from .* is shared by 4 triangles \(not edge-manifold\)",
    ),
    (
        "out_of_range.obj",
        "surface",
        MeshFileError,
        r"out_of_range\.obj: line 8: face vertex index 9 outside \[1, 4\]",
    ),
    ("truncated.obj", "surface", MeshFileError, r"truncated\.obj: line 3: vertex has 2 coord"),
    ("no_faces.obj", "surface", MeshFileError, r"no_faces\.obj: no triangles in file"),
    (
        "truncated.ply",
        "surface",
        MeshFileError,
        r"truncated\.ply: PLY header has no 'end_header' line",
    ),
    (
        "truncated.off",
        "surface",
        MeshFileError,
        r"truncated\.off: OFF file has no vertex/face count line",
    ),
    # anchor (constraint) and domain files
    (
        "truncated.constraint.txt",
        "anchors",
        MeshFileError,
        r"truncated\.constraint\.txt, line 3: expected 4 DOF index lines, found 2",
    ),
    (
        "garbled.constraint.txt",
        "anchors",
        MeshFileError,
        r"garbled\.constraint\.txt, line 4: DOF index value 'x2'",
    ),
    (
        "negative.constraint.txt",
        "anchors",
        MeshFileError,
        r"negative\.constraint\.txt, line 4: negative DOF index -2",
    ),
    (
        "label_range.domains.txt",
        "domains",
        MeshFileError,
        r"label_range\.domains\.txt, line 5: domain label 5 is outside \[0, 1\]",
    ),
    (
        "truncated.domains.txt",
        "domains",
        MeshFileError,
        r"truncated\.domains\.txt, line 5: expected 4 domain label lines, found 3",
    ),
]


@pytest.mark.parametrize(
    ("name", "reader", "error", "match"), FILE_CASES, ids=[c[0] for c in FILE_CASES]
)
def test_bad_file(name: str, reader: str, error: type[NNWarpError], match: str) -> None:
    path = BAD / name
    assert path.is_file()
    with deadline(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # e.g. the reorientation warning before a fold
        with pytest.raises(error, match=match) as info:
            READERS[reader](path)
    if isinstance(info.value, MeshFileError):
        assert info.value.path is not None


def test_every_corpus_file_is_a_case() -> None:
    """A file added to the corpus without an expectation is a mistake."""
    named = {c[0] for c in FILE_CASES} | {"seam.node"}
    stems = {Path(n).stem for n in named if n.endswith(".node")}
    for path in BAD.iterdir():
        if path.suffix == ".ele":
            assert path.stem in stems, path
        else:
            assert path.name in named, path


def test_line_numbers_are_reported() -> None:
    with pytest.raises(MeshFileError) as info:
        read_mesh(BAD / "garbled.node")
    assert info.value.line == 4


def test_duplicates_not_sharing_a_tet_warn() -> None:
    """Coincident nodes in different tets leave a seam: accepted, with a warning."""
    with pytest.warns(UserWarning, match=r"seam: 1 node\(s\) duplicate .* nodes 3 and 5"):
        mesh = read_mesh(BAD / "seam.node")
    assert mesh.n_nodes == 6


def test_consistently_inverted_file_is_reoriented() -> None:
    """A file that lists every tet in the opposite order is a convention, not a fold."""
    X = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1.0]])
    from nnwarp.mesh.tetmesh import TetMesh

    with pytest.warns(UserWarning, match="2 inverted tet"):
        m = TetMesh(X, np.array([[0, 2, 1, 3], [1, 2, 4, 3]]))
    assert (m.volumes > 0).all()


# --------------------------------------------------------------------------------------
# programmatic cases: anchors, forces, materials, net files, shards
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cube():
    mesh = box_beam(size=(2.0, 1.0, 1.0), resolution=(2, 1, 1))
    return mesh, anchors_where(mesh, "x < -0.9")


def zero_net(material: str | None = "neo-hookean") -> MLP:
    sizes = (7, 4, 3)
    return MLP(
        weights=tuple(np.zeros((o, i)) for i, o in zip(sizes[:-1], sizes[1:], strict=True)),
        biases=(np.zeros(4), np.zeros(3)),
        x_mean=np.zeros(7),
        x_std=np.ones(7),
        y_mean=np.zeros(3),
        y_std=np.ones(3),
        metadata={} if material is None else {"material": material},
    )


def test_no_anchors(cube) -> None:
    mesh, _ = cube
    with pytest.raises(ParameterError, match=r"no anchors: condition 'x > 100' selects no node"):
        anchors_where(mesh, "x > 100")
    with pytest.raises(ParameterError, match=r"no anchors: plane x = 7"):
        anchors_in_plane(mesh, "x", 7.0)
    with pytest.raises(ParameterError, match="anchor set is empty"):
        NNWarpSimulator(mesh, np.array([], dtype=np.int64), zero_net())


def test_anchors_on_every_node(cube) -> None:
    mesh, _ = cube
    with pytest.raises(ParameterError, match=rf"selects all {mesh.n_nodes} nodes"):
        anchors_where(mesh, "x > -100")
    with pytest.raises(ParameterError, match="every node is anchored"):
        LinearSimulator(mesh, np.arange(mesh.n_nodes))


def test_anchor_out_of_range(cube) -> None:
    mesh, _ = cube
    n = mesh.n_nodes
    with pytest.raises(ParameterError, match=rf"anchor node {n} is out of range \[0, {n - 1}\]"):
        LinearSimulator(mesh, np.array([0, mesh.n_nodes]))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_forces(cube, bad: float) -> None:
    mesh, anchors = cube
    f = np.zeros((mesh.n_nodes, 3))
    f[5, 1] = bad
    lin = LinearSimulator(mesh, anchors)
    with pytest.raises(ParameterError, match=r"force on node 5 is not finite"):
        lin.step(lin.init_state(), f)
    body = ElasticBody(mesh, NeoHookean.from_young_poisson(1e4, 0.3), anchors, 1.0)
    with pytest.raises(ParameterError, match=r"force on node 5 is not finite"):
        solve_static(body, f)
    nn = NNWarpSimulator(mesh, anchors, zero_net())
    with pytest.raises(ParameterError, match=r"force on node 5 is not finite"):
        nn.step(nn.init_state(), f)


def test_forces_of_wrong_shape(cube) -> None:
    mesh, anchors = cube
    lin = LinearSimulator(mesh, anchors)
    with pytest.raises(ParameterError, match=rf"forces must have shape \({mesh.n_nodes}, 3\)"):
        lin.step(lin.init_state(), np.zeros((mesh.n_nodes, 2)))


@pytest.mark.parametrize(
    ("E", "nu", "match"),
    [
        (0.0, 0.3, r"E \(Young's modulus\) must be > 0, got 0\.0"),
        (-1e4, 0.3, r"E \(Young's modulus\) must be > 0, got -10000"),
        (np.nan, 0.3, r"E \(Young's modulus\) must be finite"),
        (1e308, 0.3, r"E \(Young's modulus\) must be at most 1e\+30 Pa .*, got 1e\+308"),
        (1e4, 0.5, r"nu \(Poisson's ratio\) must lie in \(-1, 0\.5\), got 0\.5"),
        (1e4, 0.7, r"nu \(Poisson's ratio\) must lie in \(-1, 0\.5\), got 0\.7"),
        (1e4, -1.0, r"nu \(Poisson's ratio\) must lie in \(-1, 0\.5\), got -1\.0"),
        (1e4, np.inf, r"nu \(Poisson's ratio\) must be finite"),
    ],
)
def test_bad_material_parameters(cube, E: float, nu: float, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        lame_parameters(E, nu)
    with pytest.raises(ParameterError, match=match):
        LinearElastic.from_young_poisson(E, nu)
    with pytest.raises(ParameterError, match=match):
        LinearSimulator(*cube, young=E, poisson=nu)


def test_bad_extrapolation_policy(cube) -> None:
    with pytest.raises(ParameterError, match=r"on_extrapolation must be one of .*'ignore'"):
        NNWarpSimulator(*cube, zero_net(), on_extrapolation="ignore")


def test_net_of_another_material(tmp_path: Path) -> None:
    path = save_net(tmp_path / "stvk.npz", zero_net("stvk"))
    with pytest.raises(
        NetFileError, match=r"stvk\.npz: network is for material 'stvk', not 'neo-hookean'"
    ):
        load_net(path, expect_material="neo-hookean")
    bare = save_net(tmp_path / "bare.npz", zero_net(None))
    with pytest.raises(NetFileError, match=r"bare\.npz: metadata names no material"):
        load_net(bare, expect_material="neo-hookean")


@pytest.mark.parametrize("where", [0.05, 0.5, 0.95])
def test_corrupt_net_file(tmp_path: Path, where: float) -> None:
    """One flipped byte anywhere: a named NetFileError (or, in padding, a valid net)."""
    path = save_net(tmp_path / "net.npz", zero_net())
    data = bytearray(path.read_bytes())
    data[int(where * len(data))] ^= 0xFF
    path.write_bytes(bytes(data))
    with deadline():
        try:
            load_net(path)
        except NetFileError as exc:
            assert str(exc).startswith(str(path))


def _shard() -> dict[str, np.ndarray]:
    return {
        "features": np.zeros((2, 7)),
        "targets": np.zeros((2, 3)),
        "field": np.zeros(2, dtype=np.int32),
        "pose": np.arange(2, dtype=np.int32),
        "node": np.arange(2, dtype=np.int32),
        "pose_field": np.zeros(1, dtype=np.int32),
        "pose_index": np.zeros(1, dtype=np.int32),
        "pose_magnitude": np.ones(1),
        "pose_newton_iterations": np.ones(1, dtype=np.int32),
    }


@pytest.mark.parametrize("keep", [0.3, 0.8, 0.99])
def test_truncated_shard(tmp_path: Path, keep: float) -> None:
    data = encode_shard(_shard())
    path = tmp_path / "shard_00000.npz"
    path.write_bytes(data[: int(keep * len(data))])
    with pytest.raises(DatasetError, match=r"shard_00000\.npz: "):
        read_shard(path)


def test_shard_with_wrong_dtype_or_values(tmp_path: Path) -> None:
    arrays = _shard()
    path = tmp_path / "s.npz"
    np.savez(path, **{**arrays, "features": np.full((2, 7), "x")})
    with pytest.raises(
        DatasetError, match=r"s\.npz: array 'features' has dtype <U1, expected float32"
    ):
        read_shard(path)
    path.write_bytes(encode_shard({**arrays, "targets": np.full((2, 3), np.nan)}))
    with pytest.raises(DatasetError, match=r"s\.npz: non-finite features or targets"):
        read_shard(path)
    np.savez(path, **{k: v for k, v in arrays.items() if k != "node"})
    with pytest.raises(DatasetError, match=r"s\.npz: shard lacks array 'node'"):
        read_shard(path)
