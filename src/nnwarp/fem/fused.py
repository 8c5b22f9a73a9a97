"""Fused elastic energy and forces for Neo-Hookean tets, compiled with numba (optional).

One pass over the elements computes F = I + sum_a u_a g_a^T, the Neo-Hookean energy
density and first Piola stress (the same C2-extrapolated volume term as
`nnwarp.fem.materials.NeoHookean`) and scatters f_a = V P g_a into the nodal forces,
touching each element once. The numpy path of `ElasticBody` makes five passes with
(m,3,3) temporaries; on the dragon (51,850 tets) the fused pass takes about a fifth of
its time. It serves the refinement's objective (`nnwarp.sim.refine`), which evaluates
energy and forces several times a step.

numba is an optional dependency (the ``fast`` extra): `available()` says whether the
kernel can run, and callers keep the numpy path otherwise.
"""

from __future__ import annotations

import numpy as np

try:  # pragma: no cover - exercised where numba is installed (the test extra)
    import numba

    _njit = numba.njit(cache=True, nogil=True)
except ImportError:  # pragma: no cover
    numba = None
    _njit = None

__all__ = ["available", "neo_hookean_energy_forces"]


def available() -> bool:
    """Whether numba is installed, so that `neo_hookean_energy_forces` runs compiled."""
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
