"""Projection of batched symmetric matrices onto the positive semi-definite cone.

Newton's method on a nonconvex energy (Neo-Hookean, StVK and co-rotational all are, under
compression or inversion) needs a positive semi-definite system matrix to produce a
descent direction. The element Hessian of a linear tetrahedron is V B^T H B, with V the
rest volume, B the (9,12) map from nodal displacements to vec(F) and H = dP/dF the (9,9)
material tangent. If H is PSD then x^T V B^T H B x = V (Bx)^T H (Bx) >= 0, so projecting
each H onto the PSD cone (clamping its negative eigenvalues) makes every element Hessian,
and their assembled sum, PSD. This is the eigenvalue clamping of Teran, Sifakis, Irving,
Fedkiw, "Robust quasistatic finite elements and flesh simulation", SCA 2005, done here
numerically on the full 9x9 tangent rather than through its analytic eigen-system.

The projection in the Frobenius norm of a symmetric H = Q diag(w) Q^T onto
{A : A >= eps I} is Q diag(max(w, eps)) Q^T.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from nnwarp.errors import ParameterError

__all__ = ["project_psd"]


def project_psd(H: ArrayLike, eps: float = 0.0) -> NDArray[np.float64]:
    """Clamp the eigenvalues of each symmetric matrix of a batch from below at eps.

    Parameters
    ----------
    H : (m,k,k) batch of matrices, e.g. dP/dF tangents (m,9,9); only the symmetric part
        (H + H^T)/2 is used.
    eps : floor of the eigenvalues, eps >= 0 (same unit as H). 0 gives the nearest PSD
        matrix; a small positive value makes the result positive definite.

    Returns
    -------
    (m,k,k) symmetric matrices whose eigenvalues are all >= eps. Matrices whose smallest
    eigenvalue is already >= eps are returned as their symmetric part, not recomputed.

    Raises
    ------
    ParameterError
        If H is not a (m,k,k) batch of square matrices, or eps is negative or non-finite.

    Notes
    -----
    One batched ``numpy.linalg.eigh`` over the batch (LAPACK syevd per matrix inside
    numpy's gufunc loop, no Python loop), then a batched reassembly only for the matrices
    that had an eigenvalue below eps.
    """
    A = np.asarray(H, dtype=np.float64)
    if A.ndim != 3 or A.shape[1] != A.shape[2]:
        raise ParameterError(f"H must be a batch of square matrices, shape (m,k,k); got {A.shape}")
    try:
        eps = float(eps)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"eps must be a real number, got {eps!r}") from exc
    if not math.isfinite(eps) or eps < 0.0:
        raise ParameterError(f"eps must be finite and >= 0, got {eps}")

    sym = 0.5 * (A + np.swapaxes(A, 1, 2))
    if sym.shape[0] == 0:
        return sym
    w, Q = np.linalg.eigh(sym)
    bad = w[:, 0] < eps
    if np.any(bad):
        Qb = Q[bad]
        wb = np.maximum(w[bad], eps)
        P = (Qb * wb[:, None, :]) @ np.swapaxes(Qb, 1, 2)
        sym[bad] = 0.5 * (P + np.swapaxes(P, 1, 2))
    return sym
