"""Choosing anchor (fixed) nodes of a mesh, and per-component constraints.

Every ``anchors_*`` function returns sorted unique int64 node indices and raises
`ParameterError` if the selection is empty or covers every node (nothing would move).
Per-component constraints are DOF indices ``3 * node + component`` (component 0, 1, 2
for x, y, z): `constraint_nodes` chooses nodes (all of them allowed: plane strain fixes
u_z everywhere), `component_dofs` turns nodes and ``"xz"``-style components into DOFs,
and `constraints_from_file` reads an authors' DOF file as whole anchors plus DOFs.
"""

from __future__ import annotations

import operator
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.mesh.io import anchor_nodes_from_dofs, read_anchor_dofs
from nnwarp.mesh.tetmesh import TetMesh

_OPS: dict[str, Callable[[Any, Any], Any]] = {
    "<=": operator.le,
    ">=": operator.ge,
    "<": operator.lt,
    ">": operator.gt,
}
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_CLAUSE = re.compile(rf"^\s*([xyzr])\s*(<=|>=|<|>)\s*({_NUMBER})\s*$")
_AXES = {"x": 0, "y": 1, "z": 2}
_RADIUS = 3  # the clause variable r: distance from the z axis
_EXTENSION = re.compile(r"\.[A-Za-z]\w*$")  # "dragon3.1.constraint.txt", not "x < 2.9"


def _all_dropped(path: object, listed: int, what: str, mesh: TetMesh) -> str:
    """The error of an anchor file all of whose entries are of dropped nodes."""
    return (
        f"no anchors: every {what} anchor file {path} lists ({listed}) is of a node that"
        f" belongs to no tet of {mesh.name}, dropped when the mesh was read"
    )


def _finish(nodes: np.ndarray, n_nodes: int, what: str) -> np.ndarray:
    nodes = np.unique(np.asarray(nodes, dtype=np.int64))
    if nodes.size == 0:
        raise ParameterError(f"no anchors: {what} selects no node")
    if nodes.size >= n_nodes:
        raise ParameterError(f"{what} selects all {n_nodes} nodes; nothing would be free")
    return nodes


def parse_predicate(text: str) -> Callable[[np.ndarray], np.ndarray]:
    """Turn ``"x < -2.9"`` (or clauses joined by ``and``) into a predicate on positions.

    Parameters
    ----------
    text : one or more clauses ``<x|y|z|r> <op> <number>`` with op one of
        ``< <= > >=``, joined by ``and``; ``r`` is the distance from the z axis,
        sqrt(x^2 + y^2) (a tube's inner wall: ``"r < 1.001"``). Nothing is evaluated as
        Python.

    Returns
    -------
    Callable taking X (n,3) and returning a (n,) bool array.

    Raises
    ------
    ParameterError
        If a clause does not parse; text that looks like a file name (a folder
        separator or an extension, and no comparison) is reported as a missing file.
    """
    if not re.search(r"[<>]", text) and (os.sep in text or "/" in text or _EXTENSION.search(text)):
        if Path(text).exists():
            raise ParameterError(f"anchor file {text}: is not a regular file")
        raise ParameterError(
            f"anchor file {text} does not exist (nor is it a condition like 'x < -2.9')"
        )
    clauses = []
    for part in re.split(r"\s+and\s+", text.strip()):
        m = _CLAUSE.match(part)
        if m is None:
            raise ParameterError(
                f"cannot parse anchor condition {part!r} in {text!r}; expected e.g."
                " 'x < -2.9' or 'x < -2.9 and y > 0' (axis x|y|z, or r the distance from"
                " the z axis; op < <= > >=; number)"
            )
        clauses.append((_AXES.get(m.group(1), _RADIUS), _OPS[m.group(2)], float(m.group(3))))

    def predicate(X: np.ndarray) -> np.ndarray:
        keep = np.ones(len(X), dtype=bool)
        for axis, op, value in clauses:
            coord = np.hypot(X[:, 0], X[:, 1]) if axis == _RADIUS else X[:, axis]
            keep &= op(coord, value)
        return keep

    return predicate


def anchors_where(mesh: TetMesh, predicate: Callable[[np.ndarray], np.ndarray] | str) -> np.ndarray:
    """Nodes whose rest position satisfies a condition.

    Parameters
    ----------
    mesh : the mesh.
    predicate : a callable mapping X (n,3) to a (n,) bool array, or a string such as
        ``"x < -2.9"`` (see `parse_predicate`).

    Returns
    -------
    (a,) sorted int64 node indices.
    """
    if not (isinstance(predicate, str) or callable(predicate)):
        raise ParameterError(
            f"anchor predicate must be a condition like 'x < -2.9' or a callable, got {predicate!r}"
        )
    fn = parse_predicate(predicate) if isinstance(predicate, str) else predicate
    mask = np.asarray(fn(np.array(mesh.X)))
    if mask.shape != (mesh.n_nodes,) or mask.dtype != bool:
        raise ParameterError(
            f"anchor predicate must return a ({mesh.n_nodes},) bool array, got"
            f" shape {mask.shape} dtype {mask.dtype}"
        )
    return _finish(np.flatnonzero(mask), mesh.n_nodes, f"condition {predicate!r}")


def constraint_nodes(
    mesh: TetMesh, predicate: Callable[[np.ndarray], np.ndarray] | str, what: str = ""
) -> np.ndarray:
    """Nodes a per-component constraint applies to: like `anchors_where`, but every node
    may be chosen (fixing one component of all nodes, as plane strain does, leaves the
    others free).

    Parameters
    ----------
    mesh : the mesh.
    predicate : a callable X (n,3) -> (n,) bool, or a string like ``"x < 1e-9"``.
    what : where the predicate comes from, for the error message (e.g. a scene table).

    Returns
    -------
    (a,) sorted int64 node indices, a >= 1.
    """
    fn = parse_predicate(predicate) if isinstance(predicate, str) else predicate
    mask = np.asarray(fn(np.array(mesh.X)))
    if mask.shape != (mesh.n_nodes,) or mask.dtype != bool:
        raise ParameterError(
            f"{what}constraint predicate must return a ({mesh.n_nodes},) bool array, got"
            f" shape {mask.shape} dtype {mask.dtype}"
        )
    nodes = np.flatnonzero(mask)
    if not nodes.size:
        lo, hi = mesh.X.min(axis=0), mesh.X.max(axis=0)
        raise ParameterError(
            f"{what}condition {predicate!r} selects no node of {mesh.name} (bounding box"
            f" {lo.round(6).tolist()} to {hi.round(6).tolist()})"
        )
    return nodes.astype(np.int64)


def parse_components(text: str, what: str = "") -> tuple[int, ...]:
    """Component indices of ``"x"``, ``"yz"``, ``"xyz"`` (each letter at most once)."""
    if not isinstance(text, str) or not text or any(c not in _AXES for c in text):
        raise ParameterError(
            f'{what}components must be letters from \'xyz\' (e.g. "x", "yz"), got {text!r}'
        )
    if len(set(text)) != len(text):
        raise ParameterError(f"{what}components {text!r} names a component twice")
    return tuple(sorted(_AXES[c] for c in text))


def component_dofs(nodes: np.ndarray, components: str | tuple[int, ...]) -> np.ndarray:
    """(a*c,) sorted DOF indices ``3 * node + component`` of nodes (a,) and components
    (``"xz"`` or indices in 0..2)."""
    comps = parse_components(components) if isinstance(components, str) else components
    if any(c not in (0, 1, 2) for c in comps):
        raise ParameterError(f"components must be in 0, 1, 2, got {comps}")
    nodes = np.asarray(nodes, dtype=np.int64).ravel()
    return np.sort((3 * nodes[:, None] + np.asarray(comps, dtype=np.int64)[None, :]).ravel())


def anchors_in_plane(mesh: TetMesh, axis: int | str, value: float, tol: float = 1e-6) -> np.ndarray:
    """Nodes within ``tol`` of the plane ``X[:, axis] == value``.

    Parameters
    ----------
    mesh : the mesh.
    axis : 0, 1, 2 or ``"x"``, ``"y"``, ``"z"``.
    value : plane position, in mesh length units.
    tol : absolute distance tolerance, >= 0.

    Returns
    -------
    (a,) sorted int64 node indices.
    """
    if isinstance(axis, str):
        if axis not in _AXES:
            raise ParameterError(f"axis must be x, y, z or 0, 1, 2, got {axis!r}")
        axis = _AXES[axis]
    if isinstance(axis, bool | np.bool_) or axis not in (0, 1, 2):  # (True == 1, but
        # X[:, True] is a mask: node ids past the mesh)
        raise ParameterError(f"axis must be x, y, z or 0, 1, 2, got {axis!r}")
    if not tol >= 0:
        raise ParameterError(f"tol must be >= 0, got {tol}")
    hit = np.flatnonzero(np.abs(mesh.X[:, axis] - value) <= tol)
    return _finish(hit, mesh.n_nodes, f"plane {'xyz'[axis]} = {value} (tol {tol})")


def anchors_nearest(mesh: TetMesh, point: np.ndarray, k: int = 1) -> np.ndarray:
    """The ``k`` nodes nearest a point.

    Parameters
    ----------
    mesh : the mesh.
    point : (3,) position.
    k : number of nodes, 1 <= k < n.

    Returns
    -------
    (k,) sorted int64 node indices.
    """
    p = np.asarray(point, dtype=np.float64)
    if p.shape != (3,) or not np.isfinite(p).all():  # (NaN: nodes 0..k-1, unsaid)
        raise ParameterError(f"point must be 3 finite numbers, got {point!r}")
    if not 1 <= k < mesh.n_nodes:
        raise ParameterError(f"k must be in [1, {mesh.n_nodes - 1}], got {k}")
    d = np.linalg.norm(mesh.X - p, axis=1)
    return _finish(np.argsort(d, kind="stable")[:k], mesh.n_nodes, f"nearest {k} to {p}")


def constraints_from_file(
    path: str | os.PathLike[str], mesh: TetMesh
) -> tuple[np.ndarray, np.ndarray]:
    """Anchors and per-component constraints from an NNWarp ``*.constraint.txt`` file.

    The file lists DOFs ``3 * node + component`` (`nnwarp.mesh.io.read_anchor_dofs`), in
    the numbering of the mesh file's nodes (from 1 for a 1-based TetGen or Vega file:
    `TetMesh.index_base`); a node with all three listed is an anchor, the DOFs of the
    others are per-component constraints (no warning: both are meant).

    Returns
    -------
    anchors : (a,) sorted node indices of the mesh with all three DOFs fixed.
    dofs : (j,) sorted DOFs of the other listed nodes, in the mesh's numbering.
    """
    dofs = np.unique(read_anchor_dofs(path).astype(np.int64))
    listed = dofs.size
    n_file, base = mesh.n_file_nodes, mesh.index_base
    lo, hi = 3 * base, 3 * (base + n_file)
    bad = dofs[(dofs < lo) | (dofs >= hi)]
    if bad.size:
        numbered = "" if base == 0 else f", numbered from {base}"
        raise ParameterError(
            f"anchor file {path}: DOF {int(bad[0])} is outside [{lo}, {hi - 1}] for a"
            f" mesh of {n_file} nodes{numbered}"
        )
    mesh.from_file_nodes(np.unique(dofs // 3), f"anchor file {path}")  # warns on dropped
    nodes = mesh.file_node_rows(dofs // 3, f"anchor file {path}")
    kept = nodes >= 0
    nodes = nodes[kept]
    dofs = 3 * nodes + dofs[kept] % 3
    counts = np.bincount(nodes, minlength=mesh.n_nodes)
    whole = counts[nodes] == 3
    anchors = np.unique(nodes[whole])
    if not dofs.size and listed:
        raise ParameterError(_all_dropped(path, listed, "DOF", mesh))
    if not dofs.size:
        raise ParameterError(f"no anchors: anchor file {path} lists no DOF")
    if anchors.size >= mesh.n_nodes:  # as `anchors_from_file` (`_finish`)
        raise ParameterError(
            f"anchor file {path} lists every DOF of all {mesh.n_nodes} nodes; nothing would be free"
        )
    return anchors, np.sort(dofs[~whole])


def anchors_from_file(path: str | os.PathLike[str], mesh: TetMesh | int) -> np.ndarray:
    """Anchor nodes from an NNWarp ``*.constraint.txt`` file of DOF indices.

    Parameters
    ----------
    path : constraint file (see `nnwarp.mesh.io.read_anchor_dofs`); its DOFs are in the
        numbering of the mesh file's nodes (from 1 for a 1-based TetGen or Vega file).
    mesh : the mesh, whose `TetMesh.index_base` and `TetMesh.node_map` carry the file's
        numbering onto its own; or a node count n when the mesh's numbering is the
        file's, from 0.

    Returns
    -------
    (a,) sorted int64 node indices of the mesh.
    """
    n_file = mesh.n_file_nodes if isinstance(mesh, TetMesh) else int(mesh)
    base = mesh.index_base if isinstance(mesh, TetMesh) else 0
    try:
        nodes = anchor_nodes_from_dofs(read_anchor_dofs(path), n_file, base)
    except ParameterError as exc:
        raise ParameterError(f"anchor file {path}: {exc}") from None
    if isinstance(mesh, TetMesh):
        listed = np.unique(nodes).size
        nodes = mesh.from_file_nodes(nodes, f"anchor file {path}")
        if listed and not nodes.size:
            raise ParameterError(_all_dropped(path, listed, "node", mesh))
    n_nodes = mesh.n_nodes if isinstance(mesh, TetMesh) else n_file
    return _finish(nodes, n_nodes, f"anchor file {path}")
