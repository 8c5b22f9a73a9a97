"""Does the load buckle the body? The linearized stability of the loaded rest state.

Full FEM's static solve (`nnwarp.sim.full.solve_static`) minimizes the potential
energy; past a buckling load the straight, linear-like equilibrium is a saddle and
Newton lands on another branch (a column under axial compression bows sideways, a body
on thin legs folds). Linear elasticity and every warp of it stay on the linear branch,
so their errors against full FEM there say nothing about the warp: the case has to be
reported with its reason.

The test is the classic linearized buckling analysis (e.g. Bathe, "Finite Element
Procedures", Sec. 6.8.2): under the load factor t the linear branch carries the stress
t sigma_lin of the linear solution u_lin = K0^-1 f, and its tangent stiffness is

    K(t) = K0 + t K_sigma,   K_sigma = sum_e V_e G_e^T sigma_e G_e (x) I_3,

K_sigma the initial-stress (geometric) stiffness of the linear stress state, assembled
from each element's shape-function gradients G_e. sigma_e is the material's own
linearized stress, the central difference (P(I + e H_e) - P(I - e H_e)) / 2e of its
first Piola-Kirchhoff stress at the linear displacement gradient H_e. (The full
derivative of the material's tangent along t u_lin is no test: to first order a
rotation changes the tangent by a commutator that is indefinite, and a bending
cantilever's linear branch would "buckle" at 3 % deflection.) The critical load factor
lambda_cr is the smallest t > 0 at which K(t) is singular: the smallest positive
lambda of the pencil K0 phi = -lambda K_sigma phi, found as the most negative
eigenvalue mu of K_sigma phi = mu K0 phi (lambda_cr = -1 / mu) by Lanczos in K0's inner
product (`eigsh`, one pre-factorized K0 solve an iteration). K(t) is positive definite
for every t < lambda_cr and indefinite beyond, so lambda_cr < 1 says the load exceeds
the first buckling load of the linear branch, by the factor 1 / lambda_cr; phi is the
buckling mode. For a slender clamped column under its own axial load q it is Euler's
(q L)_cr = 7.837 E I / L^2 (`tests/sim/test_stability.py`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from nnwarp.errors import FactorizationError, ParameterError
from nnwarp.fem.assembly import ElasticBody
from nnwarp.sim.linear import check_forces
from nnwarp.sim.threads import one_blas_thread
from nnwarp.solvers.cholesky import Cholesky

__all__ = ["Stability", "geometric_stiffness", "linear_stability"]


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
    exact: bool = True
    """False when only the side of 1 is known (positive definite at the full load or
    not, `load_factor` then inf or 0): Lanczos did not converge in its iterations."""

    @property
    def buckles(self) -> bool:
        """Whether the load exceeds the first buckling load (lambda_cr < 1)."""
        return self.load_factor < 1.0

    @property
    def reason(self) -> str:
        """A line saying why the case buckles ("" when it does not)."""
        if not self.buckles:
            return ""
        if not self.exact:
            return (
                "buckles: the linear branch's tangent K0 + K_sigma is not positive definite"
                " at the load (linearized critical load factor < 1)"
            )
        return (
            f"buckles: the load is {1.0 / self.load_factor:.3g} x the first buckling load of"
            f" the linear branch (linearized critical load factor {self.load_factor:.3g} < 1)"
        )

    @property
    def line(self) -> str:
        """One line for a report: `reason` where the load buckles the body, else that the
        linear branch is stable (with the critical load factor where it is known)."""
        if self.buckles:
            return self.reason
        known = np.isfinite(self.load_factor) and self.exact
        factor = f" (linearized critical load factor {self.load_factor:.3g})" if known else ""
        return "the linear branch is stable under the load" + factor

    def as_dict(self) -> dict[str, float | bool | str]:
        """The figures, for JSON ("load_factor" None when infinite)."""
        lam = self.load_factor
        return {
            "load_factor": float(lam) if np.isfinite(lam) and self.exact else None,
            "buckles": self.buckles,
            "reason": self.reason,
            "line": self.line,
        }


def geometric_stiffness(body: ElasticBody, u: np.ndarray, e: float = 1e-4) -> sp.csr_matrix:
    """(f,f) the initial-stress stiffness of the linearized stress of a displacement u
    (n,3) under the body's material (see the module docstring); e: the size of the
    central difference, as a multiple of u."""
    eye = np.eye(3)
    H = body.deformation_gradients(u) - eye  # (m,3,3) displacement gradients
    material = body.material
    sigma = (material.pk1(eye + e * H) - material.pk1(eye - e * H)) / (2.0 * e)
    sigma = 0.5 * (sigma + sigma.transpose(0, 2, 1))
    g = body.grads  # (m,4,3)
    S = np.einsum("mak,mkl,mbl->mab", g, sigma, g) * body.volumes[:, None, None]
    m = len(S)
    Ke = np.einsum("mab,ij->maibj", S, eye).reshape(m, 12, 12)
    return body.assembler.matrix(Ke)


def linear_stability(
    body: ElasticBody,
    forces: np.ndarray,
    solve_K: object | None = None,
    step: float = 1e-4,
    tol: float = 1e-4,
    maxiter: int = 50,
    linear_pose: np.ndarray | None = None,
) -> Stability:
    """The critical load factor of the linear branch under external nodal forces.

    Parameters
    ----------
    body : the elastic body (its material's unprojected tangent is used).
    forces : (n,3) external nodal forces.
    solve_K : a pre-factorized solve (f,) -> (f,) with the rest stiffness K0 over the
        free DOFs; default: factorized here.
    step : the central difference's size, as max |e u_lin| / the bounding-box diagonal.
    tol : Lanczos' relative tolerance.
    maxiter : Lanczos' restarts where the load does not buckle (a Cholesky
        factorization of K0 + K_sigma decides that first); then the factor may stay
        unknown (inf, ``exact`` False).
    linear_pose : (n,3) the linear branch's pose under the whole load; default
        K0^-1 f. With prescribed displacements it is the linear static solve that holds
        them (`nnwarp.sim.linear.LinearSimulator.static_solve`): from the forces alone,
        a column pushed 5 % along its axis by its prescribed end read "stable, factor
        7.6e4" (with the push: 0.60, it buckles).

    Returns
    -------
    `Stability`.

    Its solves run on one BLAS thread (`nnwarp.sim.threads`): on the authors' dragon the
    check took 1.8-1.9 s so, 4.0-4.2 s with two threads (the same sitting).
    """
    with one_blas_thread():
        return _linear_stability(body, forces, solve_K, step, tol, maxiter, linear_pose)


def _linear_stability(
    body: ElasticBody,
    forces: np.ndarray,
    solve_K: object | None,
    step: float,
    tol: float,
    maxiter: int,
    linear_pose: np.ndarray | None,
) -> Stability:
    """`linear_stability` (its arguments as there)."""
    f_full = check_forces(forces, body.mesh.n_nodes)
    asm = body.assembler
    asm.check_static_support()
    K0 = body.stiffness(None, project=False).tocsc()
    if solve_K is None:
        solve_K = Cholesky(K0).solve
    f = asm.restrict(f_full)
    if linear_pose is not None:
        u_lin = check_forces(linear_pose, body.mesh.n_nodes)  # (shape and finiteness)
        if not np.any(u_lin):
            return Stability(np.inf)
    elif not np.any(f):
        return Stability(np.inf)
    else:
        u_lin = asm.expand(solve_K(f))
    peak = float(np.linalg.norm(u_lin, axis=1).max())
    diagonal = float(np.linalg.norm(np.ptp(body.mesh.X, axis=0)))
    if not (np.isfinite(peak) and peak > 0):
        raise ParameterError("linear_stability: the linear solve gave no finite displacement")
    D = geometric_stiffness(body, u_lin, step * diagonal / peak)
    try:  # positive definite at the full load: it does not buckle (lambda_cr > 1)
        Cholesky((K0 + D).tocsc())
        stable = True
    except FactorizationError:
        stable = False
    n = K0.shape[0]
    Minv = spla.LinearOperator((n, n), matvec=solve_K, dtype=np.float64)
    rng = np.random.default_rng(0)
    try:  # a buckling mode is well separated (mu < -1) and found in a few iterations
        mu, vecs = spla.eigsh(
            D,
            k=1,
            M=K0,
            Minv=Minv,
            which="SA",
            tol=tol,
            v0=rng.standard_normal(n),
            maxiter=maxiter if stable else None,
        )
    except spla.ArpackNoConvergence as exc:  # keep what converged
        if len(exc.eigenvalues) == 0:
            return Stability(np.inf, exact=False) if stable else Stability(0.0, exact=False)
        mu, vecs = exc.eigenvalues, exc.eigenvectors
    mu0 = float(mu[0])
    if not mu0 < 0.0:
        return Stability(np.inf)
    lam = -1.0 / mu0
    if stable == (lam < 1.0):  # Lanczos and the factorization disagree: trust the latter
        return Stability(np.inf if stable else 0.0, exact=False)
    mode = asm.expand(vecs[:, 0])
    mode /= max(float(np.linalg.norm(mode, axis=1).max()), 1e-300)
    return Stability(lam, mode)
