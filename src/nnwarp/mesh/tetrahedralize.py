"""Tetrahedralize a closed triangle surface with TetGen (the ``tetgen`` package).

The surface is checked first (closed and edge-manifold: every undirected edge lies in
exactly two triangles), because TetGen's own failures on bad input are terse.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from nnwarp.errors import MeshError, MeshFileError, ParameterError
from nnwarp.mesh.io import drop_unused_nodes, read_with_meshio
from nnwarp.mesh.tetmesh import TetMesh, signed_volumes

SURFACE_SUFFIXES = (".obj", ".off", ".stl", ".ply")

Surface = tuple[np.ndarray, np.ndarray]


def merge_duplicate_vertices(V: np.ndarray, F: np.ndarray) -> Surface:
    """Merge vertices with identical positions and drop vertices in no triangle.

    Parameters
    ----------
    V : (p,3) float vertex positions.
    F : (q,3) int triangles.

    Returns
    -------
    V : (p',3) float64 unique positions used by some triangle.
    F : (q,3) int64 triangles indexing the new V.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    uniq, inverse = np.unique(V, axis=0, return_inverse=True)
    F = inverse.ravel()[F]
    V, F, _ = drop_unused_nodes(uniq, F)
    return V, F


def read_surface(path: str | os.PathLike[str]) -> Surface:
    """Read a triangle surface (``.obj``, ``.off``, ``.stl``, ``.ply``) with meshio.

    Quads are split into two triangles; duplicate vertices (repeated for texture or
    normal data in OBJ, or per facet in STL) are merged.

    Parameters
    ----------
    path : surface file.

    Returns
    -------
    V : (p,3) float64 vertex positions.
    F : (q,3) int64 triangles.

    Raises
    ------
    MeshFileError
        If the file is missing, cannot be read, or holds no triangles.
    """
    p = Path(path)
    if p.suffix.lower() not in SURFACE_SUFFIXES:
        raise MeshFileError(
            p, f"unknown surface format, expected one of {', '.join(SURFACE_SUFFIXES)}"
        )
    m = read_with_meshio(p)
    tris = []
    for block in m.cells:
        if block.type == "triangle":
            tris.append(block.data)
        elif block.type == "quad":
            q = block.data
            tris += [q[:, [0, 1, 2]], q[:, [0, 2, 3]]]
    tris = [t for t in tris if len(t)]
    if not tris:
        kinds = sorted({c.type for c in m.cells}) or ["none"]
        raise MeshFileError(p, f"no triangles in file (cell types: {', '.join(kinds)})")
    V = np.asarray(m.points, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshFileError(p, f"points have shape {V.shape}, expected (p,3)")
    F = np.concatenate(tris).astype(np.int64)
    bad = np.flatnonzero(((F < 0) | (F >= len(V))).any(axis=1))
    if bad.size:
        raise MeshFileError(
            p,
            f"triangle {bad[0]} has vertex indices {F[bad[0]].tolist()} outside"
            f" [0, {len(V) - 1}] ({bad.size} such triangles)",
        )
    nonfinite = np.flatnonzero(~np.isfinite(V).all(axis=1))
    if nonfinite.size:
        raise MeshFileError(p, f"vertex {nonfinite[0]} has a non-finite position")
    return merge_duplicate_vertices(V, F)


def check_closed_manifold(V: np.ndarray, F: np.ndarray, name: str = "surface") -> None:
    """Raise unless every undirected edge of the surface lies in exactly two triangles.

    Parameters
    ----------
    V : (p,3) vertex positions (used in the message).
    F : (q,3) int triangles.
    name : surface name for messages.

    Raises
    ------
    MeshError
        On a degenerate triangle (repeated vertex) or an edge in one triangle (a hole)
        or in more than two (non-manifold); names the edge, its vertices' positions and
        the triangles.
    """
    rep = np.flatnonzero((F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2]))
    if rep.size:
        raise MeshError(f"{name}: triangle {rep[0]} repeats a vertex: {F[rep[0]].tolist()}")
    e = np.sort(F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    uniq, inverse, counts = np.unique(e, axis=0, return_inverse=True, return_counts=True)
    bad = np.flatnonzero(counts != 2)
    if bad.size:
        k = int(bad[np.argmin(counts[bad])])  # report a hole before a non-manifold edge
        a, b = uniq[k]
        tris = np.flatnonzero(inverse.ravel() == k) // 3
        what = (
            "a boundary edge (the surface is not closed)"
            if counts[k] == 1
            else (f"shared by {counts[k]} triangles (not edge-manifold)")
        )
        raise MeshError(
            f"{name}: edge ({a}, {b}) from {V[a].tolist()} to {V[b].tolist()} is {what};"
            f" triangles {tris.tolist()}; {bad.size} bad edge(s) in all"
        )


def tetrahedralize_surface(
    surface: str | os.PathLike[str] | Surface,
    max_volume: float | None = None,
    min_ratio: float | None = 1.5,
    name: str | None = None,
) -> TetMesh:
    """Fill a closed triangle surface with tets using TetGen.

    Parameters
    ----------
    surface : a surface file (see `read_surface`) or a ``(V (p,3), F (q,3))`` tuple.
    max_volume : target largest tet volume (TetGen ``-a``), in the surface's length
        units cubed; None for no limit. TetGen's final smoothing can leave a few tets
        slightly (about 20 %) above it.
    min_ratio : largest allowed radius-edge ratio (TetGen ``-q``), > 1; None turns off
        quality refinement (fastest, coarsest mesh: no Steiner points beyond those needed).
    name : mesh name; default the file stem or ``"surface"``.

    Returns
    -------
    TetMesh with positively oriented tets.

    Raises
    ------
    MeshError
        If the surface is not closed and edge-manifold (names an edge), or TetGen fails
        (e.g. on a self-intersecting surface).
    ParameterError
        On ``max_volume <= 0`` or ``min_ratio <= 1``.
    """
    import tetgen

    if isinstance(surface, (str, os.PathLike)):
        name = name or Path(surface).stem
        V, F = read_surface(surface)
    else:
        name = name or "surface"
        try:
            V, F = surface
        except (TypeError, ValueError):
            raise ParameterError("surface must be a path or a (V, F) tuple") from None
        V = np.asarray(V, dtype=np.float64)
        F = np.asarray(F)
        if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
            raise MeshError(f"{name}: V must be (p,3) and F (q,3), got {V.shape}, {F.shape}")
        if not np.issubdtype(F.dtype, np.integer):
            raise MeshError(f"{name}: triangle indices must be integers, got {F.dtype}")
        if len(F) == 0 or F.min() < 0 or F.max() >= len(V):
            raise MeshError(f"{name}: triangle indices must lie in [0, {len(V) - 1}]")
        if not np.isfinite(V).all():
            raise MeshError(f"{name}: non-finite vertex positions")
        V, F = merge_duplicate_vertices(V, F)
    if max_volume is not None and not (np.isfinite(max_volume) and max_volume > 0):
        raise ParameterError(f"max_volume must be positive, got {max_volume}")
    if min_ratio is not None and not (np.isfinite(min_ratio) and min_ratio > 1):
        raise ParameterError(f"min_ratio must be > 1, got {min_ratio}")
    check_closed_manifold(V, F, name)

    options: dict[str, object] = {"quiet": True, "quality": min_ratio is not None}
    if min_ratio is not None:
        options["minratio"] = float(min_ratio)
    if max_volume is not None:
        options.update(fixedvolume=True, maxvolume=float(max_volume))
    try:
        nodes, elems, *_ = tetgen.TetGen(V, F.astype(np.int32)).tetrahedralize(**options)
    except RuntimeError as exc:
        raise MeshError(f"{name}: TetGen failed: {exc}") from None
    nodes = np.asarray(nodes, dtype=np.float64)
    elems = np.asarray(elems, dtype=np.int64)
    if elems.ndim != 2 or len(elems) == 0:
        raise MeshError(f"{name}: TetGen returned no tetrahedra")
    elems = elems[:, :4]
    nodes, elems, _ = drop_unused_nodes(nodes, elems)
    neg = signed_volumes(nodes, elems) < 0
    elems[neg, 2], elems[neg, 3] = elems[neg, 3].copy(), elems[neg, 2].copy()
    return TetMesh(nodes, elems, name=name)
