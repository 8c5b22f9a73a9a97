"""Does the load buckle the body? The linearized stability of the loaded rest state.

Full FEM's static solve (`nnwarp.sim.full.solve_static`) minimizes the potential
energy; past a buckling load the straight, linear-like equilibrium is a saddle and
Newton lands on another branch (a column under axial compression bows sideways, a body
on thin legs folds). Linear elasticity and every warp of it stay on the linear branch,
so their errors against full FEM there say nothing about the warp: the case has to be
reported with its reason.

The test is the classic linearized buckling analysis, with the material's own tangent:
along the linear load path u(t) = t u_lin (u_lin = K0^-1 f) the unprojected tangent
stiffness of the nonlinear energy is, to first order,

    H(t u_lin) = K0 + t D,    D = dH/dt (t = 0) = (H(e u_lin) - H(-e u_lin)) / 2e,

(D holds the initial-stress, geometric stiffness of the linear stress state and the
first-order change of the material stiffness). The critical load factor lambda_cr is
the smallest t > 0 at which K0 + t D is singular: the smallest positive lambda of the
pencil K0 phi = -lambda D phi, found as the most negative eigenvalue mu of
D phi = mu K0 phi (lambda_cr = -1 / mu) by Lanczos in K0's inner product (`eigsh`,
one pre-factorized K0 solve an iteration). K0 + t D is positive definite for every
t < lambda_cr and indefinite beyond it, so lambda_cr < 1 says the load exceeds the
first buckling load of the linear branch, by the factor 1 / lambda_cr; phi is the
buckling mode. A slender clamped column of length L and square side a has
lambda_cr = pi^2 E a^2 / (48 L^2 |f_axial| / A) (Euler), which `tests/sim/
test_stability.py` checks against.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse.linalg as spla

from nnwarp.errors import ParameterError
from nnwarp.fem.assembly import ElasticBody
from nnwarp.sim.linear import check_forces
from nnwarp.solvers.cholesky import Cholesky

__all__ = ["Stability", "linear_stability"]


@dataclass(frozen=True)
class Stability:
    """The linearized stability of a load (see the module docstring).

    Attributes
    ----------
    load_factor : lambda_cr, the load's multiple at which the linear branch buckles
        (inf when no positive one exists: a pure tension).
    mode : (n,3) the buckling mode (unit max norm), None when load_factor is inf.
    """

    load_factor: float
    mode: np.ndarray | None = None

    @property
    def buckles(self) -> bool:
        """Whether the load exceeds the first buckling load (lambda_cr < 1)."""
        return self.load_factor < 1.0

    @property
    def reason(self) -> str:
        """A line saying why the case buckles ("" when it does not)."""
        if not self.buckles:
            return ""
        return (
            f"buckles: the load is {1.0 / self.load_factor:.3g} x the first buckling load of"
            f" the linear branch (linearized critical load factor {self.load_factor:.3g} < 1)"
        )

    def as_dict(self) -> dict[str, float | bool | str]:
        """The figures, for JSON ("load_factor" None when infinite)."""
        lam = self.load_factor
        return {
            "load_factor": None if not np.isfinite(lam) else float(lam),
            "buckles": self.buckles,
            "reason": self.reason,
        }


def linear_stability(
    body: ElasticBody,
    forces: np.ndarray,
    solve_K: object | None = None,
    step: float = 1e-4,
    tol: float = 1e-4,
) -> Stability:
    """The critical load factor of the linear branch under external nodal forces.

    Parameters
    ----------
    body : the elastic body (its material's unprojected tangent is used).
    forces : (n,3) external nodal forces.
    solve_K : a pre-factorized solve (f,) -> (f,) with the rest stiffness K0 over the
        free DOFs; default: factorized here.
    step : the finite-difference size, as max |e u_lin| / the bounding-box diagonal.
    tol : Lanczos' relative tolerance.

    Returns
    -------
    `Stability`.
    """
    f_full = check_forces(forces, body.mesh.n_nodes)
    asm = body.assembler
    K0 = body.stiffness(None, project=False).tocsc()
    if solve_K is None:
        solve_K = Cholesky(K0).solve
    f = asm.restrict(f_full)
    if not np.any(f):
        return Stability(np.inf)
    u_lin = asm.expand(solve_K(f))
    peak = float(np.linalg.norm(u_lin, axis=1).max())
    diagonal = float(np.linalg.norm(np.ptp(body.mesh.X, axis=0)))
    if not (np.isfinite(peak) and peak > 0):
        raise ParameterError("linear_stability: the linear solve gave no finite displacement")
    e = step * diagonal / peak
    D = (body.stiffness(e * u_lin, project=False) - body.stiffness(-e * u_lin, project=False)) / (
        2.0 * e
    )
    n = K0.shape[0]
    Minv = spla.LinearOperator((n, n), matvec=solve_K, dtype=np.float64)
    rng = np.random.default_rng(0)
    try:
        mu, vecs = spla.eigsh(
            D, k=1, M=K0, Minv=Minv, which="SA", tol=tol, v0=rng.standard_normal(n)
        )
    except spla.ArpackNoConvergence as exc:  # keep what converged; else no buckling found
        if len(exc.eigenvalues) == 0:
            return Stability(np.inf)
        mu, vecs = exc.eigenvalues, exc.eigenvectors
    mu0 = float(mu[0])
    if not mu0 < 0.0:
        return Stability(np.inf)
    mode = asm.expand(vecs[:, 0])
    mode /= max(float(np.linalg.norm(mode, axis=1).max()), 1e-300)
    return Stability(-1.0 / mu0, mode)
