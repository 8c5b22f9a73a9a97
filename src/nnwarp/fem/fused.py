"""Fused Neo-Hookean element passes for tets, compiled with numba (optional).

Two kernels, each touching every element once:

- `neo_hookean_energy_forces`: F = I + sum_a u_a g_a^T, the Neo-Hookean energy density
  and first Piola stress (the same C2-extrapolated volume term as
  `nnwarp.fem.materials.NeoHookean`), and the scatter of f_a = V P g_a into the nodal
  forces. The numpy path of `ElasticBody` makes five passes with (m,3,3) temporaries; on
  the dragon (51,850 tets) the fused pass takes about a fifth of its time.
- `neo_hookean_stiffness`: the tangent stiffness straight into the data array of the
  assembler's fixed CSR pattern. With psi = mu/2 (I1 - 3) + h(J),
  dP/dF = mu I + h''(J) vec(C) vec(C)^T + h'(J) dC/dF (C = cof F), and since
  dC_ij/dF_kl = eps_ikn eps_jlq F_nq, the element block of nodes (a, b) is

      K_ab = V [ mu (g_a . g_b) I + h'' (C g_a)(C g_b)^T + h' [F (g_a x g_b)]_eps ]

  with [v]_eps the 3x3 matrix sum_n eps_ikn v_n: no 9x9 tangent and no B matrices. With
  projection (Teran et al. 2005, as `nnwarp.fem.projection.project_psd`) the tangent's
  eigensystem is computed analytically from the SVD F = U diag(s) V^T (see
  `_tangent_eigensystem`: six eigenvalues mu -+ h' s_n in closed form, three from a 3x3
  block), and an element with an eigenvalue below -`PSD_TOL` times its largest gets
  K = V sum_k max(lam_k, 0) z_k z_k^T, z_k = B^T vec(M_k) = (M_k g_a)_a for eigen-matrix
  M_k; the others get the closed form above. The 3x3 SVD and eigenproblems are Jacobi
  iterations here (LAPACK's, called per element from numba, cost as much as numpy's
  batched 9x9 eigh: about 10 us an element); on the dragon (at the eighth frame of
  benchmarks/nonlinear.py's fall under gravity, 43,131 of 51,850 elements projected)
  the projected tangent took 110 ms on one thread, against 608 ms on the numpy path.
  Element blocks are computed once per node pair, the (b, a) block is the transpose,
  so the assembled matrix is exactly symmetric.

The tangent runs on numba's threads where there are several (`stiffness_threads`: one
off the main thread, without numba and under `nnwarp.compiled.one_thread`, where
another process computes on the other core; and one range per `PARALLEL_MIN_TETS`
elements at most): the elements are split into one contiguous range per thread; range
0 adds into the data array, every other range into its own zeroed copy, and the copies
are then added in range order. No entry is written by two threads, the sums do not
depend on the scheduling (the same bits on every call with as many ranges), they differ
from the serial kernel's by round-off (the order of summation), and an entry and its
mirror still get the same terms in the same order, so the matrix stays exactly
symmetric. A contiguous range of the dragon's elements touches all of the data array,
so each copy is full size (1.48 M entries, 12 MB); zeroing and adding it cost about 2
ms. Measured on the dragon on two shared cores (minimum of 290 interleaved calls of
each): projected 110 -> 57 ms, closed form 28.3 -> 17.9 ms. In a Newton iteration of
full FEM (benchmarks/nonlinear.py, the dragon's fall; minima of 5 runs each) the
tangent phase went 65 -> 41 ms and the iteration, mostly the factorization, 389 -> 376.

numba is an optional dependency (the ``fast`` extra): `available()` says whether the
kernels run compiled, and callers keep the numpy path otherwise (the kernels also run,
slowly, as plain Python, which is how the tests check them without numba).
"""

from __future__ import annotations

import threading

import numpy as np

from nnwarp import compiled
from nnwarp.errors import ParameterError

_jit = compiled.jit(cache=True, nogil=True)
_prange = compiled.prange

__all__ = [
    "available",
    "neo_hookean_energy_forces",
    "neo_hookean_stiffness",
    "neo_hookean_tangent_eigensystem",
    "stiffness_threads",
]


def available() -> bool:
    """Whether numba is installed, so that the kernels of this module run compiled."""
    return compiled.available()


def _kernel(
    u: np.ndarray,
    tets: np.ndarray,
    grads: np.ndarray,
    volumes: np.ndarray,
    mu: float,
    lam: float,
    j_min: float,
    forces: np.ndarray,
    J_out: np.ndarray,
) -> float:
    energy = 0.0
    for e in range(tets.shape[0]):
        F = np.eye(3)
        for a in range(4):
            n = tets[e, a]
            for i in range(3):
                ui = u[n, i]
                for j in range(3):
                    F[i, j] += ui * grads[e, a, j]
        # cofactor (rows are cross products of F's rows) and J
        c00 = F[1, 1] * F[2, 2] - F[1, 2] * F[2, 1]
        c01 = F[1, 2] * F[2, 0] - F[1, 0] * F[2, 2]
        c02 = F[1, 0] * F[2, 1] - F[1, 1] * F[2, 0]
        c10 = F[2, 1] * F[0, 2] - F[2, 2] * F[0, 1]
        c11 = F[2, 2] * F[0, 0] - F[2, 0] * F[0, 2]
        c12 = F[2, 0] * F[0, 1] - F[2, 1] * F[0, 0]
        c20 = F[0, 1] * F[1, 2] - F[0, 2] * F[1, 1]
        c21 = F[0, 2] * F[1, 0] - F[0, 0] * F[1, 2]
        c22 = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
        J = F[0, 0] * c00 + F[0, 1] * c01 + F[0, 2] * c02
        J_out[e] = J
        safe = J if J > j_min else j_min
        logJ = np.log(safe)
        h = -mu * logJ + 0.5 * lam * logJ * logJ
        dh = (lam * logJ - mu) / safe
        d2h = (mu + lam - lam * logJ) / (safe * safe)
        t = J - j_min if J < j_min else 0.0
        h += dh * t + 0.5 * d2h * t * t
        dh += d2h * t
        I1 = 0.0
        for i in range(3):
            for j in range(3):
                I1 += F[i, j] * F[i, j]
        V = volumes[e]
        energy += V * (0.5 * mu * (I1 - 3.0) + h)
        P = mu * F
        P[0, 0] += dh * c00
        P[0, 1] += dh * c01
        P[0, 2] += dh * c02
        P[1, 0] += dh * c10
        P[1, 1] += dh * c11
        P[1, 2] += dh * c12
        P[2, 0] += dh * c20
        P[2, 1] += dh * c21
        P[2, 2] += dh * c22
        for a in range(4):
            n = tets[e, a]
            for i in range(3):
                s = 0.0
                for j in range(3):
                    s += P[i, j] * grads[e, a, j]
                forces[n, i] += V * s
    return energy


_compiled = _jit(_kernel) if available() else None


def neo_hookean_energy_forces(
    u: np.ndarray,
    tets: np.ndarray,
    grads: np.ndarray,
    volumes: np.ndarray,
    material: object,
    jacobians: np.ndarray | None = None,
) -> tuple[float, np.ndarray]:
    """Total Neo-Hookean energy and its gradient, the nodal internal forces.

    Parameters
    ----------
    u : (n,3) nodal displacements.
    tets : (m,4) node indices; grads : (m,4,3) shape-function gradients; volumes : (m,).
    material : a `NeoHookean` (mu, lam, j_min).
    jacobians : optional (m,) array that receives det F of every element.

    Returns
    -------
    energy : float; forces : (n,3) dPsi/du (anchored nodes included).
    """
    forces = np.zeros((len(u), 3))
    J = np.empty(len(tets)) if jacobians is None else jacobians
    fn = _compiled if _compiled is not None else _kernel
    energy = fn(
        np.ascontiguousarray(u, dtype=np.float64),
        np.ascontiguousarray(tets, dtype=np.int64),
        np.ascontiguousarray(grads, dtype=np.float64),
        np.ascontiguousarray(volumes, dtype=np.float64),
        float(material.mu),
        float(material.lam),
        float(material.j_min),
        forces,
        J,
    )
    return float(energy), forces


# Elements whose smallest tangent eigenvalue is >= -PSD_TOL times the largest in
# magnitude are left as they are by the projection: clamping would change the tangent by
# at most that much, the order of its round-off. Without the tolerance, an element at
# rest (three eigenvalues mu + h'(1) = 0: infinitesimal rotations) would be projected
# on round-off.
PSD_TOL = 1e-12


@_jit
def _volume_derivatives(J: float, mu: float, lam: float, j_min: float) -> tuple[float, float]:
    """h'(J), h''(J) of the volume term, Taylor-continued below j_min (as `NeoHookean`)."""
    safe = J if J > j_min else j_min
    logJ = np.log(safe)
    dh = (lam * logJ - mu) / safe
    d2h = (mu + lam - lam * logJ) / (safe * safe)
    if J < j_min:
        dh += d2h * (J - j_min)
    return dh, d2h


@_jit
def _deformation_and_cofactor(
    u: np.ndarray, tets: np.ndarray, grads: np.ndarray, e: int, F: np.ndarray, C: np.ndarray
) -> float:
    """Fill F (3,3) = I + sum_a u_a g_a^T and C (3,3) = cof F of element e; return J."""
    for i in range(3):
        for j in range(3):
            F[i, j] = 1.0 if i == j else 0.0
    for a in range(4):
        n = tets[e, a]
        for i in range(3):
            ui = u[n, i]
            for j in range(3):
                F[i, j] += ui * grads[e, a, j]
    for i in range(3):  # row i of cof F is the cross product of rows i+1 and i+2
        r, s = (i + 1) % 3, (i + 2) % 3
        C[i, 0] = F[r, 1] * F[s, 2] - F[r, 2] * F[s, 1]
        C[i, 1] = F[r, 2] * F[s, 0] - F[r, 0] * F[s, 2]
        C[i, 2] = F[r, 0] * F[s, 1] - F[r, 1] * F[s, 0]
    return F[0, 0] * C[0, 0] + F[0, 1] * C[0, 1] + F[0, 2] * C[0, 2]


@_jit
def _sym_eig3(A: np.ndarray, w: np.ndarray, Q: np.ndarray) -> None:
    """Eigendecomposition A = Q diag(w) Q^T of a symmetric A (3,3), overwritten.

    Cyclic Jacobi rotations (Golub & Van Loan, Matrix Computations, 4th ed., Alg. 8.5.3)
    until the off-diagonal part is below round-off of the diagonal.
    """
    for r in range(3):
        for c in range(3):
            Q[r, c] = 1.0 if r == c else 0.0
    for _ in range(30):
        off = A[0, 1] * A[0, 1] + A[0, 2] * A[0, 2] + A[1, 2] * A[1, 2]
        diag = A[0, 0] * A[0, 0] + A[1, 1] * A[1, 1] + A[2, 2] * A[2, 2]
        if off <= 1e-34 * diag or off == 0.0:
            break
        for p, q in ((0, 1), (0, 2), (1, 2)):
            apq = A[p, q]
            if apq == 0.0:
                continue
            tau = (A[q, q] - A[p, p]) / (2.0 * apq)
            if tau >= 0.0:
                t = 1.0 / (tau + np.sqrt(1.0 + tau * tau))
            else:
                t = -1.0 / (-tau + np.sqrt(1.0 + tau * tau))
            c = 1.0 / np.sqrt(1.0 + t * t)
            sn = t * c
            for k in range(3):  # A <- A J, Q <- Q J
                akp, akq = A[k, p], A[k, q]
                A[k, p] = c * akp - sn * akq
                A[k, q] = sn * akp + c * akq
                qkp, qkq = Q[k, p], Q[k, q]
                Q[k, p] = c * qkp - sn * qkq
                Q[k, q] = sn * qkp + c * qkq
            for k in range(3):  # A <- J^T A
                apk, aqk = A[p, k], A[q, k]
                A[p, k] = c * apk - sn * aqk
                A[q, k] = sn * apk + c * aqk
            A[p, q] = 0.0
            A[q, p] = 0.0
    for r in range(3):
        w[r] = A[r, r]


@_jit
def _svd3(F: np.ndarray, U: np.ndarray, sigma: np.ndarray, V: np.ndarray, S: np.ndarray) -> None:
    """F (3,3) = U diag(sigma) V^T with det U = det V = 1 (sigma_3 < 0 when det F < 0).

    V from the eigenvectors of F^T F (sorted by decreasing eigenvalue), U from a
    Gram-Schmidt QR of the columns b_k = F v_k, whose third vector is u_1 x u_2, so that
    a rank-deficient F still gets an orthonormal U (S: (3,3) scratch).
    """
    for r in range(3):
        for c in range(3):
            S[r, c] = F[0, r] * F[0, c] + F[1, r] * F[1, c] + F[2, r] * F[2, c]
    _sym_eig3(S, sigma, V)
    for r in range(2):  # sort descending (three elements: bubble)
        for c in range(2 - r):
            if sigma[c] < sigma[c + 1]:
                sigma[c], sigma[c + 1] = sigma[c + 1], sigma[c]
                for k in range(3):
                    V[k, c], V[k, c + 1] = V[k, c + 1], V[k, c]
    det = (
        V[0, 0] * (V[1, 1] * V[2, 2] - V[1, 2] * V[2, 1])
        - V[0, 1] * (V[1, 0] * V[2, 2] - V[1, 2] * V[2, 0])
        + V[0, 2] * (V[1, 0] * V[2, 1] - V[1, 1] * V[2, 0])
    )
    if det < 0.0:
        for k in range(3):
            V[k, 2] = -V[k, 2]
    for r in range(3):  # S <- B = F V
        for c in range(3):
            S[r, c] = F[r, 0] * V[0, c] + F[r, 1] * V[1, c] + F[r, 2] * V[2, c]
    n1 = np.sqrt(S[0, 0] ** 2 + S[1, 0] ** 2 + S[2, 0] ** 2)
    if n1 > 0.0:
        for k in range(3):
            U[k, 0] = S[k, 0] / n1
    else:
        U[0, 0], U[1, 0], U[2, 0] = 1.0, 0.0, 0.0
    d = U[0, 0] * S[0, 1] + U[1, 0] * S[1, 1] + U[2, 0] * S[2, 1]
    for k in range(3):
        U[k, 1] = S[k, 1] - d * U[k, 0]
    n2 = np.sqrt(U[0, 1] ** 2 + U[1, 1] ** 2 + U[2, 1] ** 2)
    if n2 > 1e-14 * n1 and n2 > 0.0:
        for k in range(3):
            U[k, 1] /= n2
    else:  # F of rank <= 1: any unit vector normal to u_1
        axis = 0
        for k in range(1, 3):
            if abs(U[k, 0]) < abs(U[axis, 0]):
                axis = k
        e0 = 1.0 if axis == 0 else 0.0
        e1 = 1.0 if axis == 1 else 0.0
        e2 = 1.0 if axis == 2 else 0.0
        x0 = U[1, 0] * e2 - U[2, 0] * e1
        x1 = U[2, 0] * e0 - U[0, 0] * e2
        x2 = U[0, 0] * e1 - U[1, 0] * e0
        n = np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
        U[0, 1], U[1, 1], U[2, 1] = x0 / n, x1 / n, x2 / n
    U[0, 2] = U[1, 0] * U[2, 1] - U[2, 0] * U[1, 1]
    U[1, 2] = U[2, 0] * U[0, 1] - U[0, 0] * U[2, 1]
    U[2, 2] = U[0, 0] * U[1, 1] - U[1, 0] * U[0, 1]
    for c in range(3):
        sigma[c] = U[0, c] * S[0, c] + U[1, c] * S[1, c] + U[2, c] * S[2, c]


@_jit
def _tangent_eigensystem(
    F: np.ndarray,
    mu: float,
    dh: float,
    d2h: float,
    lam: np.ndarray,
    M: np.ndarray,
    U: np.ndarray,
    sigma: np.ndarray,
    V: np.ndarray,
    A: np.ndarray,
    w: np.ndarray,
    Q: np.ndarray,
) -> None:
    """Eigenvalues lam (9,) and unit eigen-matrices M (9,3,3) of dP/dF at F, analytic.

    With F = U diag(s) V^T (det U = det V = 1) the tangent mu I + h'' g g^T + h' dC/dF
    (g = vec cof F) acts on vec(U X V^T) as on vec(X) at diag(s), where dC/dF couples
    only X_ij with X_ji (entry -s_n, n the third axis) and X_ii with X_kk (entry s_n).
    So, for each pair i < j: X = (E_ij + E_ji)/sqrt 2 with mu - h' s_n and
    X = (E_ij - E_ji)/sqrt 2 with mu + h' s_n; and X = diag(q) for the eigenpairs
    (w, q) of the 3x3 block A_ik = mu delta_ik + h'' c_i c_k + h' s_n (i != k),
    c = (s_2 s_3, s_1 s_3, s_1 s_2). Derived here along the lines of the analytic
    eigensystems of Smith, de Goes, Kim, "Analytic eigensystems for isotropic
    distortional energies", ACM TOG 2019. U, sigma, V, A, w, Q: scratch.
    """
    _svd3(F, U, sigma, V, A)
    r2 = 1.0 / np.sqrt(2.0)
    k = 0
    for i in range(3):
        for j in range(i + 1, 3):
            sn = sigma[3 - i - j]
            for sign in (1.0, -1.0):
                lam[k] = mu - sign * dh * sn
                for r in range(3):
                    for c in range(3):
                        M[k, r, c] = r2 * (U[r, i] * V[c, j] + sign * U[r, j] * V[c, i])
                k += 1
    c0 = sigma[1] * sigma[2]
    c1 = sigma[0] * sigma[2]
    c2 = sigma[0] * sigma[1]
    A[0, 0] = mu + d2h * c0 * c0
    A[1, 1] = mu + d2h * c1 * c1
    A[2, 2] = mu + d2h * c2 * c2
    A[0, 1] = A[1, 0] = d2h * c0 * c1 + dh * sigma[2]
    A[0, 2] = A[2, 0] = d2h * c0 * c2 + dh * sigma[1]
    A[1, 2] = A[2, 1] = d2h * c1 * c2 + dh * sigma[0]
    _sym_eig3(A, w, Q)
    for m in range(3):
        lam[6 + m] = w[m]
        for r in range(3):
            for c in range(3):
                t = 0.0
                for p in range(3):
                    t += Q[p, m] * U[r, p] * V[c, p]
                M[6 + m, r, c] = t


@_jit
def _projected_element(
    lam: np.ndarray,
    M: np.ndarray,
    grads: np.ndarray,
    e: int,
    V: float,
    Z: np.ndarray,
    H: np.ndarray,
) -> None:
    """Fill H (12,12) = V sum_k max(lam_k, 0) z_k z_k^T, z_k = B^T vec(M_k) = (M_k g_a)_a.

    Z: (12,) scratch.
    """
    for r in range(12):
        for c in range(r, 12):
            H[r, c] = 0.0
    for k in range(9):
        if not lam[k] > 0.0:
            continue
        for a in range(4):
            for i in range(3):
                Z[3 * a + i] = (
                    M[k, i, 0] * grads[e, a, 0]
                    + M[k, i, 1] * grads[e, a, 1]
                    + M[k, i, 2] * grads[e, a, 2]
                )
        scale = V * lam[k]
        for r in range(12):
            zr = scale * Z[r]
            for c in range(r, 12):
                H[r, c] += zr * Z[c]
    for r in range(12):
        for c in range(r + 1, 12):
            H[c, r] = H[r, c]


@_jit
def _closed_form(
    F: np.ndarray,
    C: np.ndarray,
    grads: np.ndarray,
    e: int,
    V: float,
    mu: float,
    dh: float,
    d2h: float,
    W: np.ndarray,
    H: np.ndarray,
) -> None:
    """Fill H (12,12) from the node-pair blocks of the module docstring (W: (4,3) scratch)."""
    for a in range(4):
        for i in range(3):
            W[a, i] = C[i, 0] * grads[e, a, 0] + C[i, 1] * grads[e, a, 1] + C[i, 2] * grads[e, a, 2]
    for a in range(4):
        ga0, ga1, ga2 = grads[e, a, 0], grads[e, a, 1], grads[e, a, 2]
        for b in range(a, 4):
            gb0, gb1, gb2 = grads[e, b, 0], grads[e, b, 1], grads[e, b, 2]
            gg = mu * (ga0 * gb0 + ga1 * gb1 + ga2 * gb2)
            x0 = ga1 * gb2 - ga2 * gb1
            x1 = ga2 * gb0 - ga0 * gb2
            x2 = ga0 * gb1 - ga1 * gb0
            v0 = dh * (F[0, 0] * x0 + F[0, 1] * x1 + F[0, 2] * x2)
            v1 = dh * (F[1, 0] * x0 + F[1, 1] * x1 + F[1, 2] * x2)
            v2 = dh * (F[2, 0] * x0 + F[2, 1] * x1 + F[2, 2] * x2)
            for i in range(3):
                for k in range(i if a == b else 0, 3):
                    t = d2h * W[a, i] * W[b, k]
                    if i == k:
                        t += gg
                    elif i == 0 and k == 1:  # [v]_eps: sum_n eps_ikn v_n
                        t += v2
                    elif i == 0 and k == 2:
                        t -= v1
                    elif i == 1 and k == 0:
                        t -= v2
                    elif i == 1 and k == 2:
                        t += v0
                    elif i == 2 and k == 0:
                        t += v1
                    else:
                        t -= v0
                    t *= V
                    H[3 * a + i, 3 * b + k] = t
                    H[3 * b + k, 3 * a + i] = t


def _stiffness_kernel(
    u: np.ndarray,
    tets: np.ndarray,
    grads: np.ndarray,
    volumes: np.ndarray,
    mu: float,
    lam: float,
    j_min: float,
    slots: np.ndarray,
    project: bool,
    psd_tol: float,
    first: int,
    last: int,
    data: np.ndarray,
) -> int:
    """Add the blocks of elements first..last-1 into data; return how many were projected."""
    F = np.empty((3, 3))
    C = np.empty((3, 3))
    W = np.empty((4, 3))
    H = np.empty((12, 12))
    lam9 = np.empty(9)
    M = np.empty((9, 3, 3))
    U = np.empty((3, 3))
    sigma = np.empty(3)
    Vs = np.empty((3, 3))
    A = np.empty((3, 3))
    w = np.empty(3)
    Q = np.empty((3, 3))
    Z = np.empty(12)
    projected = 0
    for e in range(first, last):
        J = _deformation_and_cofactor(u, tets, grads, e, F, C)
        dh, d2h = _volume_derivatives(J, mu, lam, j_min)
        V = volumes[e]
        done = False
        if project:
            _tangent_eigensystem(F, mu, dh, d2h, lam9, M, U, sigma, Vs, A, w, Q)
            low, high = lam9[0], abs(lam9[0])
            for k in range(1, 9):
                low = min(low, lam9[k])
                high = max(high, abs(lam9[k]))
            if low < -psd_tol * high:
                _projected_element(lam9, M, grads, e, V, Z, H)
                projected += 1
                done = True
        if not done:
            _closed_form(F, C, grads, e, V, mu, dh, d2h, W, H)
        for r in range(12):
            for c in range(12):
                data[slots[e, 12 * r + c]] += H[r, c]
    return projected


_stiffness_compiled = _jit(_stiffness_kernel) if available() else None
_stiffness_range = _stiffness_compiled if _stiffness_compiled is not None else _stiffness_kernel
"""The serial kernel the parallel one runs on each range: compiled, or plain Python."""


def _stiffness_kernel_parallel(
    u: np.ndarray,
    tets: np.ndarray,
    grads: np.ndarray,
    volumes: np.ndarray,
    mu: float,
    lam: float,
    j_min: float,
    slots: np.ndarray,
    project: bool,
    psd_tol: float,
    data: np.ndarray,
    buffers: np.ndarray,
    counts: np.ndarray,
) -> None:
    """`_stiffness_kernel` over all elements, split into ``len(counts)`` contiguous ranges.

    Range 0 adds into data, range c > 0 into buffers[c - 1] (zeroed here, by the thread
    that fills it), and the buffers are then added into data in range order, so no
    value is written by two threads and the sums do not depend on the scheduling.
    counts[c]: the elements of range c that were projected.
    """
    chunks = counts.shape[0]
    m = tets.shape[0]
    for c in _prange(chunks):
        first, last = c * m // chunks, (c + 1) * m // chunks
        if c == 0:
            out = data
        else:
            out = buffers[c - 1]
            out[:] = 0.0
        counts[c] = _stiffness_range(
            u, tets, grads, volumes, mu, lam, j_min, slots, project, psd_tol, first, last, out
        )
    n = data.shape[0]
    for c in _prange(chunks):  # the sum, split over the entries
        first, last = c * n // chunks, (c + 1) * n // chunks
        for b in range(chunks - 1):
            for i in range(first, last):
                data[i] += buffers[b, i]


_stiffness_parallel = (
    compiled.jit(parallel=True, cache=True, nogil=True)(_stiffness_kernel_parallel)
    if available()
    else None
)

PARALLEL_MIN_TETS = 1000
"""Fewest elements of a range of the parallel tangent assembly that `neo_hookean_stiffness`
chooses by itself (``threads=None``). Measured on box beams, two threads against one
(two shared cores, minimum of 35 calls): 1,500 tets, closed form 0.44 against 0.47 ms
(projected 1.4 against 2.6 ms); 3,456 tets, 0.66 against 1.09 ms (3.3 against 6.1)."""


def stiffness_threads() -> int:
    """The ranges `neo_hookean_stiffness` splits the elements into by default: numba's
    thread count (1 under `nnwarp.compiled.one_thread`, without numba, and off the main
    thread, whose numba threads these are)."""
    if not available() or threading.current_thread() is not threading.main_thread():
        return 1
    return int(compiled.numba.get_num_threads())


def neo_hookean_stiffness(
    u: np.ndarray,
    tets: np.ndarray,
    grads: np.ndarray,
    volumes: np.ndarray,
    material: object,
    slots: np.ndarray,
    nnz: int,
    project: bool = False,
    psd_tol: float = PSD_TOL,
    threads: int | None = None,
) -> tuple[np.ndarray, int]:
    """The Neo-Hookean tangent stiffness as the data array of a fixed CSR pattern.

    Parameters
    ----------
    u : (n,3) nodal displacements.
    tets : (m,4) node indices; grads : (m,4,3) shape-function gradients; volumes : (m,).
    material : a `NeoHookean` (mu, lam, j_min).
    slots : (m,144) integer index into the CSR data of each element entry
        (e, 12 * (3a + i) + 3b + k), or nnz for an entry that is dropped (fixed DOF);
        `nnwarp.fem.assembly.Assembler.element_slots`.
    nnz : number of stored entries of the pattern.
    project : project each element's dP/dF onto the PSD cone first (see the module
        docstring and `nnwarp.fem.projection.project_psd`).
    psd_tol : relative eigenvalue tolerance below which an element is projected
        (`PSD_TOL`).
    threads : split the elements into this many contiguous ranges, assembled on numba's
        threads (1: the serial kernel); None: `stiffness_threads`, with at least
        `PARALLEL_MIN_TETS` elements a range (else serial).

    Returns
    -------
    data : (nnz,) the matrix's stored values, in the pattern's order.
    projected : number of elements whose tangent was projected (0 when not asked).
    """
    m = len(tets)
    if threads is None:
        chunks = min(stiffness_threads(), m // PARALLEL_MIN_TETS)
    elif threads < 1:
        raise ParameterError(f"threads must be >= 1, got {threads}")
    else:
        chunks = min(int(threads), m)
    data = np.zeros(nnz + 1)
    args = (
        np.ascontiguousarray(u, dtype=np.float64),
        np.ascontiguousarray(tets, dtype=np.int64),
        np.ascontiguousarray(grads, dtype=np.float64),
        np.ascontiguousarray(volumes, dtype=np.float64),
        float(material.mu),
        float(material.lam),
        float(material.j_min),
        np.ascontiguousarray(slots),
        bool(project),
        float(psd_tol),
    )
    if chunks < 2:
        projected = _stiffness_range(*args, 0, m, data)
    else:
        counts = np.zeros(chunks, dtype=np.int64)
        fn = _stiffness_parallel if _stiffness_parallel is not None else _stiffness_kernel_parallel
        fn(*args, data, np.empty((chunks - 1, nnz + 1)), counts)
        projected = counts.sum()
    return data[:nnz], int(projected)


def _eigensystem_batch(
    F: np.ndarray, mu: float, dh: np.ndarray, d2h: np.ndarray, lam: np.ndarray, vecs: np.ndarray
) -> None:
    M = np.empty((9, 3, 3))
    U = np.empty((3, 3))
    sigma = np.empty(3)
    V = np.empty((3, 3))
    A = np.empty((3, 3))
    w = np.empty(3)
    Q = np.empty((3, 3))
    lam9 = np.empty(9)
    for e in range(F.shape[0]):
        _tangent_eigensystem(F[e], mu, dh[e], d2h[e], lam9, M, U, sigma, V, A, w, Q)
        for k in range(9):
            lam[e, k] = lam9[k]
            for r in range(3):
                for c in range(3):
                    vecs[e, 3 * r + c, k] = M[k, r, c]


_eigensystem_compiled = _jit(_eigensystem_batch) if available() else None


def neo_hookean_tangent_eigensystem(
    F: np.ndarray, material: object
) -> tuple[np.ndarray, np.ndarray]:
    """The analytic eigensystem of a Neo-Hookean dP/dF, as the projection uses it.

    Parameters
    ----------
    F : (m,3,3) deformation gradients.
    material : a `NeoHookean` (mu, lam, j_min).

    Returns
    -------
    lam : (m,9) eigenvalues (Pa), unsorted.
    vecs : (m,9,9) orthonormal eigenvectors as columns, row-major vec of 3x3 matrices:
        ``dpk1(F)[e] == vecs[e] @ diag(lam[e]) @ vecs[e].T``.
    """
    F = np.ascontiguousarray(F, dtype=np.float64).reshape(-1, 3, 3)
    J = np.linalg.det(F)
    dh = np.empty(len(F))
    d2h = np.empty(len(F))
    mu, lam_, jm = float(material.mu), float(material.lam), float(material.j_min)
    for e, j in enumerate(J):
        dh[e], d2h[e] = _volume_derivatives(float(j), mu, lam_, jm)
    lam = np.empty((len(F), 9))
    vecs = np.empty((len(F), 9, 9))
    fn = _eigensystem_compiled if _eigensystem_compiled is not None else _eigensystem_batch
    fn(F, mu, dh, d2h, lam, vecs)
    return lam, vecs
