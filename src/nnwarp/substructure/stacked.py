"""The domains of a substructured mesh stacked into one mesh of disconnected pieces,
and the NNWarp simulator of a group of them.

`StackedDomains` gives every domain its own copy of the interface nodes it shares, so
that one block-diagonal linear system steps all domains (or a group of them, in a worker
process: `nnwarp.substructure.parallel`) at once; `DomainWarpFrame` warps each copy in
its own domain's frame; `group_simulator` builds the NNWarp simulator of a group. Used
by `nnwarp.substructure.simulate.SubstructuredSimulator`.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.features import MeshFeatureCache, StaticFeatures
from nnwarp.nn.mlp import MLP
from nnwarp.nn.rotation import GradientOperator
from nnwarp.nn.warp import WarpFrame
from nnwarp.sim.linear import LowRankMass
from nnwarp.sim.nnwarp import NNWarpSimulator
from nnwarp.sim.reduced import ReducedNNWarpSimulator

if TYPE_CHECKING:
    from nnwarp.substructure.domains import Domains

__all__ = ["DomainWarpFrame", "StackedDomains", "group_simulator"]


class StackedDomains:
    """The domains of a mesh stacked into one mesh of disconnected pieces.

    Parameters
    ----------
    mesh : the whole rest mesh (n nodes).
    domains : its decomposition.
    anchors : (k,) anchored global node indices (all in the root domain).
    order : the order the domains are stacked in, a permutation of all of them; default
        ``domains.order`` (root first). Domains that run together (`group`) are stacked
        next to each other.

    Attributes
    ----------
    mesh : the stacked mesh (N nodes, the domains in ``order``).
    order : (d,) the stacking order.
    copy_of : (N,) global node of each stacked node.
    domain_of : (N,) domain of each stacked node.
    copies : per domain, the (n_k,) stacked indices of its nodes (sorted by global id).
    slices : per domain, the same as a slice (a domain's copies are contiguous).
    starts : (d,) first stacked index of each domain, in ``order`` (increasing).
    submeshes : per domain, its own `TetMesh` (local node numbering = ``copies`` order).
    local_anchors : per domain, the (k_d,) local indices clamped in its frame: the
        anchors for the root, the parent interface for the others.
    anchors : (K,) stacked indices of all clamped nodes.
    parent_copies : per domain, the (k_d,) stacked indices of the parent's copies of
        its interface nodes (empty for the root).
    owned : per domain, the stacked indices whose value the global node takes.
    owner_copy : (n,) the stacked node whose value each global node takes.
    """

    def __init__(
        self,
        mesh: TetMesh,
        domains: Domains,
        anchors: np.ndarray,
        order: np.ndarray | None = None,
    ) -> None:
        self.domains = domains
        d = domains.n_domains
        order = domains.order if order is None else np.asarray(order, dtype=np.int64)
        if sorted(order.tolist()) != list(range(d)):
            raise ParameterError(f"stacking order must be a permutation of the {d} domains")
        self.order = order
        nodes = [domains.domain_nodes(k) for k in range(d)]
        offsets = np.zeros(d, dtype=np.int64)
        running = 0
        for k in order:
            offsets[k] = running
            running += len(nodes[k])
        self.copies = [offsets[k] + np.arange(len(nodes[k])) for k in range(d)]
        self.slices = [slice(int(offsets[k]), int(offsets[k]) + len(nodes[k])) for k in range(d)]
        self.starts = offsets[order]
        copy_of = np.empty(running, dtype=np.int64)
        domain_of = np.empty(running, dtype=np.int64)
        tets = []
        self.submeshes: list[TetMesh] = []
        self.local_anchors: list[np.ndarray] = []
        anchors = np.unique(np.asarray(anchors, dtype=np.int64))
        for k in range(d):
            copy_of[self.copies[k]] = nodes[k]
            domain_of[self.copies[k]] = k
            local = np.searchsorted(nodes[k], mesh.tets[domains.domain_tets(k)])
            tets.append((order.tolist().index(k), offsets[k] + local))
            self.submeshes.append(TetMesh(mesh.X[nodes[k]], local, name=f"{mesh.name}:domain{k}"))
            clamp = anchors if k == domains.root else domains.interfaces[k]
            self.local_anchors.append(np.searchsorted(nodes[k], clamp))
        tets.sort(key=lambda t: t[0])
        with warnings.catch_warnings():
            # The pieces touch at duplicated interface nodes: that is the point here.
            warnings.simplefilter("ignore")
            self.mesh = TetMesh(
                mesh.X[copy_of], np.concatenate([t for _, t in tets]), name=f"{mesh.name}:stacked"
            )
        self.copy_of = copy_of
        self.domain_of = domain_of
        self.anchors = np.concatenate([self.copies[k][self.local_anchors[k]] for k in range(d)])
        self.parent_copies = []
        for k in range(d):
            p = domains.parent[k]
            if p < 0:
                self.parent_copies.append(np.zeros(0, dtype=np.int64))
            else:
                local = np.searchsorted(nodes[p], domains.interfaces[k])
                self.parent_copies.append(self.copies[p][local])
        # A global node takes the value of the first domain in root-first order
        # (breadth-first, so the smallest depth) that holds it.
        seen = np.zeros(mesh.n_nodes, dtype=bool)
        self.owned = []
        for k in domains.order:
            c = self.copies[k]
            mine = ~seen[copy_of[c]]
            self.owned.append((k, c[mine]))
            seen[copy_of[c[mine]]] = True
        self.owned = [c for _, c in sorted(self.owned, key=lambda t: t[0])]
        self.owner_copy = np.empty(mesh.n_nodes, dtype=np.int64)
        for c in self.owned:
            self.owner_copy[copy_of[c]] = c

    def group(self, members: list[int]) -> tuple[slice, TetMesh, np.ndarray]:
        """The stacked nodes of domains that are stacked next to each other.

        Parameters
        ----------
        members : the domains, a contiguous run of ``order``.

        Returns
        -------
        nodes : the slice of their stacked nodes.
        mesh : their part of the stacked mesh (node i is stacked node ``nodes.start + i``).
        clamped : (k,) the part's clamped nodes, numbered like ``mesh``.
        """
        members = sorted({int(k) for k in members})
        position = sorted(self.order.tolist().index(k) for k in members)
        if not members or position != list(range(position[0], position[0] + len(members))):
            raise ParameterError(
                f"domains {members} are not stacked next to each other (order {self.order})"
            )
        first, last = self.order[position[0]], self.order[position[-1]]
        nodes = slice(self.slices[first].start, self.slices[last].stop)
        if nodes == slice(0, self.mesh.n_nodes):
            return nodes, self.mesh, self.anchors
        tets = self.mesh.tets
        mine = (tets[:, 0] >= nodes.start) & (tets[:, 0] < nodes.stop)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # duplicated interface nodes, as in `mesh`
            part = TetMesh(
                self.mesh.X[nodes],
                tets[mine] - nodes.start,
                name=f"{self.mesh.name}:domains{'-'.join(map(str, members))}",
            )
        clamped = self.anchors[(self.anchors >= nodes.start) & (self.anchors < nodes.stop)]
        return nodes, part, clamped - nodes.start


class DomainWarpFrame(WarpFrame):
    """`WarpFrame` of stacked domains: per-domain length scale and static features.

    The curl operator acts on the stacked mesh (each copy sees only its domain's tets),
    ``radius`` is the (N,1) bounding-sphere radius of each node's domain, and the static
    features (geodesic, potential, digression) are computed on each domain with its own
    clamped nodes as the anchors.

    Parameters
    ----------
    stacked : the stacked domains.
    members : the domains this frame covers, stacked next to each other (`group`);
        default all.
    """

    def __init__(self, stacked: StackedDomains, members: list[int] | None = None) -> None:
        members = list(range(stacked.domains.n_domains)) if members is None else members
        nodes, self.mesh, self.anchors = stacked.group(members)
        self.members = sorted(int(k) for k in members)
        self.gradient = GradientOperator.from_mesh(self.mesh)
        # Each member's nodes, numbered like this frame's mesh.
        self.copies = [stacked.copies[k] - nodes.start for k in self.members]
        self.caches = [
            MeshFeatureCache.from_mesh(stacked.submeshes[k], stacked.local_anchors[k])
            for k in self.members
        ]
        radius = np.empty((self.mesh.n_nodes, 1))
        for k, c in zip(self.members, self.copies, strict=True):
            radius[c, 0] = stacked.submeshes[k].bounding_sphere[1]
        self.radius = radius

    def static(self, field: object, poisson: float) -> StaticFeatures:
        parts = [c.static(field, poisson) for c in self.caches]
        n = self.mesh.n_nodes
        out = {name: np.empty(n) for name in ("geodesic", "potential", "digression", "poisson")}
        for c, s in zip(self.copies, parts, strict=True):
            for name in out:
                out[name][c] = getattr(s, name)
        return StaticFeatures(**out)


def group_simulator(
    stacked: StackedDomains,
    members: list[int],
    net: MLP,
    options: dict,
    added_mass: LowRankMass | None = None,
    modes: int | None = None,
) -> NNWarpSimulator:
    """The NNWarp simulator of a group of stacked domains (`StackedDomains.group`): one
    block-diagonal factorization of their clamped matrices, their features batched.

    Parameters
    ----------
    stacked : the stacked domains.
    members : the group's domains.
    net : the per-node network.
    options : keyword arguments of `NNWarpSimulator` (material, integrator, field, ...).
    added_mass : the group's rigid added mass (`SubstructuredSimulator`), or None.
    modes : reduce the linear step to this many modes (`ReducedNNWarpSimulator`).
    """
    _, mesh, clamped = stacked.group(members)
    frame = DomainWarpFrame(stacked, members)
    if modes is None:
        return NNWarpSimulator(mesh, clamped, net, **options, frame=frame, added_mass=added_mass)
    return ReducedNNWarpSimulator(
        mesh, clamped, net, r=int(modes), **options, frame=frame, added_mass=added_mass
    )
