"""The pre-factorized linear-elasticity simulator (NNWarp's runtime engine).

The effective matrix c_M M + c_C C + K of the chosen integrator (see
`nnwarp.sim.integrators`) is constant for linear elasticity, so it is factorized once in
the constructor and every `step` is one sparse triangular solve pair. A per-node force
rotation hook lets stiffness-warping style methods (and NNWarp)
rotate each node's external force back to its rest orientation before the solve.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from nnwarp.errors import FactorizationError, ParameterError
from nnwarp.fem.assembly import ElasticBody
from nnwarp.fem.materials import MAX_FORCE, LinearElastic, check_force
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.sim import fused_step
from nnwarp.sim.integrators import ImplicitEuler, Integrator, Newmark
from nnwarp.sim.prescribed import PrescribedDisplacements
from nnwarp.sim.setup import DENSITY, POISSON, RAYLEIGH, YOUNG, Setup, check_rayleigh
from nnwarp.sim.simulator import BuildOptions, built_in
from nnwarp.sim.state import State, check_state
from nnwarp.sim.threads import blas_at_most
from nnwarp.solvers.cholesky import Cholesky, check_backend
from nnwarp.solvers.supernodal import check_dtype

ForceRotation = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""Hook (u (n,3), forces (n,3)) -> rotated forces (n,3)."""

FACTOR_DTYPE = np.float32
"""How `LinearSimulator`'s step stores its factor for the compiled solves: float32 (sums
in float64). On the dragon a step's solve is then 1.3e-7 relative from the float64 one
and a quarter faster (two threads: 6.4 -> 4.7 ms; `nnwarp.solvers.supernodal`)."""


def check_forces(forces: np.ndarray, n_nodes: int) -> np.ndarray:
    """Validate an (n,3) nodal force array, each node's force finite and at most
    `nnwarp.fem.materials.MAX_FORCE` long (1e150 overflowed the solves' norms: NNWarp
    said "force on node 4 is not finite: [inf, -inf, inf]", full FEM's Newton failed);
    raise ParameterError naming the problem and the node."""
    try:
        f = np.asarray(forces, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(
            f"forces must be an array of numbers, shape ({n_nodes}, 3), got {forces!r}"
        ) from None
    if f.shape != (n_nodes, 3):
        raise ParameterError(f"forces must have shape ({n_nodes}, 3), got {f.shape}")
    # A NaN, an inf or a force beyond the bound makes the sum of squares exceed the
    # bound's square (so do many forces within it, which the node-wise test then
    # clears): one pass without a temporary, and without BLAS (`sum_of_squares`).
    with np.errstate(over="ignore", invalid="ignore"):
        square = fused_step.sum_of_squares(f)
    if not square <= MAX_FORCE**2:
        bad = np.flatnonzero(~np.isfinite(f).all(axis=1))
        if bad.size:
            node = int(bad[0])
            raise ParameterError(f"force on node {node} is not finite: {f[node].tolist()}")
        top = np.abs(f).max(axis=1)  # a node's force is at most sqrt(3) times as long
        for node in np.flatnonzero(top > MAX_FORCE / 2):
            check_force(f[node], f"force on node {node}")
    return f


class RayleighOperator:
    """x -> alpha M x + beta K x, skipping a term whose coefficient is zero.

    Parameters
    ----------
    M, K : (f,f) sparse matrices (or anything with `@`).
    alpha, beta : Rayleigh coefficients.
    """

    def __init__(self, M: object, K: sp.spmatrix, alpha: float, beta: float) -> None:
        self.M, self.K, self.alpha, self.beta = M, K, alpha, beta

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        out = self.alpha * (self.M @ x) if self.alpha else np.zeros_like(x)
        if self.beta:
            out += self.beta * (self.K @ x)
        return out


@dataclass(frozen=True)
class LowRankMass:
    """A mass matrix ``U C U^T`` of low rank q (e.g. rigid bodies seen through nodes).

    Parameters
    ----------
    U : (3n,q) sparse basis over all DOFs.
    C : (q,q) symmetric positive semi-definite core.
    """

    U: sp.spmatrix
    C: np.ndarray

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        """(3n,) ``U (C (U^T x))`` for x (3n,), without the dense blocks."""
        return self.U @ (self.C @ (self.U.T @ x))

    def matrix(self) -> sp.csr_matrix:
        """(3n,3n) the assembled ``U C U^T``."""
        U = sp.csr_matrix(self.U)
        return (U @ sp.csr_matrix(self.C) @ U.T).tocsr()


class DiagonalPlusLowRank:
    """x -> D x + U (C (U^T x)): a lumped mass plus a low-rank added mass, applied
    without forming the dense blocks of ``U C U^T``."""

    def __init__(self, diagonal: np.ndarray, U: sp.csr_matrix, C: np.ndarray) -> None:
        self.diagonal, self.U, self.Ut, self.C = diagonal, U, U.T.tocsr(), C

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        return self.diagonal * x + self.U @ (self.C @ (self.Ut @ x))

    def tocsr(self) -> sp.csr_matrix:
        """The assembled (f,f) matrix."""
        return (sp.diags(self.diagonal) + self.U @ sp.csr_matrix(self.C) @ self.Ut).tocsr()


def plain_diagonal(M: object) -> np.ndarray | None:
    """(f,) the diagonal of a mass operator M that is a plain diagonal matrix (a lumped
    mass without added mass), else None (a consistent mass, a `DiagonalPlusLowRank`
    whose low-rank part a diagonal fast path would drop)."""
    if isinstance(M, sp.dia_matrix) and list(M.offsets) == [0]:
        return M.data[0]
    return None


class Dynamics:
    """What every simulator of one body shares: body, mass, damping, integrator.

    Parameters
    ----------
    body : elastic body (mesh, anchors, material, density).
    integrator : time integrator; default implicit Euler with dt = 0.01 s.
    rayleigh : (alpha, beta) of the damping C = alpha M + beta K0, K0 the rest stiffness.
    lumped_mass : lumped (diagonal) or consistent mass matrix.
    prescribed : fixed DOFs of the body that move (`nnwarp.sim.prescribed`); each step
        holds them at their values of the time it steps to (`coupling`, `advance`).

    ``integrator`` and ``rayleigh`` are read-only (`built_in`): they are built into the
    damping, the system matrix and its factor, so to change them build a new simulator.
    """

    integrator = built_in("integrator", lambda sim: sim._integrator)
    rayleigh = built_in("rayleigh", lambda sim: sim._rayleigh)

    def __init__(
        self,
        body: ElasticBody,
        integrator: Integrator | None = None,
        rayleigh: tuple[float, float] = RAYLEIGH,
        lumped_mass: bool = True,
        prescribed: PrescribedDisplacements | None = None,
    ) -> None:
        alpha, beta = check_rayleigh(rayleigh)
        if integrator is not None and not isinstance(integrator, ImplicitEuler | Newmark):
            raise ParameterError(
                "integrator must be an Integrator (nnwarp.sim.integrators: ImplicitEuler(dt)"
                f" or Newmark(dt)), got {integrator!r}"
            )
        self.body = body
        self._integrator = integrator or ImplicitEuler()
        self._rayleigh = (alpha, beta)
        self.lumped_mass = bool(lumped_mass)
        self.M = body.mass_matrix(lumped=lumped_mass)
        self.K0 = self.rest_stiffness()
        self.C = body.assembler.linear_combination([(alpha, self.M), (beta, self.K0)])
        # Products in the per-step right-hand side: a lumped M (stored on K's pattern for
        # assembly) is applied as a diagonal, and C x as alpha M x + beta K0 x, so a step
        # costs one stiffness-sized product instead of two.
        self.M_op = sp.diags(self.M.diagonal()) if lumped_mass else self.M
        self.C_op = RayleighOperator(self.M_op, self.K0, alpha, beta)
        self.prescribed = prescribed if prescribed is not None and len(prescribed) else None
        if self.prescribed is not None:
            self._couple_prescribed()

    def _couple_prescribed(self) -> None:
        """The (f,p) blocks of M, C and K0 between the free and the prescribed DOFs."""
        asm, body = self.assembler, self.body
        p = self.prescribed.dofs
        free = np.ones(3 * self.mesh.n_nodes, dtype=bool)
        free[asm.free_dofs] = False
        loose = p[~free[p]]
        if loose.size:
            dof = int(loose[0])
            raise ParameterError(
                f"prescribed DOF {dof} (node {dof // 3}, component {'xyz'[dof % 3]}) is not"
                " a fixed DOF of the body: anchor it or list it in fixed_dofs"
            )
        # the same body with nothing fixed gives the blocks over all DOFs
        loose_body = ElasticBody(self.mesh, body.material, None, body.density)
        K_fp = sp.csr_matrix(loose_body.stiffness())[asm.free_dofs][:, p]
        M_fp = sp.csr_matrix(loose_body.mass_matrix(lumped=self.lumped_mass))[asm.free_dofs][:, p]
        alpha, beta = self.rayleigh
        self._K_fp, self._M_fp = K_fp.tocsr(), M_fp.tocsr()
        self._C_fp = (alpha * M_fp + beta * K_fp).tocsr()

    def prescribed_values(self, state: State) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(g, gv, ga), each (p,): the prescribed DOFs' displacement, velocity and
        acceleration in `state`."""
        p = self.prescribed.dofs
        return tuple(np.asarray(a).reshape(-1)[p] for a in (state.u, state.v, state.acc))

    def coupling(self, state: State, stiffness: bool = True) -> np.ndarray:
        """(f,) what the prescribed DOFs add to the right-hand side of the step from
        `state`: ``-(c_M M_fp + c_C C_fp [+ K_fp]) g1`` plus the integrator's inertial
        terms of their old values, g1 their values at the step's end time; zeros when
        nothing is prescribed. ``stiffness=False`` leaves ``K_fp g1`` out, for a
        nonlinear body whose elastic forces see g1 through the displacement."""
        if self.prescribed is None:
            return np.zeros(self.assembler.n_free)
        g0, gv0, ga0 = self.prescribed_values(state)
        g1 = self.prescribed.values(state.time + self.integrator.dt)
        cM, cC = self.integrator.coefficients()
        out = self.integrator.inertial_rhs(self._M_fp, self._C_fp, g0, gv0, ga0)
        out -= cM * (self._M_fp @ g1) + cC * (self._C_fp @ g1)
        if stiffness:
            out -= self._K_fp @ g1
        return out

    def advance(
        self, state: State, free: tuple[np.ndarray, np.ndarray, np.ndarray], u1: np.ndarray
    ) -> State:
        """The state after a step from `state` whose free DOFs (u0, v0, a0) went to u1
        (f,): velocities and accelerations by the integrator, prescribed DOFs at their
        values of the new time."""
        u0, v0, a0 = free
        v1, a1 = self.integrator.update(u0, v0, a0, u1)
        ex = self.assembler.expand
        t1 = state.time + self.integrator.dt
        u, v, acc = ex(u1), ex(v1), ex(a1)
        if self.prescribed is not None:
            p = self.prescribed.dofs
            g1 = self.prescribed.values(t1)
            if self.integrator.name == "newmark":
                # the motion's own rates: Newmark's update of the prescribed path kept its
                # kink at the ramp's end as a mode that never decays (a held end read
                # |v| 1.57, alternating, and |acc| 1.5e5 growing, 10 s after the ramp)
                gv1, ga1 = self.prescribed.rates(t1)
            else:  # backward differences, the step's own (they forget a kink at once)
                g0, gv0, ga0 = self.prescribed_values(state)
                gv1, ga1 = self.integrator.update(g0, gv0, ga0, g1)
            for out, value in ((u, g1), (v, gv1), (acc, ga1)):
                out.reshape(-1)[p] = value
        return State(u, v, acc, t1)

    def final_prescribed(self) -> np.ndarray:
        """(n,3) the prescribed DOFs at their final values, zero elsewhere (a static
        solve's boundary values)."""
        if self.prescribed is None:
            return np.zeros((self.mesh.n_nodes, 3))
        return self.prescribed.field(None)

    def inertia_matrix(self) -> sp.csr_matrix:
        """(f,f) the step's constant matrix A = c_M M + c_C C, on the body's pattern."""
        cM, cC = self.integrator.coefficients()
        return self.assembler.linear_combination([(cM, self.M), (cC, self.C)])

    def damped_inertia(self, K: sp.csr_matrix) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """(C, A): the damping alpha M + beta K for a stiffness K (f,f) on the body's
        pattern, and the step's constant matrix A = c_M M + c_C C."""
        alpha, beta = self.rayleigh
        cM, cC = self.integrator.coefficients()
        C = self.assembler.linear_combination([(alpha, self.M), (beta, K)])
        return C, self.assembler.linear_combination([(cM, self.M), (cC, C)])

    def damping_operator(self, u: np.ndarray) -> sp.spmatrix:
        """The damping C (as a (f,f) operator) acting at displacement u (n,3); C = alpha M +
        beta K0 whatever u here, a subclass may make it depend on u."""
        return self.C_op

    def rest_stiffness(self) -> sp.csr_matrix:
        """(f,f) stiffness at rest used for Rayleigh damping."""
        return self.body.stiffness()

    @property
    def mesh(self) -> TetMesh:
        return self.body.mesh

    @property
    def assembler(self):  # noqa: ANN201 - the Assembler of the body
        return self.body.assembler

    def init_state(self) -> State:
        """Body at rest."""
        return State.at_rest(self.mesh.n_nodes)

    def free_state(self, state: State) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        r = self.assembler.restrict
        return r(state.u), r(state.v), r(state.acc)

    def internal_forces(self, u: np.ndarray) -> np.ndarray:
        """(n,3) the method's internal forces at displacement u (n,3): the body's; a
        subclass whose forces are not its body's (co-rotational) overrides this."""
        return self.body.internal_forces(u)

    def with_consistent_acceleration(self, state: State, forces: np.ndarray) -> State:
        """The state with acc solving M acc = f_ext - f_int(u) - C(u) v (Newmark's start),
        f_int the method's `internal_forces` and C(u) its `damping_operator` at u (the
        co-rotational simulator took the linear K u and the rest damping: 4768 m/s^2 at
        its own equilibrium), M the step's mass (an added mass included: it was left
        out, and Newmark, which never forgets its start, kept an energy error of 2.2
        against a load work of 10.8) and the prescribed DOFs' velocity and acceleration
        coupled in (``C_fp gv + M_fp ga``, as the step has them)."""
        asm = self.assembler
        f = check_forces(forces, self.mesh.n_nodes)
        C = self.damping_operator(state.u)
        rhs = asm.restrict(f - self.internal_forces(state.u)) - C @ asm.restrict(state.v)
        if self.prescribed is not None:
            _, gv, ga = self.prescribed_values(state)
            rhs -= self._C_fp @ gv + self._M_fp @ ga
        M = self.M_op.tocsr() if isinstance(self.M_op, DiagonalPlusLowRank) else self.M_op
        acc = spla.spsolve(sp.csc_matrix(M), rhs)
        return State(state.u, state.v, asm.expand(acc), state.time, state.aux)

    def kinetic_energy(self, state: State) -> float:
        """0.5 v_f^T M v_f of the free DOFs (a lumped mass: one compiled pass where numba
        is installed, `fused_step.free_mass_norm`)."""
        diagonal = plain_diagonal(self.M_op)
        if fused_step.available() and diagonal is not None:
            return 0.5 * fused_step.free_mass_norm(self.assembler.free_dofs, diagonal, state.v)
        v = self.assembler.restrict(state.v)
        return 0.5 * float(v @ (self.M_op @ v))

    def equilibrium(self, forces: np.ndarray) -> tuple[np.ndarray, bool]:
        """(n,3) the method's equilibrium under constant forces, and True (a direct or
        Newton solve, which raises when it fails)."""
        return self.static_solve(forces), True

    def close(self) -> None:
        """Nothing to release (`nnwarp.sim.simulator.Simulator`)."""


def linear_body(
    mesh: TetMesh,
    anchors: np.ndarray,
    young: float = YOUNG,
    poisson: float = POISSON,
    density: float = DENSITY,
    fixed_dofs: np.ndarray | None = None,
) -> ElasticBody:
    """The linear elastic body of the linear simulators (no Hessian projection needed);
    ``fixed_dofs`` (j,) are per-component constraints ``3 * node + component``."""
    material = LinearElastic.from_young_poisson(young, poisson)
    return ElasticBody(mesh, material, anchors, density, False, fixed_dofs)


class LinearSimulator(Dynamics):
    """Linear elasticity with one factorization for all time steps.

    Parameters
    ----------
    mesh : rest mesh.
    anchors : (k,) anchored node indices.
    young, poisson : Young's modulus (Pa) and Poisson's ratio.
    density : kg / m^3.
    fixed_dofs : (j,) per-component constraints ``3 * node + component`` besides the
        anchors (`nnwarp.sim.setup.Body`); default none.
    integrator, rayleigh, lumped_mass : see `Dynamics`.
    force_rotation : optional hook rotating the external forces before each solve.
    backend : Cholesky backend name, default the best available.
    added_mass : optional mass added to M on the free DOFs (in the system matrix, the
        inertial right-hand side and the alpha M damping): a (3n,3n) sparse symmetric PSD
        matrix, or a `LowRankMass` (applied as ``U C U^T`` in the products, so a lumped
        M stays cheap); substructuring uses it for the rigid inertia of the domains a
        domain carries.
    factorize : factorize the system matrix now (default); False defers it to the first
        use of `factor` (a reduced simulator that only borrows the mass matrix and the
        integrator never factors it).
    prescribed : fixed DOFs that move (`nnwarp.sim.prescribed`); see `Dynamics`.
    factor_dtype : how the step's compiled solves store the factor (`FACTOR_DTYPE`,
        float32: half the memory a solve streams, the step's solution within about
        1e-7 relative of float64's; `nnwarp.solvers.supernodal`), or np.float64. The
        static solves (`equilibrium`) keep a float64 factor.

    Attributes
    ----------
    factor_seconds : wall time of the factorization (0 until it is made).
    """

    blas_threads = 1
    """Its step is a pre-factorized solve: one BLAS thread is faster (`nnwarp.sim.threads`)."""

    def __init__(
        self,
        mesh: TetMesh,
        anchors: np.ndarray,
        young: float = YOUNG,
        poisson: float = POISSON,
        density: float = DENSITY,
        integrator: Integrator | None = None,
        rayleigh: tuple[float, float] = RAYLEIGH,
        lumped_mass: bool = True,
        force_rotation: ForceRotation | None = None,
        fixed_dofs: np.ndarray | None = None,
        backend: str | None = None,
        added_mass: sp.spmatrix | None = None,
        factorize: bool = True,
        prescribed: PrescribedDisplacements | None = None,
        factor_dtype: type | None = None,
    ) -> None:
        try:
            self.factor_dtype = check_dtype(FACTOR_DTYPE if factor_dtype is None else factor_dtype)
        except FactorizationError as exc:
            raise ParameterError(f"factor_dtype: {exc}") from None
        body = linear_body(mesh, anchors, young, poisson, density, fixed_dofs)
        super().__init__(body, integrator, rayleigh, lumped_mass, prescribed)
        self.K = self.K0
        self.force_rotation = force_rotation
        cM, cC = self.integrator.coefficients()
        self.system = self.assembler.linear_combination([(cM, self.M), (cC, self.C), (1.0, self.K)])
        if added_mass is not None:
            n3 = 3 * mesh.n_nodes
            low_rank = isinstance(added_mass, LowRankMass)
            shape = added_mass.U.shape[0] if low_rank else added_mass.shape
            if shape != (n3 if low_rank else (n3, n3)):
                raise ParameterError(f"added_mass must be over all {n3} DOFs, got shape {shape}")
            free = self.assembler.free_dofs
            if low_rank:
                U = sp.csr_matrix(added_mass.U)[free]
                C = np.asarray(added_mass.C, dtype=np.float64)
                Ma = (U @ sp.csr_matrix(C) @ U.T).tocsr()
                if lumped_mass:
                    self.M_op = DiagonalPlusLowRank(self.M.diagonal(), U, C)
                else:
                    self.M_op = (self.M_op + Ma).tocsr()
            else:
                Ma = sp.csr_matrix(added_mass)[free][:, free]
                self.M_op = (self.M_op + Ma).tocsr()
            self.C_op = RayleighOperator(self.M_op, self.K0, *self.rayleigh)
            self.system = self.system + (cM + cC * self.rayleigh[0]) * Ma
        self.system = self.system.tocsc()
        self._backend = check_backend(backend)
        self._factor: Cholesky | None = None
        self._factor_seconds = 0.0
        if factorize:
            self.factor  # noqa: B018 - factorize now, so a bad matrix fails here
        self._static_factor: Cholesky | None = None
        # (the displacement array last returned by `step`, K times its free part)
        self._stiffness_cache: tuple[np.ndarray, np.ndarray] | None = None
        # the compiled right-hand side and update (`nnwarp.sim.fused_step`), where they apply
        self._kernels = None
        low_rank = isinstance(self.M_op, DiagonalPlusLowRank)
        lumped = lumped_mass and (added_mass is None or low_rank) and self.prescribed is None
        if lumped and self._reuses_stiffness_product() and fused_step.available():
            self._kernels = fused_step.ImplicitEulerKernels(
                self.assembler.free_dofs,
                self.M.diagonal(),
                self.integrator.dt,
                self.rayleigh,
                mesh.n_nodes,
                (self.M_op.U, self.M_op.C) if low_rank else None,
            )

    @property
    def factor(self) -> Cholesky:
        """The Cholesky factor of the system matrix (made on first use when the simulator
        was built with ``factorize=False``)."""
        if self._factor is None:
            t0 = time.perf_counter()
            self._factor = Cholesky(self.system, self._backend, dtype=self.factor_dtype)
            self._factor_seconds = time.perf_counter() - t0
        return self._factor

    @property
    def factor_seconds(self) -> float:
        """Seconds the system matrix took to factorize (0 while it is not factored)."""
        return self._factor_seconds

    @property
    def backend(self) -> str:
        return self._backend

    def step(
        self, state: State, forces: np.ndarray, latent_forces: np.ndarray | None = None
    ) -> State:
        """Advance one time step under external nodal forces (n,3).

        ``latent_forces`` (n,3), if given, are added after the force rotation (a warped
        simulator's correction of this model's dynamics, `nnwarp.sim.dynamics_fix`).

        Under implicit Euler with stiffness damping, the ``beta K u0`` product of the
        right-hand side is not recomputed when ``state.u`` is the displacement this
        simulator returned last: the solve itself gives it, since
        ``A u1 = b`` with ``A = (c_M + c_C alpha) M + (1 + c_C beta) K`` makes
        ``K u1 = (b - (c_M + c_C alpha) M u1) / (1 + c_C beta)`` (the error of this
        recursion shrinks by ``c_C beta / (1 + c_C beta)`` a step). That saves the one
        stiffness-sized product of a step (2 ms on the dragon).

        The step runs on at most ``blas_threads`` BLAS threads
        (`nnwarp.sim.threads.blas_at_most`), however it is called.
        """
        f = check_forces(forces, self.mesh.n_nodes)
        check_state(state, self.mesh.n_nodes)
        return self.step_checked(state, f, latent_forces)

    def step_checked(
        self, state: State, forces: np.ndarray, latent_forces: np.ndarray | None = None
    ) -> State:
        """`step` for forces already validated by `check_forces` (a float64 (n,3) array)
        and a state checked against this mesh (`State.check`): a warped simulator's step
        validates them once for both (`nnwarp.sim.warped_dynamics`)."""
        with blas_at_most(self.blas_threads):
            return self._step(state, forces, latent_forces)

    def _step(self, state: State, f: np.ndarray, latent_forces: np.ndarray | None) -> State:
        if self.force_rotation is not None:
            f = self.force_rotation(state.u, f)
        if latent_forces is not None:
            f = f + latent_forces
        cached = self._stiffness_cache
        if self._kernels is not None and cached is not None and cached[0] is state.u:
            return self._compiled_step(state, f, cached[1])
        free = self.free_state(state)
        rhs = self.right_hand_side(state, f, free)
        if self.prescribed is not None:
            rhs = rhs + self.coupling(state)
        u1 = self.factor.solve(rhs)
        out = self.advance(state, free, u1)
        self.remember_stiffness_product(out, rhs, u1)
        return out

    def _compiled_step(self, state: State, f: np.ndarray, Ku0: np.ndarray) -> State:
        """`step` by the compiled kernels, with K u0 (f,) of the state's displacement."""
        kernels = self._kernels
        rhs = kernels.rhs(f, state.u, state.v, Ku0)
        u1 = self.factor.solve(rhs)
        u, v, acc, Ku1 = kernels.advance(u1, state.u, state.v, rhs)
        u.setflags(write=False)  # the cache is keyed on this very array
        self._stiffness_cache = (u, Ku1)
        return State(u, v, acc, state.time + self.integrator.dt)

    def _reuses_stiffness_product(self) -> bool:
        return isinstance(self.integrator, ImplicitEuler) and self.rayleigh[1] != 0.0

    def right_hand_side(
        self,
        state: State,
        forces: np.ndarray,
        free: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """(f,) right-hand side of the step from `state` under (already rotated) forces.

        Parameters
        ----------
        state : the state stepped from.
        forces : (n,3) external nodal forces.
        free : the state's free-DOF (u0, v0, a0), if already at hand.
        """
        u0, v0, a0 = self.free_state(state) if free is None else free
        if not self._reuses_stiffness_product():
            return self.assembler.restrict(forces) + self.integrator.inertial_rhs(
                self.M_op, self.C_op, u0, v0, a0
            )
        h = self.integrator.dt
        alpha, beta = self.rayleigh
        cached = self._stiffness_cache
        Ku0 = cached[1] if cached is not None and cached[0] is state.u else self.K @ u0
        rhs = self.assembler.restrict(forces)
        rhs += (self.M_op @ ((1.0 + alpha * h) * u0 + h * v0)) / (h * h)
        rhs += (beta / h) * Ku0
        return rhs

    def remember_stiffness_product(self, out: State, rhs: np.ndarray, u1: np.ndarray) -> None:
        """Keep K u1 of a step's solution u1 (free DOFs) for the step from `out`."""
        if not self._reuses_stiffness_product():
            return
        cM, cC = self.integrator.coefficients()
        alpha, beta = self.rayleigh
        Ku1 = (rhs - (cM + cC * alpha) * (self.M_op @ u1)) / (1.0 + cC * beta)
        out.u.setflags(write=False)  # the cache is keyed on this very array
        self._stiffness_cache = (out.u, Ku1)

    def adopt_correction(
        self, stepped: np.ndarray, corrected: np.ndarray, forces: np.ndarray
    ) -> None:
        """Keep K u for the next step when a step's displacement ``stepped`` (n,3, the
        array `step` returned) was corrected to ``corrected`` (n,3) = stepped + A^-1 f by
        extra forces f = ``forces`` (n,3) on the same step (contact through the step's
        compliance, `nnwarp.contact.compliance`): A du = f gives K du = (f - (c_M + c_C
        alpha) M du) / (1 + c_C beta), so the next step keeps its one product saved and
        its compiled path. Nothing is kept where ``stepped`` is not the cached array."""
        cached = self._stiffness_cache
        if cached is None or cached[0] is not stepped or not self._reuses_stiffness_product():
            return
        cM, cC = self.integrator.coefficients()
        alpha, beta = self.rayleigh
        du = self.assembler.restrict(corrected - stepped)
        f = self.assembler.restrict(forces)
        Ku = cached[1] + (f - (cM + cC * alpha) * (self.M_op @ du)) / (1.0 + cC * beta)
        corrected.setflags(write=False)  # the cache is keyed on this very array
        self._stiffness_cache = (corrected, Ku)

    def static_solve(self, forces: np.ndarray) -> np.ndarray:
        """(n,3) equilibrium displacement K u = f (factorizes K on first use), with the
        prescribed DOFs at their final values."""
        f = check_forces(forces, self.mesh.n_nodes)
        if self._static_factor is None:
            self.assembler.check_static_support()
            self._static_factor = Cholesky(self.K.tocsc(), self._backend)
        rhs = self.assembler.restrict(f)
        if self.prescribed is None:
            return self.assembler.expand(self._static_factor.solve(rhs))
        g = self.prescribed.values(None)
        u = self.assembler.expand(self._static_factor.solve(rhs - self._K_fp @ g))
        return u + self.final_prescribed()

    def potential_energy(self, state: State) -> float:
        u = self.assembler.restrict(state.u)
        return 0.5 * float(u @ (self.K @ u))


def build(setup: Setup, options: BuildOptions) -> LinearSimulator:
    """The "linear" method of `nnwarp.sim.registry`: plain linear elasticity."""
    return LinearSimulator(
        setup.mesh,
        setup.anchors,
        **setup.linear_model(options.backend),
        factor_dtype=options.solve_dtype,
        factorize=not options.static,
    )
