"""Vectorized assembly of global vectors and sparse matrices, and an elastic body.

`Assembler` precomputes, once per mesh and constraint set, where each entry of each
element's 12 x 12 matrix lands in the CSR data array of the global matrix restricted to
the free DOFs. Constraints are whole anchored nodes (all three DOFs fixed, the common
case) and, optionally, single fixed DOFs ``3 * node + component`` (a symmetry plane, a
sliding support, plane strain). Assembling is then one `np.bincount` over all element
entries: no Python loop over elements and no COO-to-CSR conversion per call.

`ElasticBody` couples the assembler with a material: total energy, internal forces and
tangent stiffness at a displacement u, plus mass matrices and Rayleigh damping.
"""

from __future__ import annotations

import weakref
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from nnwarp.errors import ParameterError
from nnwarp.fem import fused as _fused
from nnwarp.fem.elements import (
    deformation_gradients,
    element_forces,
    element_hessians,
    shape_gradients,
    strain_displacement,
)
from nnwarp.fem.materials import NeoHookean, check_density
from nnwarp.fem.projection import project_psd
from nnwarp.mesh.tetmesh import TetMesh

ROUND_OFF = 4.0
"""Factor of `ElasticBody.force_round_off` over ``eps (|mu| + |lam|) ||S||``: 5-30 x the
round-off measured (the estimate's docstring), so that a Newton floor set to it is
reached, and small beside any load it can resolve."""


def indices(values: object, n: int, what: str) -> np.ndarray:
    """(k,) int64 indices in [0, n) from an integer array of any shape.

    Raises
    ------
    ParameterError
        If the values are not integers (a boolean mask or floats were cast silently
        before: a mask of 9 anchors became nodes 0 and 1) or one is out of range; the
        message starts with ``what``.
    """
    a = np.asarray(values)
    if a.size and not np.issubdtype(a.dtype, np.integer):
        hint = "; for a mask use np.flatnonzero(mask)" if a.dtype == bool else ""
        raise ParameterError(f"{what} indices must be integers, got dtype {a.dtype}{hint}")
    a = a.astype(np.int64).ravel()
    bad = a[(a < 0) | (a >= n)]
    if bad.size:
        raise ParameterError(f"{what} {int(bad[0])} is out of range [0, {n - 1}]")
    return a


def _free_rigid_motions(X: np.ndarray, held: np.ndarray) -> int:
    """How many of the six rigid motions of the nodes X (k,3) the held DOFs (k,3) bool
    leave free: the rank deficit of the motions' values there (translations e_c,
    rotations e_a x (x - centroid) / size)."""
    size = max(float(np.ptp(X, axis=0).max()), 1e-300)
    r = (X - X.mean(axis=0)) / size
    modes = np.zeros((len(X), 3, 6))  # the six rigid motions' displacement at each node
    modes[:, [0, 1, 2], [0, 1, 2]] = 1.0
    for axis in range(3):
        modes[:, :, 3 + axis] = np.cross(np.eye(3)[axis], r)
    rows = modes[held]  # (held DOFs, 6)
    sv = np.linalg.svd(rows, compute_uv=False) if len(rows) else np.zeros(0)
    return 6 - int(np.sum(sv > 1e-8 * max(float(sv.max(initial=0.0)), 1.0)))


class _Pattern:
    """The CSR pattern of one mesh's free-DOF matrix under one set of fixed DOFs, shared
    by every `Assembler` of that mesh and those DOFs (`_shared_pattern`).

    Attributes
    ----------
    arrays : (slot (m*144,), indices (nnz,), indptr (f+1,)) as `Assembler._block_pattern`
        returns them; the slots read-only (the CSR arrays are every assembled matrix's
        own, as they were for the matrices of one assembler before).
    """

    __slots__ = ("__weakref__", "_element_slots", "arrays", "n_tets")

    def __init__(self, arrays: tuple[np.ndarray, np.ndarray, np.ndarray], n_tets: int) -> None:
        arrays[0].setflags(write=False)
        self.arrays = arrays
        self.n_tets = n_tets
        self._element_slots: np.ndarray | None = None

    @property
    def element_slots(self) -> np.ndarray:
        """(m,144) the slots as int32 (int64 past its range), made on first use."""
        if self._element_slots is None:
            slot, indices, _ = self.arrays
            dtype = np.int32 if len(indices) < np.iinfo(np.int32).max else np.int64
            self._element_slots = slot.astype(dtype).reshape(self.n_tets, 144)
        return self._element_slots


_PATTERNS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
"""mesh -> {fixed DOFs' bytes -> _Pattern}, the values weak: a pattern lives while an
assembler holds it, or while it is the last one made (`_LAST_PATTERN`). A simulator's
set-up builds several assemblers of one mesh and one set of anchors (its linear model,
the physics check, the refinement, the repair; a choice among nets builds a simulator a
net): on the dragon the pattern took 0.15 s each, 14 times in ``nnwarp solve --method
auto --refine 10``. A `TetMesh` is immutable (its arrays are read-only), so the key is
its identity."""


_LAST_PATTERN: list[_Pattern] = []
"""The pattern made last, kept alive: the steps of one run (a choice among nets, its
refinement, the buckling check, the physics check) build their simulators one after the
other, each after the last one's assemblers are gone."""


def _shared_pattern(mesh: TetMesh, dof_fixed: np.ndarray) -> _Pattern | None:
    """The pattern an assembler of ``mesh`` with these fixed DOFs (n,3) bool holds, or None."""
    patterns = _PATTERNS.get(mesh)
    return None if patterns is None else patterns.get(np.packbits(dof_fixed).tobytes())


def _share_pattern(mesh: TetMesh, dof_fixed: np.ndarray, assembler: Assembler) -> _Pattern:
    """The just computed pattern of ``assembler`` made shared (`_PATTERNS`)."""
    pattern = _Pattern((assembler._slot, assembler._indices, assembler._indptr), mesh.n_tets)
    patterns = _PATTERNS.setdefault(mesh, weakref.WeakValueDictionary())
    patterns[np.packbits(dof_fixed).tobytes()] = pattern
    _LAST_PATTERN[:] = [pattern]
    return pattern


class Assembler:
    """Index maps from element DOFs to global free DOFs and CSR storage.

    Parameters
    ----------
    mesh : the mesh.
    fixed_nodes : (k,) indices of anchored nodes; all their DOFs are removed.
    fixed_dofs : (j,) further fixed DOF indices ``3 * node + component`` (component 0,
        1, 2 for x, y, z) into the flattened (3n,) DOF vector; a node whose three DOFs
        are all listed counts as anchored.

    Attributes
    ----------
    fixed_nodes : (a,) sorted nodes with all three DOFs fixed (the anchors).
    free_nodes : (n - a,) sorted nodes with at least one free DOF.
    free_dofs : (f,) sorted indices into the flattened (3n,) DOF vector of the free DOFs.
    fixed_dofs : (3n - f,) sorted indices of the fixed DOFs (anchors' included).
    partial_dofs : (p,) sorted fixed DOFs of nodes that are not anchored (empty when
        only whole nodes are fixed).
    n_free : number of free DOFs.
    """

    def __init__(
        self,
        mesh: TetMesh,
        fixed_nodes: np.ndarray | None = None,
        fixed_dofs: np.ndarray | None = None,
    ) -> None:
        self.mesh = mesh
        n = mesh.n_nodes
        dof_fixed = np.zeros((n, 3), dtype=bool)
        if fixed_nodes is not None:
            dof_fixed[indices(fixed_nodes, n, f"{mesh.name}: anchor node")] = True
        if fixed_dofs is not None:
            dofs = indices(fixed_dofs, 3 * n, f"{mesh.name}: fixed DOF (3 * node + component)")
            dof_fixed.reshape(-1)[dofs] = True
        fixed = dof_fixed.all(axis=1)
        if dof_fixed.all():
            raise ParameterError(f"{mesh.name}: every node is anchored; nothing to simulate")
        self.fixed_nodes = np.flatnonzero(fixed)
        self.free_nodes = np.flatnonzero(~fixed)
        self.free_dofs = np.flatnonzero(~dof_fixed.reshape(-1))
        self.fixed_dofs = np.flatnonzero(dof_fixed.reshape(-1))
        self.partial_dofs = np.flatnonzero((dof_fixed & ~fixed[:, None]).reshape(-1))
        self.n_free = len(self.free_dofs)
        self._pattern = _shared_pattern(mesh, dof_fixed)
        if self._pattern is None:
            self._slot, self._indices, self._indptr = self._block_pattern(mesh.tets, fixed)
            if self.partial_dofs.size:
                keep = ~dof_fixed[self.free_nodes].reshape(-1)
                self._slot, self._indices, self._indptr = self._drop_dofs(keep)
            self._pattern = _share_pattern(mesh, dof_fixed, self)
        self._slot, self._indices, self._indptr = self._pattern.arrays
        self.nnz = len(self._indices)

    def check_static_support(self) -> None:
        """Raise unless the fixed DOFs hold every part of the mesh against all six rigid
        motions, so that a static solve K u = f has one solution.

        Per connected part of the mesh (tets sharing nodes), the rigid motions' values at
        its fixed DOFs (translations e_c; rotations e_k x (x - centroid) / size) must
        have rank 6: one anchored node leaves the rotations about it free, collinear
        anchors the rotation about their line, and a part with no fixed DOF all six.
        A singular K would otherwise be factorized with a tiny pivot and give a huge
        displacement (measured: max |u| 9e12 on a beam anchored at one node).

        Raises
        ------
        ParameterError
            Naming the part (its first node), its fixed DOFs and the motions left free.
        """
        mesh, n = self.mesh, self.mesh.n_nodes
        tets = mesh.tets
        rows = np.repeat(tets[:, :1], 3, axis=1).ravel()
        A = sp.csr_matrix((np.ones(rows.size), (rows, tets[:, 1:].ravel())), shape=(n, n))
        parts, label = csgraph.connected_components(A, directed=False)
        fixed = np.zeros(3 * n, dtype=bool)
        fixed[self.fixed_dofs] = True
        fixed = fixed.reshape(n, 3)
        for part in range(parts):
            nodes = np.flatnonzero(label == part)
            held = fixed[nodes]
            free = _free_rigid_motions(mesh.X[nodes], held)
            if free:
                which = "all six rigid motions" if not held.any() else f"{free} rigid motion(s)"
                raise ParameterError(
                    f"{mesh.name}: the part with node {nodes[0]} ({len(nodes)} nodes) has"
                    f" {int(held.sum())} fixed DOF(s), which leave {which} free: a static"
                    " solve has no unique solution; anchor at least three nodes not on one"
                    " line in every part (or run a dynamic simulation)"
                )
        self._check_hinges(fixed)

    def _check_hinges(self, fixed: np.ndarray) -> None:
        """Raise where a piece of tets joined by shared triangles meets the rest at an edge
        or a corner only (two voxels touching along an edge) and turns there freely, the
        rest held as if rigid: a hinge is a zero-energy motion K does not see as one
        part's (the check by shared nodes passed it, and the static solve was singular).
        ``fixed`` (n,3) bool: the fixed DOFs."""
        mesh = self.mesh
        pairs = mesh.face_pairs[0]
        m = mesh.n_tets
        P = sp.csr_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
        pieces, piece = csgraph.connected_components(P, directed=False)
        if pieces == 1:
            return
        node_piece = np.unique(np.c_[mesh.tets.ravel(), np.repeat(piece, 4)], axis=0)
        shared = np.bincount(node_piece[:, 0], minlength=mesh.n_nodes) > 1
        for k in range(pieces):
            nodes = node_piece[node_piece[:, 1] == k, 0]
            joints = nodes[shared[nodes]]
            if not joints.size:
                continue  # a part of its own, checked above
            held = fixed[nodes] | shared[nodes, None]
            free = _free_rigid_motions(mesh.X[nodes], held)
            if free:
                first = int(np.flatnonzero(piece == k)[0])
                raise ParameterError(
                    f"{mesh.name}: the piece with tet {first} ({int(np.sum(piece == k))}"
                    f" tets) meets the rest at {joints.size} node(s) only (first: node"
                    f" {joints[0]}), an edge or a corner and no shared triangle, and turns"
                    f" there freely ({free} rigid motion(s)): a static solve has no unique"
                    " solution; join it by a face, anchor it, or run a dynamic simulation"
                )

    def _drop_dofs(self, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The pattern of the free-node matrix with only the DOFs ``keep`` (3 nf,) bool.

        The node-block pattern is sliced as a matrix whose data are the entries' own
        positions, so the slice says where each kept entry lands; every other entry
        goes to the discard bin, as anchored ones do.
        """
        nnz = len(self._indices)
        n3 = len(self._indptr) - 1
        tag = sp.csr_matrix(
            (np.arange(1, nnz + 1, dtype=np.float64), self._indices, self._indptr), shape=(n3, n3)
        )
        sub = tag[keep][:, keep].tocsr()
        sub.sort_indices()
        old = sub.data.astype(np.int64) - 1
        remap = np.full(nnz + 1, len(old), dtype=np.int64)
        remap[old] = np.arange(len(old))
        slot = remap[self._slot]
        return slot, sub.indices.astype(np.int32), sub.indptr.astype(np.int32)

    @staticmethod
    def _block_pattern(
        tets: np.ndarray, fixed: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """CSR pattern of the free-DOF matrix and each element entry's place in it.

        An anchor fixes all three DOFs of its node, so the free DOFs are the free nodes'
        in node order and the matrix is made of dense 3x3 blocks, one per pair of free
        nodes sharing a tet. The pattern is found on those node pairs (16 a tet, not 144
        DOF pairs), and a block's entries are placed arithmetically: row 3p+a of free
        node p with deg_p blocks starts at ``9 B_p + 3 a deg_p`` (B_p: blocks in earlier
        rows), and block (p, q) of rank r in that row holds columns ``3q + b`` at
        ``+ 3 r + b``. On the 414,800-tet refined dragon set-up takes 5.1 s and 1.5 GB at
        peak, against 15.1 s and 4.6 GB for sorting all DOF pairs; assembling is 1.6x
        faster too (no gather of the kept entries: anchored ones go to a discard bin).

        Returns
        -------
        slot : (m*144,) the CSR data index of each (e, 3i+a, 3j+b) element entry, or nnz
            (a discard bin) where node i or j is anchored.
        indices, indptr : int32 CSR column indices and row pointers.
        """
        nf = int((~fixed).sum())
        free_index = np.full(len(fixed), -1, dtype=np.int64)
        free_index[~fixed] = np.arange(nf)
        local = free_index[tets]  # (m,4)
        P = np.broadcast_to(local[:, :, None], (len(tets), 4, 4))
        Q = np.broadcast_to(local[:, None, :], (len(tets), 4, 4))
        free_pair = (P >= 0) & (Q >= 0)
        keys = np.where(free_pair, P * nf + Q, -1).ravel()
        unique, block = np.unique(keys, return_inverse=True)
        block = block.reshape(len(tets), 4, 4)
        if unique[0] == -1:  # pairs with an anchored node: no block
            unique = unique[1:]
            block = block - 1
        row, col = unique // nf, unique % nf
        first = np.searchsorted(row, np.arange(nf + 1))  # B_p: first block of each row
        degree = np.diff(first)
        nnz = 9 * len(unique)
        rank = np.arange(len(unique)) - first[row]
        base = 9 * first[row] + 3 * rank  # (blocks,) entry (a=0, b=0) of each block
        a = np.arange(3)[:, None]
        b = np.arange(3)[None, :]
        # Column indices: block u's entry (a, b) holds column 3 q + b.
        indices = np.empty(nnz, dtype=np.int32)
        place = base[:, None, None] + 3 * a * degree[row][:, None, None] + b
        indices[place.ravel()] = np.broadcast_to(3 * col[:, None, None] + b, place.shape).ravel()
        indptr = np.empty(3 * nf + 1, dtype=np.int64)
        indptr[:-1] = (9 * first[:-1, None] + 3 * np.arange(3) * degree[:, None]).ravel()
        indptr[-1] = nnz
        # Element entries (e, i, a, j, b) in (m,12,12) order.
        blk = np.where(block >= 0, block, 0)
        start = base[blk]  # (m,4,4)
        stride = 3 * degree[row[blk]]  # (m,4,4): row step of a in that block's row
        slot = (
            start[:, :, None, :, None]
            + a[None, None, :, None, :] * stride[:, :, None, :, None]
            + b[None, None, None, :, :]
        )
        slot = np.where(block[:, :, None, :, None] >= 0, slot, nnz)
        return slot.reshape(-1), indices, indptr.astype(np.int32)

    @property
    def element_slots(self) -> np.ndarray:
        """(m,144) int32 CSR data index of each element entry (e, 12 (3a+i) + 3b+k), or
        nnz where the entry is dropped (a fixed DOF): what a compiled kernel scatters
        element matrices with (`nnwarp.fem.fused.neo_hookean_stiffness`); shared by the
        assemblers of one pattern, not to be edited."""
        return self._pattern.element_slots

    def matrix(self, element_matrices: np.ndarray) -> sp.csr_matrix:
        """Assemble (m,12,12) element matrices into the (f,f) free-DOF CSR matrix."""
        data = np.bincount(
            self._slot, weights=element_matrices.reshape(-1), minlength=self.nnz + 1
        )[: self.nnz]
        return self.csr(data)

    def csr(self, data: np.ndarray) -> sp.csr_matrix:
        """The (f,f) free-DOF CSR matrix with this pattern and stored values data (nnz,)."""
        return sp.csr_matrix((data, self._indices, self._indptr), shape=(self.n_free, self.n_free))

    def linear_combination(self, terms: list[tuple[float, sp.csr_matrix]]) -> sp.csr_matrix:
        """sum_k c_k A_k of matrices assembled here, keeping the common CSR pattern exactly.

        scipy's sparse addition may prune entries that cancel, which would break the
        numeric refactorization that relies on a fixed pattern; this sums data arrays.
        """
        data = np.zeros(self.nnz)
        for coef, A in terms:
            if A.nnz != self.nnz or not np.array_equal(A.indices, self._indices):
                raise ValueError("matrix was not assembled by this Assembler")
            data += coef * A.data
        return sp.csr_matrix((data, self._indices, self._indptr), shape=(self.n_free, self.n_free))

    def vector(self, element_vectors: np.ndarray) -> np.ndarray:
        """Assemble (m,4,3) element vectors into (n,3) nodal vectors (all nodes)."""
        n = self.mesh.n_nodes
        idx = self.mesh.tets.reshape(-1)
        out = np.empty((n, 3))
        for i in range(3):
            out[:, i] = np.bincount(idx, weights=element_vectors[:, :, i].reshape(-1), minlength=n)
        return out

    def restrict(self, v: np.ndarray) -> np.ndarray:
        """(n,3) nodal vector -> (f,) free-DOF vector."""
        return np.asarray(v, dtype=np.float64).reshape(-1)[self.free_dofs]

    def expand(self, x: np.ndarray) -> np.ndarray:
        """(f,) free-DOF vector -> (n,3) nodal vector with zeros at the fixed DOFs."""
        out = np.zeros(3 * self.mesh.n_nodes)
        out[self.free_dofs] = x
        return out.reshape(-1, 3)


class ElasticBody:
    """A mesh, its anchors and a hyperelastic material: energy, forces, stiffness, mass.

    Parameters
    ----------
    mesh : rest mesh.
    material : object with `energy`, `pk1`, `dpk1` on (m,3,3) deformation gradients.
    anchors : (k,) anchored node indices (may be empty for a free body).
    density : mass per unit volume.
    project_hessian : project every dP/dF to positive semi-definite before assembling
        the tangent stiffness (Teran et al. 2005). Off by default: near equilibrium the
        assembled tangent is positive definite even where single elements are not, exact
        Newton converges quadratically, and Newton's diagonal shift handles the rest;
        on, every Newton step is a descent step but convergence becomes linear.
    fixed_dofs : (j,) further fixed DOFs ``3 * node + component`` (see `Assembler`).
    fused : evaluate a Neo-Hookean body's energy, forces and tangent (with its PSD
        projection) by the compiled kernels of `nnwarp.fem.fused`, one pass over the
        elements each; None (default): when the material is `NeoHookean` and numba is
        installed. False forces the numpy path (a material's `energy`, `pk1`, `dpk1`).

    Attributes
    ----------
    fused : whether the fused kernels are used; may be switched off on a built body
        (benchmarks/nonlinear.py compares both paths this way).
    last_projected : elements whose tangent was projected by the last `stiffness` call
        on the fused path (-1 on the numpy path or before any call).
    """

    def __init__(
        self,
        mesh: TetMesh,
        material: object,
        anchors: np.ndarray | None = None,
        density: float = 1.0,
        project_hessian: bool = False,
        fixed_dofs: np.ndarray | None = None,
        fused: bool | None = None,
    ) -> None:
        if not isinstance(mesh, TetMesh):  # every simulator's body: named, not AttributeError
            raise ParameterError(
                "mesh must be a TetMesh (nnwarp.mesh.load.load_mesh, or TetMesh(X, tets) for"
                f" arrays), got {type(mesh).__name__}"
            )
        if not all(hasattr(material, m) for m in ("energy", "pk1", "dpk1")):
            raise ParameterError(
                "material must be a material object (nnwarp.fem.materials, e.g."
                f" NeoHookean.from_young_poisson(E, nu) or material_by_name), got {material!r}"
            )
        check_density(density)
        self.mesh = mesh
        self.material = material
        self.density = float(density)
        self.project_hessian = project_hessian
        self.assembler = Assembler(mesh, anchors, fixed_dofs)
        self.grads, self.volumes = shape_gradients(mesh.X, mesh.tets)
        self.B = strain_displacement(self.grads)
        neo = type(material) is NeoHookean
        self._fused_request = fused
        self.fused = (neo and _fused.available()) if fused is None else bool(fused)
        self.last_projected = -1

    @property
    def fused(self) -> bool:
        """Whether the compiled kernels of `nnwarp.fem.fused` evaluate this body; may be
        switched on or off on a built body (on for a Neo-Hookean material only)."""
        return self._fused

    @fused.setter
    def fused(self, on: bool) -> None:
        if on and type(self.material) is not NeoHookean:
            raise ParameterError(
                f"fused kernels exist for NeoHookean only, not {type(self.material).__name__}"
            )
        self._fused = bool(on)

    @property
    def anchors(self) -> np.ndarray:
        """(a,) nodes with all three DOFs fixed."""
        return self.assembler.fixed_nodes

    @property
    def partial_dofs(self) -> np.ndarray:
        """(p,) fixed DOFs ``3 * node + component`` of nodes that are not anchored."""
        return self.assembler.partial_dofs

    def with_material(self, material: object, project_hessian: bool | None = None) -> ElasticBody:
        """The same mesh, constraints and density under another material (the fused
        kernels as asked at construction, where the material has them)."""
        project = self.project_hessian if project_hessian is None else project_hessian
        neo = type(material) is NeoHookean
        return ElasticBody(
            self.mesh,
            material,
            self.anchors,
            self.density,
            project,
            self.partial_dofs,
            fused=None if self._fused_request is None else self._fused_request and neo,
        )

    @cached_property
    def force_round_off(self) -> float:
        """Norm over the free DOFs of the round-off in `internal_forces` (force units):
        ``ROUND_OFF eps (|mu| + |lam|) ||S||``, S_a = sum over node a's tets of
        V_e |grad N_a| (the force a unit stress puts on the node). The stress of a
        nonlinear material near F = I is a difference of O(mu + lam) terms (Neo-Hookean:
        mu F - mu F^-T + ...), so its forces carry that much absolute round-off however
        small the load: measured as ||f_int(x) - K0 x|| at |x| ~ 1e-9: 0.12-0.18 of
        ``eps (|mu| + |lam|) ||S||`` (Neo-Hookean, StVK; E = 1e4 and 1e9, two
        resolutions) and 0.5-0.8 (co-rotational's SVD). Full FEM's Newton floor
        (`nnwarp.sim.full`)."""
        m = self.material
        scale = abs(float(m.mu)) + abs(float(m.lam))
        per_node = self.volumes[:, None] * np.linalg.norm(self.grads, axis=2)  # (m,4)
        S = np.bincount(self.mesh.tets.ravel(), per_node.ravel(), self.mesh.n_nodes)
        S_free = self.assembler.restrict(np.repeat(S[:, None], 3, axis=1))
        return ROUND_OFF * float(np.finfo(np.float64).eps) * scale * float(np.linalg.norm(S_free))

    @cached_property
    def node_volume(self) -> np.ndarray:
        """(n,) lumped nodal volume: a quarter of each incident tet's volume."""
        return self.mesh.node_volumes

    def deformation_gradients(self, u: np.ndarray) -> np.ndarray:
        """(m,3,3) deformation gradients for nodal displacements u (n,3)."""
        return deformation_gradients(self.grads, self.mesh.tets, u)

    def _fused_energy_forces(self, u: np.ndarray) -> tuple[float, np.ndarray]:
        return _fused.neo_hookean_energy_forces(
            u, self.mesh.tets, self.grads, self.volumes, self.material
        )

    def energy(self, u: np.ndarray) -> float:
        """Total elastic energy for displacements u (n,3)."""
        if self.fused:
            return self._fused_energy_forces(u)[0]
        F = self.deformation_gradients(u)
        return float(self.volumes @ self.material.energy(F))

    def internal_forces(self, u: np.ndarray) -> np.ndarray:
        """(n,3) gradient of the elastic energy with respect to u."""
        if self.fused:
            return self._fused_energy_forces(u)[1]
        P = self.material.pk1(self.deformation_gradients(u))
        return self.assembler.vector(element_forces(self.grads, self.volumes, P))

    def energy_and_forces(self, u: np.ndarray) -> tuple[float, np.ndarray]:
        """Total elastic energy and its gradient (n,3), sharing the F computation."""
        if self.fused:
            return self._fused_energy_forces(u)
        F = self.deformation_gradients(u)
        e = float(self.volumes @ self.material.energy(F))
        P = self.material.pk1(F)
        return e, self.assembler.vector(element_forces(self.grads, self.volumes, P))

    def stiffness(self, u: np.ndarray | None = None, project: bool | None = None) -> sp.csr_matrix:
        """(f,f) tangent stiffness on the free DOFs at u (rest when None).

        project : project every dP/dF to PSD first; None (default) follows the body's
            ``project_hessian``.
        """
        if u is None:
            u = np.zeros((self.mesh.n_nodes, 3))
        project = self.project_hessian if project is None else project
        if self.fused:
            asm = self.assembler
            data, self.last_projected = _fused.neo_hookean_stiffness(
                u,
                self.mesh.tets,
                self.grads,
                self.volumes,
                self.material,
                asm.element_slots,
                asm.nnz,
                project=project,
            )
            return asm.csr(data)
        dP = self.material.dpk1(self.deformation_gradients(u))
        if project:
            dP = project_psd(dP)
        return self.assembler.matrix(element_hessians(self.grads, self.volumes, dP, self.B))

    def mass_matrix(self, lumped: bool = True) -> sp.csr_matrix:
        """(f,f) mass matrix on the free DOFs, lumped (diagonal) or consistent.

        The consistent tet mass matrix is rho V / 20 (1 + delta_ab) per node pair and axis.
        """
        m = self.mesh.n_tets
        if lumped:
            block = np.eye(4) / 4.0
        else:
            block = (np.ones((4, 4)) + np.eye(4)) / 20.0
        Me = np.einsum("ab,ij->aibj", block, np.eye(3)).reshape(12, 12)
        Me = np.broadcast_to(Me, (m, 12, 12)) * (self.density * self.volumes)[:, None, None]
        return self.assembler.matrix(Me)
