"""The tetrahedral mesh every other part of nnwarp is built on.

A `TetMesh` holds rest positions and tetrahedra, validates them once, and derives its
topology (boundary faces, edges, node adjacency) lazily, caching each result.
"""

from __future__ import annotations

import math
import numbers
import warnings
from functools import cached_property
from itertools import chain

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from nnwarp.errors import MeshError, ParameterError

# Local faces of a positively oriented tet (v0..v3), each ordered so its normal points out.
TET_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]], dtype=np.int64)
TET_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]], dtype=np.int64)
WRAP_TOL = 1e-6
"""Relative excess over 4 pi of the solid angles of the tets at a node that
`TetMesh` refuses as overlap (rounding stays below 1e-12 on the shipped meshes)."""
MAX_COORDINATE = 1e100
"""Largest |coordinate| accepted: beyond it, tet volumes (cubes of lengths) and
stiffnesses overflow float64."""


def signed_volumes(X: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Signed volumes of tetrahedra.

    Parameters
    ----------
    X : (n,3) float array of node positions.
    tets : (m,4) int array of node indices.

    Returns
    -------
    (m,) float array; positive for tets with (x1-x0, x2-x0, x3-x0) right-handed.
    """
    x0 = X[tets[:, 0]]
    edges = X[tets[:, 1:]] - x0[:, None, :]
    return np.linalg.det(edges) / 6.0


def _file_ids(n: int, node_map: np.ndarray | None, index_base: int) -> np.ndarray:
    """(n,) int64 the id of each mesh node in its file's numbering (`TetMesh.node_map`,
    `TetMesh.index_base`), by which the messages name nodes; ``arange(n)`` for a mesh
    numbered as its arrays."""
    if node_map is None:
        return np.arange(n, dtype=np.int64) + index_base
    ids = np.empty(n, dtype=np.int64)
    kept = np.flatnonzero(node_map >= 0)
    ids[node_map[kept]] = kept + index_base
    return ids


def _check_duplicate_nodes(
    X: np.ndarray, tets: np.ndarray, name: str, ids: np.ndarray
) -> np.ndarray | None:
    """Raise if a tet uses two nodes at one position; warn if other nodes coincide.

    Parameters
    ----------
    X : (n,3) positions; tets : (m,4) valid node indices; name : for messages; ids :
    (n,) the nodes' ids in messages (`_file_ids`).

    Returns
    -------
    (n,) int64 the lowest-numbered node at each node's position, None if no two nodes
    share one.
    """
    _, first, inverse, counts = np.unique(
        X, axis=0, return_index=True, return_inverse=True, return_counts=True
    )
    if (counts == 1).all():
        return None
    inverse = inverse.ravel()
    rep = np.sort(inverse[tets], axis=1)
    hit = np.flatnonzero((rep[:, 1:] == rep[:, :-1]).any(axis=1))
    if hit.size:
        e = int(hit[0])
        local = inverse[tets[e]]
        i, j = next((a, b) for a in range(4) for b in range(a + 1, 4) if local[a] == local[b])
        a, b = int(tets[e, i]), int(tets[e, j])
        raise MeshError(
            f"{name}: tet {e} (nodes {ids[tets[e]].tolist()}) uses nodes {ids[a]} and {ids[b]},"
            f" which are duplicates at the same position {X[a].tolist()} (zero volume;"
            f" {hit.size} such tets)"
        )
    k = int(np.flatnonzero(counts > 1)[0])
    a = int(first[k])
    b = int(np.flatnonzero(inverse == k)[1])
    warnings.warn(
        f"{name}: {int((counts[counts > 1] - 1).sum())} node(s) duplicate the position of"
        f" another node, first nodes {ids[a]} and {ids[b]} at {X[a].tolist()}; the tets on either"
        " side are not connected there (merge duplicate nodes?)",
        stacklevel=3,
    )
    return first[inverse].astype(np.int64)


def _pair_faces(
    tets: np.ndarray, ids: np.ndarray, name: str, reoriented: bool, merged: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Match the tets' faces: raise on a face of three or more tets, or on two tets on the
    same side of their shared face.

    A consistently oriented mesh lists each interior face in opposite cyclic orders in
    its two tets; the same order means the two (positively oriented) tets lie on the same
    side of it and overlap: one was inverted through the face (a folded mesh), or a tet
    was added on top of another.

    Parameters
    ----------
    tets : (m,4) positively oriented tets; ids : (n,) the nodes' ids in messages
        (`_file_ids`); name : for messages.
    reoriented : whether some tets were inverted (reoriented), which the message names.
    merged : whether the nodes at one position were taken as one (`_check_duplicate_nodes`),
        which the message says: tets on either side of a seam meet there.

    Returns
    -------
    once : (4m,) bool over the faces ``tets[:, TET_FACES]`` (tet-major): True for a
        face of one tet only, a boundary face.
    pairs : (k,2) int64 tets that share a face.
    shared : (k,3) int64 node ids of that face, ascending.
    """
    n = len(ids)
    faces = tets[:, TET_FACES].reshape(-1, 3)
    f0, f1, f2 = faces.T
    even = ((f0 > f1).astype(np.int8) + (f0 > f2) + (f1 > f2)) % 2 == 0  # a sorted rotation
    key = np.sort(faces, axis=1)
    if n <= 2**21:  # the three node ids in one int64 key: one sort instead of three
        single = (key[:, 0] * n + key[:, 1]) * n + key[:, 2]
        perm = np.argsort(single, kind="stable")
        s = single[perm]
        equal = s[1:] == s[:-1]
    else:
        perm = np.lexsort(key.T[::-1])
        s = key[perm]
        equal = (s[1:] == s[:-1]).all(axis=1)
    owner = perm // 4
    start = np.r_[True, ~equal]
    group = np.cumsum(start) - 1
    counts = np.bincount(group)
    note = "; nodes at one position taken as one" if merged else ""
    if (counts > 2).any():
        g = int(np.flatnonzero(counts > 2)[0])
        owners = np.sort(owner[group == g])
        raise MeshError(
            f"{name}: triangle {ids[key[perm[group == g][0]]].tolist()} is shared by"
            f" {len(owners)} tets ({', '.join(str(int(e)) for e in owners)}); at most two"
            f" tets can share a face (overlapping tets?{note})"
        )
    k = np.flatnonzero(equal)  # the first of each pair, in sorted order
    same = k[even[perm[k]] == even[perm[k + 1]]]
    if same.size:
        a, b = sorted((int(owner[same[0]]), int(owner[same[0] + 1])))
        why = "an inverted, folded tet" if reoriented else "both tets lie on the same side of it"
        raise MeshError(
            f"{name}: tets {a} and {b} overlap across their shared face"
            f" {ids[key[perm[same[0]]]].tolist()} ({why}; {same.size} such faces{note})"
        )
    once = np.empty(len(faces), dtype=bool)
    once[perm] = counts[group] == 1
    return once, np.c_[owner[k], owner[k + 1]], key[perm[k]]


def _check_wrapping(
    tets: np.ndarray, vol: np.ndarray, sq: np.ndarray, ids: np.ndarray, name: str
) -> None:
    """Raise if the tets at a node cover more than the whole sphere of directions there.

    Tets that do not overlap have disjoint cones at a shared node, so their solid angles
    there sum to at most 4 pi (exactly 4 pi at an interior node); more means some of them
    overlap, e.g. tets that wind twice around an interior node, whatever their faces.

    Parameters
    ----------
    tets : (m,4) node indices; vol : (m,) their signed volumes; sq : (m,6) squared edge
    lengths, edges in `TET_EDGES` order; ids : (n,) the nodes' ids in messages
    (`_file_ids`); name : for messages.
    """
    edge = {(int(i), int(j)): k for k, (i, j) in enumerate(TET_EDGES)}
    length = np.sqrt(sq)
    triple = 6.0 * np.abs(vol)  # |a . (b x c)| at every corner
    angles = np.empty((len(tets), 4))
    for i in range(4):
        j, k, l = (c for c in range(4) if c != i)
        ij, ik, il = (edge[tuple(sorted((i, c)))] for c in (j, k, l))
        jk, jl, kl = edge[(j, k)], edge[(j, l)], edge[(k, l)]
        la, lb, lc = length[:, ij], length[:, ik], length[:, il]
        # a . b from the three edge lengths of the face (law of cosines)
        ab = 0.5 * (sq[:, ij] + sq[:, ik] - sq[:, jk])
        ac = 0.5 * (sq[:, ij] + sq[:, il] - sq[:, jl])
        bc = 0.5 * (sq[:, ik] + sq[:, il] - sq[:, kl])
        den = la * lb * lc + ab * lc + ac * lb + bc * la
        angles[:, i] = 2.0 * np.arctan2(triple, den)  # Van Oosterom and Strackee
    total = np.bincount(tets.ravel(), weights=angles.ravel(), minlength=len(ids))
    over = np.flatnonzero(total > 4.0 * np.pi * (1.0 + WRAP_TOL))
    if over.size:
        v = int(over[np.argmax(total[over])])
        around = np.flatnonzero((tets == v).any(axis=1))
        shown = ", ".join(str(int(e)) for e in around[:8]) + (", ..." if around.size > 8 else "")
        raise MeshError(
            f"{name}: the {around.size} tets at node {ids[v]} ({shown}) overlap: their solid"
            " angles"
            f" there sum to {total[v]:.4g} sr, {total[v] / (4 * np.pi):.3g} times the full"
            f" sphere's 4 pi ({over.size} such nodes)"
        )


def _points_near(P: np.ndarray, Q: np.ndarray, chunk: int = 1 << 15):
    """Yield (tet, point) index pairs, ``Q[point]`` within the ball about tet's centre
    that holds its corners (so every point inside the tet occurs), some tets at a time.

    Parameters
    ----------
    P : (s,4,3) the tets' corners; Q : (q,3) points; chunk : tets a query.

    Yields
    ------
    (k,) tet indices and (k,) point indices.
    """
    tree = cKDTree(Q)
    centre = P.mean(axis=1)
    radius = np.sqrt(((P - centre[:, None]) ** 2).sum(axis=2).max(axis=1)) * (1.0 + 1e-9)
    for s in range(0, len(P), chunk):
        near = tree.query_ball_point(centre[s : s + chunk], radius[s : s + chunk])
        counts = np.fromiter(map(len, near), np.int64, len(near))
        points = np.fromiter(chain.from_iterable(near), np.int64, int(counts.sum()))
        yield np.repeat(np.arange(s, s + len(near)), counts), points


def _check_overlapping_parts(
    X: np.ndarray,
    tets: np.ndarray,
    pairs: np.ndarray,
    longest: np.ndarray,
    ids: np.ndarray,
    name: str,
) -> None:
    """Raise if a node or a tet's centre lies inside another tet, where the mesh is made
    of parts whose bounding boxes overlap.

    The parts are the groups of tets connected through shared faces (nodes at one
    position taken as one: `_pair_faces`). Where two parts' boxes overlap, the tets
    whose own box meets another part's are searched for the nodes and centres of those
    tets (a point strictly inside a tet it is not a corner or the centre of means two
    tets overlap). Neither a mesh of one part nor overlap that no node or centre lies in
    (two long tets crossing like an X) is searched or seen.

    Parameters
    ----------
    X : (n,3) positions; tets : (m,4) positively oriented tets; pairs : (k,2) tets that
    share a face; longest : (m,) longest edges; ids : (n,) the nodes' ids in messages
    (`_file_ids`); name : for messages.
    """
    m = len(tets)
    graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
    n_parts, part = connected_components(graph, directed=False)
    if n_parts == 1:
        return
    P = X[tets]
    lo, hi = P.min(axis=1), P.max(axis=1)
    by_part = np.argsort(part, kind="stable")
    starts = np.searchsorted(part[by_part], np.arange(n_parts))
    plo = np.minimum.reduceat(lo[by_part], starts)
    phi = np.maximum.reduceat(hi[by_part], starts)
    if n_parts <= 256:
        meet = ((plo[:, None] < phi[None]) & (plo[None] < phi[:, None])).all(axis=2)
        np.fill_diagonal(meet, False)
        if not meet.any():
            return
        sel = np.flatnonzero(meet.any(axis=1)[part])
        near = np.zeros(len(sel), dtype=bool)  # the tet's box meets another part's
        for q in np.flatnonzero(meet.any(axis=1)):
            others = sel[part[sel] != q]
            hit = ((lo[others] < phi[q]) & (plo[q] < hi[others])).all(axis=1)
            near[np.searchsorted(sel, others[hit])] = True
        sel = sel[near]
    else:  # a soup of parts: every tet
        sel = np.arange(m)
    nodes = np.unique(tets[sel])
    point = np.r_[nodes, -(sel + 1)]  # a point: a node, or -(e + 1) for tet e's centre
    Q = np.r_[X[nodes], P[sel].mean(axis=1)]
    f = P[sel][:, TET_FACES]  # (s, 4 faces, 3 corners, 3)
    normal = -np.cross(f[:, :, 1] - f[:, :, 0], f[:, :, 2] - f[:, :, 0])  # inward
    normal /= np.linalg.norm(normal, axis=2, keepdims=True)
    anchor = f[:, :, 0]
    tol = 1e-6 * longest[sel]
    box_lo, box_hi, coord = lo[sel].T.copy(), hi[sel].T.copy(), Q.T.copy()
    found = None
    for b, q in _points_near(P[sel], Q):
        for axis in (1, 2, 0):  # strictly inside the box, one cheap axis at a time
            c = coord[axis, q]
            keep = (c > box_lo[axis, b]) & (c < box_hi[axis, b])
            b, q = b[keep], q[keep]
        e, p = sel[b], point[q]
        keep = (tets[e] != p[:, None]).all(axis=1) & (p != -(e + 1))  # not its own point
        b, q = b[keep], q[keep]
        depth = np.einsum("kfi,kfi->kf", normal[b], Q[q][:, None, :] - anchor[b]).min(axis=1)
        hit = np.flatnonzero(depth > tol[b])
        if hit.size:
            i = hit[np.argmin(b[hit])]
            found = int(sel[b[i]]), int(point[q[i]]), float(depth[i])
            break
    if found is None:
        return
    e, p, depth = found
    if p >= 0:
        other = int(np.flatnonzero((tets == p).any(axis=1))[0])
        what = f"node {ids[p]} (of tet {other}) lies inside tet {e}"
    else:
        what = f"the centre of tet {-p - 1} lies inside tet {e}"
    raise MeshError(
        f"{name}: {what}, {depth:.3g} from its faces: the mesh's parts overlap (a region"
        f" given twice, or parts pushed into each other?; {n_parts} parts connected"
        " through faces)"
    )


def _positions(X: np.ndarray, name: str) -> np.ndarray:
    """(n,3) float64 copy of the rest positions; MeshError if they are not real numbers."""
    try:
        if np.iscomplexobj(X):  # (the cast kept the real parts, with numpy's warning only)
            raise MeshError(f"{name}: positions must be real numbers, got complex ones")
        return np.array(X, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise MeshError(f"{name}: positions must be an (n,3) array of numbers ({exc})") from None


def _index_value(v: object) -> float:
    """One entry of an object array of tets as a float: NaN if it is not a number, and
    +-1e300 for an integer too large for a float (out of range either way)."""
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        return math.nan
    try:
        return float(v)
    except OverflowError:
        return 1e300 if v > 0 else -1e300


def _tet_values(tets: np.ndarray, name: str) -> np.ndarray:
    """The tets as a numeric (integer or float) array, not yet checked or cast to int64.

    An object array (Python integers beyond int64, or entries that are not numbers)
    becomes floats, so the range check names a huge index instead of a cast overflowing.
    """
    try:
        raw = np.asarray(tets)
    except (TypeError, ValueError) as exc:
        raise MeshError(f"{name}: tets must be an (m,4) array of node indices ({exc})") from None
    if raw.dtype.kind in "iuf":
        return raw
    if raw.dtype == object:
        values = np.frompyfunc(_index_value, 1, 1)(raw).astype(np.float64)
        bad = np.isnan(values)
        if not bad.any():
            return values
    else:
        bad = np.ones(raw.shape, dtype=bool)
    if raw.ndim == 2 and raw.shape[1] == 4 and len(raw):
        e = np.flatnonzero(bad.any(axis=1))[0]
        raise MeshError(
            f"{name}: tet {e} has node indices {raw[e].tolist()}, which are not all"
            f" numbers ({raw.dtype} values)"
        )
    raise MeshError(f"{name}: tet node indices must be integers, got {raw.dtype} values")


def _check_duplicate_tets(
    tets: np.ndarray, sorted_tets: np.ndarray, name: str, ids: np.ndarray
) -> None:
    """Raise if two tets use the same 4 nodes (in any order); ``sorted_tets`` is ``tets``
    with each row sorted, ``ids`` the nodes' ids in messages (`_file_ids`)."""
    s = sorted_tets
    n = int(s[:, 3].max()) + 1
    # two node ids in one int64 key (exact below 2**31 nodes): sorting 2 keys beats 4
    keys = [s[:, 2] * n + s[:, 3], s[:, 0] * n + s[:, 1]] if n <= 2**31 else list(s.T[::-1])
    perm = np.lexsort(keys)  # stable: equal rows keep their tet order
    equal = np.ones(len(s) - 1, dtype=bool)
    for key in keys:  # 2 or 4 columns, not tets
        key = key[perm]
        equal &= key[1:] == key[:-1]
    same = np.flatnonzero(equal)
    if same.size:
        k = same[np.argmin(perm[same + 1])]  # the lowest-numbered repeat, and its original
        a, b = int(perm[k]), int(perm[k + 1])
        raise MeshError(
            f"{name}: tets {a} and {b} are the same tet (nodes {ids[tets[a]].tolist()} and"
            f" {ids[tets[b]].tolist()}; {same.size} duplicate tets); remove the duplicate"
        )


def _node_ids(nodes: np.ndarray, what: str) -> np.ndarray:
    """(k,) int64 node ids from a list or array of integers (whole floats allowed, as a
    TOML or JSON list may give them); ParameterError naming ``what`` otherwise."""
    raw = np.asarray(nodes).ravel()
    if raw.size == 0 or raw.dtype.kind in "iu":
        return raw.astype(np.int64)
    if raw.dtype.kind == "f":
        bad = np.flatnonzero(~(np.isfinite(raw) & (raw == np.round(raw))))
        if not bad.size:
            return raw.astype(np.int64)
        raise ParameterError(f"{what}: node id {raw[bad[0]]} is not an integer")
    raise ParameterError(f"{what}: node ids must be integers, got {raw.dtype} values")


class TetMesh:
    """A validated linear tetrahedral mesh.

    Parameters
    ----------
    X : (n,3) array of rest positions, converted to float64.
    tets : (m,4) array of node indices (0-based), converted to int64; floats must be
        whole numbers.
    name : label used in error messages and outputs.
    volume_tol : a tet whose |volume| is below ``volume_tol * L**3``, L its longest
        edge, is degenerate (a regular tet has 0.118 L**3); relative to the tet itself,
        so one huge or tiny tet does not make the others look flat. Finite, >= 0.
    node_map : (n_file,) int64 old -> new map when the nodes were renumbered from a
        file's (`nnwarp.mesh.io.read_mesh` drops nodes that belong to no tet): the mesh
        index of each of the file's nodes, -1 for a dropped one. None: the mesh's
        numbering is the file's. Files indexed by the file's nodes (anchor DOF files,
        point-force node lists) go through `from_file_nodes`; files indexed by tets
        (domains) need nothing, since tets are never renumbered.
    index_base : the id of the file's first node (0, or 1 for a TetGen ``.node`` or Vega
        ``.veg`` file numbered from 1): node ids given in the file's numbering run over
        ``[index_base, index_base + n_file_nodes - 1]`` (`from_file_nodes`).

    Raises
    ------
    MeshError
        On wrong shapes, non-numeric positions, non-finite ones or ones beyond
        `MAX_COORDINATE`, non-integral or out-of-range indices, repeated nodes in a tet,
        two tets on the same 4 nodes, unused nodes, zero-volume tets, or overlapping
        tets: a face of three tets, two tets on one side of their shared face (a fold),
        tets whose solid angles at a node sum to more than the full sphere, or, in a
        mesh of parts that share no face (nodes at one position taken as one), a node
        or a tet's centre inside another tet (overlap that no node or centre lies in, or
        within one part, is not searched for); the message names the offending tet
        (counted from 0) or node (by its id in the file's numbering: `node_map`,
        ``index_base``).
        Inverted tets (negative volume: the other node order) are reoriented, two of
        their nodes swapped, with a warning; the mesh's node and tet numbering is kept.
    ParameterError
        If ``volume_tol`` is not a finite number >= 0.
    """

    def __init__(
        self,
        X: np.ndarray,
        tets: np.ndarray,
        name: str = "mesh",
        volume_tol: float = 1e-10,
        node_map: np.ndarray | None = None,
        index_base: int = 0,
    ) -> None:
        self.name = name
        if isinstance(index_base, bool) or not isinstance(index_base, (int, np.integer)):
            raise MeshError(f"{name}: index_base must be an integer, got {index_base!r}")
        if index_base < 0:
            raise MeshError(f"{name}: index_base must be >= 0, got {index_base}")
        if (
            isinstance(volume_tol, bool)
            or not isinstance(volume_tol, (int, float, np.integer, np.floating))
            or not np.isfinite(volume_tol)
            or volume_tol < 0
        ):
            raise ParameterError(
                f"{name}: volume_tol must be a finite number >= 0, got {volume_tol!r}"
            )
        X = _positions(X, name)
        tets = _tet_values(tets, name)
        if X.ndim != 2 or X.shape[1] != 3:
            raise MeshError(f"{name}: positions must have shape (n,3), got {X.shape}")
        if tets.ndim != 2 or tets.shape[1] != 4:
            raise MeshError(f"{name}: tets must have shape (m,4), got {tets.shape}")
        if len(tets) == 0:
            raise MeshError(f"{name}: mesh has no tetrahedra")
        n = len(X)
        if node_map is not None:
            node_map = np.array(node_map, dtype=np.int64)
            kept = node_map[node_map >= 0]
            if node_map.ndim != 1 or not np.array_equal(np.sort(kept), np.arange(n)):
                raise MeshError(
                    f"{name}: node_map must map the file's nodes onto each of the {n} mesh"
                    " nodes once (-1 for a dropped node)"
                )
            node_map.setflags(write=False)
        ids = _file_ids(n, node_map, int(index_base))
        bad = np.flatnonzero(~np.isfinite(X).all(axis=1))
        if bad.size:
            raise MeshError(f"{name}: node {ids[bad[0]]} has a non-finite position {X[bad[0]]}")
        big = np.flatnonzero((np.abs(X) > MAX_COORDINATE).any(axis=1))
        if big.size:
            raise MeshError(
                f"{name}: node {ids[big[0]]} has position {X[big[0]].tolist()}, beyond"
                f" +-{MAX_COORDINATE:g}, where tet volumes and stiffnesses overflow"
                f" ({big.size} such nodes); rescale the mesh"
            )
        if tets.dtype.kind == "f":  # whole floats (as a text or JSON file may give) pass
            frac = np.flatnonzero(~(np.isfinite(tets) & (tets == np.round(tets))).all(axis=1))
            if frac.size:
                e = frac[0]
                raise MeshError(
                    f"{name}: tet {e} has node indices {tets[e].tolist()} that are not"
                    f" integers ({frac.size} such tets)"
                )
        out = np.flatnonzero(((tets < 0) | (tets >= n)).any(axis=1))
        if out.size:
            e = out[0]
            raise MeshError(
                f"{name}: tet {e} has node indices {tets[e].tolist()} outside [0, {n - 1}]"
                f" ({out.size} such tets)"
            )
        tets = tets.astype(np.int64)  # a copy: reorienting below must not touch the input
        s = np.sort(tets, axis=1)
        rep = np.flatnonzero((s[:, 1:] == s[:, :-1]).any(axis=1))
        if rep.size:
            e = rep[0]
            raise MeshError(f"{name}: tet {e} repeats a node: {ids[tets[e]].tolist()}")
        _check_duplicate_tets(tets, s, name, ids)
        used = np.zeros(n, dtype=bool)
        used[tets.ravel()] = True
        unused = np.flatnonzero(~used)
        if unused.size:
            raise MeshError(
                f"{name}: {unused.size} node(s) belong to no tet, first is node {ids[unused[0]]};"
                " remove unused nodes before building the mesh"
            )
        same_place = _check_duplicate_nodes(X, tets, name, ids)
        vol = signed_volumes(X, tets)
        edges = X[tets[:, TET_EDGES[:, 1]]] - X[tets[:, TET_EDGES[:, 0]]]  # (m,6,3)
        sq = np.einsum("mek,mek->me", edges, edges)
        longest = np.sqrt(sq.max(axis=1))
        flat = np.flatnonzero(np.abs(vol) <= volume_tol * longest**3)
        if flat.size:
            e = flat[0]
            raise MeshError(
                f"{name}: tet {e} (nodes {ids[tets[e]].tolist()}) has zero volume {vol[e]:.3e}"
                f" for its size (below {volume_tol:g} x its longest edge {longest[e]:.3e}"
                f" cubed; {flat.size} degenerate tets)"
            )
        inverted = np.flatnonzero(vol < 0)
        if inverted.size:
            warnings.warn(
                f"{name}: {inverted.size} inverted tet(s) (negative volume: nodes listed in"
                f" the other order) reoriented by swapping their last two nodes, first is"
                f" tet {inverted[0]}; folded (overlapping) tets are refused",
                stacklevel=2,
            )
            tets[inverted, 2], tets[inverted, 3] = (
                tets[inverted, 3].copy(),
                tets[inverted, 2].copy(),
            )
            sq[inverted] = sq[inverted][:, [0, 2, 1, 4, 3, 5]]  # edges follow their nodes
        once, pairs, shared = _pair_faces(tets, ids, name, reoriented=inverted.size > 0)
        self._pairs = pairs, shared
        glued = tets
        if same_place is not None:  # tets on either side of a seam meet there
            glued = same_place[tets]
            _, pairs, _ = _pair_faces(glued, ids, name, inverted.size > 0, merged=True)
        _check_wrapping(glued, vol, sq, ids, name)
        _check_overlapping_parts(X, tets, pairs, longest, ids, name)
        X.setflags(write=False)
        tets.setflags(write=False)
        boundary = tets[:, TET_FACES].reshape(-1, 3)[once]
        boundary.setflags(write=False)
        self._boundary_faces = boundary
        self.X = X
        self.tets = tets
        self.node_map = node_map
        self.index_base = int(index_base)

    def __repr__(self) -> str:
        return f"TetMesh({self.name!r}, nodes={self.n_nodes}, tets={self.n_tets})"

    @property
    def n_nodes(self) -> int:
        return len(self.X)

    @property
    def n_tets(self) -> int:
        return len(self.tets)

    @property
    def n_file_nodes(self) -> int:
        """Number of nodes in the source file's numbering (`node_map`)."""
        return self.n_nodes if self.node_map is None else len(self.node_map)

    def file_node_rows(self, nodes: np.ndarray, what: str = "node list") -> np.ndarray:
        """Mesh rows of node ids given in the source file's numbering, -1 for the ones
        the reader dropped (they belong to no tet).

        Parameters
        ----------
        nodes : (k,) int node ids as the file numbers them, in ``[index_base,
            index_base + n_file_nodes - 1]`` (from 1 for a 1-based TetGen or Vega file).
        what : how a message names where they came from (e.g. the anchor file).

        Returns
        -------
        (k,) int64 mesh indices, in the given order; -1 where the node was dropped.

        Raises
        ------
        ParameterError
            If an id is not an integer or is outside the file's numbering.
        """
        ids = _node_ids(nodes, what)
        n, base = self.n_file_nodes, self.index_base
        bad = np.flatnonzero((ids < base) | (ids >= base + n))
        if bad.size:
            numbering = f"numbered from {base}"
            if base == 0:
                numbering += " in file order"
            if base == 1 and ids[bad[0]] == 0:
                numbering += ", so it has no node 0"
            raise ParameterError(
                f"{what}: node {ids[bad[0]]} is outside [{base}, {base + n - 1}] ({n} nodes"
                f" in {self.name}'s file, {numbering})"
            )
        rows = ids - base
        return rows if self.node_map is None else self.node_map[rows]

    def from_file_nodes(self, nodes: np.ndarray, what: str = "node list") -> np.ndarray:
        """Mesh indices of nodes given in the source file's numbering.

        Parameters
        ----------
        nodes : (k,) int node ids as the file numbers them, in ``[index_base,
            index_base + n_file_nodes - 1]`` (`file_node_rows`).
        what : how a message names where they came from (e.g. the anchor file).

        Returns
        -------
        (k',) int64 mesh indices, in the given order; nodes the reader dropped (they
        belong to no tet) are left out with a warning.

        Raises
        ------
        ParameterError
            If an id is outside the file's numbering; names it and the valid range.
        """
        ids = _node_ids(nodes, what)
        new = self.file_node_rows(ids, what)
        dropped = ids[new < 0]
        if dropped.size:
            warnings.warn(
                f"{what}: {dropped.size} node(s) belong to no tet of {self.name} and were"
                f" dropped when it was read (first is the file's node {dropped[0]});"
                " they are ignored",
                stacklevel=2,
            )
        return new[new >= 0]

    @cached_property
    def volumes(self) -> np.ndarray:
        """(m,) positive rest volumes of the tets."""
        v = signed_volumes(self.X, self.tets)
        v.setflags(write=False)
        return v

    @cached_property
    def node_volumes(self) -> np.ndarray:
        """(n,) lumped nodal volumes: a quarter of each incident tet's volume."""
        v = np.bincount(
            self.tets.reshape(-1),
            weights=np.repeat(self.volumes / 4.0, 4),
            minlength=self.n_nodes,
        )
        v.setflags(write=False)
        return v

    @property
    def volume(self) -> float:
        """Total rest volume."""
        return float(self.volumes.sum())

    @cached_property
    def face_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """Every pair of tets that share a triangle (found once, when the mesh is checked).

        Returns
        -------
        pairs : (f,2) int64 tet indices, smaller first, one row per interior triangle,
            rows sorted.
        faces : (f,3) int64 node ids of that triangle, ascending.
        """
        pairs, faces = self._pairs
        pairs = np.sort(pairs, axis=1)
        order = np.lexsort(pairs.T[::-1])
        pairs, faces = pairs[order], faces[order]
        pairs.setflags(write=False)
        faces.setflags(write=False)
        return pairs, faces

    @property
    def boundary_faces(self) -> np.ndarray:
        """(k,3) int array of boundary triangles (faces of one tet only), oriented with
        outward normals, in tet order."""
        return self._boundary_faces

    @cached_property
    def boundary_nodes(self) -> np.ndarray:
        """(b,) sorted indices of the nodes on the boundary surface."""
        return np.unique(self.boundary_faces)

    @cached_property
    def edges(self) -> np.ndarray:
        """(k,2) int array of unique edges, each with its smaller index first."""
        e = np.sort(self.tets[:, TET_EDGES].reshape(-1, 2), axis=1)
        e = np.unique(e, axis=0)
        e.setflags(write=False)
        return e

    @cached_property
    def adjacency(self) -> sp.csr_matrix:
        """(n,n) symmetric CSR matrix with a 1 for every pair of nodes sharing an edge."""
        e = self.edges
        n = self.n_nodes
        ones = np.ones(2 * len(e))
        a = sp.csr_matrix((ones, (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n))
        a.sum_duplicates()
        return a

    @cached_property
    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        """(center (3,), radius) of the sphere about the bounding-box centre holding all nodes.

        The box is the axis-aligned one, so for a body without central symmetry the
        sphere turns with the world axes, not with the body (r spans 11 % over rigid
        rotations of the T beam shape): NNWarp's features and output scale take r, and
        its pose then depends on the body's orientation (docs/method.md)."""
        c = 0.5 * (self.X.min(axis=0) + self.X.max(axis=0))
        r = float(np.linalg.norm(self.X - c, axis=1).max())
        return c, r

    def scaled_to_unit_sphere(self) -> TetMesh:
        """A copy translated and uniformly scaled so its bounding sphere is the unit sphere."""
        c, r = self.bounding_sphere
        return TetMesh(
            (self.X - c) / r,
            self.tets,
            name=self.name,
            node_map=self.node_map,
            index_base=self.index_base,
        )

    def with_positions(self, X: np.ndarray) -> TetMesh:
        """A mesh with the same tets (and `node_map`, `index_base`) and new rest positions
        (n,3)."""
        return TetMesh(
            X, self.tets, name=self.name, node_map=self.node_map, index_base=self.index_base
        )
