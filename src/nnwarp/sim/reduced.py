"""Model reduction of NNWarp's linear step: linear modal analysis and modal dynamics.

NNWarp's linear step is one pre-factorized solve in the full space of 3n DOFs. Linear
modal analysis (Pentland and Williams 1989; Barbic and James 2005, Sec. 3) replaces it
by r decoupled scalar equations: with the r lowest solutions of the generalized
eigenproblem on the free DOFs

    K phi_k = lambda_k M phi_k,        Phi^T M Phi = I,  Phi^T K Phi = Lambda,

the displacement is u = Phi q, and M u'' + C u' + K u = f with Rayleigh damping
C = alpha M + beta K becomes, for every mode k,

    q_k'' + (alpha + beta lambda_k) q_k' + lambda_k q_k = phi_k^T f.

The same implicit integrator as the full linear simulator (`nnwarp.sim.integrators`)
then needs one division per mode: (c_M + c_C d_k + lambda_k) q_k = g_k + b_k, with
d_k = alpha + beta lambda_k and b the integrator's inertial right-hand side evaluated
with M = I, C = diag(d). A step costs O(r) for the modal update plus O(n r) for the
projection g = Phi^T R(a)^T f and the reconstruction a = Phi q; with r = all free DOFs
it is the full linear step exactly (the projection is a change of basis).

The per-node NNWarp correction (force rotation by the curl of the previous linear pose,
features, network, warp back) is unchanged: `ReducedNNWarpSimulator` subclasses
`NNWarpSimulator` and replaces only the linear step. The reduced linear state carries
the modal coordinates in `State.aux` ("q", "q_dot", "q_ddot", each (r,)) beside the
reconstructed nodal arrays ("u_linear", "v_linear", "acc_linear", as in
`nnwarp.sim.warped_dynamics`).

Modal analysis uses ARPACK's shift-invert Lanczos (`scipy.sparse.linalg.eigsh`,
mode "normal", Ericsson and Ruhe 1980) with the operator (K - sigma M)^-1 applied by an
existing sparse Cholesky factor, so scipy never factorizes again. With sigma = 0 that is
the factor of K that `LinearSimulator.static_solve` uses. The Lanczos vectors are then
polished by one Rayleigh-Ritz step on the (r,r) projected pencil, which makes
Phi^T M Phi = I and Phi^T K Phi diagonal to round-off.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from nnwarp.errors import ConvergenceError, ParameterError
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.mlp import MLP
from nnwarp.sim.linear import (
    DiagonalPlusLowRank,
    Dynamics,
    ForceRotation,
    LinearSimulator,
    check_forces,
)
from nnwarp.sim.nnwarp import NNWarpSimulator
from nnwarp.sim.simulator import built_in
from nnwarp.sim.state import State, check_state
from nnwarp.sim.warped_dynamics import WarpedDynamics
from nnwarp.solvers.cholesky import Cholesky

__all__ = [
    "MODAL_KEYS",
    "ReducedLinearSimulator",
    "ReducedNNWarpSimulator",
    "linear_modes",
]

MODAL_KEYS = ("q", "q_dot", "q_ddot")
"""`State.aux` keys of the modal coordinates, their velocities and accelerations (r,)."""

BASIS_KEY = "modal_basis"
"""The ``state.aux`` key of the basis's fingerprint (`ReducedLinearSimulator.fingerprint`)
beside `MODAL_KEYS`: modal coordinates are read only in the basis that wrote them."""

SIGN_TIE = 1e-8
"""Entries within this relative distance of a mode's largest magnitude tie for its sign."""

MODES_TOL = 1e-6
"""Relative residual of K Phi c = M Phi Lambda c and Phi^T M Phi c = c (c a fixed
combination) above which a basis given as ``modes`` is refused as another body's."""

Solve = Callable[[np.ndarray], np.ndarray]


def _mass_operator(M: object, n: int) -> sp.spmatrix | np.ndarray:
    """M as a sparse matrix (a diagonal given as an (n,) array becomes `sp.diags`)."""
    if isinstance(M, np.ndarray) and M.ndim == 1:
        if M.shape != (n,):
            raise ParameterError(f"M_free: diagonal must have shape ({n},), got {M.shape}")
        if not np.all(M > 0):
            raise ParameterError("M_free: diagonal masses must be positive")
        return sp.diags(M).tocsr()
    if getattr(M, "shape", None) != (n, n):
        raise ParameterError(
            f"M_free must be an ({n},) diagonal or an ({n},{n}) matrix, got"
            f" shape {getattr(M, 'shape', None)}"
        )
    return M if sp.issparse(M) else np.asarray(M, dtype=np.float64)


def _dense(A: object) -> np.ndarray:
    return A.toarray() if sp.issparse(A) else np.asarray(A, dtype=np.float64)


def _fix_signs(modes: np.ndarray) -> np.ndarray:
    """Flip each column so that its first entry within `SIGN_TIE` of its largest magnitude
    is positive (a canonical sign). The largest entry alone tied on a symmetric mesh, in
    +- pairs of one size, and round-off chose: two bases of one beam differed in 8 of 20
    signs."""
    size = np.abs(modes)
    near = size >= (1.0 - SIGN_TIE) * size.max(axis=0)
    idx = near.argmax(axis=0)  # the first such row
    s = np.sign(modes[idx, np.arange(modes.shape[1])])
    s[s == 0] = 1.0
    return modes * s


def _check_r(r: object, n: int) -> int:
    """r as an int in [1, n]; ParameterError naming r otherwise."""
    if isinstance(r, bool) or not isinstance(r, int | np.integer) or not 1 <= r <= n:
        raise ParameterError(f"r must be an integer in [1, {n}] (free DOFs), got {r!r}")
    return int(r)


def _resolve_method(method: str, r: int, n: int) -> str:
    """The modal-analysis method "auto" stands for: dense when 2 r >= n, else arpack."""
    if method not in ("auto", "arpack", "dense"):
        raise ParameterError(f"method must be 'auto', 'arpack' or 'dense', got {method!r}")
    if method == "auto":
        return "dense" if 2 * r >= n else "arpack"
    return method


def linear_modes(
    K_free: sp.spmatrix | np.ndarray,
    M_free: np.ndarray | sp.spmatrix,
    r: int,
    factor: Cholesky | Solve | None = None,
    sigma: float = 0.0,
    method: str = "auto",
    tol: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The r lowest modes of K phi = lambda M phi on the free DOFs, M-orthonormal.

    Linear modal analysis (Barbic and James 2005, Sec. 3): shift-invert Lanczos
    (`scipy.sparse.linalg.eigsh` with ``sigma``) whose operator (K - sigma M)^-1 is the
    given factor, followed by a Rayleigh-Ritz step on the projected (r,r) pencil.

    Parameters
    ----------
    K_free : (f,f) symmetric positive-definite stiffness on the free DOFs (anchored
        DOFs removed).
    M_free : (f,) lumped (diagonal) masses, or the (f,f) mass matrix.
    r : number of modes, 1 <= r <= f.
    factor : factorization of K - sigma M (a `Cholesky`, or any callable b -> x solving
        (K - sigma M) x = b for b (f,)); default: a `Cholesky` of it is made here (the
        only factorization; scipy is never asked to factor).
    sigma : the shift; 0 (default) for the factor of K itself. Any sigma below the lowest
        eigenvalue keeps K - sigma M positive definite; the modes nearest sigma converge
        first, so sigma < lambda_1 still returns the r lowest.
    method : "arpack" (shift-invert Lanczos), "dense" (LAPACK on dense copies, for
        small f), or "auto": dense when 2 r >= f (ARPACK needs r < f and gains nothing
        over LAPACK for more than half the spectrum), else arpack.
    tol : ARPACK's relative accuracy of the Ritz values (0: machine precision).

    Returns
    -------
    eigenvalues : (r,) ascending lambda_k = omega_k^2 (rad^2 / s^2).
    modes : (f,r) Phi with Phi^T M Phi = I and Phi^T K Phi = diag(eigenvalues); each
        column's first entry within `SIGN_TIE` of its largest magnitude is positive (a
        canonical sign, so cached and recomputed bases agree where the eigenvalues are
        distinct).

    Raises
    ------
    ParameterError
        When r, method or the shapes are invalid, or K is not positive definite.
    ConvergenceError
        When ARPACK does not converge.
    """
    n = K_free.shape[0]
    if K_free.shape != (n, n):
        raise ParameterError(f"K_free must be square, got shape {K_free.shape}")
    r = _check_r(r, n)
    if not np.isfinite(sigma):
        raise ParameterError(f"sigma must be finite, got {sigma}")
    M = _mass_operator(M_free, n)
    method = _resolve_method(method, r, n)
    if method == "arpack" and r >= n - 1:
        raise ParameterError(f"r = {r}: ARPACK needs r < f - 1 = {n - 1}; use method='dense'")
    if method == "dense":
        lam, modes = sla.eigh(_dense(K_free), _dense(M), subset_by_index=[0, r - 1])
    else:
        if factor is None:
            shifted = K_free - sigma * M if sigma else K_free
            factor = Cholesky(sp.csc_matrix(shifted))
        solve = factor.solve if hasattr(factor, "solve") else factor
        op = spla.LinearOperator((n, n), matvec=solve, dtype=np.float64)
        try:
            _, vecs = spla.eigsh(K_free, k=r, M=M, sigma=sigma, which="LM", OPinv=op, tol=tol)
        except spla.ArpackNoConvergence as exc:
            raise ConvergenceError(
                f"linear_modes: ARPACK found {len(exc.eigenvalues)} of r = {r} modes"
            ) from None
        # Rayleigh-Ritz on span(vecs): exact M-orthonormality and a diagonal K.
        Kr = vecs.T @ (K_free @ vecs)
        Mr = vecs.T @ (M @ vecs)
        lam, Z = sla.eigh(0.5 * (Kr + Kr.T), 0.5 * (Mr + Mr.T))
        modes = vecs @ Z
    if not lam[0] > 0:
        raise ParameterError(
            f"K_free is not positive definite (lowest eigenvalue {lam[0]:.3e}); are"
            " enough nodes anchored?"
        )
    return np.ascontiguousarray(lam), np.ascontiguousarray(_fix_signs(modes))


def _check_modes(dynamics: Dynamics, lam: np.ndarray, phi: np.ndarray) -> None:
    """Refuse a given basis that is not this body's: one combination c (fixed) must give
    K0 Phi c = M Phi (lam c) and Phi^T M Phi c = c to `MODES_TOL` (an O(nnz + f r) check;
    a basis of E = 5e3 reused at 5e5 was taken and ran 106 x off, one of density 1 at
    density 10 85 % off)."""
    M = dynamics.M_op
    c = np.random.default_rng(0).standard_normal(len(lam))
    x = phi @ c
    Kx = dynamics.K0 @ x
    Mx = M @ x
    mode_residual = np.linalg.norm(Kx - M @ (phi @ (lam * c))) / max(np.linalg.norm(Kx), 1e-300)
    mass_residual = np.linalg.norm(phi.T @ Mx - c) / np.linalg.norm(c)
    if not (mode_residual <= MODES_TOL and mass_residual <= MODES_TOL):
        raise ParameterError(
            "modes are not this body's (K Phi = M Phi Lambda off by"
            f" {mode_residual:.2g}, Phi^T M Phi = I by {mass_residual:.2g}, relative): a basis"
            " of another mesh, anchors, material or density; compute them for this body"
        )


class _Diagonal:
    """x -> d * x: a diagonal (r,r) matrix for the integrators' `M @ x`, `C @ x`."""

    def __init__(self, d: np.ndarray) -> None:
        self.d = d

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        return self.d * x


def _stiffness_factor(dynamics: Dynamics) -> Cholesky:
    """The Cholesky factor of the rest stiffness K0, shared with `static_solve`."""
    if isinstance(dynamics, LinearSimulator):
        # LinearSimulator factors K lazily for static_solve; make that factor here and
        # hand it back so static solves (NNWarp's quasi_static) reuse it.
        if dynamics._static_factor is None:
            dynamics._static_factor = Cholesky(dynamics.K.tocsc(), dynamics.backend)
        return dynamics._static_factor
    return Cholesky(dynamics.K0.tocsc())


class ReducedLinearSimulator:
    """Linear dynamics projected onto the r lowest vibration modes of a body.

    The modal equations q'' + D q' + Lambda q = Phi^T f (module docstring; Barbic and
    James 2005, Sec. 3) advanced by the body's own integrator, so with r = all free DOFs
    a step equals `LinearSimulator.step` to round-off.

    Parameters
    ----------
    dynamics : the full-space body (mass, Rayleigh damping, integrator, rest stiffness
        K0), typically a `LinearSimulator`, whose static-solve factor of K is reused for
        the modal analysis.
    r : number of modes, 1 <= r <= f (free DOFs).
    force_rotation : optional hook (u (n,3), forces (n,3)) -> rotated forces (n,3)
        applied before the projection, as in `LinearSimulator`.
    modes : precomputed (eigenvalues (r,), modes (f,r)) from `linear_modes` (e.g. a
        cached basis); default: computed here.
    method : `linear_modes` method ("auto", "arpack", "dense").

    Attributes
    ----------
    eigenvalues : (r,) lambda_k (rad^2/s^2), ascending.
    damping : (r,) modal damping d_k = alpha + beta lambda_k (1/s).
    modal_seconds : wall time of the modal analysis (0 when `modes` was given).
    factor_seconds : wall time of factorizing K for it (0 when the factor already existed,
        e.g. from an earlier `static_solve` or reduction of the same simulator).
    timings : accumulated seconds of "rotation", "project", "solve" (modal update) and
        "reconstruct" over `steps` steps.
    """

    def __init__(
        self,
        dynamics: Dynamics,
        r: int,
        force_rotation: ForceRotation | None = None,
        modes: tuple[np.ndarray, np.ndarray] | None = None,
        method: str = "auto",
    ) -> None:
        if getattr(dynamics, "prescribed", None) is not None:  # no coupling term here
            raise ParameterError(
                "the modal-reduced step does not move prescribed nodes (their motion was"
                " ignored); use a full-space simulator for prescribed motion"
            )
        self.dynamics = dynamics
        self.force_rotation = force_rotation
        asm = dynamics.assembler
        n_free = asm.n_free
        self.factor_seconds = 0.0
        if modes is None:
            t0 = time.perf_counter()
            arpack = _resolve_method(method, _check_r(r, n_free), n_free) == "arpack"
            factor = _stiffness_factor(dynamics) if arpack else None
            t1 = time.perf_counter()
            M = dynamics.M_op
            if isinstance(M, DiagonalPlusLowRank):
                M = M.tocsr()
            lam, phi = linear_modes(dynamics.K0, M, r, factor, method=method)
            self.factor_seconds = t1 - t0
            self.modal_seconds = time.perf_counter() - t1
        else:
            _check_r(r, n_free)  # (r = 0 with empty modes was taken, and did nothing)
            lam, phi = (np.asarray(m, dtype=np.float64) for m in modes)
            if lam.ndim != 1 or phi.shape != (n_free, len(lam)) or len(lam) != r:
                raise ParameterError(
                    f"modes must be (eigenvalues ({r},), modes ({n_free},{r})), got"
                    f" {lam.shape} and {phi.shape}"
                )
            if not np.all(lam > 0):
                raise ParameterError("modes: eigenvalues must be positive")
            _check_modes(dynamics, lam, phi)
            self.modal_seconds = 0.0
        self.r = len(lam)
        self.eigenvalues = lam
        alpha, beta = dynamics.rayleigh
        self.damping = alpha + beta * lam
        cM, cC = self.integrator.coefficients()
        self._denominator = cM + cC * self.damping + lam
        self._identity = _Diagonal(np.ones(self.r))
        self._damping_op = _Diagonal(self.damping)
        # Phi^T on all 3n DOFs, zero columns at anchors: projection and reconstruction
        # are then one BLAS product each with no restrict/expand copies, and both stream
        # the (r,3n) rows contiguously (measured on the dragon at r = 160, one thread:
        # 8.5 ms against 20 ms for the (3n,r) layout's reconstruction).
        basis_t = np.zeros((self.r, 3 * self.mesh.n_nodes))
        basis_t[:, asm.free_dofs] = phi.T
        self._basis_t = basis_t
        probe = np.random.default_rng(1).standard_normal(3 * self.mesh.n_nodes)
        self.fingerprint = basis_t @ probe  # (r,) Phi^T w of a fixed w: which basis
        self.fingerprint.flags.writeable = False
        self.timings = {"rotation": 0.0, "project": 0.0, "solve": 0.0, "reconstruct": 0.0}
        self.steps = 0

    @property
    def mesh(self) -> TetMesh:
        return self.dynamics.mesh

    integrator = built_in("integrator", lambda sim: sim.dynamics.integrator)
    rayleigh = built_in("rayleigh", lambda sim: sim.dynamics.rayleigh)

    @property
    def modes(self) -> np.ndarray:
        """(f,r) M-orthonormal modes on the free DOFs (a copy)."""
        return self._basis_t[:, self.dynamics.assembler.free_dofs].T.copy()

    def zero_modal(self) -> dict[str, np.ndarray]:
        """Modal coordinates of the body at rest (`modal_aux`)."""
        zero = np.zeros(self.r)
        return self.modal_aux(zero, zero.copy(), zero.copy())

    def modal_aux(
        self, q: np.ndarray, q_dot: np.ndarray, q_ddot: np.ndarray
    ) -> dict[str, np.ndarray]:
        """A state's aux entries of modal coordinates (r,) each: `MODAL_KEYS` and the
        basis's `fingerprint` (`BASIS_KEY`), so that another basis does not read them."""
        return {
            **dict(zip(MODAL_KEYS, (q, q_dot, q_ddot), strict=True)),
            BASIS_KEY: self.fingerprint,
        }

    def _own_modal(self, aux: dict) -> bool:
        """Whether aux holds modal coordinates written in this basis."""
        mark = aux.get(BASIS_KEY)
        if not all(k in aux for k in MODAL_KEYS) or mark is None:
            return False
        mark = np.asarray(mark, dtype=np.float64)
        scale = float(np.abs(self.fingerprint).max())
        return mark.shape == self.fingerprint.shape and bool(
            np.abs(mark - self.fingerprint).max() <= 1e-10 * scale
        )

    def init_state(self) -> State:
        """Body at rest, modal coordinates in aux."""
        s = State.at_rest(self.mesh.n_nodes)
        return State(s.u, s.v, s.acc, 0.0, self.zero_modal())

    def project_nodal(self, x: np.ndarray) -> np.ndarray:
        """(r,) modal coordinates Phi^T M x of a nodal field x (n,3) (exact in span Phi)."""
        asm = self.dynamics.assembler
        mx = self.dynamics.M_op @ asm.restrict(x)
        return self._basis_t[:, asm.free_dofs] @ mx

    def modal_state(
        self, state: State, nodal: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, q_dot, q_ddot), each (r,), of a state.

        Read from ``state.aux`` when it holds `MODAL_KEYS` written in this basis (its
        `fingerprint`); otherwise projected from the nodal fields ``nodal`` (default
        ``state.u, state.v, state.acc``) by `project_nodal`, so a full-space state can
        seed a reduced run, and a state saved by another instance of the body, whose
        modes may differ in sign or, for repeated eigenvalues, within their eigenspace,
        resumes (its coordinates were read in this basis: 37 % off the uninterrupted run).
        """
        aux = state.aux
        if self._own_modal(aux):
            q = tuple(np.asarray(aux[k], dtype=np.float64) for k in MODAL_KEYS)
            if any(x.shape != (self.r,) for x in q):
                raise ParameterError(
                    f"state aux {MODAL_KEYS} must have shape ({self.r},), got"
                    f" {[x.shape for x in q]}"
                )
            return q
        fields = nodal if nodal is not None else (state.u, state.v, state.acc)
        q, qd, qdd = (self.project_nodal(x) for x in fields)
        return q, qd, qdd

    def consistent_acceleration(
        self, q: np.ndarray, q_dot: np.ndarray, g: np.ndarray
    ) -> np.ndarray:
        """(r,) q'' = g - D q' - Lambda q of the modal equations at (q, q') (r,) under
        modal forces g (r,): Newmark's consistent start, the modal form of
        `LinearSimulator.with_consistent_acceleration`."""
        return g - self.damping * q_dot - self.eigenvalues * q

    def with_consistent_acceleration(self, state: State, forces: np.ndarray) -> State:
        """The state with Newmark's consistent start under external forces (n,3)
        (`nnwarp.sim.run.start_state`): the modal q'' and its nodal acceleration. Without
        it a run from rest started from q'' = 0, which Newmark's trapezoidal rule never
        forgets: with every mode kept, 4.7 % off the full linear model after 20 frames."""
        f = check_forces(forces, self.mesh.n_nodes)
        if self.force_rotation is not None:
            f = self.force_rotation(state.u, f)
        q, q_dot, _ = self.modal_state(state)
        q_ddot = self.consistent_acceleration(q, q_dot, self.project(f))
        acc = self.reconstruct(q, q_dot, q_ddot)[2]
        modal = self.modal_aux(q, q_dot, q_ddot)
        return State(state.u, state.v, acc, state.time, {**(state.aux or {}), **modal})

    def project(self, forces: np.ndarray) -> np.ndarray:
        """(r,) modal forces Phi^T f of nodal forces (n,3) (anchored nodes drop out)."""
        return self._basis_t @ forces.reshape(-1)

    def advance(
        self, q: np.ndarray, q_dot: np.ndarray, q_ddot: np.ndarray, g: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One integrator step of the r decoupled modal equations under modal forces g.

        Parameters
        ----------
        q, q_dot, q_ddot : (r,) modal state at the start of the step.
        g : (r,) modal forces Phi^T f.

        Returns
        -------
        (q1, q_dot1, q_ddot1), each (r,).
        """
        b = self.integrator.inertial_rhs(self._identity, self._damping_op, q, q_dot, q_ddot)
        q1 = (g + b) / self._denominator
        v1, a1 = self.integrator.update(q, q_dot, q_ddot, q1)
        return q1, v1, a1

    def reconstruct(
        self, q: np.ndarray, q_dot: np.ndarray, q_ddot: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nodal (u, v, acc), each (n,3), of modal coordinates (r,): one (3n,r) x (r,3)
        product, so the velocity and acceleration cost little beyond the displacement."""
        n = self.mesh.n_nodes
        out = np.stack([q, q_dot, q_ddot]) @ self._basis_t
        return out[0].reshape(n, 3), out[1].reshape(n, 3), out[2].reshape(n, 3)

    def step(self, state: State, forces: np.ndarray) -> State:
        """Advance one time step under external nodal forces (n,3)."""
        f = check_forces(forces, self.mesh.n_nodes)
        check_state(state, self.mesh.n_nodes)
        t0 = time.perf_counter()
        if self.force_rotation is not None:
            f = self.force_rotation(state.u, f)
        t1 = time.perf_counter()
        q = self.modal_state(state)
        g = self.project(f)
        t2 = time.perf_counter()
        q1 = self.advance(*q, g)
        t3 = time.perf_counter()
        u, v, acc = self.reconstruct(*q1)
        t4 = time.perf_counter()
        for k, dt in zip(self.timings, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
            self.timings[k] += dt
        self.steps += 1
        return State(u, v, acc, state.time + self.integrator.dt, self.modal_aux(*q1))

    def potential_energy(self, state: State) -> float:
        """1/2 q^T Lambda q (equals 1/2 u^T K u for u = Phi q)."""
        q = self.modal_state(state)[0]
        return 0.5 * float(q @ (self.eigenvalues * q))

    def kinetic_energy(self, state: State) -> float:
        """1/2 q'^T q' (equals 1/2 v^T M v for v = Phi q')."""
        qd = self.modal_state(state)[1]
        return 0.5 * float(qd @ qd)


class ReducedNNWarpSimulator(NNWarpSimulator):
    """NNWarp whose linear step runs in the r lowest vibration modes.

    Same interface and per-node correction as `NNWarpSimulator` (force rotation by the
    curl of the previous linear pose, features, network, warp back); only the linear
    step is replaced by `ReducedLinearSimulator`'s O(r) modal update with its O(n r)
    projection and reconstruction.

    Parameters
    ----------
    mesh : rest mesh.
    anchors : (k,) anchored node indices.
    net : trained network (numpy inference).
    r : number of modes, 1 <= r <= f (free DOFs).
    modes : precomputed (eigenvalues (r,), modes (f,r)) of this body (see
        `linear_modes`); default: computed with the factor of K.
    modal_method : `linear_modes` method.
    options : `NNWarpSimulator`'s keyword arguments (young, poisson, density,
        integrator, rayleigh, field, net_dtype, frame, added_mass, ...).

    Attributes
    ----------
    reduced : the `ReducedLinearSimulator` that advances the linear state.
    modal_seconds : wall time of the modal analysis.
    timings : accumulated seconds over `steps` steps of "rotation" (R^T f), "project"
        (Phi^T f), "modal" (the O(r) update), "reconstruct" (a = Phi q and its
        velocity and acceleration) and "warp" (curl, features, net, warp back, and with
        the fused kernels the next step's R^T f under the same forces, so that its
        "rotation" is a cache hit); "solve"
        is rotation + project + modal + reconstruct, the counterpart of
        `NNWarpSimulator`'s "solve".

    Notes
    -----
    `NNWarpSimulator.__init__` builds the full-space `LinearSimulator`, which this class
    keeps for the mass matrix, the integrator and the static solves of `quasi_static`
    (which stays full-space) but never steps, so its system matrix is not factorized
    (`steps_full_space`; on the 414,800-tet dragon that saved a 5 s, 562 MB factor).
    """

    steps_full_space = False

    def __init__(
        self,
        mesh: TetMesh,
        anchors: np.ndarray,
        net: MLP,
        r: int,
        *,
        modes: tuple[np.ndarray, np.ndarray] | None = None,
        modal_method: str = "auto",
        **options: Any,
    ) -> None:
        super().__init__(mesh, anchors, net, **options)
        if self.refine.active:  # its step is the modal one, never refined
            raise ParameterError(
                "ReducedNNWarpSimulator steps unrefined (refine was ignored); refine a"
                " full-space NNWarpSimulator, or drop refine"
            )
        self.reduced = ReducedLinearSimulator(self.linear, r, None, modes, modal_method)
        self.timings = {
            "solve": 0.0,
            "warp": 0.0,
            "rotation": 0.0,
            "project": 0.0,
            "modal": 0.0,
            "reconstruct": 0.0,
        }

    @property
    def r(self) -> int:
        return self.reduced.r

    @property
    def modal_seconds(self) -> float:
        return self.reduced.modal_seconds

    def init_state(self) -> State:
        """Body at rest (linear state and modal coordinates in aux); resets the guard."""
        s = super().init_state()
        return State(s.u, s.v, s.acc, s.time, {**s.aux, **self.reduced.zero_modal()})

    def with_consistent_acceleration(self, state: State, forces: np.ndarray) -> State:
        """The state with the modal linear model's Newmark start under its rotated forces
        (n,3): q'' in aux and its nodal acceleration as the linear and the warped one (the
        warp's correction adds its second rate, nothing at rest). `WarpedDynamics`' own
        set the nodal one only, which the modal step never reads."""
        f = check_forces(forces, self.mesh.n_nodes)
        lin = self.linear_state(state)
        red = self.reduced
        at = State(lin.u, lin.v, lin.acc, state.time, state.aux)
        q, q_dot, _ = red.modal_state(at, (lin.u, lin.v, lin.acc))
        q_ddot = red.consistent_acceleration(q, q_dot, red.project(self._rotate_forces(lin.u, f)))
        acc = red.reconstruct(q, q_dot, q_ddot)[2]
        acc.flags.writeable = False  # as a stepped state's (`nnwarp.sim.warped_dynamics`)
        modal = red.modal_aux(q, q_dot, q_ddot)
        aux = {**(state.aux or {}), "acc_linear": acc, **modal}
        return State(state.u, state.v, acc, state.time, aux)

    def step(self, state: State, forces: np.ndarray) -> State:
        """Advance one step under external nodal forces (n,3), unrefined, on at most
        ``blas_threads`` BLAS threads (`WarpedDynamics.step`).

        A state without modal coordinates (e.g. from `NNWarpSimulator`) is projected
        onto the modes first (`ReducedLinearSimulator.modal_state`).
        """
        return WarpedDynamics.step(self, state, forces)

    def _step(self, state: State, forces: np.ndarray) -> State:
        f = check_forces(forces, self.mesh.n_nodes)
        check_state(state, self.mesh.n_nodes)
        lin = self.linear_state(state)
        red = self.reduced
        t0 = time.perf_counter()
        fr = self._rotate_forces(lin.u, f)
        t1 = time.perf_counter()
        q = red.modal_state(state, (lin.u, lin.v, lin.acc))
        g = red.project(fr)
        t2 = time.perf_counter()
        q1 = red.advance(*q, g)
        t3 = time.perf_counter()
        a, va, acca = red.reconstruct(*q1)
        t4 = time.perf_counter()
        a.flags.writeable = False  # before the warp: its caches key on this array
        u = self.warp_under(a, f)  # also the next step's rotation, in the warp's pass
        t5 = time.perf_counter()
        parts = (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)
        for k, dt in zip(
            ("rotation", "project", "modal", "reconstruct", "warp"), parts, strict=True
        ):
            self.timings[k] += dt
        self.timings["solve"] += t4 - t0
        self.steps += 1
        aux = {**self._aux(a, va, acca), **red.modal_aux(*q1)}
        v, acc = self.warped_rates(state, u, State(a, va, acca))
        return State(u, v, acc, state.time + self.linear.integrator.dt, aux)
