"""Vectorized assembly of global vectors and sparse matrices, and an elastic body.

`Assembler` precomputes, once per mesh and anchor set, where each entry of each
element's 12 x 12 matrix lands in the CSR data array of the global matrix restricted to
the free DOFs. Assembling is then one `np.bincount` over all element entries: no Python
loop over elements and no COO-to-CSR conversion per call.

`ElasticBody` couples the assembler with a material: total energy, internal forces and
tangent stiffness at a displacement u, plus mass matrices and Rayleigh damping.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
import scipy.sparse as sp

from nnwarp.errors import ParameterError
from nnwarp.fem.elements import (
    deformation_gradients,
    element_forces,
    element_hessians,
    shape_gradients,
    strain_displacement,
)
from nnwarp.fem.projection import project_psd
from nnwarp.mesh.tetmesh import TetMesh


class Assembler:
    """Index maps from element DOFs to global free DOFs and CSR storage.

    Parameters
    ----------
    mesh : the mesh.
    fixed_nodes : (k,) indices of anchored nodes; all their DOFs are removed.

    Attributes
    ----------
    free_dofs : (f,) indices into the flattened (3n,) DOF vector of the free DOFs.
    n_free : number of free DOFs.
    """

    def __init__(self, mesh: TetMesh, fixed_nodes: np.ndarray | None = None) -> None:
        self.mesh = mesh
        n = mesh.n_nodes
        fixed = np.zeros(n, dtype=bool)
        if fixed_nodes is not None:
            idx = np.asarray(fixed_nodes, dtype=np.int64).ravel()
            if idx.size and (idx.min() < 0 or idx.max() >= n):
                raise ParameterError(f"anchor node index out of range [0, {n - 1}]")
            fixed[idx] = True
        if fixed.all():
            raise ParameterError(f"{mesh.name}: every node is anchored; nothing to simulate")
        self.fixed_nodes = np.flatnonzero(fixed)
        self.free_nodes = np.flatnonzero(~fixed)
        dof_fixed = np.repeat(fixed, 3)
        self.free_dofs = np.flatnonzero(~dof_fixed)
        self.n_free = len(self.free_dofs)
        full_to_free = np.full(3 * n, -1, dtype=np.int64)
        full_to_free[self.free_dofs] = np.arange(self.n_free)
        elem_dofs = (3 * mesh.tets[:, :, None] + np.arange(3)[None, None, :]).reshape(-1, 12)
        local = full_to_free[elem_dofs]
        rows = np.broadcast_to(local[:, :, None], (len(local), 12, 12)).ravel()
        cols = np.broadcast_to(local[:, None, :], (len(local), 12, 12)).ravel()
        keep = (rows >= 0) & (cols >= 0)
        self._keep = np.flatnonzero(keep)
        keys = rows[keep] * self.n_free + cols[keep]
        unique, self._slot = np.unique(keys, return_inverse=True)
        self._indices = (unique % self.n_free).astype(np.int32)
        row_of = unique // self.n_free
        self._indptr = np.searchsorted(row_of, np.arange(self.n_free + 1)).astype(np.int32)
        self.nnz = len(unique)

    def matrix(self, element_matrices: np.ndarray) -> sp.csr_matrix:
        """Assemble (m,12,12) element matrices into the (f,f) free-DOF CSR matrix."""
        data = np.bincount(
            self._slot, weights=element_matrices.reshape(-1)[self._keep], minlength=self.nnz
        )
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
        """(f,) free-DOF vector -> (n,3) nodal vector with zeros at anchors."""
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
    """

    def __init__(
        self,
        mesh: TetMesh,
        material: object,
        anchors: np.ndarray | None = None,
        density: float = 1.0,
        project_hessian: bool = False,
    ) -> None:
        if not np.isfinite(density) or density <= 0:
            raise ParameterError(f"density must be positive, got {density}")
        self.mesh = mesh
        self.material = material
        self.density = float(density)
        self.project_hessian = project_hessian
        self.assembler = Assembler(mesh, anchors)
        self.grads, self.volumes = shape_gradients(mesh.X, mesh.tets)
        self.B = strain_displacement(self.grads)

    @property
    def anchors(self) -> np.ndarray:
        return self.assembler.fixed_nodes

    @cached_property
    def node_volume(self) -> np.ndarray:
        """(n,) lumped nodal volume: a quarter of each incident tet's volume."""
        return self.mesh.node_volumes

    def deformation_gradients(self, u: np.ndarray) -> np.ndarray:
        """(m,3,3) deformation gradients for nodal displacements u (n,3)."""
        return deformation_gradients(self.grads, self.mesh.tets, u)

    def energy(self, u: np.ndarray) -> float:
        """Total elastic energy for displacements u (n,3)."""
        F = self.deformation_gradients(u)
        return float(self.volumes @ self.material.energy(F))

    def internal_forces(self, u: np.ndarray) -> np.ndarray:
        """(n,3) gradient of the elastic energy with respect to u."""
        P = self.material.pk1(self.deformation_gradients(u))
        return self.assembler.vector(element_forces(self.grads, self.volumes, P))

    def energy_and_forces(self, u: np.ndarray) -> tuple[float, np.ndarray]:
        """Total elastic energy and its gradient (n,3), sharing the F computation."""
        F = self.deformation_gradients(u)
        e = float(self.volumes @ self.material.energy(F))
        P = self.material.pk1(F)
        return e, self.assembler.vector(element_forces(self.grads, self.volumes, P))

    def stiffness(self, u: np.ndarray | None = None) -> sp.csr_matrix:
        """(f,f) tangent stiffness on the free DOFs at u (rest when None)."""
        if u is None:
            u = np.zeros((self.mesh.n_nodes, 3))
        dP = self.material.dpk1(self.deformation_gradients(u))
        if self.project_hessian:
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
