"""Property-based tests of the readers and writers (hypothesis).

1. Whatever bytes a file holds, every reader either returns or raises an `NNWarpError`
   subclass naming the file: never an IndexError or ValueError from numpy or meshio
   internals, never ``SystemExit`` (meshio exits when no reader accepts a file), never
   a hang (each read runs under a deadline). Inputs are random bytes, random text from
   the formats' alphabets, and random mutations (truncation, flipped bytes, inserted or
   deleted runs) of small valid files, which reach far deeper into the parsers.
2. Random valid meshes (Delaunay tets of random points, any scale and offset) round-trip
   exactly through `write_mesh` / `read_mesh` in every writable format.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from pathlib import Path

import meshio
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.spatial import Delaunay

from nnwarp.data.dataset import encode_shard, read_shard
from nnwarp.errors import NNWarpError
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.io import drop_unused_nodes, read_anchor_dofs, read_domains, read_mesh, write_mesh
from nnwarp.mesh.tetmesh import TetMesh, signed_volumes
from nnwarp.mesh.tetrahedralize import read_surface
from nnwarp.nn.mlp import MLP
from nnwarp.nn.netfile import load_net, save_net
from nnwarp.sim.recording import write_surface_obj
from timeouts import deadline

FUZZ = settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


def _net() -> MLP:
    rng = np.random.default_rng(0)
    return MLP(
        weights=(rng.normal(size=(4, 7)), rng.normal(size=(3, 4))),
        biases=(np.zeros(4), np.zeros(3)),
        x_mean=np.zeros(7),
        x_std=np.ones(7),
        y_mean=np.zeros(3),
        y_std=np.ones(3),
        metadata={"material": "neo-hookean"},
    )


def _shard_bytes() -> bytes:
    i32 = np.int32
    return encode_shard(
        {
            "features": np.ones((3, 7)),
            "targets": np.ones((3, 3)),
            "field": np.zeros(3, i32),
            "pose": np.arange(3, dtype=i32),
            "node": np.arange(3, dtype=i32),
            "pose_field": np.zeros(1, i32),
            "pose_index": np.zeros(1, i32),
            "pose_magnitude": np.ones(1),
            "pose_newton_iterations": np.ones(1, i32),
        }
    )


@pytest.fixture(scope="module")
def seeds(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    """Valid small files of every format, keyed by file name (the suffix picks the reader)."""
    d = tmp_path_factory.mktemp("seeds")
    mesh = box_beam(size=(1.0, 1.0, 1.0), resolution=(1, 1, 1))
    for suffix in (".node", ".msh", ".vtu", ".vtk"):
        write_mesh(mesh, d / f"m{suffix}")
    cells = [("tetra", np.asarray(mesh.tets))]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        meshio.write(d / "m.mesh", meshio.Mesh(mesh.X, cells))
        meshio.write(d / "a.vtu", meshio.Mesh(mesh.X, cells), binary=False)
        meshio.write(d / "a.msh", meshio.Mesh(mesh.X, cells), file_format="gmsh22", binary=False)
        tris = [("triangle", np.asarray(mesh.boundary_faces))]
        for suffix in ("off", "stl", "ply"):
            meshio.write(d / f"s.{suffix}", meshio.Mesh(mesh.X, tris))
    write_surface_obj(d / "s.obj", mesh)
    veg = [f"*VERTICES\n{mesh.n_nodes} 3 0 0\n"]
    veg += [f"{i + 1} {x:.17g} {y:.17g} {z:.17g}\n" for i, (x, y, z) in enumerate(mesh.X)]
    veg += [f"*ELEMENTS\nTET\n{mesh.n_tets} 4 0\n"]
    veg += [f"{i + 1} " + " ".join(str(j + 1) for j in t) + "\n" for i, t in enumerate(mesh.tets)]
    save_net(d / "net.npz", _net())
    out = {
        "mesh.node": (d / "m.node").read_bytes(),
        "mesh.ele": (d / "m.ele").read_bytes(),
        "mesh.veg": "".join(veg).encode(),
        "mesh.msh": (d / "m.msh").read_bytes(),
        "ascii.msh": (d / "a.msh").read_bytes(),
        "mesh.mesh": (d / "m.mesh").read_bytes(),
        "mesh.vtu": (d / "m.vtu").read_bytes(),
        "ascii.vtu": (d / "a.vtu").read_bytes(),
        "mesh.vtk": (d / "m.vtk").read_bytes(),
        "surface.obj": (d / "s.obj").read_bytes(),
        "surface.off": (d / "s.off").read_bytes(),
        "surface.stl": (d / "s.stl").read_bytes(),
        "surface.ply": (d / "s.ply").read_bytes(),
        "a.constraint.txt": b"6\n0\n1\n2\n3\n4\n5\n",
        "d.domains.txt": b"2\n6\n0\n0\n0\n1\n1\n1\n",
        "net.npz": (d / "net.npz").read_bytes(),
        "shard.npz": _shard_bytes(),
    }
    return out


def _reader(name: str) -> Callable[[Path], object]:
    if name.endswith(".constraint.txt"):
        return read_anchor_dofs
    if name.endswith(".domains.txt"):
        return read_domains
    if name == "net.npz":
        return load_net
    if name == "shard.npz":
        return read_shard
    if name.startswith("surface."):
        return read_surface
    return read_mesh


NAMES = [
    "mesh.node",
    "mesh.ele",
    "mesh.veg",
    "mesh.msh",
    "ascii.msh",
    "mesh.mesh",
    "mesh.vtu",
    "ascii.vtu",
    "mesh.vtk",
    "surface.obj",
    "surface.off",
    "surface.stl",
    "surface.ply",
    "a.constraint.txt",
    "d.domains.txt",
    "net.npz",
    "shard.npz",
]


def _read_or_nnwarp_error(folder: Path, name: str, data: bytes, seeds: dict[str, bytes]) -> None:
    """Write ``data`` as ``name`` in folder (with a valid TetGen partner) and read it."""
    path = folder / name
    path.write_bytes(data)
    if name == "mesh.node":
        (folder / "mesh.ele").write_bytes(seeds["mesh.ele"])
    elif name == "mesh.ele":
        (folder / "mesh.node").write_bytes(seeds["mesh.node"])
    with deadline(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            _reader(name)(path)
        except NNWarpError as exc:
            # The message names the file (TetGen errors may name the partner file).
            assert str(folder) in str(exc), exc


ALPHABETS = {
    "digits": b"0123456789 -+.e\n",
    "tokens": b'0123456789 .-\n#*$TETVERTICESLMNbdfvOFplyhamrx<>/="',
}


@pytest.mark.parametrize("name", NAMES)
@FUZZ
@given(
    raw=st.one_of(
        st.binary(max_size=400),
        st.sampled_from(sorted(ALPHABETS)).flatmap(
            lambda k: st.lists(st.sampled_from(list(ALPHABETS[k])), max_size=300).map(bytes)
        ),
    )
)
def test_random_bytes_raise_only_nnwarp_errors(
    name: str, raw: bytes, seeds: dict[str, bytes], tmp_path_factory: pytest.TempPathFactory
) -> None:
    _read_or_nnwarp_error(tmp_path_factory.mktemp("raw"), name, raw, seeds)


@st.composite
def mutations(draw: st.DrawFn, seed: bytes) -> bytes:
    """``seed`` with 1 to 4 random edits: truncate, flip, insert digits, delete a run."""
    b = bytearray(seed)
    for _ in range(draw(st.integers(1, 4))):
        if not b:
            break
        i = draw(st.integers(0, len(b) - 1))
        kind = draw(st.sampled_from(["truncate", "flip", "insert", "delete", "digit"]))
        if kind == "truncate":
            del b[i:]
        elif kind == "flip":
            b[i] ^= draw(st.integers(1, 255))
        elif kind == "insert":
            b[i:i] = draw(st.lists(st.sampled_from(list(b"0123456789-. \n")), max_size=6))
        elif kind == "delete":
            del b[i : i + draw(st.integers(1, 24))]
        else:
            b[i] = draw(st.sampled_from(list(b"0123456789-.e ")))
    return bytes(b)


@pytest.mark.parametrize("name", NAMES)
@FUZZ
@given(data=st.data())
def test_mutated_valid_files_raise_only_nnwarp_errors(
    name: str,
    data: st.DataObject,
    seeds: dict[str, bytes],
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    mutated = data.draw(mutations(seeds[name]))
    _read_or_nnwarp_error(tmp_path_factory.mktemp("mut"), name, mutated, seeds)


def test_seed_files_are_valid(seeds: dict[str, bytes], tmp_path: Path) -> None:
    """The mutation seeds themselves read (so mutations start from real files)."""
    for name in NAMES:
        (tmp_path / name).write_bytes(seeds[name])
    (tmp_path / "mesh.ele").write_bytes(seeds["mesh.ele"])
    (tmp_path / "mesh.node").write_bytes(seeds["mesh.node"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name in NAMES:
            _reader(name)(tmp_path / name)


# --------------------------------------------------------------------------------------
# round trips of random valid meshes
# --------------------------------------------------------------------------------------


@st.composite
def random_meshes(draw: st.DrawFn) -> TetMesh:
    """Delaunay tets of 5..40 random points, then scaled and shifted; slivers removed
    (a Delaunay of the shifted points themselves can overlap: TetMesh refuses it)."""
    n = draw(st.integers(5, 40))
    seed = draw(st.integers(0, 2**32 - 1))
    scale = draw(st.floats(1e-3, 1e3))
    offset = draw(st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3))
    rng = np.random.default_rng(seed)
    unit = rng.uniform(-1.0, 1.0, size=(n, 3))
    try:  # on the unit points: qhull on a spread of 1e-3 about 1e3 can fold tets
        tets = Delaunay(unit).simplices.astype(np.int64)
    except Exception:  # qhull: degenerate point set
        assume(False)
    X = unit * scale + np.asarray(offset)
    vol = signed_volumes(X, tets)
    keep = np.abs(vol) > 1e-6 * np.abs(vol).max()
    assume(keep.sum() >= 1)
    tets = tets[keep]
    neg = vol[keep] < 0
    tets[neg, 2], tets[neg, 3] = tets[neg, 3].copy(), tets[neg, 2].copy()
    X, tets, _ = drop_unused_nodes(X, tets)
    return TetMesh(X, tets, name="random")


@pytest.mark.parametrize("suffix", [".node", ".vtu", ".vtk", ".msh"])
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mesh=random_meshes())
def test_random_meshes_round_trip(
    suffix: str, mesh: TetMesh, tmp_path_factory: pytest.TempPathFactory
) -> None:
    path = tmp_path_factory.mktemp("rt") / f"random{suffix}"
    write_mesh(mesh, path, point_data={"id": np.arange(mesh.n_nodes, dtype=np.float64)})
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a valid mesh reads back without any warning
        back = read_mesh(path)
    np.testing.assert_array_equal(back.X, mesh.X)
    np.testing.assert_array_equal(back.tets, mesh.tets)
    assert back.volume == pytest.approx(mesh.volume, rel=1e-12)
