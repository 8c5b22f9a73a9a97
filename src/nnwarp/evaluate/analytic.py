"""Closed-form elasticity solutions that the solvers are checked against.

Lame's thick-walled cylinder (Timoshenko & Goodier, Theory of Elasticity, 3rd ed.,
1970, Sec. 28): a long tube of radii a < b under internal pressure p, plane strain
(eps_z = 0), linear elastic with Young's modulus E and Poisson's ratio nu, has the
radial displacement

    u_r(r) = (1 + nu) p a^2 / (E (b^2 - a^2)) * ((1 - 2 nu) r + b^2 / r),

the radial stress sigma_r = p a^2 / (b^2 - a^2) (1 - b^2 / r^2) and the hoop stress
sigma_t = p a^2 / (b^2 - a^2) (1 + b^2 / r^2).
"""

from __future__ import annotations

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.mesh.tetmesh import TetMesh

__all__ = ["lame_radial_displacement", "lame_wall_error"]


def lame_radial_displacement(
    r: np.ndarray | float, inner: float, outer: float, pressure: float, young: float, poisson: float
) -> np.ndarray:
    """Lame's plane-strain radial displacement u_r (same shape as r) of a tube of radii
    inner < outer under internal pressure (Pa), E = young (Pa), nu = poisson."""
    if not 0 < inner < outer:
        raise ParameterError(f"Lame's cylinder needs 0 < inner < outer, got {inner}, {outer}")
    a, b, nu = inner, outer, poisson
    r = np.asarray(r, dtype=np.float64)
    return (1 + nu) * pressure * a * a / (young * (b * b - a * a)) * ((1 - 2 * nu) * r + b * b / r)


def lame_wall_error(
    mesh: TetMesh,
    u: np.ndarray,
    inner: float,
    outer: float,
    pressure: float,
    young: float,
    poisson: float,
) -> dict[str, float]:
    """The computed radial displacement at the inner wall against Lame's.

    Parameters
    ----------
    mesh : the tube (or a sector of it) about the z axis.
    u : (n,3) displacement.
    inner, outer, pressure, young, poisson : as `lame_radial_displacement`.

    Returns
    -------
    {"u_r": mean computed u_r over the nodes at r = inner, "u_r_reference": Lame's
    u_r(inner), "relative_error": u_r / u_r_reference - 1, "nodes": how many}.
    """
    X = np.asarray(mesh.X)
    r = np.hypot(X[:, 0], X[:, 1])
    wall = np.abs(r - inner) <= 1e-9 * outer
    if not wall.any():
        raise ParameterError(f"{mesh.name}: no node at the inner radius {inner}")
    ur = (u[wall, 0] * X[wall, 0] + u[wall, 1] * X[wall, 1]) / r[wall]
    ref = float(lame_radial_displacement(inner, inner, outer, pressure, young, poisson))
    mean = float(ur.mean())
    return {
        "u_r": mean,
        "u_r_reference": ref,
        "relative_error": mean / ref - 1.0,
        "nodes": int(wall.sum()),
    }
