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
  projection (Teran et al. 2005, as `nnwarp.fem.projection.project_psd`) the 9x9 dP/dF
  is built and tested by a Cholesky factorization; only elements where it fails are
  eigendecomposed (numba's ``np.linalg.eigh``), clamped and contracted with the shape
  gradients. Element blocks are computed once per node pair, the (b, a) block is the
  transpose, so the assembled matrix is exactly symmetric.

numba is an optional dependency (the ``fast`` extra): `available()` says whether the
kernels run compiled, and callers keep the numpy path otherwise (the kernels also run,
slowly, as plain Python, which is how the tests check them without numba).
"""

from __future__ import annotations

import numpy as np

try:  # pragma: no cover - exercised where numba is installed (the test extra)
    import numba

    _njit = numba.njit(cache=True, nogil=True)
except ImportError:  # pragma: no cover
    numba = None
    _njit = None

__all__ = ["available", "neo_hookean_energy_forces", "neo_hookean_stiffness"]


def available() -> bool:
    """Whether numba is installed, so that the kernels of this module run compiled."""
    return numba is not None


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


_compiled = _njit(_kernel) if _njit is not None else None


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


# Elements whose dP/dF + PSD_TOL * max|diag| I has a Cholesky factorization are left as
# they are by the projection: their smallest eigenvalue is >= -PSD_TOL * max|diag|, so
# clamping it would change the tangent by at most that much (round-off of the tangent
# itself is ~1e-16 of it). Without the tolerance, every element of a body at rest (three
# exactly zero eigenvalues: infinitesimal rotations) would be eigendecomposed.
PSD_TOL = 1e-12


def _volume_derivatives(J: float, mu: float, lam: float, j_min: float) -> tuple[float, float]:
    """h'(J), h''(J) of the volume term, Taylor-continued below j_min (as `NeoHookean`)."""
    safe = J if J > j_min else j_min
    logJ = np.log(safe)
    dh = (lam * logJ - mu) / safe
    d2h = (mu + lam - lam * logJ) / (safe * safe)
    if J < j_min:
        dh += d2h * (J - j_min)
    return dh, d2h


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


def _tangent9(
    F: np.ndarray, C: np.ndarray, mu: float, dh: float, d2h: float, D: np.ndarray
) -> None:
    """Fill D (9,9) = dP/dF = mu I + h'' vec(C) vec(C)^T + h' dC/dF, row-major vec."""
    for i in range(3):
        for j in range(3):
            for k in range(3):
                for p in range(3):
                    v = d2h * C[i, j] * C[k, p]
                    if i == k and j == p:
                        v += mu
                    if i != k and j != p:
                        # dC_ij/dF_kp = eps_ikn eps_jpq F_nq, n and q the remaining axes
                        s = 1.0 if (k - i) % 3 == 1 else -1.0
                        if (p - j) % 3 != 1:
                            s = -s
                        v += dh * s * F[3 - i - k, 3 - j - p]
                    D[3 * i + j, 3 * k + p] = v


def _is_psd(D: np.ndarray, L: np.ndarray, tol: float) -> bool:
    """Whether D (9,9) + tol * max|diag D| I has a Cholesky factorization (L: scratch)."""
    shift = 0.0
    for r in range(9):
        shift = max(shift, abs(D[r, r]))
    shift *= tol
    for c in range(9):
        s = D[c, c] + shift
        for p in range(c):
            s -= L[c, p] * L[c, p]
        if not s > 0.0:
            return False
        L[c, c] = np.sqrt(s)
        for r in range(c + 1, 9):
            t = D[r, c]
            for p in range(c):
                t -= L[r, p] * L[c, p]
            L[r, c] = t / L[c, c]
    return True


def _project9(D: np.ndarray) -> None:
    """Replace D (9,9) by Q max(w, 0) Q^T from its eigendecomposition (exactly symmetric)."""
    w, Q = np.linalg.eigh(D)
    for r in range(9):
        for c in range(r, 9):
            t = 0.0
            for p in range(9):
                if w[p] > 0.0:
                    t += Q[r, p] * w[p] * Q[c, p]
            D[r, c] = t
            D[c, r] = t


def _contract(
    D: np.ndarray, grads: np.ndarray, e: int, V: float, T: np.ndarray, H: np.ndarray
) -> None:
    """Fill H (12,12) = V B^T D B of element e for a symmetric 9x9 D (T: (9,12) scratch)."""
    for r in range(9):
        for b in range(4):
            for k in range(3):
                t = 0.0
                for p in range(3):
                    t += D[r, 3 * k + p] * grads[e, b, p]
                T[r, 3 * b + k] = t
    for a in range(4):
        for i in range(3):
            row = 3 * a + i
            for col in range(row, 12):
                t = 0.0
                for j in range(3):
                    t += grads[e, a, j] * T[3 * i + j, col]
                H[row, col] = V * t
                H[col, row] = V * t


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
    data: np.ndarray,
) -> int:
    F = np.empty((3, 3))
    C = np.empty((3, 3))
    W = np.empty((4, 3))
    D = np.empty((9, 9))
    L = np.empty((9, 9))
    T = np.empty((9, 12))
    H = np.empty((12, 12))
    projected = 0
    for e in range(tets.shape[0]):
        J = _deformation_and_cofactor(u, tets, grads, e, F, C)
        dh, d2h = _volume_derivatives(J, mu, lam, j_min)
        V = volumes[e]
        done = False
        if project:
            _tangent9(F, C, mu, dh, d2h, D)
            if not _is_psd(D, L, psd_tol):
                _project9(D)
                _contract(D, grads, e, V, T, H)
                projected += 1
                done = True
        if not done:
            _closed_form(F, C, grads, e, V, mu, dh, d2h, W, H)
        for r in range(12):
            for c in range(12):
                data[slots[e, 12 * r + c]] += H[r, c]
    return projected


if _njit is not None:
    _volume_derivatives = _njit(_volume_derivatives)
    _deformation_and_cofactor = _njit(_deformation_and_cofactor)
    _tangent9 = _njit(_tangent9)
    _is_psd = _njit(_is_psd)
    _project9 = _njit(_project9)
    _contract = _njit(_contract)
    _closed_form = _njit(_closed_form)
    _stiffness_compiled = _njit(_stiffness_kernel)
else:  # pragma: no cover
    _stiffness_compiled = None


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

    Returns
    -------
    data : (nnz,) the matrix's stored values, in the pattern's order.
    projected : number of elements whose tangent was projected (0 when not asked).
    """
    data = np.zeros(nnz + 1)
    fn = _stiffness_compiled if _stiffness_compiled is not None else _stiffness_kernel
    projected = fn(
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
        data,
    )
    return data[:nnz], int(projected)
