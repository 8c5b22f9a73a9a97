"""Per-node displacement gradients, curls and rotations (paper Eq. 6).

For node i with edge neighbours j, let ``P_i = [X_j - X_i]`` (3 x deg) and
``U_i = [u_j - u_i]`` (3 x deg). The least-squares displacement gradient is

    G_i = U_i P_i^T (P_i P_i^T)^-1,

i.e. the 3x3 matrix minimizing ``sum_j |G_i (X_j - X_i) - (u_j - u_i)|^2``; it reproduces
any affine field ``u = A X + c`` exactly. Writing ``c_ij = (P_i P_i^T)^-1 (X_j - X_i)``,

    G_i[a, b] = sum_j c_ij[b] (u_j[a] - u_i[a]),

which is linear in u, so all gradients are one sparse (9n, 3n) matrix ``G`` built once per
mesh. The curl ``w_i`` is the axial vector of the skew part ``(G_i - G_i^T)/2`` (so that
``[w_i]_x = skew(G_i)`` and a rigid infinitesimal rotation ``u = w0 x X`` gives ``w_i = w0``;
this is half the vector-calculus curl). It is again linear in u: a sparse (3n, 3n) matrix
``W``. The node's rotation is ``R_i = exp([w_i]_x)`` (Rodrigues' formula).

Flattening conventions: u is node-major, ``u[3*i + a]``; ``G_i[a, b]`` sits at row
``9*i + 3*a + b``; ``w_i[a]`` at row ``3*i + a``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from nnwarp.errors import ParameterError
from nnwarp.mesh.tetmesh import TetMesh

# Rows of G_i (flattened 3*a + b) whose half-difference is w_i: w[0] = (G[2,1] - G[1,2])/2,
# w[1] = (G[0,2] - G[2,0])/2, w[2] = (G[1,0] - G[0,1])/2.
_CURL_PLUS = np.array([7, 2, 3], dtype=np.int64)
_CURL_MINUS = np.array([5, 6, 1], dtype=np.int64)

# Below this rotation angle (radians) Rodrigues' coefficients use their Taylor series.
RODRIGUES_TAYLOR_ANGLE = 1e-4


def _check_nodal(v: np.ndarray, n: int, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    if v.shape != (n, 3):
        raise ParameterError(f"{what} must have shape ({n}, 3), got {v.shape}")
    return v


def _pinv_sym3(A: np.ndarray, rcond: float) -> tuple[np.ndarray, np.ndarray]:
    """Batched pseudo-inverse of symmetric positive semi-definite 3x3 matrices.

    Parameters
    ----------
    A : (n,3,3) symmetric PSD matrices.
    rcond : eigenvalues at or below ``rcond * max eigenvalue`` (per matrix) are dropped.

    Returns
    -------
    Ainv : (n,3,3) pseudo-inverses (the exact inverse where A is well conditioned).
    rank : (n,) number of eigenvalues kept.
    """
    lam, V = np.linalg.eigh(A)
    keep = lam > rcond * lam[:, -1:]
    inv = np.where(keep, 1.0 / np.where(keep, lam, 1.0), 0.0)
    return np.einsum("nik,nk,njk->nij", V, inv, V), keep.sum(axis=1)


@dataclass(frozen=True)
class GradientOperator:
    """Sparse maps from nodal displacements to nodal gradients and curls (Eq. 6).

    Build with `GradientOperator.from_mesh`; apply with `gradients` and `curl` (or use the
    matrices directly on flattened displacements).

    Attributes
    ----------
    G : (9n,3n) CSR matrix; ``G @ u.ravel()`` stacks every ``G_i`` flattened row-major.
    W : (3n,3n) CSR matrix; ``W @ u.ravel()`` stacks every curl ``w_i``.
    rank : (n,) int rank of each node's ``P_i P_i^T`` (3 except for degenerate
        neighbourhoods, where the pseudo-inverse was used).
    """

    G: sp.csr_matrix
    W: sp.csr_matrix
    rank: np.ndarray

    @property
    def n_nodes(self) -> int:
        return self.W.shape[0] // 3

    @classmethod
    def from_mesh(cls, mesh: TetMesh, rcond: float = 1e-10) -> GradientOperator:
        """Build the operators for a mesh, vectorized over its edges.

        Parameters
        ----------
        mesh : the mesh; neighbours are the nodes sharing an edge (``mesh.edges``).
        rcond : relative eigenvalue cut-off of the pseudo-inverse of ``P_i P_i^T``. A
            valid tet mesh always gives each node three non-coplanar neighbours, so
            ``P_i P_i^T`` is invertible and the cut-off never acts; if a neighbourhood
            is degenerate (e.g. coplanar), the pseudo-inverse yields the minimum-norm
            gradient, which is exact along the spanned directions and zero across them.

        Returns
        -------
        GradientOperator
        """
        n = mesh.n_nodes
        e = mesh.edges
        # Directed edges i -> j, both ways.
        i = np.concatenate([e[:, 0], e[:, 1]])
        j = np.concatenate([e[:, 1], e[:, 0]])
        d = mesh.X[j] - mesh.X[i]  # (2k,3) columns of P_i
        PPt = np.zeros((n, 3, 3))
        np.add.at(PPt, i, d[:, :, None] * d[:, None, :])
        Minv, rank = _pinv_sym3(PPt, rcond)
        c = np.einsum("eab,eb->ea", Minv[i], d)  # (2k,3) c_ij
        csum = np.zeros((n, 3))
        np.add.at(csum, i, c)

        # B (3n, n): row 3*i + b holds c_ij[b] at column j and -sum_j c_ij[b] at column i,
        # so G_i[a, b] = B[3i + b] . u[:, a]: row 9i + 3a + b of G is row 3i + b of B with
        # each column j moved to 3j + a. Built as CSR directly (kron + permute is slower).
        nodes = np.arange(n)
        b_rows = np.concatenate([3 * i[:, None] + np.arange(3), 3 * nodes[:, None] + np.arange(3)])
        b_cols = np.concatenate([np.repeat(j, 3), np.repeat(nodes, 3)])
        b_vals = np.concatenate([c.ravel(), -csum.ravel()])
        B = sp.csr_matrix((b_vals, (b_rows.ravel(), b_cols)), shape=(3 * n, n))
        B.sum_duplicates()
        src = (3 * nodes[:, None, None] + np.arange(3)[None, None, :]).repeat(3, axis=1).ravel()
        comp = np.tile(np.repeat(np.arange(3), 3), n)  # a of each G row
        lengths = np.diff(B.indptr)[src]
        indptr = np.zeros(9 * n + 1, dtype=np.int64)
        np.cumsum(lengths, out=indptr[1:])
        offset = np.repeat(B.indptr[src] - indptr[:-1], lengths)
        take = np.arange(indptr[-1]) + offset
        cols = 3 * B.indices[take] + np.repeat(comp, lengths)
        G = sp.csr_matrix((B.data[take], cols, indptr), shape=(9 * n, 3 * n))

        # W = S G with S picking half-differences of the skew entries of each G_i.
        wr = np.arange(3 * n)
        node = wr // 3
        comp = wr % 3
        s_rows = np.concatenate([wr, wr])
        s_cols = np.concatenate([9 * node + _CURL_PLUS[comp], 9 * node + _CURL_MINUS[comp]])
        s_vals = np.concatenate([np.full(3 * n, 0.5), np.full(3 * n, -0.5)])
        S = sp.csr_matrix((s_vals, (s_rows, s_cols)), shape=(3 * n, 9 * n))
        W = (S @ G).tocsr()
        W.sum_duplicates()
        rank.setflags(write=False)
        return cls(G=G, W=W, rank=rank)

    def gradients(self, u: np.ndarray) -> np.ndarray:
        """Least-squares displacement gradients of every node.

        Parameters
        ----------
        u : (n,3) nodal displacements.

        Returns
        -------
        (n,3,3) array, ``G_i[a, b] = d u_a / d X_b`` at node i.
        """
        n = self.n_nodes
        u = _check_nodal(u, n, "displacement u")
        return (self.G @ u.ravel()).reshape(n, 3, 3)

    def curl(self, u: np.ndarray) -> np.ndarray:
        """Axial vectors of the skew parts of the nodal gradients.

        Parameters
        ----------
        u : (n,3) nodal displacements.

        Returns
        -------
        (n,3) array w with ``[w_i]_x = (G_i - G_i^T) / 2``.
        """
        n = self.n_nodes
        u = _check_nodal(u, n, "displacement u")
        return (self.W @ u.ravel()).reshape(n, 3)


def skew(w: np.ndarray) -> np.ndarray:
    """Cross-product matrices.

    Parameters
    ----------
    w : (...,3) vectors, e.g. (n,3) or one (3,).

    Returns
    -------
    (...,3,3) array K with ``K_i v = w_i x v``.
    """
    w = np.asarray(w, dtype=np.float64)
    K = np.zeros((*w.shape[:-1], 3, 3))
    K[..., 0, 1] = -w[..., 2]
    K[..., 0, 2] = w[..., 1]
    K[..., 1, 0] = w[..., 2]
    K[..., 1, 2] = -w[..., 0]
    K[..., 2, 0] = -w[..., 1]
    K[..., 2, 1] = w[..., 0]
    return K


def _rodrigues_coefficients(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of ``exp([w]_x) = I + A [w]_x + B [w]_x^2`` per row of w (n,3); see
    `rotations_from_curl` for the forms and the Taylor branch."""
    t2 = np.einsum("ni,ni->n", w, w)
    t = np.sqrt(t2)
    small = t < RODRIGUES_TAYLOR_ANGLE
    ts = np.where(small, 1.0, t)
    A = np.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, np.sin(ts) / ts)
    half = np.sin(0.5 * ts) / (0.5 * ts)
    B = np.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, 0.5 * half * half)
    return A, B


def rotations_from_curl(w: np.ndarray) -> np.ndarray:
    """Rotation matrices ``R_i = exp([w_i]_x)`` by Rodrigues' formula.

    ``R = I + A K + B K^2`` with ``K = [w]_x``, ``t = |w|``, ``A = sin(t)/t`` and
    ``B = (1 - cos t)/t^2 = 2 sin^2(t/2)/t^2`` (the half-angle form avoids cancellation).
    Below ``t = 1e-4`` both coefficients use their Taylor series through ``t^4``
    (truncation error below 1e-26), so ``w -> 0`` and ``w = 0`` are exact.

    Parameters
    ----------
    w : (n,3) rotation vectors (axis times angle in radians).

    Returns
    -------
    (n,3,3) proper rotation matrices.
    """
    w = np.asarray(w, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != 3:
        raise ParameterError(f"rotation vectors w must have shape (n, 3), got {w.shape}")
    A, B = _rodrigues_coefficients(w)
    K = skew(w)
    R = A[:, None, None] * K + B[:, None, None] * (K @ K)
    R[:, [0, 1, 2], [0, 1, 2]] += 1.0
    return R


def rotate_nodal(R: np.ndarray, f: np.ndarray, transpose: bool = False) -> np.ndarray:
    """Rotate one vector per node.

    Parameters
    ----------
    R : (n,3,3) per-node matrices.
    f : (n,3) per-node vectors.
    transpose : apply ``R_i^T`` instead of ``R_i``.

    Returns
    -------
    (n,3) array ``R_i f_i`` (or ``R_i^T f_i``).
    """
    R = np.asarray(R, dtype=np.float64)
    f = np.asarray(f, dtype=np.float64)
    if R.ndim != 3 or R.shape[1:] != (3, 3) or f.shape != (R.shape[0], 3):
        raise ParameterError(
            f"rotate_nodal needs R (n,3,3) and f (n,3) with the same n, got {R.shape}, {f.shape}"
        )
    return np.einsum("nji,nj->ni" if transpose else "nij,nj->ni", R, f)


def rotate_by_curl(w: np.ndarray, f: np.ndarray, transpose: bool = False) -> np.ndarray:
    """``exp([w_i]_x) f_i`` (or its transpose applied) without forming the matrices.

    Rodrigues' formula on vectors: ``R f = f + A w x f + B w x (w x f)`` with the
    coefficients A, B of `rotations_from_curl` (same Taylor branch), and ``R^T`` is
    ``exp(-[w]_x)``, i.e. A's sign flips. Equals ``rotate_nodal(rotations_from_curl(w),
    f, transpose)`` to round-off, at a fraction of the cost (no (n,3,3) arrays).

    Parameters
    ----------
    w : (n,3) rotation vectors.
    f : (n,3) vectors.
    transpose : apply ``R_i^T``.

    Returns
    -------
    (n,3) rotated vectors.
    """
    w = np.asarray(w, dtype=np.float64)
    f = np.asarray(f, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != 3 or f.shape != w.shape:
        raise ParameterError(
            f"rotate_by_curl needs w and f of the same shape (n, 3), got {w.shape}, {f.shape}"
        )
    A, B = _rodrigues_coefficients(w)
    wf = cross_rows(w, f)
    wwf = cross_rows(w, wf)
    if transpose:
        A = -A
    wf *= A[:, None]
    wwf *= B[:, None]
    wf += wwf
    wf += f
    return wf


def cross_rows(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Row-wise u x v for (n,3) arrays (np.cross's axis handling costs more on small n)."""
    out = np.empty_like(u)
    out[:, 0] = u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1]
    out[:, 1] = u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2]
    out[:, 2] = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    return out
