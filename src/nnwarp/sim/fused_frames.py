"""The refinement's node frames, compiled with numba (optional).

`nnwarp.sim.refine._NodeFrames` turns the tets' deformation gradients into one rotation
per node, the volume-weighted average of F at the node (sparse products, optionally
smoothed) put through the scaled Newton polar iteration of `nnwarp.sim.refine.polar_newton`
(Higham 1986), R <- (g R + R^-T / g) / 2 with g = |det R|^(-1/3); and it rotates each
node's 3-vector of a gradient by R_i or R_i^T twice an iteration (`_NodeFrames.apply`).
The numpy path makes each of these a dozen passes with (p,3) and (p,3,3) temporaries.
Here:

- `polar_newton` takes `BLOCK` nodes at a time through the iterations, its loops
  running along the block's nodes so that they vectorize; only libm's pow is called per
  node. The operations are numpy's, in numpy's order (cofactor columns as numpy's cross
  products, det = a . (b x c), |det| clamped at `DET_FLOOR`, R^-T = cof / det), without
  multiply-adds, so the factors are numpy's: bit for bit on the dragon, to round-off
  where numpy's pow differs (tests/sim/test_fused_frames.py). Nodes that are not
  rotated get the identity in the same pass;
- `sparse_times_matrices`: a CSR matrix (the node averages, the smoothing passes) times
  (s,3,3) matrices, nine running sums a row in the order of the row's entries, as
  scipy's product sums them (and equal to it on the dragon);
- `rotate_blocks`: g with each rotated node's 3-vector replaced by R_i g_i (or
  R_i^T g_i) in one pass, without the (p,3,3) and (p,3) gathers.

On the dragon (13,642 nodes with free DOFs; a 2-core machine loaded by another process,
min of repeats, three sittings) the polar factors took 1.2 ms against 4.8 ms in numpy,
two thirds of it in pow; the frames with one smoothing pass 3.3-3.8 ms against 7.3-7.9
ms, the sparse averages (1.1 ms, smoothing 0.8 ms) most of the rest; a rotation of a
gradient 0.055 ms against 0.71 ms. The kernels are serial: the frames are made once per
refined step or static solve, and on that machine the polar kernel split over two
numba threads (prange) took 2.0 ms (median 6.7) against 1.2 ms serial.

numba is an optional dependency (the ``fast`` extra): `available()` says whether the
kernels run compiled; the refiner uses them when it does and keeps the numpy path
otherwise (the kernels also run, slowly, as plain Python, which is how the tests check
them without numba).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from nnwarp import compiled
from nnwarp.errors import ParameterError

# error_model="numpy": a division by zero gives inf, as numpy's does, and lets the loops
# vectorize; no fastmath, so that no multiply-add is contracted.
_jit = compiled.jit(cache=True, nogil=True, error_model="numpy")

__all__ = [
    "BLOCK",
    "DET_FLOOR",
    "available",
    "polar_newton",
    "rotate_blocks",
    "sparse_times_matrices",
]

BLOCK = 64
"""Nodes the polar kernel takes through the iterations at once (its scratch, 20 x 64
floats, stays in L1)."""

DET_FLOOR = 1e-300
"""|det R| at or below which the polar iteration uses DET_FLOOR instead (as
`nnwarp.sim.refine.polar_newton`)."""


def available() -> bool:
    """Whether numba is installed, so that the kernels of this module run compiled."""
    return compiled.available()


@_jit
def _polar_kernel(
    F: np.ndarray, iterations: int, rotate: np.ndarray, floor: float, out: np.ndarray
) -> None:
    """out (n,9) = the polar iteration of F (n,9) (row-major 3x3), identity where not
    ``rotate``. Entry r = 3 i + j of the block scratch X is R_ij: column a of R is
    X[0], X[3], X[6], b is X[1], X[4], X[7], c is X[2], X[5], X[8]; C holds cof R."""
    n = F.shape[0]
    third = -1.0 / 3.0
    X = np.empty((9, BLOCK))
    C = np.empty((9, BLOCK))
    D = np.empty(BLOCK)
    G = np.empty(BLOCK)
    for start in range(0, n, BLOCK):
        m = min(BLOCK, n - start)
        for r in range(9):
            for q in range(m):
                X[r, q] = F[start + q, r]
        for _ in range(iterations):
            for q in range(m):
                a0, a1, a2 = X[0, q], X[3, q], X[6, q]
                b0, b1, b2 = X[1, q], X[4, q], X[7, q]
                c0, c1, c2 = X[2, q], X[5, q], X[8, q]
                # cofactor columns b x c, c x a, a x b (numpy's cross: u1 v2 - u2 v1, ...)
                x0 = b1 * c2 - b2 * c1
                x1 = b2 * c0 - b0 * c2
                x2 = b0 * c1 - b1 * c0
                C[0, q], C[3, q], C[6, q] = x0, x1, x2
                C[1, q] = c1 * a2 - c2 * a1
                C[4, q] = c2 * a0 - c0 * a2
                C[7, q] = c0 * a1 - c1 * a0
                C[2, q] = a1 * b2 - a2 * b1
                C[5, q] = a2 * b0 - a0 * b2
                C[8, q] = a0 * b1 - a1 * b0
                det = a0 * x0 + a1 * x1 + a2 * x2
                D[q] = det if abs(det) > floor else floor
            for q in range(m):  # the one scalar call a node (libm's pow)
                G[q] = abs(D[q]) ** third
            for q in range(m):
                D[q] = G[q] * D[q]
            for r in range(9):
                for q in range(m):
                    X[r, q] = 0.5 * (G[q] * X[r, q] + C[r, q] / D[q])
        for q in range(m):
            p = start + q
            if rotate[p]:
                for r in range(9):
                    out[p, r] = X[r, q]
            else:
                for r in range(9):
                    out[p, r] = 1.0 if r % 4 == 0 else 0.0


def polar_newton(
    F: np.ndarray, iterations: int = 4, rotate: np.ndarray | None = None
) -> np.ndarray:
    """`nnwarp.sim.refine.polar_newton`, compiled (see the module docstring).

    Parameters
    ----------
    F : (n,3,3) matrices.
    iterations : Newton iterations (>= 0).
    rotate : (n,) bool, False where the result is the identity instead (None: all).

    Returns
    -------
    (n,3,3) near-orthogonal factors, float64.
    """
    F = np.asarray(F, dtype=np.float64)
    if F.ndim != 3 or F.shape[1:] != (3, 3):
        raise ParameterError(f"polar_newton: F must have shape (n, 3, 3), got {F.shape}")
    if isinstance(iterations, bool) or not (
        isinstance(iterations, int | np.integer) and iterations >= 0
    ):
        raise ParameterError(
            f"polar_newton: iterations must be an integer >= 0, got {iterations!r}"
        )
    n = len(F)
    if rotate is None:
        rotate = np.ones(n, dtype=np.bool_)
    rotate = np.ascontiguousarray(rotate, dtype=np.bool_)
    if rotate.shape != (n,):
        raise ParameterError(f"polar_newton: rotate must have shape ({n},), got {rotate.shape}")
    out = np.empty((n, 9))
    _polar_kernel(np.ascontiguousarray(F.reshape(n, 9)), int(iterations), rotate, DET_FLOOR, out)
    return out.reshape(n, 3, 3)


@_jit
def _csr9_kernel(
    indptr: np.ndarray,
    indices: np.ndarray,
    data: np.ndarray,
    rows: np.ndarray,
    X: np.ndarray,
    out: np.ndarray,
) -> None:
    # nine named sums: a loop over the columns would keep them in memory (1.4 x slower)
    for r in range(out.shape[0]):
        i = rows[r]
        s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = s8 = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            a = data[k]
            j = indices[k]
            s0 += a * X[j, 0]
            s1 += a * X[j, 1]
            s2 += a * X[j, 2]
            s3 += a * X[j, 3]
            s4 += a * X[j, 4]
            s5 += a * X[j, 5]
            s6 += a * X[j, 6]
            s7 += a * X[j, 7]
            s8 += a * X[j, 8]
        out[r, 0], out[r, 1], out[r, 2] = s0, s1, s2
        out[r, 3], out[r, 4], out[r, 5] = s3, s4, s5
        out[r, 6], out[r, 7], out[r, 8] = s6, s7, s8


def sparse_times_matrices(
    A: sp.csr_matrix, F: np.ndarray, rows: np.ndarray | None = None
) -> np.ndarray:
    """``(A @ F.reshape(s, 9))[rows].reshape(-1, 3, 3)`` for a CSR matrix A (r,s) and
    F (s,3,3) (or (s,9)), in one compiled pass that computes only those rows: each row's
    sums run over its entries in their stored order, as scipy's do.

    Parameters
    ----------
    A : (r,s) CSR matrix; F : (s,3,3) or (s,9); rows : (q,) row indices (None: all r).

    Returns
    -------
    (q,3,3) float64.
    """
    if not sp.issparse(A) or A.format != "csr":
        raise ParameterError(f"sparse_times_matrices: A must be a CSR matrix, got {type(A)}")
    F = np.asarray(F, dtype=np.float64)
    if F.shape[1:] not in ((3, 3), (9,)) or len(F) != A.shape[1]:
        raise ParameterError(
            f"sparse_times_matrices: A {A.shape} cannot multiply F {F.shape} (s,3,3)"
        )
    r = A.shape[0]
    rows = np.arange(r) if rows is None else np.asarray(rows, dtype=np.int64)
    if rows.ndim != 1 or (rows.size and (rows.min() < 0 or rows.max() >= r)):
        raise ParameterError(f"sparse_times_matrices: rows must be indices below {r}")
    out = np.empty((rows.size, 9))
    data = np.asarray(A.data, dtype=np.float64)
    X = np.ascontiguousarray(F.reshape(len(F), 9))
    _csr9_kernel(A.indptr, A.indices, data, rows, X, out)
    return out.reshape(-1, 3, 3)


@_jit
def _rotate_kernel(
    R: np.ndarray, g: np.ndarray, dofs: np.ndarray, transpose: bool, out: np.ndarray
) -> int:
    """out[dofs[p]] = R[p] g[dofs[p]] (or R[p]^T ...) where dofs[p, 0] >= 0; returns the
    number of blocks skipped for an index outside g (none written there)."""
    n = g.shape[0]
    bad = 0
    for p in range(dofs.shape[0]):
        i0, i1, i2 = dofs[p, 0], dofs[p, 1], dofs[p, 2]
        if i0 < 0:
            continue
        if i0 >= n or i1 < 0 or i1 >= n or i2 < 0 or i2 >= n:
            bad += 1
            continue
        g0, g1, g2 = g[i0], g[i1], g[i2]
        if transpose:
            out[i0] = R[p, 0, 0] * g0 + R[p, 1, 0] * g1 + R[p, 2, 0] * g2
            out[i1] = R[p, 0, 1] * g0 + R[p, 1, 1] * g1 + R[p, 2, 1] * g2
            out[i2] = R[p, 0, 2] * g0 + R[p, 1, 2] * g1 + R[p, 2, 2] * g2
        else:
            out[i0] = R[p, 0, 0] * g0 + R[p, 0, 1] * g1 + R[p, 0, 2] * g2
            out[i1] = R[p, 1, 0] * g0 + R[p, 1, 1] * g1 + R[p, 1, 2] * g2
            out[i2] = R[p, 2, 0] * g0 + R[p, 2, 1] * g1 + R[p, 2, 2] * g2
    return bad


def rotate_blocks(
    R: np.ndarray, g: np.ndarray, dofs: np.ndarray, transpose: bool = False
) -> np.ndarray:
    """g with each block ``g[dofs[p]]`` replaced by ``R[p] @ g[dofs[p]]`` (or
    ``R[p].T @ g[dofs[p]]``), in one compiled pass; the other entries copied.

    Parameters
    ----------
    R : (p,3,3) matrices.
    g : (f,) values.
    dofs : (p,3) integer indices into g, no index in two blocks; a row starting with a
        negative index marks a block left as it is.
    transpose : rotate by R^T.

    Returns
    -------
    (f,) float64, a new array.
    """
    R = np.ascontiguousarray(R, dtype=np.float64)
    if R.ndim != 3 or R.shape[1:] != (3, 3) or np.shape(dofs) != (len(R), 3):
        raise ParameterError(
            f"rotate_blocks: R {R.shape} and dofs {np.shape(dofs)} must be (p,3,3) and (p,3)"
        )
    g = np.ascontiguousarray(g, dtype=np.float64)
    if g.ndim != 1:
        raise ParameterError(f"rotate_blocks: g must have shape (f,), got {g.shape}")
    out = g.copy()
    bad = _rotate_kernel(R, g, np.ascontiguousarray(dofs, dtype=np.int64), bool(transpose), out)
    if bad:
        raise ParameterError(f"rotate_blocks: {bad} blocks index outside the {g.size} values")
    return out
