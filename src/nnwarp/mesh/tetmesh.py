"""The tetrahedral mesh every other part of nnwarp is built on.

A `TetMesh` holds rest positions and tetrahedra, validates them once, and derives its
topology (boundary faces, edges, node adjacency) lazily, caching each result.
"""

from __future__ import annotations

import math
import numbers
import warnings
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from nnwarp.errors import MeshError, ParameterError

# Local faces of a positively oriented tet (v0..v3), each ordered so its normal points out.
TET_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]], dtype=np.int64)
TET_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]], dtype=np.int64)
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


def _check_duplicate_nodes(X: np.ndarray, tets: np.ndarray, name: str) -> None:
    """Raise if a tet uses two nodes at one position; warn if other nodes coincide.

    Parameters
    ----------
    X : (n,3) positions; tets : (m,4) valid node indices; name : for messages.
    """
    _, first, inverse, counts = np.unique(
        X, axis=0, return_index=True, return_inverse=True, return_counts=True
    )
    if (counts == 1).all():
        return
    inverse = inverse.ravel()
    rep = np.sort(inverse[tets], axis=1)
    hit = np.flatnonzero((rep[:, 1:] == rep[:, :-1]).any(axis=1))
    if hit.size:
        e = int(hit[0])
        local = inverse[tets[e]]
        i, j = next((a, b) for a in range(4) for b in range(a + 1, 4) if local[a] == local[b])
        a, b = int(tets[e, i]), int(tets[e, j])
        raise MeshError(
            f"{name}: tet {e} (nodes {tets[e].tolist()}) uses nodes {a} and {b}, which are"
            f" duplicates at the same position {X[a].tolist()} (zero volume;"
            f" {hit.size} such tets)"
        )
    k = int(np.flatnonzero(counts > 1)[0])
    a = int(first[k])
    b = int(np.flatnonzero(inverse == k)[1])
    warnings.warn(
        f"{name}: {int((counts[counts > 1] - 1).sum())} node(s) duplicate the position of"
        f" another node, first nodes {a} and {b} at {X[a].tolist()}; the tets on either"
        " side are not connected there (merge duplicate nodes?)",
        stacklevel=3,
    )


def _check_folds(tets: np.ndarray, name: str) -> None:
    """Raise if two tets (both positively oriented) lie on the same side of a shared face.

    A consistently oriented mesh lists each interior face in opposite cyclic orders in
    its two tets; the same order means they overlap, i.e. one tet was inverted through
    the face (a folded mesh), which reorienting its node order cannot repair.
    """
    faces = tets[:, TET_FACES].reshape(-1, 3)
    order = np.argsort(faces, axis=1)
    even = (order[:, 1] - order[:, 0]) % 3 == 1  # a cyclic rotation of the sorted face
    key = np.sort(faces, axis=1)
    perm = np.lexsort(key.T[::-1])
    key, even, owner = key[perm], even[perm], perm // 4
    same = np.flatnonzero((key[1:] == key[:-1]).all(axis=1) & (even[1:] == even[:-1]))
    if same.size:
        k = int(same[0])
        a, b = sorted((int(owner[k]), int(owner[k + 1])))
        raise MeshError(
            f"{name}: tets {a} and {b} overlap across their shared face {key[k].tolist()}"
            f" (an inverted, folded tet; {same.size} such faces)"
        )


def _positions(X: np.ndarray, name: str) -> np.ndarray:
    """(n,3) float64 copy of the rest positions; MeshError if they are not numbers."""
    try:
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


def _check_duplicate_tets(tets: np.ndarray, sorted_tets: np.ndarray, name: str) -> None:
    """Raise if two tets use the same 4 nodes (in any order); ``sorted_tets`` is ``tets``
    with each row sorted."""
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
            f"{name}: tets {a} and {b} are the same tet (nodes {tets[a].tolist()} and"
            f" {tets[b].tolist()}; {same.size} duplicate tets); remove the duplicate"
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
        two tets on the same 4 nodes, unused nodes, zero-volume tets or folded
        (overlapping) tets; the message names the offending tet or node.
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
        bad = np.flatnonzero(~np.isfinite(X).all(axis=1))
        if bad.size:
            raise MeshError(f"{name}: node {bad[0]} has a non-finite position {X[bad[0]]}")
        big = np.flatnonzero((np.abs(X) > MAX_COORDINATE).any(axis=1))
        if big.size:
            raise MeshError(
                f"{name}: node {big[0]} has position {X[big[0]].tolist()}, beyond"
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
        n = len(X)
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
            raise MeshError(f"{name}: tet {e} repeats a node: {tets[e].tolist()}")
        _check_duplicate_tets(tets, s, name)
        used = np.zeros(n, dtype=bool)
        used[tets.ravel()] = True
        unused = np.flatnonzero(~used)
        if unused.size:
            raise MeshError(
                f"{name}: {unused.size} node(s) belong to no tet, first is node {unused[0]};"
                " remove unused nodes before building the mesh"
            )
        _check_duplicate_nodes(X, tets, name)
        vol = signed_volumes(X, tets)
        edges = X[tets[:, TET_EDGES[:, 1]]] - X[tets[:, TET_EDGES[:, 0]]]  # (m,6,3)
        longest = np.sqrt(np.einsum("mek,mek->me", edges, edges).max(axis=1))
        flat = np.flatnonzero(np.abs(vol) <= volume_tol * longest**3)
        if flat.size:
            e = flat[0]
            raise MeshError(
                f"{name}: tet {e} (nodes {tets[e].tolist()}) has zero volume {vol[e]:.3e}"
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
            if inverted.size < len(tets):
                _check_folds(tets, name)
        if node_map is not None:
            node_map = np.array(node_map, dtype=np.int64)
            kept = node_map[node_map >= 0]
            if node_map.ndim != 1 or not np.array_equal(np.sort(kept), np.arange(n)):
                raise MeshError(
                    f"{name}: node_map must map the file's nodes onto each of the {n} mesh"
                    " nodes once (-1 for a dropped node)"
                )
            node_map.setflags(write=False)
        X.setflags(write=False)
        tets.setflags(write=False)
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
    def boundary_faces(self) -> np.ndarray:
        """(k,3) int array of boundary triangles, oriented with outward normals."""
        faces = self.tets[:, TET_FACES].reshape(-1, 3)
        key = np.sort(faces, axis=1)
        _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        inverse = inverse.ravel()
        once = counts[inverse] == 1
        if (counts > 2).any():
            k = int(np.flatnonzero(counts > 2)[0])
            owners = np.flatnonzero(inverse == k) // 4  # the tets holding that triangle
            sets = np.sort(self.tets[owners], axis=1)
            same = [
                (a, b) for a in range(len(owners)) for b in range(a) if (sets[a] == sets[b]).all()
            ]
            if same:
                a, b = sorted(int(owners[i]) for i in same[0])
                raise MeshError(
                    f"{self.name}: tets {a} and {b} are the same tet (nodes"
                    f" {self.tets[a].tolist()} and {self.tets[b].tolist()}); remove the duplicate"
                )
            raise MeshError(
                f"{self.name}: triangle {key[np.flatnonzero(inverse == k)[0]].tolist()} is shared"
                f" by {len(owners)} tets ({', '.join(str(int(e)) for e in owners)}); at most two"
                " tets can share a face (overlapping tets?)"
            )
        f = faces[once]
        f.setflags(write=False)
        return f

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
        """(center (3,), radius) of the sphere about the bounding-box centre holding all nodes."""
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
