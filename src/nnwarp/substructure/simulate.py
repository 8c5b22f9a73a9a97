"""Hierarchical (substructured) NNWarp: each domain warps in its parent interface's frame.

Luo et al. 2020 (Sec. 4) apply one beam-trained net to complex models by cutting them
into near-convex domains and running NNWarp per domain, from the root (the domain
holding the anchors) outwards, each child in the non-inertial frame of its interface
with the parent (Luo et al. 2020, Sec. 4). Here, per step:

1. **Forces into the frames.** Each domain's nodes get their share of the external
   forces (a node shared by several domains is split by lumped mass), the interface
   forces of their children from the previous step, and the fictitious forces of their
   frame's motion (`nnwarp.sim.frames`), all rotated into the frame.
2. **One NNWarp step of all domains.** The domains are stacked into one mesh whose
   pieces are disconnected (shared nodes duplicated): every domain is clamped at its
   parent interface (the root at the anchors), its matrix is one diagonal block of a
   single block-diagonal factorization (so one pre-factorized matrix per domain, solved
   in one call), and the features and the net run batched over all nodes. The net's
   length scale and the static features are each domain's own (`DomainWarpFrame`), so
   a branch looks to the net like the beam it was trained on.
3. **Frames, root first.** A child's frame is fitted to where its parent put the
   interface nodes and a band of parent nodes around them (`InterfaceFit`, the polar
   decomposition of the affine fit), and its local displacements are mapped to the
   world through it. A node shared by several domains takes the value of the domain
   nearest the root.
4. **Interface forces** (Barbic and Zhao 2011): the resultant force F and moment tau of
   the external loads on each child's subtree are applied to the parent's interface
   nodes in the next step, distributed as a rigid patch load with the nodes' shares w_j
   of the shared triangles' area: ``f_j = w_j (F + omega x r_j)``, ``J omega = tau``,
   ``J = sum w (|r|^2 I - r r^T)``, r from the weighted centroid. The parent carries the
   children's inertia through an implicit rigid added mass (`rigid_added_mass`).

Where the paper is silent (choices made here): the frame kinematics (angular velocity
and acceleration, origin acceleration) are backward differences of the fitted poses,
and enter the next step's fictitious forces (one step of lag, like the interface
forces); the static features (potential and digression) use the force field's rest
direction in every frame.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from scipy.spatial import cKDTree

from nnwarp.errors import ParameterError, SimulationError
from nnwarp.fem.assembly import ElasticBody
from nnwarp.fem.loads import ForceField
from nnwarp.fem.materials import Material
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.mlp import MLP
from nnwarp.nn.nets import load_shipped_net
from nnwarp.nn.rotation import cross_rows
from nnwarp.sim import fused_step
from nnwarp.sim.frames import FrameMotion, InterfaceFit, polar_rotation
from nnwarp.sim.linear import LowRankMass, check_forces
from nnwarp.sim.nnwarp import net_dtype
from nnwarp.sim.repair import RepairInfo, RepairOptions, repair_inversions
from nnwarp.sim.run import run_simulation
from nnwarp.sim.setup import DENSITY, Setup
from nnwarp.sim.simulator import BuildOptions, built_in
from nnwarp.sim.state import State
from nnwarp.substructure import step_kernels
from nnwarp.substructure.parallel import GroupRecipe, GroupWorker, SplitStep, balanced_groups
from nnwarp.substructure.stacked import StackedDomains, group_simulator
from nnwarp.substructure.step_kernels import INTERFACE_RCOND

if TYPE_CHECKING:
    from nnwarp.substructure.domains import Domains

__all__ = ["SubstructuredSimulator", "build_substructured"]

REACTION_INERTIA = ("added-mass", "none")

MAX_FRAME_TURN = 0.5
"""Radians a domain frame may turn in one step before the step is declared unstable."""


class SubstructuredSimulator:
    """NNWarp on a domain hierarchy (module docstring), with the `step(state, forces)`
    interface of the other simulators; states hold world displacements of the mesh's
    nodes.

    Parameters
    ----------
    mesh : whole rest mesh.
    anchors : (k,) anchored node indices (all in the root domain).
    domains : the decomposition (`Domains.from_file`, `Domains.from_labels`).
    net : the per-node network, e.g. the beam-trained shipped net.
    inertial : add the fictitious forces of the moving frames (default True).
    reaction_inertia : how a parent feels the inertia of the domains it carries:
        "added-mass" (default) adds each child subtree's rigid-body mass, seen through
        its interface nodes, to the parent's matrix (implicit, so stable; `added_mass`);
        "none" leaves it out. The interface forces themselves are quasi-static.
    weighted_interface : distribute each interface force as a rigid patch load weighted by
        the area of the shared triangles at each node (default), not uniformly per node:
        a traction, not a per-node force. Zero net, gravity, 150 steps, against the
        uncut mesh: dragon 9.8% (uniform 11.3%), armadillo 4.7% (4.4%), cut beams
        1.4-4.3% (1.8-5.7%).
    modes : if given, the stacked linear step is modal-reduced to this many modes
        (`nnwarp.sim.reduced.ReducedNNWarpSimulator`; the modes of the block-diagonal
        system are those of the domains, lowest first); default the full linear step.
    frame_band : a child's frame is fitted to its interface nodes and the parent's nodes
        within this fraction of the interface's RMS radius of them (default 0.5; 0: the
        interface alone). The interface is a free surface of the parent, loaded by the
        interface forces, and fitted to it alone the frame over-rotates where the mesh
        is fine: on the authors' dragon (zero net, gravity, 150 steps) the error against
        the uncut mesh is 27% with the interface alone, 13% with 0.5, 12% with 1; on
        cut beams, where a band reaches into the bending parent, 1.8-5.7% with 0 and
        0.5, 4.8-7.7% with 1 (measured with the uniform interface load).
    workers : 1 (default) steps all domains in this process; 2 splits them into two
        groups of about equal size and steps the second in a worker process at the same
        time (`nnwarp.substructure.parallel`), the same result to round-off. Call `close`
        (or use the simulator as a context manager) to stop the worker; it also stops
        when the simulator is collected or the program ends.
    material : the body's nonlinear material, with which `equilibrium` repairs the
        settled pose's inverted elements (`nnwarp.sim.repair`); None: no repair.
    repair : True (default: `RepairOptions()`), False, or `RepairOptions`.
    options : `NNWarpSimulator`'s keyword arguments (young, poisson, density,
        integrator, rayleigh, lumped_mass, field, backend, on_extrapolation,
        net_dtype), for every domain.

    Attributes
    ----------
    stacked : the `StackedDomains`.
    inner : the `NNWarpSimulator` of the stacked mesh (with two workers, the
        `SplitStep` of the two groups).
    timings : accumulated seconds of "forces", "nnwarp" (the inner step), "frames" and
        "interface" over `steps` steps.
    compiled : whether the per-node passes around the inner step run as numba kernels
        (True where numba is installed); False takes the numpy path, which gives the same
        numbers to round-off.
    blas_threads : 1, the BLAS threads `nnwarp.sim.run.run_simulation` steps it with
        (`nnwarp.sim.threads.step_threads`), as a warped simulator: its inner step holds
        itself to one, and a BLAS call between the steps (a scene's physics check of
        each frame) would otherwise leave OpenBLAS's threads spinning on the core the
        next step's two-thread kernels run on.
    """

    blas_threads = 1

    integrator = built_in("integrator", lambda sim: sim._integrator)

    def __init__(
        self,
        mesh: TetMesh,
        anchors: np.ndarray,
        domains: Domains,
        net: MLP,
        *,
        inertial: bool = True,
        reaction_inertia: str = "added-mass",
        frame_band: float = 0.5,
        modes: int | None = None,
        weighted_interface: bool = True,
        workers: int = 1,
        material: Material | None = None,
        repair: RepairOptions | bool = True,
        **options: Any,
    ) -> None:
        if len(domains.labels) != mesh.n_tets:
            raise ParameterError(
                f"{mesh.name}: the decomposition labels {len(domains.labels)} tets but the"
                f" mesh has {mesh.n_tets}"
            )
        if reaction_inertia not in REACTION_INERTIA:
            raise ParameterError(
                f"reaction_inertia must be one of {', '.join(REACTION_INERTIA)},"
                f" got {reaction_inertia!r}"
            )
        integrator = options.get("integrator")
        if integrator is not None and getattr(integrator, "name", None) != "implicit-euler":
            # (no consistent start and the warped trajectory's own Newmark rates: one
            # domain over the whole beam was 50 % off full-space NNWarp at frame 0)
            raise ParameterError(
                f"substructured NNWarp steps with implicit Euler only, got"
                f" {getattr(integrator, 'name', integrator)!r}: run it with implicit-euler,"
                " or NNWarp in full space with Newmark"
            )
        self.mesh = mesh
        self.anchors = np.unique(np.asarray(anchors, dtype=np.int64))
        if self.anchors.size == 0:  # (it failed in the root domain's features: "domain0:
            # the anchor set is empty")
            raise ParameterError(
                f"{mesh.name}: substructured NNWarp needs anchors (they hold its root domain);"
                " a free-floating body runs in full space (nnwarp.sim.floating)"
            )
        root_nodes = domains.domain_nodes(domains.root)
        outside = self.anchors[~np.isin(self.anchors, root_nodes)]
        if outside.size:  # (they were mapped by searchsorted onto other nodes, unsaid)
            raise ParameterError(
                f"{mesh.name}: {outside.size} anchor(s) lie outside the root domain"
                f" {domains.root} (first: node {int(outside[0])}); the domains were made with"
                " other anchors: give these anchors to Domains.from_labels / from_file"
            )
        self.domains = domains
        self.material = material
        self.repair = RepairOptions.of(repair)
        self.last_repair: RepairInfo | None = None
        self._density = float(options.get("density", DENSITY))
        self.inertial = bool(inertial)
        self.reaction_inertia = reaction_inertia
        if workers not in (1, 2):
            raise ParameterError(f"workers must be 1 or 2, got {workers!r}")
        if workers == 2 and modes is not None:
            raise ParameterError("modes (the reduced step) runs in one process: use workers=1")
        groups = None
        if workers == 2:
            sizes = [len(domains.domain_nodes(k)) for k in range(domains.n_domains)]
            groups = balanced_groups(domains, np.array(sizes))
        order = None if groups is None else np.array(groups[0] + groups[1])
        self.stacked = st = StackedDomains(mesh, domains, self.anchors, order)
        d = domains.n_domains
        self.frame_nodes = [self._frame_patch(k, frame_band) for k in range(d)]
        self.frame_fits = {
            k: InterfaceFit(mesh.X[self.frame_nodes[k]]) for k in range(d) if k != domains.root
        }
        # The same nodes as the parent's copies (the frame follows the parent's pose).
        self.frame_copies = [
            st.owner_copy[:0]
            if k == domains.root
            else st.copies[domains.parent[k]][
                np.searchsorted(domains.domain_nodes(domains.parent[k]), self.frame_nodes[k])
            ]
            for k in range(d)
        ]
        self.mass = options.get("density", DENSITY) * st.mesh.node_volumes
        self.rest_origin = np.zeros((d, 3))
        for k in range(d):
            if k != domains.root:
                self.rest_origin[k] = mesh.X[self.frame_nodes[k]].mean(axis=0)
        self.children = [k for k in domains.order if k != domains.root]
        # The children by depth, shallowest first (`place` fits a level at once).
        self._levels = [
            [k for k in self.children if domains.depth[k] == level]
            for level in range(1, int(domains.depth.max()) + 1)
        ]
        # Stacked nodes of each domain's subtree (the domain and all its descendants).
        below: list[list[int]] = [[k] for k in range(d)]
        for k in domains.order[::-1]:
            if domains.parent[k] >= 0:
                below[domains.parent[k]].extend(below[k])
        self.subtree = [np.concatenate([st.copies[j] for j in below[k]]) for k in range(d)]
        self.interface_weights = self._interface_weights() if weighted_interface else None
        carried = self.children if reaction_inertia == "added-mass" else []
        self.rigid_added = {k: self.rigid_added_mass(k) for k in carried}
        # The carried rigid masses on all stacked DOFs (also for their fictitious loads).
        self._carried_mass = self._added_mass_matrix(list(range(d))) if self.rigid_added else None
        if groups is None:
            self.inner = group_simulator(
                st, list(range(d)), net, options, self._carried_mass, modes
            )
            linear = self.inner.linear
        else:
            first, second = groups
            nodes = st.group(second)[0]
            recipe = GroupRecipe(
                mesh, self.anchors, domains, st.order, second, net, options,
                self._added_mass_matrix(second),
            )  # fmt: skip
            # The worker builds (and factors) its group while this process builds the other.
            worker = GroupWorker(recipe, nodes.stop - nodes.start)
            try:
                local = group_simulator(st, first, net, options, self._added_mass_matrix(first))
                worker.wait_ready()
            except BaseException:
                worker.close()
                raise
            self.inner = SplitStep(local, worker, nodes.start)
            linear = local.linear
        self.dt = float(linear.integrator.dt)
        self._integrator = linear.integrator
        self.global_mass = np.bincount(st.copy_of, weights=self.mass, minlength=mesh.n_nodes)
        self.share = self.mass / self.global_mass[st.copy_of]
        self.rest_offset = st.mesh.X - self.rest_origin[st.domain_of]
        # Every child's interface patch in one run of arrays (children in `children`
        # order): the parent's copies, their load weights, and where each child starts.
        patches = [st.parent_copies[k] for k in self.children]
        self._patch_nodes = np.concatenate(patches) if patches else np.zeros(0, dtype=np.int64)
        self._patch_child = np.repeat(np.arange(len(patches)), [len(p) for p in patches])
        self._patch_starts = np.cumsum([0] + [len(p) for p in patches[:-1]]).astype(np.int64)
        self._patch_weights = np.concatenate(
            [
                np.full(len(p), 1.0 / len(p))
                if self.interface_weights is None
                else self.interface_weights[k]
                for k, p in zip(self.children, patches, strict=True)
            ]
            or [np.zeros(0)]
        )
        self._prepare_step()
        self.timings = {"forces": 0.0, "nnwarp": 0.0, "frames": 0.0, "interface": 0.0}
        self.steps = 0

    def _prepare_step(self) -> None:
        """Index arrays with which a step treats all domains' nodes at once (`local_forces`,
        `place`, `interface_forces`), compiled per node where numba is installed
        (`compiled`)."""
        dom = self.domains
        d = dom.n_domains
        self.compiled = step_kernels.available()
        # (d,2) each domain's run of stacked nodes, [start, stop).
        self._bounds = np.array([[sl.start, sl.stop] for sl in self.stacked.slices], dtype=np.int64)
        # Per level of `_levels`: its children, their frame patches' stacked nodes in
        # one run, the domain (the parent) that places each, their fit weights (columns
        # of `InterfaceFit.G`), and where each child's patch starts and its size.
        self._level_fits = []
        for level in self._levels:
            nodes = [self.frame_copies[k] for k in level]
            sizes = [len(c) for c in nodes]
            self._level_fits.append(
                (
                    np.asarray(level, dtype=np.int64),
                    np.concatenate(nodes),
                    np.repeat(dom.parent[level], sizes),
                    np.concatenate([self.frame_fits[k].G.T for k in level]),
                    np.cumsum([0] + sizes[:-1]).astype(np.int64),
                    np.array(sizes, dtype=np.float64),
                )
            )
        # The same for the compiled fit (`_fit_frames`), all children in one run.
        children = np.asarray(self.children, dtype=np.int64)
        self._fit_children = children
        self._fit_parent = np.asarray(dom.parent, dtype=np.int64)[children]
        patches = [self.frame_copies[k] for k in self.children]
        self._fit_nodes = np.concatenate(patches) if patches else np.zeros(0, dtype=np.int64)
        self._fit_G = np.concatenate(
            [self.frame_fits[k].G.T for k in self.children] or [np.zeros((0, 3))]
        )
        self._fit_offsets = np.cumsum([0] + [len(c) for c in patches]).astype(np.int64)
        self._patch_offsets = np.append(self._patch_starts, len(self._patch_nodes))
        # (d,d) 1 where domain j is in domain k's subtree (its resultants add up to k's).
        self._parent = np.asarray(dom.parent, dtype=np.int64)
        self._subtree_sum = np.zeros((d, d))
        for k in range(d):
            j = k
            while j >= 0:
                self._subtree_sum[j, k] = 1.0
                j = dom.parent[j]
        # The interface loads summed onto the distinct parent copies they land on.
        self._load_nodes, slot = np.unique(self._patch_nodes, return_inverse=True)
        self._load_sum = sp.csr_matrix(
            (np.ones(len(slot)), (slot, np.arange(len(slot)))),
            shape=(len(self._load_nodes), len(slot)),
        )
        # The carried masses act on the parent copies of the children's interfaces only:
        # their low-rank factors restricted to those DOFs.
        self._carried = None
        if self._carried_mass is not None:
            dofs = (3 * self._load_nodes[:, None] + np.arange(3)).ravel()
            U = self._carried_mass.U.tocsr()
            if U[dofs].nnz != U.nnz:  # pragma: no cover - the factors are built so
                raise SimulationError("the carried masses reach beyond the interface nodes")
            Ui = U[dofs]
            self._carried = (Ui, Ui.T.tocsr(), np.asarray(self._carried_mass.C))
        # For the compiled path, per carried child (in `children` order, like the patch
        # run): its T (6,3j) blocks side by side (6,3J), and its M6 (6,6).
        if self.rigid_added:
            self._carried_T = np.concatenate(
                [self.rigid_added[k][0] for k in self.children], axis=1
            )
            self._carried_M6 = np.stack([self.rigid_added[k][1] for k in self.children])

    def _frame_patch(self, k: int, band: float) -> np.ndarray:
        """Nodes a child's frame is fitted to: its interface and the parent's nodes within
        ``band`` times the interface's RMS radius of it."""
        dom = self.domains
        if k == dom.root:
            return np.zeros(0, dtype=np.int64)
        iface = dom.interfaces[k]
        P = self.mesh.X[iface]
        radius = float(np.sqrt(np.mean(np.sum((P - P.mean(axis=0)) ** 2, axis=1))))
        if band <= 0:
            return iface
        parent = dom.domain_nodes(dom.parent[k])
        dist, _ = cKDTree(P).query(self.mesh.X[parent], distance_upper_bound=band * radius)
        return np.union1d(iface, parent[np.isfinite(dist)])

    def added_mass(self, k: int) -> np.ndarray:
        """(3j,3j) the dense ``T^T M6 T`` of `rigid_added_mass` (for inspection)."""
        T, M6 = self.rigid_added[k]
        return T.T @ M6 @ T

    def rigid_added_mass(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(3j,3j) rigid-body mass of domain k's subtree on its parent's j interface nodes.

        The parent's interface patch moves (in least squares) rigidly,
        ``u_i = t + theta x r_i = G_i xi`` with ``xi = (t, theta)`` and ``r_i`` the rest
        offsets from the interface centroid, so ``xi = T u_I`` with ``T = G^+``. The subtree
        carried rigidly has kinetic energy ``xi'^T M6 xi' / 2`` with
        ``M6 = sum_c m_c H_c^T H_c``, ``H_c = [I, -[r_c]_x]``; on the interface DOFs that is
        ``T^T M6 T`` (computed at rest, like the rest of the constant system matrix).

        Returns
        -------
        T : (6, 3j) the rigid fit of the parent's j interface nodes.
        M6 : (6,6) the subtree's rigid-body mass about the rest interface centroid.
        """
        st = self.stacked
        origin = self.rest_origin[k]

        def rigid_basis(r: np.ndarray) -> np.ndarray:
            H = np.zeros((len(r), 3, 6))
            H[:, [0, 1, 2], [0, 1, 2]] = 1.0
            # -[r]_x in the rotation columns.
            H[:, 0, 4], H[:, 0, 5] = r[:, 2], -r[:, 1]
            H[:, 1, 3], H[:, 1, 5] = -r[:, 2], r[:, 0]
            H[:, 2, 3], H[:, 2, 4] = r[:, 1], -r[:, 0]
            return H

        c = self.subtree[k]
        H = rigid_basis(st.mesh.X[c] - origin)
        M6 = np.einsum("n,nai,naj->ij", self.mass[c], H, H)
        G = rigid_basis(st.mesh.X[st.parent_copies[k]] - origin).reshape(-1, 6)
        return np.linalg.pinv(G, rcond=1e-10), M6

    def _interface_weights(self) -> dict[int, np.ndarray]:
        """Per child, the (j,) area of the shared triangles lumped to the parent's copies
        of its interface nodes (a third of each triangle to each corner), normalized to
        sum to 1."""

        dom = self.domains
        pairs, faces = self.mesh.face_pairs
        la, lb = dom.labels[pairs[:, 0]], dom.labels[pairs[:, 1]]
        X = self.mesh.X
        area = 0.5 * np.linalg.norm(
            np.cross(X[faces[:, 1]] - X[faces[:, 0]], X[faces[:, 2]] - X[faces[:, 0]]), axis=1
        )
        out = {}
        for k in self.children:
            p = dom.parent[k]
            hit = ((la == k) & (lb == p)) | ((la == p) & (lb == k))
            w = np.zeros(self.mesh.n_nodes)
            np.add.at(w, faces[hit].ravel(), np.repeat(area[hit] / 3.0, 3))
            wk = w[dom.interfaces[k]]
            out[k] = wk / wk.sum() if wk.sum() > 0 else np.full(len(wk), 1.0 / len(wk))
        return out

    def _added_mass_matrix(self, members: list[int]) -> LowRankMass | None:
        """The rigid added masses of the children carried by the domains `members` (a
        `StackedDomains.group`), ``U C U^T`` on the group's stacked DOFs with U the T^T
        blocks (3N_g, 6c) and C the block-diagonal M6s; None when they carry none."""
        nodes = self.stacked.group(members)[0]
        carried = [k for k in self.rigid_added if self.domains.parent[k] in members]
        if not carried:
            return None
        rows, cols, vals, cores = [], [], [], []
        for i, k in enumerate(carried):
            T, M6 = self.rigid_added[k]
            local = self.stacked.parent_copies[k] - nodes.start
            dofs = (3 * local[:, None] + np.arange(3)).ravel()
            rows.append(np.repeat(dofs, 6))
            cols.append(np.tile(6 * i + np.arange(6), len(dofs)))
            vals.append(T.T.ravel())
            cores.append(M6)
        n3 = 3 * (nodes.stop - nodes.start)
        U = sp.csr_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(n3, 6 * len(cores)),
        )
        return LowRankMass(U, scipy.linalg.block_diag(*cores))

    @property
    def net(self) -> MLP:
        return self.inner.net

    def set_field(self, field: ForceField) -> None:
        """Recompute the field-dependent static features (see `NNWarpSimulator`)."""
        self.inner.set_field(field)

    @property
    def guard_stats(self) -> dict[str, object]:
        return self.inner.guard_stats

    @property
    def factor_seconds(self) -> float:
        """Seconds the stacked matrix took to factorize (two workers: the longer group)."""
        if isinstance(self.inner, SplitStep):
            return self.inner.factor_seconds
        return self.inner.linear.factor_seconds

    def close(self) -> None:
        """Stop the worker process, if any (the simulator cannot step afterwards)."""
        if isinstance(self.inner, SplitStep):
            self.inner.close()

    def equilibrium(
        self, forces: np.ndarray, frames: int = 2000, tol: float = 1e-6
    ) -> tuple[np.ndarray, bool]:
        """(n,3) the settled pose under constant forces, and whether it settled.

        Substructured NNWarp has no direct static solve: the body is stepped from rest
        with its own integrator and damping (`nnwarp.sim.run.run_simulation`) until a
        step moves it by less than ``tol`` times its displacement, at most ``frames``
        frames (the paper's way to its static figures). With a ``material``, the
        settled pose's inverted elements are then repaired (``repair``; `last_repair`
        says what was done).
        """

        done = []

        def settled(k: int, before: State, new: State) -> bool:
            step = float(np.linalg.norm(new.u - before.u))
            if step <= tol * max(float(np.linalg.norm(new.u)), np.finfo(float).tiny):
                done.append(k)
            return bool(done)

        result = run_simulation(self, forces, frames, until=settled)
        u = result.state.u
        if self.material is not None and self.repair is not None:
            body = ElasticBody(self.mesh, self.material, self.anchors, self._density)
            u, self.last_repair = repair_inversions(body, u, forces, self.repair)
        return u, bool(done)

    def __enter__(self) -> SubstructuredSimulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def init_state(self) -> State:
        """Whole body at rest, frames at rest."""
        inner = self.inner.init_state()
        n, N = self.mesh.n_nodes, self.stacked.mesh.n_nodes
        z = np.zeros((n, 3))
        aux = {
            "domain_u": inner.u,
            "domain_v": inner.v,
            "domain_acc": inner.acc,
            **{f"domain_{k}": a for k, a in inner.aux.items()},
            **FrameMotion.at_rest(self.rest_origin).as_arrays(),
            "interface_forces": np.zeros((N, 3)),
        }
        return State(z, z.copy(), z.copy(), 0.0, aux)

    def _inner_state(self, state: State) -> State:
        aux = state.aux
        try:
            return State(
                aux["domain_u"],
                aux["domain_v"],
                aux["domain_acc"],
                state.time,
                {k: aux[f"domain_{k}"] for k in ("u_linear", "v_linear", "acc_linear")},
            )
        except KeyError:
            raise ParameterError(
                "state lacks the domain states; start from SubstructuredSimulator.init_state()"
            ) from None

    def local_forces(self, state: State, forces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """External world forces on the stacked nodes (N,3) (each its mass share), and in
        their frames (N,3), with the children's interface forces and the fictitious forces.

        Parameters
        ----------
        state : the substructured state (its domain displacements and velocities, frame
            motion and interface forces).
        forces : (n,3) world external forces on the mesh's nodes.
        """
        st, aux = self.stacked, state.aux
        motion = FrameMotion.from_arrays(aux)
        if self.compiled:
            n = st.mesh.n_nodes
            f_ext, f_local, acc = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
            step_kernels.frame_forces(
                forces, st.copy_of, self.share, aux["interface_forces"], self._bounds,
                motion.rotation, *self._point_acceleration(motion), self.mass,
                self.rest_offset, aux["domain_u"], aux["domain_v"], f_ext, f_local, acc,
            )  # fmt: skip
        else:
            f_ext = forces[st.copy_of] * self.share[:, None]
            f_world = f_ext + aux["interface_forces"]
            f_local = np.einsum("ni,nij->nj", f_world, motion.rotation[st.domain_of])
            acc = self.frame_accelerations(state, motion)
            f_local -= self.mass[:, None] * acc
        if self.inertial and self._carried is not None:
            # A carried subtree feels its parent frame's acceleration like the parent's
            # interface nodes: T^T M6 T times their accelerations.
            if self.compiled:
                step_kernels.carried_forces(
                    acc, self._patch_nodes, self._patch_offsets, self._carried_T,
                    self._carried_M6, f_local,
                )  # fmt: skip
            else:
                U, Ut, C = self._carried
                nodes = self._load_nodes
                f_local[nodes] -= (U @ (C @ (Ut @ acc[nodes].reshape(-1)))).reshape(-1, 3)
        return f_ext, f_local

    def _point_acceleration(self, motion: FrameMotion) -> tuple[np.ndarray, ...]:
        """(d,3), (d,3,3), (d,3,3): `FrameMotion.point_acceleration` of the frames, zero
        for the root (whose frame is fixed) and without ``inertial``."""
        if not self.inertial:
            d = self.domains.n_domains
            return np.zeros((d, 3)), np.zeros((d, 3, 3)), np.zeros((d, 3, 3))
        a, A, B = motion.point_acceleration()
        root = self.domains.root
        a[root], A[root], B[root] = 0.0, 0.0, 0.0
        return a, A, B

    def frame_accelerations(self, state: State, motion: FrameMotion) -> np.ndarray:
        """(N,3) acceleration of each stacked node's frame point, in its frame:
        ``R^T a_0 + alpha x r + 2 omega x v + omega x (omega x r)`` (zero in the root,
        whose frame is fixed, and without ``inertial``); the fictitious force on a node is
        -m times it (`nnwarp.sim.frames.inertial_forces`)."""
        a, A, B = self._point_acceleration(motion)
        k = self.stacked.domain_of
        r = self.rest_offset + state.aux["domain_u"]
        return (
            a[k]
            + np.einsum("nij,nj->ni", A[k], r)
            + np.einsum("nij,nj->ni", B[k], state.aux["domain_v"])
        )

    def place(self, u_local: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fit the frames root first and map local displacements to the world.

        Parameters
        ----------
        u_local : (N,3) displacements of the stacked nodes in their domains' frames.

        Returns
        -------
        u : (n,3) world displacement of the mesh's nodes.
        x : (N,3) world positions of the stacked nodes.
        rotation, origin : (d,3,3) and (d,3) the frames.
        """
        st, d = self.stacked, self.domains.n_domains
        x_local = self.rest_offset + u_local
        rotation = np.tile(np.eye(3), (d, 1, 1))
        origin = np.zeros((d, 3))
        # Root first: a child's parent is placed when its frame is fitted. Only the patch
        # nodes go to the world here (a patch is in its child's parent), all nodes at
        # the end.
        if self.compiled:
            step_kernels.fit_frames(
                x_local, self._fit_children, self._fit_parent, self._fit_nodes, self._fit_G,
                self._fit_offsets, rotation, origin,
            )  # fmt: skip
            x, u = np.empty_like(x_local), np.empty((self.mesh.n_nodes, 3))
            step_kernels.to_world(
                x_local, self._bounds, rotation, origin, st.owner_copy, self.mesh.X, x, u
            )
        else:
            # Depth by depth: a level's frames fit at once.
            for children, nodes, parent, G, starts, sizes in self._level_fits:
                Rp, Pp = rotation[parent], x_local[nodes]
                Q = origin[parent] + np.einsum("mij,mj->mi", Rp, Pp)
                # Each child's G Q (3,3) summed over its patch: A^T (`InterfaceFit.affine`).
                GQ = np.add.reduceat(G[:, :, None] * Q[:, None, :], starts, axis=0)
                origin[children] = np.add.reduceat(Q, starts, axis=0) / sizes[:, None]
                rotation[children] = polar_rotation(np.swapaxes(GQ, 1, 2))
            k = st.domain_of
            x = origin[k] + np.einsum("nij,nj->ni", rotation[k], x_local)
            u = x[st.owner_copy] - self.mesh.X
        return u, x, (rotation, origin)

    def interface_forces(self, forces: np.ndarray, x: np.ndarray) -> np.ndarray:
        """(N,3) world forces each child's subtree applies to its parent's interface nodes.

        Parameters
        ----------
        forces : (N,3) world external forces on the stacked nodes (their mass shares).
        x : (N,3) world positions of the stacked nodes.
        """
        st, dom = self.stacked, self.domains
        if not self.children:
            return np.zeros_like(forces)
        if self.compiled:
            out = np.zeros_like(forces)
            step_kernels.interface_loads(
                forces, x, self._bounds, dom.order, self._parent, self._fit_children,
                self._patch_nodes, self._patch_offsets, self._patch_weights, out,
            )  # fmt: skip
            return out
        # Per-domain resultant and moment about the world origin, then subtree sums.
        F = np.zeros((dom.n_domains, 3))
        M = np.zeros((dom.n_domains, 3))
        F[st.order] = np.add.reduceat(forces, st.starts, axis=0)
        M[st.order] = np.add.reduceat(cross_rows(x, forces), st.starts, axis=0)
        F, M = self._subtree_sum @ F, self._subtree_sum @ M
        # Rigid patch loads of all children at once (weights w sum to 1 per child):
        # f_j = w_j (F + omega x r_j), r about the weighted centroid c, J omega = tau with
        # J = sum w (|r|^2 I - r r^T) and tau the moment about c.
        kids = np.asarray(self.children)
        child, starts, w = self._patch_child, self._patch_starts, self._patch_weights
        xj = x[self._patch_nodes]
        centroid = np.add.reduceat(w[:, None] * xj, starts, axis=0)
        r = xj - centroid[child]
        Fk = F[kids]
        tau = M[kids] - cross_rows(centroid, Fk)
        rr = np.einsum("ni,ni->n", r, r)
        inertia = rr[:, None, None] * np.eye(3) - r[:, :, None] * r[:, None, :]
        J = np.add.reduceat(w[:, None, None] * inertia, starts, axis=0)
        omega = np.einsum("cij,cj->ci", np.linalg.pinv(J, rcond=INTERFACE_RCOND), tau)
        load = w[:, None] * (Fk[child] + cross_rows(omega[child], r))
        out = np.zeros_like(forces)
        out[self._load_nodes] = self._load_sum @ load
        return out

    def step(self, state: State, forces: np.ndarray) -> State:
        """Advance one step under external nodal forces (n,3) on the whole mesh."""
        f = check_forces(forces, self.mesh.n_nodes)
        t0 = time.perf_counter()
        inner_state = self._inner_state(state)
        f_ext, f_local = self.local_forces(state, f)
        t1 = time.perf_counter()
        inner = self.inner.step(inner_state, f_local)
        t2 = time.perf_counter()
        u, x, (rotation, origin) = self.place(inner.u)
        motion = FrameMotion.from_arrays(state.aux).advanced(rotation, origin, self.dt)
        self._check_frames(motion, inner.time)
        t3 = time.perf_counter()
        reaction = self.interface_forces(f_ext, x)
        t4 = time.perf_counter()
        for key, dt in zip(self.timings, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
            self.timings[key] += dt
        self.steps += 1
        aux = {
            "domain_u": inner.u,
            "domain_v": inner.v,
            "domain_acc": inner.acc,
            **{f"domain_{k}": a for k, a in inner.aux.items()},
            **motion.as_arrays(),
            "interface_forces": reaction,
        }
        v, acc = fused_step.backward_rates(u, state.u, state.v, self.dt)  # (implicit Euler)
        return State(u, v, acc, inner.time, aux)

    def _check_frames(self, motion: FrameMotion, t: float) -> None:
        """Raise `SimulationError` when a frame turns by more than MAX_FRAME_TURN in one step
        or stops being finite: the lagged frame kinematics have gone unstable."""
        turn = np.linalg.norm(motion.omega, axis=1) * self.dt
        bad = ~np.isfinite(turn) | (turn > MAX_FRAME_TURN)
        if np.any(bad):
            k = int(np.flatnonzero(bad)[0])
            raise SimulationError(
                f"substructured step to t = {t:.4g} s: the frame of domain {k} turned by"
                f" {turn[k]:.3g} rad in one step (more than {MAX_FRAME_TURN}); the"
                " explicitly lagged frame motion is unstable at this softness and time step"
                " (use a smaller dt, a stiffer material, or inertial=False)",
                frame=max(int(round(t / self.dt)) - 1, 0),  # (the steps taken since any
                # start: a second run's same failure read frame 34, not 17)
            )

    def kinetic_energy(self, state: State) -> float:
        """0.5 v^T M v of the world velocity with the lumped global masses."""
        return 0.5 * float(np.sum(self.global_mass[:, None] * state.v**2))


def build_substructured(
    setup: Setup, options: BuildOptions, domains: Domains, workers: int = 1
) -> SubstructuredSimulator:
    """NNWarp substructured on ``domains`` for a set-up (the scenes' ``[mesh] domains``),
    with ``options.net`` (default the shipped net of the body's material), stepped in
    ``workers`` processes (1 or 2)."""
    body = setup.body
    if body.moving is not None:
        raise ParameterError(
            "substructured NNWarp does not hold prescribed displacements (moving"
            " constraints); drop [mesh] domains, or use linear, nnwarp or full"
        )
    if body.constrained:
        raise ParameterError(
            "substructured NNWarp anchors whole nodes only; this body has per-component"
            " constraints (fixed_dofs): drop [mesh] domains or the per-component constraints"
        )
    net = options.net if options.net is not None else load_shipped_net(body.material)
    linear = setup.linear_model(options.backend)
    linear.pop("fixed_dofs")
    linear["factor_dtype"] = options.solve_dtype
    return SubstructuredSimulator(
        setup.mesh,
        setup.anchors,
        domains,
        net,
        **linear,
        net_dtype=net_dtype(options),  # every domain's, like full space's
        field=setup.feature_field(),
        workers=workers,
        material=body.constitutive(),
        repair=options.repair,
    )
