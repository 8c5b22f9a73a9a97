"""Automatic domains: approximate convex decomposition of a mesh's surface.

The boundary surface goes to CoACD (Wei et al. 2022, the ``domains`` extra), which cuts
it into nearly convex parts. Each tet joins the part whose convex hull holds its
centroid; a centroid outside every hull joins the nearest one, by the signed plane
distance ``max_f (n_f . c + b_f)`` (the hull's supporting-plane distance, <= 0 inside,
a lower bound of the true distance outside), which also settles overlaps (the deepest
hull wins). The labels are then made face-connected (each label split into its
face-connected pieces), pieces below ``min_fraction`` of the tets are merged, smallest
first, into the face neighbour they share most triangles with, and the labels are
renumbered 0..d-1 by their first tet.
"""

from __future__ import annotations

import heapq
from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

from nnwarp.errors import MeshError, ParameterError
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.substructure.domains import Domains
from nnwarp.substructure.graph import check_labels

_CHUNK = 1 << 22  # centroid-plane products evaluated at once


def boundary_surface(mesh: TetMesh) -> tuple[np.ndarray, np.ndarray]:
    """The boundary surface as a compact triangle mesh.

    Parameters
    ----------
    mesh : the tet mesh.

    Returns
    -------
    V : (b,3) float64 positions of the boundary nodes (`TetMesh.boundary_nodes` order).
    F : (k,3) int64 outward-oriented triangles indexing V.
    """
    nodes = mesh.boundary_nodes
    new = np.full(mesh.n_nodes, -1, dtype=np.int64)
    new[nodes] = np.arange(len(nodes))
    return mesh.X[nodes], new[mesh.boundary_faces]


def convex_parts(
    mesh: TetMesh,
    threshold: float = 0.05,
    seed: int = 0,
    *,
    max_convex_hull: int = -1,
    preprocess_resolution: int = 50,
    resolution: int = 2000,
    mcts_nodes: int = 20,
    mcts_iterations: int = 150,
    mcts_max_depth: int = 3,
) -> list[np.ndarray]:
    """CoACD's approximate convex decomposition of the mesh's boundary surface.

    Parameters
    ----------
    mesh : the tet mesh.
    threshold : CoACD's concavity threshold, in (0, 1] (relative to the bounding-box
        diagonal); smaller gives more, more nearly convex parts.
    seed : CoACD's random seed; equal inputs and seeds give equal parts.
    max_convex_hull : at most this many parts (-1: no limit).
    preprocess_resolution, resolution, mcts_nodes, mcts_iterations, mcts_max_depth :
        CoACD's voxel resolution of its manifold pre-pass, its sampling resolution and
        its cut search (Monte Carlo tree search) settings.

    Returns
    -------
    One (v_i,3) float64 array of hull vertices per part.

    Raises
    ------
    ParameterError
        On a threshold outside (0, 1], or if coacd is not installed (the ``domains``
        extra).
    MeshError
        If CoACD returns no parts.
    """
    if not 0 < threshold <= 1:
        raise ParameterError(f"threshold must be in (0, 1], got {threshold}")
    try:
        import coacd
    except ImportError:
        raise ParameterError(
            "automatic domains need coacd: install nnwarp's 'domains' extra"
        ) from None
    coacd.set_log_level("off")  # CoACD logs every cut to stdout otherwise
    V, F = boundary_surface(mesh)
    parts = coacd.run_coacd(
        coacd.Mesh(V, F.astype(np.int32)),
        threshold=float(threshold),
        max_convex_hull=int(max_convex_hull),
        preprocess_resolution=int(preprocess_resolution),
        resolution=int(resolution),
        mcts_nodes=int(mcts_nodes),
        mcts_iterations=int(mcts_iterations),
        mcts_max_depth=int(mcts_max_depth),
        seed=int(seed),
    )
    if not parts:
        raise MeshError(f"{mesh.name}: CoACD returned no convex parts")
    return [np.asarray(v, dtype=np.float64) for v, _ in parts]


def labels_from_hulls(mesh: TetMesh, hulls: Sequence[np.ndarray]) -> np.ndarray:
    """Assign each tet to the convex hull that holds (or is nearest to) its centroid.

    Parameters
    ----------
    mesh : the tet mesh.
    hulls : p arrays (v_i,3) of points; part i is their convex hull. Flat or too small
        point sets (no 3-d hull) get no tets.

    Returns
    -------
    (m,) int64 index in [0, p) of the hull with the smallest signed plane distance
    ``max_f (n_f . c + b_f)`` to each tet centroid c (negative inside).

    Raises
    ------
    ParameterError
        If no hull is 3-dimensional.
    """
    from scipy.spatial import ConvexHull, QhullError

    planes, owner = [], []
    for i, pts in enumerate(hulls):
        pts = np.asarray(pts, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 4:
            continue
        try:
            eq = ConvexHull(pts).equations  # (f,4): unit outward normal, offset
        except QhullError:
            continue
        planes.append(eq)
        owner.append(np.full(len(eq), i))
    if not planes:
        raise ParameterError(f"{mesh.name}: none of the {len(hulls)} hulls is 3-dimensional")
    eq, own = np.concatenate(planes), np.concatenate(owner)
    # Hull faces grouped by part: the per-part max is a reduceat over contiguous runs.
    starts = np.r_[0, np.flatnonzero(own[1:] != own[:-1]) + 1]
    parts = own[starts]
    c = mesh.X[mesh.tets].mean(axis=1)
    out = np.empty(mesh.n_tets, dtype=np.int64)
    step = max(1, _CHUNK // len(eq))
    for s in range(0, mesh.n_tets, step):
        dist = c[s : s + step] @ eq[:, :3].T + eq[:, 3]
        per_part = np.maximum.reduceat(dist, starts, axis=1)
        out[s : s + step] = parts[np.argmin(per_part, axis=1)]
    return out


def _adjacent(labels: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    return labels[pairs[:, 0]] == labels[pairs[:, 1]]


def split_components(mesh: TetMesh, labels: np.ndarray) -> np.ndarray:
    """Split every label into its face-connected pieces.

    Parameters
    ----------
    mesh : the mesh; labels : (m,) non-negative int labels.

    Returns
    -------
    (m,) int64 labels, one per face-connected piece of a label, numbered by first tet.
    """
    labels = check_labels(mesh, labels)
    pairs, _ = mesh.face_pairs
    same = _adjacent(labels, pairs)
    m = mesh.n_tets
    adj = sp.coo_matrix((np.ones(int(same.sum())), tuple(pairs[same].T)), shape=(m, m))
    return relabel(csgraph.connected_components(adj, directed=False)[1])


def merge_small(mesh: TetMesh, labels: np.ndarray, min_fraction: float) -> np.ndarray:
    """Merge labels with fewer than ``min_fraction * m`` tets into a face neighbour.

    The smallest label goes first (ties: lowest id) into the neighbour it shares most
    triangles with (ties: lowest id); a merged label that is still small is merged
    again. A small label with no face neighbour is kept.

    Parameters
    ----------
    mesh : the mesh; labels : (m,) non-negative int labels;
    min_fraction : in [0, 1).

    Returns
    -------
    (m,) int64 labels, numbered by first tet (`relabel`); face-connected labels stay
    face-connected.
    """
    if not 0 <= min_fraction < 1:
        raise ParameterError(f"min_fraction must be in [0, 1), got {min_fraction}")
    labels = check_labels(mesh, labels)
    d = int(labels.max()) + 1
    size = np.bincount(labels, minlength=d).astype(np.int64)
    limit = min_fraction * mesh.n_tets
    pairs, _ = mesh.face_pairs
    lab = np.sort(labels[pairs], axis=1)
    ends, n_faces = np.unique(lab[lab[:, 0] != lab[:, 1]], axis=0, return_counts=True)
    adj: list[dict[int, int]] = [{} for _ in range(d)]
    for (j, k), n in zip(ends.tolist(), n_faces.tolist(), strict=True):
        adj[j][k] = adj[k][j] = n
    into = np.arange(d)
    heap = [(int(size[k]), k) for k in range(d) if 0 < size[k] < limit]
    heapq.heapify(heap)
    while heap:
        s, k = heapq.heappop(heap)
        if into[k] != k or s != size[k] or not adj[k]:
            continue  # merged away, stale entry, or isolated
        j = min(adj[k], key=lambda w: (-adj[k][w], w))
        for w, n in adj[k].items():
            del adj[w][k]
            if w != j:
                adj[j][w] = adj[w][j] = adj[j].get(w, 0) + n
        adj[k] = {}
        size[j] += size[k]
        size[k] = 0
        into[k] = j
        if size[j] < limit:
            heapq.heappush(heap, (int(size[j]), j))
    for k in range(d):  # follow merge chains to their end
        r = k
        while into[r] != r:
            r = into[r]
        into[k] = r
    return relabel(into[labels])


def relabel(labels: np.ndarray) -> np.ndarray:
    """Renumber labels 0..d-1 in the order of their first tet.

    Parameters
    ----------
    labels : (m,) int labels.

    Returns
    -------
    (m,) int64 labels; ``out[i] < out[j]`` when label i's first tet comes first.
    """
    labels = np.asarray(labels)
    _, first, inverse = np.unique(labels, return_index=True, return_inverse=True)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first)] = np.arange(len(first))
    return rank[inverse.ravel()]


def decompose(
    mesh: TetMesh,
    threshold: float = 0.05,
    min_fraction: float = 0.01,
    seed: int = 0,
    *,
    anchors: np.ndarray | None = None,
    **coacd: int,
) -> np.ndarray:
    """Domains of a mesh by approximate convex decomposition of its surface.

    Parameters
    ----------
    mesh : the tet mesh.
    threshold : CoACD's concavity threshold in (0, 1]; smaller gives more domains.
    min_fraction : pieces with fewer than ``min_fraction * m`` tets are merged into a
        face neighbour, in [0, 1).
    seed : CoACD's random seed (the result is deterministic for a given seed).
    anchors : (k,) anchored nodes; when given, parts attached to their parent in the
        middle are split into branches (`split_branches`), as NNWarp's hierarchy wants
        each domain clamped at one end.
    coacd : CoACD's options, passed to `convex_parts` (max_convex_hull,
        preprocess_resolution, resolution, mcts_nodes, mcts_iterations, mcts_max_depth).

    Returns
    -------
    (m,) int64 labels in [0, d), every domain face-connected, numbered by first tet;
    ready for `nnwarp.substructure.domains.Domains.from_labels`.

    Raises
    ------
    ParameterError
        On parameters out of range or a missing coacd.
    MeshError
        If CoACD returns nothing usable.
    """
    if not 0 <= min_fraction < 1:
        raise ParameterError(f"min_fraction must be in [0, 1), got {min_fraction}")
    hulls = convex_parts(mesh, threshold, seed, **coacd)
    labels = labels_from_hulls(mesh, hulls)
    labels = merge_small(mesh, split_components(mesh, labels), min_fraction)
    if anchors is not None and len(anchors):
        labels = merge_small(mesh, split_branches(mesh, labels, anchors), min_fraction)
    return labels


def split_branches(
    mesh: TetMesh, labels: np.ndarray, anchors: np.ndarray, side_fraction: float = 0.2
) -> np.ndarray:
    """Split each domain that hangs off its parent in the middle into its branches.

    NNWarp runs each domain clamped at its parent interface, like the cantilever beams
    it was trained on. A convex part attached in the middle (the crossbar of a T on its
    stem) is two cantilevers: along the part's principal axis, its tets within the
    interface's extent join the parent (the junction), and the rest fall apart into one
    domain per side. A part is split when each side holds at least ``side_fraction`` of
    its tets. Parents come from a breadth-first tree from the domain holding most
    anchors; parts are visited root first, once.

    Parameters
    ----------
    mesh : the mesh; labels : (m,) domain labels; anchors : (k,) anchored nodes.
    side_fraction : smallest share of a part's tets on each side of the interface.

    Returns
    -------
    (m,) labels, relabelled 0..d-1 (`relabel`).
    """

    labels = check_labels(mesh, labels)
    dom = Domains.from_labels(mesh, labels, anchors, max_stray=0)
    # Its numbering: anchored domains (and loops) merged are renumbered, and the labels
    # of the input were read with the merged domains' interfaces and parents.
    labels = dom.labels
    centroids = mesh.X[mesh.tets].mean(axis=1)
    out = labels.copy()
    fresh = int(labels.max()) + 1
    for k in dom.order[1:]:
        tets = np.flatnonzero(labels == k)
        c = centroids[tets]
        # Principal axis of the part's tet centroids.
        axis = np.linalg.svd(c - c.mean(axis=0), full_matrices=False)[2][0]
        t = (c - c.mean(axis=0)) @ axis
        ti = (mesh.X[dom.interfaces[k]] - c.mean(axis=0)) @ axis
        below, above = t < ti.min(), t > ti.max()
        if min(below.sum(), above.sum()) < side_fraction * len(tets):
            continue
        out[tets[~below & ~above]] = dom.parent[k]
        out[tets[above]] = fresh
        fresh += 1
    return split_components(mesh, relabel(out))
