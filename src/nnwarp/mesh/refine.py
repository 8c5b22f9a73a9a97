"""Uniform 1:8 refinement of a tetrahedral mesh (red refinement, Bey 1995).

Every edge gets a midpoint; each tet (v0, v1, v2, v3) splits into the four corner tets,
the parent shrunk by 1/2 towards one of its vertices, and the four tets of the inner
octahedron spanned by the six midpoints. The octahedron is cut along one of its three
diagonals (the segments joining midpoints of opposite edges); the shortest one keeps
the children closest to the parent's shape (Bey 1995, Zhang 1995). Every child holds
exactly 1/8 of its parent's volume, faces split into the same four triangles from
either side (the mesh stays conforming), and all children keep the parent's
orientation.

Node numbering: the refined mesh keeps the n coarse nodes as nodes 0..n-1, and the
midpoint of coarse edge e (``mesh.edges[e]``, sorted pairs) is node n + e. The eight
children of coarse tet t are tets 8 t .. 8 t + 7, so per-tet data (domain labels) is
inherited by ``np.repeat(labels, 8)``.
"""

from __future__ import annotations

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.mesh.tetmesh import TET_EDGES, TetMesh, signed_volumes

__all__ = ["CHILDREN_PER_TET", "prolong", "refine", "refine_anchors"]

CHILDREN_PER_TET = 8

# Local ids of a tet's ten refined nodes: 0-3 its vertices, 4 + k the midpoint of local
# edge TET_EDGES[k], i.e. 4: m01, 5: m02, 6: m03, 7: m12, 8: m13, 9: m23.
_CORNERS = np.array(
    [[0, 4, 5, 6], [4, 1, 7, 8], [5, 7, 2, 9], [6, 8, 9, 3]], dtype=np.int64
)  # homotheties of the parent by 1/2 about each vertex, so positively oriented
_DIAGONALS = np.array([[4, 9], [5, 8], [6, 7]], dtype=np.int64)  # m01-m23, m02-m13, m03-m12


def _octahedron_tables() -> np.ndarray:
    """(3,4,4) local ids of the four inner tets for each diagonal, positively oriented.

    Around a diagonal (a, b) the other four midpoints form a cycle c0..c3 (consecutive
    ones share a parent vertex); the tets are (a, b, c_i, c_i+1). Orientation is fixed on
    the reference tet: an orientation-preserving affine map takes it to every positive
    parent, and signs of volumes are affine invariants.
    """
    ref = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    ref_nodes = np.vstack([ref, 0.5 * (ref[TET_EDGES[:, 0]] + ref[TET_EDGES[:, 1]])])
    parents = [set(TET_EDGES[k].tolist()) for k in range(6)]
    tables = np.empty((3, 4, 4), dtype=np.int64)
    for d, (a, b) in enumerate(_DIAGONALS):
        ring = [m for m in range(4, 10) if m not in (a, b)]
        cycle = [ring.pop(0)]
        while ring:
            nxt = next(m for m in ring if parents[m - 4] & parents[cycle[-1] - 4])
            ring.remove(nxt)
            cycle.append(nxt)
        for i in range(4):
            tables[d, i] = (a, b, cycle[i], cycle[(i + 1) % 4])
    vol = signed_volumes(ref_nodes, tables.reshape(-1, 4)).reshape(3, 4)
    neg = vol < 0
    tables[neg, 2], tables[neg, 3] = tables[neg, 3].copy(), tables[neg, 2].copy()
    return tables


_OCTAHEDRA = _octahedron_tables()


def _tet_edge_ids(mesh: TetMesh) -> np.ndarray:
    """(m,6) index into ``mesh.edges`` of each tet's local edges (TET_EDGES order)."""
    pairs = np.sort(mesh.tets[:, TET_EDGES].reshape(-1, 2), axis=1)
    edges = mesh.edges  # sorted unique rows; a row's key is lo * n + hi
    n = np.int64(mesh.n_nodes)
    ids = np.searchsorted(edges[:, 0] * n + edges[:, 1], pairs[:, 0] * n + pairs[:, 1])
    return ids.reshape(-1, 6)


def refine(
    mesh: TetMesh, labels: np.ndarray | None = None, name: str | None = None
) -> tuple[TetMesh, np.ndarray | None]:
    """Split every tet into eight by its edge midpoints (module docstring).

    Parameters
    ----------
    mesh : the coarse mesh, n nodes, m tets, e edges (``mesh.edges``).
    labels : optional (m,) per-tet labels (e.g. domains), any dtype.
    name : name of the refined mesh; default ``f"{mesh.name}:refined"``.

    Returns
    -------
    refined : TetMesh with n + e nodes (coarse nodes first, then the midpoint of
        ``mesh.edges[k]`` as node n + k) and 8 m positively oriented tets, the children
        of coarse tet t being 8 t .. 8 t + 7 (four corners, then four octahedron tets).
    labels : (8 m,) the children's labels, each its parent's; None when none were given.

    Raises
    ------
    ParameterError
        If labels is not one entry a tet.
    """
    if labels is not None:
        labels = np.asarray(labels)
        if labels.shape != (mesh.n_tets,):
            raise ParameterError(
                f"labels must have shape ({mesh.n_tets},), one a tet of {mesh.name},"
                f" got {labels.shape}"
            )
    n = mesh.n_nodes
    edges = mesh.edges
    X = np.vstack([mesh.X, 0.5 * (mesh.X[edges[:, 0]] + mesh.X[edges[:, 1]])])
    local = np.hstack([mesh.tets, n + _tet_edge_ids(mesh)])  # (m,10) refined node ids
    # Shortest diagonal of each octahedron.
    ends = local[:, _DIAGONALS]  # (m,3,2)
    length = np.linalg.norm(X[ends[:, :, 0]] - X[ends[:, :, 1]], axis=2)
    inner = _OCTAHEDRA[np.argmin(length, axis=1)]  # (m,4,4) local ids
    corner = np.broadcast_to(_CORNERS, (mesh.n_tets, 4, 4))
    child_local = np.concatenate([corner, inner], axis=1)  # (m,8,4)
    tets = np.take_along_axis(local, child_local.reshape(mesh.n_tets, -1), axis=1)
    refined = TetMesh(X, tets.reshape(-1, 4), name=name or f"{mesh.name}:refined")
    out = None if labels is None else np.repeat(labels, CHILDREN_PER_TET)
    return refined, out


def refine_anchors(mesh: TetMesh, anchors: np.ndarray) -> np.ndarray:
    """The anchors of `refine(mesh)`: the coarse anchors and the midpoints between two.

    Parameters
    ----------
    mesh : the coarse mesh (n nodes).
    anchors : (k,) coarse anchor node indices in [0, n).

    Returns
    -------
    (k',) sorted int64 indices into the refined mesh's nodes: the coarse anchors (which
    keep their indices) and n + e for every coarse edge e with both ends anchored, so an
    anchored face or patch stays anchored, and only it.

    Raises
    ------
    ParameterError
        If anchors is not a 1-d integer array of node indices of the mesh.
    """
    a = np.asarray(anchors)
    if a.ndim != 1 or (a.size and a.dtype.kind not in "iu"):
        raise ParameterError(
            f"anchors must be a 1-d array of node indices, got {a.dtype} {a.shape}"
        )
    a = np.unique(a.astype(np.int64))
    n = mesh.n_nodes
    if a.size and (a[0] < 0 or a[-1] >= n):
        bad = a[0] if a[0] < 0 else a[-1]
        raise ParameterError(f"anchors: node {bad} is outside [0, {n - 1}] of {mesh.name}")
    fixed = np.zeros(n, dtype=bool)
    fixed[a] = True
    both = np.flatnonzero(fixed[mesh.edges].all(axis=1))
    return np.concatenate([a, n + both])


def prolong(mesh: TetMesh, values: np.ndarray) -> np.ndarray:
    """Nodal values of the coarse mesh carried to `refine(mesh)` by linear interpolation.

    Parameters
    ----------
    mesh : the coarse mesh (n nodes, e edges).
    values : (n,) or (n,k) values at the coarse nodes (e.g. a displacement (n,3)).

    Returns
    -------
    (n + e,) or (n + e, k): the coarse values, then the mean of each edge's two ends, so
    a field linear on each coarse tet is reproduced exactly on the refined nodes.

    Raises
    ------
    ParameterError
        If values does not have one row a coarse node.
    """
    v = np.asarray(values)
    if v.ndim not in (1, 2) or v.shape[0] != mesh.n_nodes:
        raise ParameterError(
            f"values must have shape ({mesh.n_nodes},) or ({mesh.n_nodes}, k), one row a"
            f" node of {mesh.name}, got {v.shape}"
        )
    e = mesh.edges
    return np.concatenate([v, 0.5 * (v[e[:, 0]] + v[e[:, 1]])])
