"""Domains of a substructured mesh and their hierarchy (Luo et al. 2020, Sec. 4).

A model is split into domains, one label a tet. The root domain is the one holding the
anchors; every other domain hangs off a parent in a breadth-first spanning tree of the
domain graph, and runs NNWarp in the frame of the interface it shares with that
parent. The interface of domain k is the set of nodes of the triangles shared by k and
its parent; the frame fit there (shape matching, rotation of the centred positions)
needs at least three non-collinear nodes, which is checked here once.

A node belongs to every domain that has a tet on it, so interface nodes belong to both
sides.

A hierarchy is a tree, so a domain graph with loops (a ring of domains, or a body on two
feet whose anchored domains are also joined through the torso) cannot be stepped as it
is: the spanning tree would cut the loop at one interface and the body would come apart
there. The domains of every loop (every biconnected block of three or more domains) are
merged into one, with a warning (`_merge_loops`).
"""

from __future__ import annotations

import os
import warnings
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import networkx as nx
import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

from nnwarp.errors import MeshError, ParameterError
from nnwarp.mesh.io import read_domains, read_file_bytes
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.substructure.graph import check_labels, domain_cycles, graph_from_pairs

MAX_STRAY = 8
"""Default largest stray piece (tets) moved to a neighbouring domain (`Domains.from_labels`)."""

COLLINEAR_TOL = 1e-9
"""An interface is collinear when its second singular value (centred rest positions) is
below this fraction of its first."""


def _bfs_tree(graph: nx.Graph, root: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(parent, order, depth), each (d,), of a BFS from root visiting neighbours by id."""
    d = graph.number_of_nodes()
    parent = np.full(d, -1, dtype=np.int64)
    depth = np.full(d, -1, dtype=np.int64)
    depth[root] = 0
    order = [root]
    queue = deque([root])
    while queue:
        j = queue.popleft()
        for k in sorted(graph.neighbors(j)):
            if depth[k] < 0:
                depth[k] = depth[j] + 1
                parent[k] = j
                order.append(k)
                queue.append(k)
    return parent, np.array(order, dtype=np.int64), depth


def _pieces(labels: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """(m,) id of each tet's face-connected piece within its own domain."""
    same = labels[pairs[:, 0]] == labels[pairs[:, 1]]
    a, b = pairs[same, 0], pairs[same, 1]
    m = len(labels)
    adj = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(m, m))
    return csgraph.connected_components(adj, directed=False)[1]


def _main_pieces(labels: np.ndarray, piece: np.ndarray, d: int) -> np.ndarray:
    """(m,) bool: the tet is in the largest piece of its domain (ties: lowest piece id)."""
    size = np.bincount(piece)
    dom = np.zeros(len(size), dtype=np.int64)
    dom[piece] = labels
    # Sort pieces by (domain, -size, id); the first of each domain is its main piece.
    ids = np.lexsort((np.arange(len(size)), -size, dom))
    first = np.r_[True, dom[ids][1:] != dom[ids][:-1]]
    main = np.zeros(len(size), dtype=bool)
    main[ids[first]] = True
    return main[piece]


def _absorb_strays(
    labels: np.ndarray, pairs: np.ndarray, d: int, max_stray: int, where: str
) -> tuple[np.ndarray, np.ndarray, str]:
    """Move small stray pieces of domains into the domain they share most faces with.

    Parameters
    ----------
    labels : (m,) checked labels; pairs : (f,2) face-neighbour tet pairs; d : domains;
    max_stray : the largest piece (not a domain's largest) that is moved;
    where : prefix of error messages.

    Returns
    -------
    labels : (m,) repaired copy; moved : (s,) ascending tets whose label changed;
    note : a description of the first move ("" when none).

    Raises
    ------
    MeshError
        If a domain has a piece, other than its largest, of more than ``max_stray`` tets.
    """
    given = labels
    labels = labels.copy()
    piece = _pieces(labels, pairs)
    main = _main_pieces(labels, piece, d)
    if main.all():
        return labels, np.zeros(0, dtype=np.int64), ""
    size = np.bincount(piece)
    big = np.flatnonzero(~main & (size[piece] > max_stray))
    if big.size:
        k = int(labels[big[0]])
        ps = np.unique(piece[labels == k])
        sizes = np.sort(size[ps])[::-1]
        raise MeshError(
            f"{where}: domain {k} is not face-connected: its {sizes.sum()} tets form"
            f" {len(ps)} pieces (sizes {sizes.tolist()[:8]}); pieces of up to {max_stray}"
            " tets would be moved to a neighbouring domain, larger ones are an error"
        )
    note = ""
    # Each pass moves every stray piece that touches a main piece into the domain whose
    # main pieces it shares most faces with (ties: the lowest id); main pieces only grow,
    # and the strays' union touches some main piece, so every pass makes progress.
    while not main.all():
        a, b = pairs[:, 0], pairs[:, 1]
        cross = main[a] != main[b]
        stray_t = np.where(main[a[cross]], b[cross], a[cross])
        host_t = np.where(main[a[cross]], a[cross], b[cross])
        p, host = piece[stray_t], labels[host_t]
        key, n = np.unique(np.stack([p, host], axis=1), axis=0, return_counts=True)
        best = np.lexsort((key[:, 1], -n, key[:, 0]))
        first = np.r_[True, key[best, 0][1:] != key[best, 0][:-1]][: len(best)]
        target = np.full(len(size), -1, dtype=np.int64)
        target[key[best[first], 0]] = key[best[first], 1]
        go = ~main & (target[piece] >= 0)
        if not go.any():  # strays in a part of the mesh with no main piece
            t = int(np.flatnonzero(~main)[0])
            raise MeshError(
                f"{where}: domain {labels[t]} is not face-connected: a piece of"
                f" {size[piece[t]]} tets (tet {t}) is cut off from every domain's main"
                " piece (a separate body?)"
            )
        change = go & (target[piece] != labels)
        if not note and change.any():
            t = int(np.flatnonzero(change)[0])
            note = (
                f"first: {size[piece[t]]} tet(s) of domain {labels[t]} into domain"
                f" {target[piece[t]]}"
            )
        labels[go] = target[piece[go]]
        main |= go
    # A stray may end up back in its own domain (when it touched only other strays).
    return labels, np.flatnonzero(labels != given), note


def _root_domain(mesh: TetMesh, labels: np.ndarray, anchors: np.ndarray | None, d: int) -> int:
    if anchors is None or len(anchors) == 0:
        # A free-floating body: the domain of the tet nearest the centre of mass.
        c = mesh.X[mesh.tets].mean(axis=1)
        centre = (mesh.volumes[:, None] * c).sum(axis=0) / mesh.volume
        return int(labels[np.argmin(np.linalg.norm(c - centre, axis=1))])
    node_dom = sp.csr_matrix(
        (np.ones(4 * mesh.n_tets), (mesh.tets.ravel(), np.repeat(labels, 4))),
        shape=(mesh.n_nodes, d),
    )
    node_dom.data[:] = 1.0  # each (node, domain) counts once
    counts = np.asarray(node_dom[anchors].sum(axis=0)).ravel()
    return int(np.argmax(counts))


def _merge_anchored(
    mesh: TetMesh, labels: np.ndarray, anchors: np.ndarray, d: int
) -> tuple[np.ndarray, int, list[int]]:
    """Merge every domain that holds anchors outside the root into the root.

    A body standing on several separately anchored regions (two feet) has anchors in
    several domains; NNWarp's hierarchy steps the anchored part in the world frame, so
    those domains become one root (possibly in several pieces, each anchored).

    Parameters
    ----------
    mesh : the mesh; labels : (m,) domain labels; anchors : (a,) anchor nodes; d : domains.

    Returns
    -------
    labels : (m,) the labels with the merged domains renumbered 0..d'-1 in order;
    d' : the new domain count; merged : the original ids merged into the root.
    """
    labels = labels.copy()
    root = _root_domain(mesh, labels, anchors, d)
    merged: list[int] = []
    while True:
        in_root = np.zeros(mesh.n_nodes, dtype=bool)
        in_root[mesh.tets[labels == root].ravel()] = True
        out = anchors[~in_root[anchors]]
        if not out.size:
            break
        k = _root_domain(mesh, labels, out, d)  # the domain holding most of the rest
        labels[labels == k] = root
        merged.append(k)
    if merged:
        used = np.unique(labels)
        labels = np.searchsorted(used, labels).astype(np.int64)
    return labels, int(labels.max()) + 1, merged


def _merge_loops(labels: np.ndarray, pairs: np.ndarray) -> tuple[np.ndarray, list[list[int]]]:
    """Merge the domains of every loop of the domain graph into one domain.

    The loops are the biconnected blocks of three or more domains; blocks that share a
    domain are merged together, so the graph that remains is a tree (every remaining
    block is a single interface).

    Parameters
    ----------
    labels : (m,) checked labels 0..d-1; pairs : (f,2) face-neighbour tet pairs.

    Returns
    -------
    labels : (m,) the labels with each merged group renumbered into one, 0..d'-1 in
        order of the smallest original id; groups : the original ids merged together,
        one sorted list per group (empty when the graph had no loop).
    """
    graph = graph_from_pairs(labels, pairs)
    owner = list(range(graph.number_of_nodes()))

    def find(k: int) -> int:
        while owner[k] != k:
            owner[k] = owner[owner[k]]
            k = owner[k]
        return k

    looped = False
    for block in nx.biconnected_components(graph):
        if len(block) < 3:
            continue
        looped = True
        first, *rest = sorted(block)
        for k in rest:
            a, b = find(first), find(k)
            owner[max(a, b)] = min(a, b)
    if not looped:
        return labels, []
    roots = np.array([find(k) for k in range(len(owner))])
    groups = [np.flatnonzero(roots == r).tolist() for r in np.unique(roots)]
    used = np.unique(roots)
    return np.searchsorted(used, roots[labels]).astype(np.int64), [g for g in groups if len(g) > 1]


def _check_anchors(mesh: TetMesh, anchors: np.ndarray | None) -> np.ndarray:
    if anchors is None:
        return np.zeros(0, dtype=np.int64)
    a = np.asarray(anchors)
    if a.ndim != 1 or (a.size and a.dtype.kind not in "iu"):
        raise ParameterError(
            f"{mesh.name}: anchors must be a 1-d array of node ids, got {a.dtype} {a.shape}"
        )
    a = np.unique(a.astype(np.int64))
    bad = a[(a < 0) | (a >= mesh.n_nodes)]
    if bad.size:
        raise ParameterError(
            f"{mesh.name}: anchor node {bad[0]} is outside [0, {mesh.n_nodes - 1}]"
        )
    return a


@dataclass(frozen=True, eq=False)
class Domains:
    """A mesh split into face-connected domains, with the hierarchy rooted at the anchors.

    Build it with `from_labels` or `from_file`, which validate everything below.

    Attributes
    ----------
    mesh : the mesh.
    labels : (m,) int64 domain of each tet, in [0, d).
    root : the domain holding the most anchor nodes.
    parent : (d,) int64 parent of each domain in the BFS spanning tree of the domain
        graph from the root (neighbours visited by ascending id); -1 for the root.
    order : (d,) int64 domains in BFS order: the root first, each after its parent.
    depth : (d,) int64 number of tree edges from the root.
    interfaces : d sorted (n_k,) int64 arrays; ``interfaces[k]`` are the global ids of
        the nodes of the triangles shared by domain k and ``parent[k]`` (empty for the
        root).
    graph : the domain graph (`nnwarp.substructure.graph.domain_graph`), frozen, with
        ``graph.graph["root"] = root``.
    anchors : (a,) sorted int64 anchor nodes (empty for a free-floating body).
    strays : (s,) ascending tets whose input label was changed: small pieces cut off
        from their domain, moved to a neighbour (see `from_labels`).
    """

    mesh: TetMesh = field(repr=False)
    labels: np.ndarray = field(repr=False)
    root: int
    parent: np.ndarray
    order: np.ndarray
    depth: np.ndarray
    interfaces: tuple[np.ndarray, ...] = field(repr=False)
    graph: nx.Graph = field(repr=False)
    anchors: np.ndarray = field(repr=False)
    strays: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        d = len(self.parent)
        for name in ("order", "depth"):
            if len(getattr(self, name)) != d:
                raise ParameterError(f"Domains.{name} must have {d} entries, one a domain")
        if len(self.interfaces) != d or self.graph.number_of_nodes() != d:
            raise ParameterError(f"Domains: interfaces and graph must have {d} domains")
        if len(self.labels) != self.mesh.n_tets:
            raise ParameterError(f"Domains.labels must have {self.mesh.n_tets} entries")
        arrays = (self.labels, self.parent, self.order, self.depth, self.anchors, self.strays)
        for a in (*arrays, *self.interfaces):
            a.setflags(write=False)

    @classmethod
    def from_labels(
        cls,
        mesh: TetMesh,
        labels: np.ndarray,
        anchors: np.ndarray | None,
        n_domains: int | None = None,
        max_stray: int = MAX_STRAY,
        merge_anchored: bool = True,
        merge_loops: bool = True,
    ) -> Domains:
        """Domains from a label a tet, validated.

        Parameters
        ----------
        mesh : the mesh.
        labels : (m,) int domain label a tet, every id in [0, d) used.
        anchors : (a,) anchor node ids; the root is the domain holding most of them
            (ties: the lowest id). None or empty: a free-floating body, whose root is
            the domain of the tet nearest the centre of mass.
        n_domains : the domain count d, when known apart from the labels (a file
            header); default ``max(labels) + 1``.
        max_stray : a piece of a domain that is not its largest face-connected piece
            and has at most this many tets is a labelling stray: it is moved, with a
            warning, to the neighbouring domain it shares most faces with (the
            authors' files have a few, of 1-3 tets). 0 makes every split an error.
        merge_anchored : when anchors lie in several domains (a body on two feet), merge
            those domains into the root, with a warning (`_merge_anchored`); False: an
            error, as before.
        merge_loops : merge the domains of every loop of the domain graph into one, with
            a warning (`_merge_loops`): a hierarchy is a tree; False: a loop is an error.

        Returns
        -------
        Domains; ``strays`` lists the tets whose label was changed.

        Raises
        ------
        ParameterError
            On a wrong label count, non-integer or negative labels, or anchors outside
            the mesh's nodes.
        MeshError
            If a domain id has no tets, a domain's tets are not face-connected (beyond
            strays), the domain graph is not connected or (with ``merge_loops=False``)
            has a loop, an anchor lies outside the root domain, or an interface has
            fewer than 3 nodes or only collinear ones; the message names the domains.
        """
        return cls._build(
            mesh, labels, anchors, n_domains, max_stray, mesh.name, merge_anchored, merge_loops
        )

    @classmethod
    def from_file(
        cls,
        mesh: TetMesh,
        path: str | os.PathLike[str],
        anchors: np.ndarray | None,
        max_stray: int = MAX_STRAY,
        merge_anchored: bool = True,
        merge_loops: bool = True,
    ) -> Domains:
        """Domains from an NNWarp ``*.domains.txt`` file (`nnwarp.mesh.io.read_domains`).

        Parameters
        ----------
        mesh : the mesh the file labels, tets in ``.ele`` order.
        path : the domains file; its header's domain count must match the labels used.
        anchors : (a,) anchor node ids, or None (see `from_labels`).
        max_stray, merge_anchored, merge_loops : see `from_labels`.

        Returns
        -------
        Domains.

        Raises
        ------
        MeshFileError
            If the file cannot be parsed or is for another tet count.
        MeshError, ParameterError
            As `from_labels`, the message naming the file.
        """

        p = Path(path)
        labels = read_domains(p, mesh.n_tets)
        # read_domains has checked the header: its first datum is d
        lines = read_file_bytes(p).decode("utf-8-sig").splitlines()  # as read_domains
        d = int(next(t for ln in lines if (t := ln.split("#", 1)[0].split()))[0])
        where = f"{p} ({mesh.name})"
        return cls._build(mesh, labels, anchors, d, max_stray, where, merge_anchored, merge_loops)

    @classmethod
    def _build(
        cls,
        mesh: TetMesh,
        labels: np.ndarray,
        anchors: np.ndarray | None,
        n_domains: int | None,
        max_stray: int,
        where: str,
        merge_anchored: bool = True,
        merge_loops: bool = True,
    ) -> Domains:
        labels = check_labels(mesh, labels)
        anchors = _check_anchors(mesh, anchors)
        if not (isinstance(max_stray, int | np.integer) and max_stray >= 0):
            raise ParameterError(f"max_stray must be a non-negative int, got {max_stray!r}")
        d = int(labels.max()) + 1 if n_domains is None else int(n_domains)
        if d <= labels.max():
            raise ParameterError(
                f"{where}: label {labels.max()} is outside [0, {d - 1}] for {d} domains"
            )
        counts = np.bincount(labels, minlength=d)
        empty = np.flatnonzero(counts == 0)
        if empty.size:
            raise MeshError(
                f"{where}: domain {empty[0]} has no tets ({empty.size} of the {d} domain"
                " ids are unused); labels must use every id in [0, d)"
            )

        pairs, faces = mesh.face_pairs
        labels, strays, note = _absorb_strays(labels, pairs, d, max_stray, where)
        if strays.size:
            warnings.warn(
                f"{where}: moved {strays.size} stray tet(s), pieces of at most {max_stray}"
                f" tets cut off from the rest of their domain, to the neighbouring domain"
                f" they share most faces with ({note})",
                stacklevel=3,
            )

        if anchors.size and merge_anchored:
            labels, d, merged = _merge_anchored(mesh, labels, anchors, d)
            if merged:
                warnings.warn(
                    f"{where}: anchors lie in {len(merged) + 1} domains: merged domains"
                    f" {sorted(merged)} into the root, which steps the anchored part in the"
                    f" world frame ({d} domains remain)",
                    stacklevel=3,
                )
        graph = graph_from_pairs(labels, pairs)
        cycles = domain_cycles(graph)
        if cycles and not merge_loops:
            raise MeshError(
                f"{where}: the domain graph has a loop (cycle {'-'.join(map(str, cycles[0]))}"
                f"{' of the merged root' if anchors.size and merge_anchored and merged else ''}):"
                " the hierarchy would cut the body at an interface of that loop. Merge the"
                " loop's domains (merge_loops=True), use full-space NNWarp, or domains"
                " without loops"
            )
        if cycles:
            labels, groups = _merge_loops(labels, pairs)
            d = int(labels.max()) + 1
            warnings.warn(
                f"{where}: the domain graph has {len(cycles)} independent loop(s) (cycle"
                f" {'-'.join(map(str, cycles[0]))}): merged domains"
                f" {'; '.join(str(g) for g in groups)} into one each, since a hierarchy is"
                f" a tree ({d} domains remain)",
                stacklevel=3,
            )
            graph = graph_from_pairs(labels, pairs)
        root = _root_domain(mesh, labels, anchors, d)
        graph.graph["root"] = root
        nx.freeze(graph)
        parent, order, depth = _bfs_tree(graph, root)
        lost = np.flatnonzero(depth < 0)
        if lost.size:
            raise MeshError(
                f"{where}: the domain graph is not connected: domain {lost[0]} cannot be"
                f" reached from the root domain {root} through shared faces"
                f" ({lost.size} unreachable domain(s))"
            )

        if anchors.size:
            in_root = np.zeros(mesh.n_nodes, dtype=bool)
            in_root[mesh.tets[labels == root].ravel()] = True
            out = anchors[~in_root[anchors]]
            if out.size:
                v = int(out[0])
                doms = np.unique(labels[np.flatnonzero((mesh.tets == v).any(axis=1))])
                raise MeshError(
                    f"{where}: anchor node {v} lies in domain(s) {doms.tolist()}, not in"
                    f" the root domain {root} ({out.size} of {anchors.size} anchors"
                    " outside it); all anchors must lie in one domain"
                )

        fl = np.sort(labels[pairs], axis=1)
        interfaces: list[np.ndarray] = []
        for k in range(d):
            if k == root:
                interfaces.append(np.zeros(0, dtype=np.int64))
                continue
            j = int(parent[k])
            hit = (fl[:, 0] == min(j, k)) & (fl[:, 1] == max(j, k))
            nodes = np.unique(faces[hit])
            _check_interface(mesh.X, nodes, j, k, where)
            interfaces.append(nodes)
        return cls(
            mesh=mesh,
            labels=labels,
            root=root,
            parent=parent,
            order=order,
            depth=depth,
            interfaces=tuple(interfaces),
            graph=graph,
            anchors=anchors,
            strays=strays,
        )

    @property
    def n_domains(self) -> int:
        """Number of domains d."""
        return len(self.parent)

    def _check_domain(self, k: int) -> int:
        if not 0 <= int(k) < self.n_domains or int(k) != k:
            raise ParameterError(
                f"{self.mesh.name}: domain {k} is outside [0, {self.n_domains - 1}]"
            )
        return int(k)

    def domain_tets(self, k: int) -> np.ndarray:
        """(m_k,) ascending indices of the tets of domain k."""
        return np.flatnonzero(self.labels == self._check_domain(k))

    def domain_nodes(self, k: int) -> np.ndarray:
        """(n_k,) sorted global ids of the nodes of domain k (interfaces included)."""
        return np.unique(self.mesh.tets[self.labels == self._check_domain(k)])

    @property
    def tree(self) -> nx.DiGraph:
        """The hierarchy as a networkx.DiGraph with edges parent -> child.

        Vertices carry ``n_tets`` and ``depth``; edges carry ``n_faces`` (shared
        triangles) and ``n_interface`` (interface nodes).
        """
        t = nx.DiGraph(root=self.root)
        for k in range(self.n_domains):
            t.add_node(k, n_tets=self.graph.nodes[k]["n_tets"], depth=int(self.depth[k]))
        for k in self.order[1:].tolist():
            j = int(self.parent[k])
            t.add_edge(
                j,
                k,
                n_faces=self.graph.edges[j, k]["n_faces"],
                n_interface=len(self.interfaces[k]),
            )
        return t


def _check_interface(X: np.ndarray, nodes: np.ndarray, j: int, k: int, where: str) -> None:
    """Raise unless the interface of domains j (parent) and k has 3 non-collinear nodes."""
    if len(nodes) < 3:
        raise MeshError(
            f"{where}: the interface of domain {k} with its parent {j} has"
            f" {len(nodes)} node(s); fitting its frame needs at least 3"
        )
    P = X[nodes] - X[nodes].mean(axis=0)
    s = np.linalg.svd(P, compute_uv=False)
    if s[1] <= COLLINEAR_TOL * s[0]:
        raise MeshError(
            f"{where}: the {len(nodes)} interface nodes of domain {k} with its parent"
            f" {j} are collinear; its frame's rotation is undefined"
        )


def domains_table(domains: Domains) -> str:
    """A plain-text summary of a decomposition: one row a domain, the edges, the cycles.

    Parameters
    ----------
    domains : the decomposition.

    Returns
    -------
    Text: a table with columns domain, tets, nodes, parent, depth and interface nodes
    (parent "-" and interface "-" for the root), then a line of the graph's edges with
    their shared triangle counts, a line of its independent cycles ("none" for a tree)
    and a line with the root, anchor and stray counts.
    """

    head = ("domain", "tets", "nodes", "parent", "depth", "interface nodes")
    rows = [head]
    for k in range(domains.n_domains):
        root = k == domains.root
        rows.append(
            (
                str(k),
                str(len(domains.domain_tets(k))),
                str(len(domains.domain_nodes(k))),
                "-" if root else str(domains.parent[k]),
                str(domains.depth[k]),
                "-" if root else str(len(domains.interfaces[k])),
            )
        )
    width = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, width, strict=True)) for r in rows]
    g = domains.graph
    edges = ", ".join(f"{j}-{k} ({g.edges[j, k]['n_faces']})" for j, k in sorted(g.edges))
    cycles = domain_cycles(g)
    lines.append(f"edges (shared triangles): {edges or 'none'}")
    lines.append(
        "cycles: " + ("; ".join("-".join(map(str, c)) for c in cycles) if cycles else "none")
    )
    lines.append(
        f"root {domains.root}, {len(domains.anchors)} anchor nodes"
        f"{'' if len(domains.anchors) else ' (free-floating)'},"
        f" {domains.n_domains} domains, {len(domains.strays)} stray tets moved"
    )
    return "\n".join(lines)


def _graph_of(x: Domains | nx.Graph, rooted: bool, what: str) -> nx.Graph:
    g = x if isinstance(x, nx.Graph) else getattr(x, "graph", None)
    if not isinstance(g, nx.Graph):
        raise ParameterError(f"{what} must be a Domains or a networkx.Graph, got {type(x)}")
    if not rooted:
        return g
    root = g.graph.get("root") if isinstance(x, nx.Graph) else x.root
    if root is None or root not in g:
        raise ParameterError(
            f"{what}: a rooted comparison needs a root (a Domains, or a graph with a"
            " 'root' graph attribute that is one of its vertices)"
        )
    h = nx.Graph(g)
    nx.set_node_attributes(h, {v: v == root for v in h}, "is_root")
    return h


def is_isomorphic(a: Domains | nx.Graph, b: Domains | nx.Graph, rooted: bool = False) -> bool:
    """Whether two domain graphs have the same structure.

    Parameters
    ----------
    a, b : `Domains` or domain graphs (attributes such as tet counts are ignored).
    rooted : also require the isomorphism to map root to root; the root of a graph is
        its ``graph["root"]`` attribute (set on ``Domains.graph``).

    Returns
    -------
    True if a vertex bijection maps the edges of one onto the edges of the other.

    Raises
    ------
    ParameterError
        On inputs of another type, or ``rooted`` with no root to use.
    """
    ga, gb = _graph_of(a, rooted, "a"), _graph_of(b, rooted, "b")
    if rooted:
        return nx.is_isomorphic(ga, gb, node_match=lambda u, v: u["is_root"] == v["is_root"])
    return nx.is_isomorphic(ga, gb)
