"""Stress and strain measures of a displacement field, per element and averaged to nodes.

With F = I + grad u per tet and the material's first Piola stress P(F), the Cauchy
stress is sigma = P F^T / J (J = det F), and its von Mises equivalent is
sqrt(3/2 s:s) with s = sigma - tr(sigma)/3 I its deviator (uniaxial stress sigma_0 gives
sigma_0). The Green strain is E = (F^T F - I) / 2. Per-node values are averages of the
incident tets' values weighted by their volumes, the usual smoothing for plotting a
piecewise constant field.
"""

from __future__ import annotations

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.mesh.tetmesh import TetMesh

__all__ = ["cauchy_stress", "green_strain", "nodal_average", "von_mises"]


def cauchy_stress(material: object, F: np.ndarray) -> np.ndarray:
    """(m,3,3) Cauchy stresses P F^T / J of deformation gradients F (m,3,3) under a
    material with ``pk1`` (`nnwarp.fem.materials`), in Pa."""
    F = np.asarray(F, dtype=np.float64)
    P = material.pk1(F)
    J = np.linalg.det(F)
    if np.any(J <= 0):
        J = np.where(J > 0, J, np.nan)  # an inverted element has no Cauchy stress
    return np.einsum("mij,mkj->mik", P, F) / J[:, None, None]


def von_mises(sigma: np.ndarray) -> np.ndarray:
    """(m,) von Mises equivalent stress sqrt(3/2 s:s) of stresses sigma (m,3,3)."""
    sigma = 0.5 * (sigma + np.swapaxes(sigma, 1, 2))
    s = sigma - np.trace(sigma, axis1=1, axis2=2)[:, None, None] / 3.0 * np.eye(3)
    return np.sqrt(1.5 * np.einsum("mij,mij->m", s, s))


def green_strain(F: np.ndarray) -> np.ndarray:
    """(m,3,3) Green-Lagrange strains (F^T F - I) / 2 of F (m,3,3)."""
    return 0.5 * (np.einsum("mki,mkj->mij", F, F) - np.eye(3))


def nodal_average(mesh: TetMesh, values: np.ndarray) -> np.ndarray:
    """(n,) volume-weighted average over each node's tets of per-tet values (m,)."""
    values = np.asarray(values, dtype=np.float64)
    if values.shape != (mesh.n_tets,):
        raise ParameterError(f"per-tet values must have shape ({mesh.n_tets},), got {values.shape}")
    w = np.repeat(mesh.volumes, 4)
    idx = mesh.tets.reshape(-1)
    total = np.bincount(idx, weights=w * np.repeat(values, 4), minlength=mesh.n_nodes)
    weight = np.bincount(idx, weights=w, minlength=mesh.n_nodes)
    return total / np.where(weight > 0, weight, 1.0)
