"""A mesh and its anchors from a name: a mesh file with its anchor file, or a generated
beam shape built like the training beam. What the command line's ``MESH`` argument, a
scene's ``[mesh]`` table and the benchmarks mean by a mesh.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.mesh.anchors import anchors_from_file, anchors_where, constraints_from_file
from nnwarp.mesh.generate import BEAM_KINDS, beam_shape
from nnwarp.mesh.io import on_disk, read_mesh
from nnwarp.mesh.shipped import find_mesh, present
from nnwarp.mesh.tetmesh import TetMesh

__all__ = ["beam_like", "load_constrained", "load_mesh"]


def beam_like(
    kind: str, resolution: tuple[int, int, int], split: str = "kuhn"
) -> tuple[TetMesh, np.ndarray]:
    """A `beam_shape` made to look like the training beam: length 6 along x, anchored at
    its max-x face.

    The generators anchor their beams at min x; a half turn about y, (x, y, z) ->
    (-x, y, -z), moves that face to +x without inverting any tet.

    Parameters
    ----------
    kind : a `nnwarp.mesh.generate.BEAM_KINDS` name.
    resolution : (3,) stem cells along x, y, z.
    split : how a grid cell is cut into tets (`nnwarp.mesh.generate.SPLITS`).

    Returns
    -------
    mesh, anchors (k,).
    """
    base = beam_shape(kind, resolution=resolution, size=(6.0, 1.0, 1.0), split=split)
    X = base.X * np.array([-1.0, 1.0, -1.0])
    mesh = TetMesh(X, base.tets, name=f"{kind} {resolution[0]}x{resolution[1]}x{resolution[2]}")
    top = float(X[:, 0].max())
    return mesh, anchors_where(mesh, f"x > {top - 1e-6}")


def load_mesh(
    spec: str,
    anchors: str | None = None,
    resolution: tuple[int, int, int] = (24, 4, 4),
    split: str = "kuhn",
) -> tuple[TetMesh, np.ndarray]:
    """A mesh and its anchors from a command-line spec.

    Parameters
    ----------
    spec : a tet mesh path (e.g. the authors' ``.../dummybar.1``), a shipped mesh's name
        (``"nnwarp-authors/dummybar.1"``, ``"nnwarp-authors/dragon.1"``:
        `nnwarp.mesh.shipped`), ``"beam"`` (the box training beam), or a
        `nnwarp.mesh.generate.BEAM_KINDS` name; beams are built like the training beam,
        [-3,3] x [-0.5,0.5]^2, anchored at the x = +3 end (`beam_like`).
    anchors : an anchor DOF file's path (authors' format) or a predicate like
        ``"x > 2.9"``; default the ``<mesh>.constraint.txt`` beside a mesh file, or the +x
        end of a beam. Where the anchor file is named otherwise, give it: the shipped
        dragon's is ``dragon3.1.constraint.txt`` (path from
        `nnwarp.mesh.shipped.mesh_path`; example below).
        A file's node with only some DOFs listed is anchored whole, with a warning
        (`load_constrained` keeps them per component).
    resolution : (3,) stem cells of a generated beam.
    split : how a generated beam's grid cells are cut (`nnwarp.mesh.generate.SPLITS`).

    Returns
    -------
    mesh, anchors (k,).

    Examples
    --------
    >>> from nnwarp.mesh.shipped import mesh_path
    >>> mesh, anchors = load_mesh(
    ...     "nnwarp-authors/dragon.1",
    ...     anchors=str(mesh_path("nnwarp-authors/dragon3.1.constraint.txt")),
    ... )
    >>> mesh, anchors = load_mesh("nnwarp-authors/dummybar.1")  # its .constraint.txt beside it
    >>> mesh, anchors = load_mesh("beam", anchors="x > 2.9")
    """
    mesh, nodes, source = _mesh_and_anchors(spec, anchors, resolution, split)
    if source is not None:
        nodes = anchors_from_file(source, mesh)
    return mesh, nodes


def load_constrained(
    spec: str,
    anchors: str | None = None,
    resolution: tuple[int, int, int] = (24, 4, 4),
    split: str = "kuhn",
) -> tuple[TetMesh, np.ndarray, np.ndarray]:
    """A mesh, its anchors and its per-component constraints from a command-line spec
    (as `load_mesh`): an anchor DOF file's nodes with all three DOFs listed are anchors,
    the others are held in the listed components only.

    Returns
    -------
    mesh, anchors (k,), fixed_dofs (j,) sorted DOFs ``3 * node + component`` of the
    partially fixed nodes (none for a predicate or a generated beam).
    """
    mesh, nodes, source = _mesh_and_anchors(spec, anchors, resolution, split)
    if source is not None:
        return (mesh, *constraints_from_file(source, mesh))
    return mesh, nodes, np.zeros(0, dtype=np.int64)


def anchor_file_beside(spec: str) -> Path:
    """Where a mesh file's ``<mesh>.constraint.txt`` lies: beside it, named after a TetGen
    pair's basename (``bar.1.node`` has ``bar.1.constraint.txt``: it was looked for as
    ``bar.1.node.constraint.txt``) and after a compressed file's plain name. Its ``.gz``
    twin alone is read as the file (`nnwarp.mesh.io.on_disk`); the path may not exist."""
    p = Path(spec)
    if p.suffix.lower() == ".gz":
        p = p.with_suffix("")
    if p.suffix.lower() in (".node", ".ele"):
        p = p.with_suffix("")
    return p.with_name(p.name + ".constraint.txt")


def anchor_file_of(spec: str) -> Path | None:
    """The `anchor_file_beside` a mesh file where it (or its ``.gz`` twin) is a file, else
    None."""
    beside = anchor_file_beside(spec)
    return beside if on_disk(beside).is_file() else None


def mesh_file(spec: str, name: str | None = None) -> str:
    """A mesh path as given where a file is there, else the shipped mesh of that name
    (``name``, default ``spec``: e.g. ``nnwarp-authors/dummybar.1``), else ``spec``
    (whose reading then names it)."""
    if present(Path(spec)):
        return spec
    shipped = find_mesh(spec if name is None else name)
    return spec if shipped is None else str(shipped)


def _mesh_and_anchors(
    spec: str, anchors: str | None, resolution: tuple[int, int, int], split: str = "kuhn"
) -> tuple[TetMesh, np.ndarray | None, str | None]:
    """The mesh, and either its anchor nodes or the anchor DOF file to read them from."""
    kind = "box" if spec == "beam" else spec
    if kind in BEAM_KINDS:
        mesh, nodes = beam_like(kind, tuple(resolution), split)  # (checked there: int()
        # here made a resolution of 24.7 cells a 24-cell beam, unsaid)
        mesh = TetMesh(mesh.X, mesh.tets, name=spec)
    else:
        spec = mesh_file(spec)
        mesh = read_mesh(spec)
        nodes = None
        if anchors is None:
            guess = anchor_file_beside(spec)
            if not on_disk(guess).is_file():
                raise ParameterError(f"{spec}: no anchors given and no {guess.name} beside it")
            anchors = str(guess)
    if anchors is None:
        return mesh, nodes, None
    if isinstance(anchors, os.PathLike):  # a path, found or not (it was taken for a
        anchors = os.fspath(anchors)  # predicate and called: a TypeError)
    if on_disk(anchors).is_file():
        return mesh, None, anchors
    return mesh, anchors_where(mesh, anchors), None
