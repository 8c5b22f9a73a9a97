"""Linear tetrahedral elements: shape-function gradients, deformation gradients, and the
element force and Hessian from a material's stress and its derivative.

For a tet with nodes 0..3, barycentric shape functions N_a have constant gradients g_a:
with Dm = [X1-X0, X2-X0, X3-X0] (columns), rows of Dm^-1 are g_1..g_3 and
g_0 = -(g_1 + g_2 + g_3). The deformation gradient is F = I + sum_a u_a g_a^T.
For an energy V psi(F) the element force on node a is f_a = V P g_a (P = dpsi/dF), and
the element Hessian block (a,b) is V sum_jl dP[i j, k l] g_aj g_bl.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from nnwarp.errors import MeshError


def shape_gradients(X: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Barycentric shape-function gradients and rest volumes.

    Parameters
    ----------
    X : (n,3) rest positions.
    tets : (m,4) node indices, positively oriented.

    Returns
    -------
    grads : (m,4,3) gradient of each node's shape function in each tet.
    volumes : (m,) rest volumes.
    """
    x0 = X[tets[:, 0]]
    Dm = np.transpose(X[tets[:, 1:]] - x0[:, None, :], (0, 2, 1))
    det = np.linalg.det(Dm)
    if np.any(det <= 0):
        bad = int(np.flatnonzero(det <= 0)[0])
        raise MeshError(f"tet {bad} is inverted or degenerate (6V = {det[bad]:.3e})")
    inv = np.linalg.inv(Dm)
    grads = np.empty((len(tets), 4, 3))
    grads[:, 1:, :] = inv
    grads[:, 0, :] = -inv.sum(axis=1)
    return grads, det / 6.0


def deformation_gradients(grads: np.ndarray, tets: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Per-tet deformation gradients F = I + du/dX.

    Parameters
    ----------
    grads : (m,4,3) shape-function gradients.
    tets : (m,4) node indices.
    u : (n,3) nodal displacements.

    Returns
    -------
    (m,3,3) deformation gradients.
    """
    F = np.einsum("mai,maj->mij", u[tets], grads)
    F[:, 0, 0] += 1.0
    F[:, 1, 1] += 1.0
    F[:, 2, 2] += 1.0
    return F


def element_forces(grads: np.ndarray, volumes: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Element internal forces (gradient of V psi) on each element node.

    Parameters
    ----------
    grads : (m,4,3) shape-function gradients.
    volumes : (m,) rest volumes.
    P : (m,3,3) first Piola-Kirchhoff stresses.

    Returns
    -------
    (m,4,3) force of each element on each of its nodes (f_a = V P g_a).
    """
    return np.einsum("mij,maj->mai", P, grads) * volumes[:, None, None]


def strain_displacement(grads: np.ndarray) -> np.ndarray:
    """B matrices mapping an element's 12 nodal displacements to vec(F - I).

    Parameters
    ----------
    grads : (m,4,3) shape-function gradients.

    Returns
    -------
    (m,9,12) with B[e, 3i+j, 3a+i] = g_aj (row-major vec of F, DOF order 3a + i).
    """
    m = len(grads)
    B = np.zeros((m, 3, 3, 4, 3))
    gT = grads.transpose(0, 2, 1)
    for i in range(3):
        B[:, i, :, :, i] = gT
    return B.reshape(m, 9, 12)


def element_hessians(
    grads: np.ndarray, volumes: np.ndarray, dP: np.ndarray, B: np.ndarray | None = None
) -> np.ndarray:
    """Element Hessians V B^T dP B of V psi with respect to the 12 nodal displacements.

    Parameters
    ----------
    grads : (m,4,3) shape-function gradients.
    volumes : (m,) rest volumes.
    dP : (m,9,9) derivative of P, row-major (dP[e, 3i+j, 3k+l] = dP_ij / dF_kl).
    B : (m,9,12) precomputed `strain_displacement(grads)`, built when None.

    Returns
    -------
    (m,12,12) Hessians, DOF order 3*a + i for element node a and axis i.
    """
    if B is None:
        B = strain_displacement(grads)
    H = np.matmul(B.transpose(0, 2, 1), np.matmul(dP, B))
    H *= volumes[:, None, None]
    return H


def gradient_operator(grads: np.ndarray, tets: np.ndarray, n_nodes: int) -> sp.csr_matrix:
    """The sparse map from nodal displacements to displacement gradients.

    ``(G @ u.ravel()).reshape(m,3,3) == deformation_gradients(grads, tets, u) - I``, and
    ``G.T @ (V P).ravel()`` assembles the element forces of stresses P: one sparse
    product each way instead of per-element einsums.

    Parameters
    ----------
    grads : (m,4,3) shape-function gradients.
    tets : (m,4) node indices.
    n_nodes : number of nodes n.

    Returns
    -------
    (9m, 3n) CSR matrix; row 9e + 3i + j holds g_aj at column 3 tets[e,a] + i.
    """
    m = len(tets)
    e, i, j, a = np.meshgrid(np.arange(m), np.arange(3), np.arange(3), np.arange(4), indexing="ij")
    rows = (9 * e + 3 * i + j).ravel()
    cols = (3 * tets[e, a] + i).ravel()
    vals = grads[e, a, j].ravel()
    return sp.csr_matrix((vals, (rows, cols)), shape=(9 * m, 3 * n_nodes))
