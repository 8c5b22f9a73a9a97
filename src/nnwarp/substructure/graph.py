"""The domain graph of a substructured mesh: a vertex per domain, an edge per pair of
domains that share at least one triangle.

Two tets are face neighbours when they share a triangle; that relation is found once,
when the mesh is checked (`nnwarp.mesh.tetmesh.TetMesh.face_pairs`). Domains whose
graphs are isomorphic can share one trained network (Luo et al. 2020, Sec. 4), which
`nnwarp.substructure.domains.is_isomorphic` checks on structure alone.
"""

from __future__ import annotations

import networkx as nx
import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.mesh.tetmesh import TetMesh


def check_labels(mesh: TetMesh, labels: np.ndarray) -> np.ndarray:
    """Labels as a (m,) int64 array, checked against the mesh.

    Parameters
    ----------
    mesh : the mesh; labels : (m,) non-negative integer domain label a tet.

    Returns
    -------
    (m,) int64 copy of the labels.

    Raises
    ------
    ParameterError
        On a wrong shape or count, non-integer or negative labels.
    """
    a = np.asarray(labels)
    if a.ndim != 1 or len(a) != mesh.n_tets:
        raise ParameterError(
            f"{mesh.name}: domain labels have shape {a.shape}, expected one label for each"
            f" of the {mesh.n_tets} tets"
        )
    if a.dtype.kind not in "iu":
        if a.dtype.kind != "f" or not np.array_equal(a, np.round(a)):
            raise ParameterError(f"{mesh.name}: domain labels must be integers, got {a.dtype}")
    out = a.astype(np.int64)
    if (out < 0).any():
        e = int(np.flatnonzero(out < 0)[0])
        raise ParameterError(f"{mesh.name}: tet {e} has a negative domain label {out[e]}")
    return out


def domain_graph(mesh: TetMesh, labels: np.ndarray) -> nx.Graph:
    """The domain graph: a vertex per domain, an edge per face-connected pair.

    Parameters
    ----------
    mesh : the mesh.
    labels : (m,) int domain label a tet, in [0, d).

    Returns
    -------
    networkx.Graph on the vertices 0..d-1 (d = max label + 1), each with attribute
    ``n_tets`` (a label that no tet uses is a vertex with 0 tets and no edges); an edge
    (j, k) for every pair of domains sharing triangles, with attribute ``n_faces``, the
    number of shared triangles.

    Raises
    ------
    ParameterError
        If the labels do not fit the mesh (see `check_labels`).
    """
    labels = check_labels(mesh, labels)
    return graph_from_pairs(labels, mesh.face_pairs[0])


def graph_from_pairs(labels: np.ndarray, pairs: np.ndarray) -> nx.Graph:
    """`domain_graph` from checked labels and the mesh's `TetMesh.face_pairs`.

    Parameters
    ----------
    labels : (m,) int64 non-negative labels; pairs : (f,2) face-neighbour tet pairs.

    Returns
    -------
    networkx.Graph, as `domain_graph`.
    """
    d = int(labels.max()) + 1
    g = nx.Graph()
    for k, n in enumerate(np.bincount(labels, minlength=d).tolist()):
        g.add_node(k, n_tets=n)
    lab = labels[pairs]
    cross = lab[:, 0] != lab[:, 1]
    ends, n_faces = np.unique(np.sort(lab[cross], axis=1), axis=0, return_counts=True)
    for (j, k), n in zip(ends.tolist(), n_faces.tolist(), strict=True):
        g.add_edge(j, k, n_faces=n)
    return g


def domain_cycles(graph: nx.Graph) -> list[list[int]]:
    """A cycle basis of a domain graph, in a deterministic order.

    Parameters
    ----------
    graph : a domain graph.

    Returns
    -------
    One list of domain ids per independent cycle, each rotated to start at its smallest
    id and oriented so its second entry is the smaller neighbour; the lists are sorted.
    Empty when the graph is a forest.
    """
    out = []
    for cyc in nx.cycle_basis(graph):
        i = cyc.index(min(cyc))
        c = cyc[i:] + cyc[:i]
        if len(c) > 2 and c[-1] < c[1]:
            c = [c[0]] + c[1:][::-1]
        out.append([int(v) for v in c])
    return sorted(out)
