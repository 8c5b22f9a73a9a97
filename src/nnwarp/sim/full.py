"""Full-space nonlinear FEM: static equilibrium and dynamics (the ground truth).

Each dynamic step minimizes the integrator's incremental potential (see
`nnwarp.sim.integrators`) with Newton's method and a Wolfe line search; static
equilibrium f_int(u) = f_ext minimizes Psi(u) - f_ext . u. The Hessian is assembled on
one fixed CSR pattern, so the Cholesky symbolic analysis is done once per simulator and
only the numeric factorization repeats across Newton iterations and time steps.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import scipy.sparse as sp

from nnwarp.errors import ConvergenceError, ParameterError, is_count
from nnwarp.fem.assembly import ElasticBody
from nnwarp.fem.materials import LinearElastic
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.sim.integrators import Integrator
from nnwarp.sim.linear import Dynamics, check_forces
from nnwarp.sim.prescribed import PrescribedDisplacements
from nnwarp.sim.setup import DENSITY, RAYLEIGH, Setup, check_damping
from nnwarp.sim.simulator import BuildOptions
from nnwarp.sim.state import State, check_state
from nnwarp.sim.threads import one_blas_thread
from nnwarp.solvers.cholesky import Cholesky
from nnwarp.solvers.newton import LAGGED, NewtonOptions, NewtonResult, newton_minimize


class IncrementalPotential:
    """Phi(x) = 1/2 x^T A x - b^T x + Psi(x) - f^T x over the free DOFs x (f,).

    Parameters
    ----------
    body : elastic body giving Psi, its gradient and tangent stiffness.
    forces : (f,) external force on the free DOFs.
    inertia : (f,f) constant matrix A = c_M M + c_C C assembled on the body's pattern,
        or None for a static problem.
    b : (f,) inertial right-hand side, or None.
    lift : (n,3) the fixed DOFs' displacements (prescribed motions), zero at the free
        DOFs; None: all fixed DOFs at zero. Psi is evaluated at ``expand(x) + lift``.
    """

    def __init__(
        self,
        body: ElasticBody,
        forces: np.ndarray,
        inertia: sp.csr_matrix | None = None,
        b: np.ndarray | None = None,
        lift: np.ndarray | None = None,
    ) -> None:
        self.body = body
        self.f = forces
        self.A = inertia
        self.b = np.zeros_like(forces) if b is None else b
        self.lift = lift

    def displacement(self, x: np.ndarray) -> np.ndarray:
        """(n,3) the whole body's displacement of free DOFs x (f,)."""
        u = self.body.assembler.expand(x)
        return u if self.lift is None else u + self.lift

    def _quadratic(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        if self.A is None:
            return -float((self.b + self.f) @ x), -(self.b + self.f)
        Ax = self.A @ x
        return 0.5 * float(x @ Ax) - float((self.b + self.f) @ x), Ax - self.b - self.f

    def energy_gradient(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        e, f_int = self.body.energy_and_forces(self.displacement(x))
        q, g = self._quadratic(x)
        return e + q, g + self.body.assembler.restrict(f_int)

    def energy(self, x: np.ndarray) -> float:
        return self.body.energy(self.displacement(x)) + self._quadratic(x)[0]

    def gradient(self, x: np.ndarray) -> np.ndarray:
        return self.energy_gradient(x)[1]

    def hessian(self, x: np.ndarray) -> sp.csr_matrix:
        K = self.body.stiffness(self.displacement(x))
        if self.A is None:
            return K
        return self.body.assembler.linear_combination([(1.0, K), (1.0, self.A)])


def with_round_off_floor(options: NewtonOptions, body: ElasticBody) -> NewtonOptions:
    """The options with the body's round-off (`ElasticBody.force_round_off`) as Newton's
    absolute floor, unless they set one (``atol``)."""
    if options.atol is not None:
        return options
    return replace(options, atol=body.force_round_off)


def _check_resolvable(
    body: ElasticBody, f: np.ndarray, options: NewtonOptions, lift: np.ndarray | None
) -> None:
    """Refuse a load (f,) within the round-off of the material's forces (Newton would
    take the rest pose as converged); warn where rtol cannot be reached above it."""
    load, floor = float(np.linalg.norm(f)), float(options.atol)
    if lift is not None or load == 0.0 or options.rtol * load >= floor:
        return
    if load <= 10.0 * floor:
        raise ParameterError(
            f"the load (norm {load:.3g}) is within 10 x the round-off of the material's"
            f" internal forces ({floor:.3g}: mu {body.material.mu:.3g}, lam"
            f" {body.material.lam:.3g}): full FEM cannot resolve it; scale the load or"
            " the units (e.g. kPa and mm instead of Pa and m)"
        )
    warnings.warn(
        f"rtol = {options.rtol:g} is below what the round-off of the material's internal"
        f" forces ({floor:.3g}) leaves of the load (norm {load:.3g}): full FEM's static"
        f" pose is accurate to about {floor / load:.1e} relative",
        stacklevel=3,
    )


def solve_static(
    body: ElasticBody,
    forces: np.ndarray,
    u0: np.ndarray | None = None,
    options: NewtonOptions | None = None,
    factor: Cholesky | None = None,
    load_steps: int = 1,
    max_substeps: int = 64,
    progress: Callable[[str], None] | None = None,
    lift: np.ndarray | None = None,
) -> tuple[np.ndarray, NewtonResult]:
    """Nonlinear static equilibrium f_int(u) = f_ext by Newton with a Wolfe line search.

    Parameters
    ----------
    body : elastic body.
    forces : (n,3) external nodal forces (anchored nodes ignored).
    u0 : (n,3) initial guess (e.g. the previous pose), default rest.
    options : Newton options.
    factor : a Cholesky object whose symbolic analysis can be reused (same pattern).
    load_steps : apply the load in this many equal increments.
    max_substeps : when an increment fails, it is retried with a stricter line search
        (strong-Wolfe c2 = 0.1, when ``options.c1 < 0.1``) and, if that fails too,
        halved, down to 1/max_substeps of the load; after each success the increment
        doubles again, up to 1/load_steps.
    progress : called with one line of text per load step and per Newton iteration
        (e.g. ``print``), for solves that take minutes; None: silent.
    lift : (n,3) prescribed displacements of fixed DOFs (zero at the free ones), applied
        in the same increments as the load; None: fixed DOFs at zero.

    Returns
    -------
    u : (n,3) equilibrium displacement.
    result : the last Newton solve's result (iterations, residual history, timings).

    Raises
    ------
    ConvergenceError
        When even the smallest load increment fails with both line searches; carries
        the residual history of the last attempt and says how many attempts failed.
    """
    for name, value in (("load_steps", load_steps), ("max_substeps", max_substeps)):
        if not (is_count(value) and value >= 1):
            raise ParameterError(f"{name} must be an integer >= 1, got {value!r}")
    asm = body.assembler
    f_full = check_forces(forces, body.mesh.n_nodes)
    f = asm.restrict(f_full)
    x = asm.restrict(u0) if u0 is not None else np.zeros(asm.n_free)
    asm.check_static_support()
    options = with_round_off_floor(options or NewtonOptions(), body)
    _check_resolvable(body, f, options, lift)
    # A stricter curvature condition keeps steps short where the energy is far from
    # quadratic (large rotations, near-inverted tets), where c2 = 0.9 overshoots.
    attempts = [options]
    if options.c1 < 0.1 < options.c2:
        attempts.append(replace(options, c2=0.1))
    done, step = 0.0, 1.0 / max(1, int(load_steps))
    base_step = step
    result = None
    failures = 0
    while done < 1.0 - 1e-12:
        target = min(1.0, done + step)
        objective = IncrementalPotential(
            body, target * f, lift=None if lift is None else target * np.asarray(lift)
        )
        result = None
        scale = max(np.linalg.norm(f) * target, 1e-300)
        steps = attempts
        if lift is not None:
            # The round-off floor is taken at rest, and a prescribed motion's stress raises
            # the forces' round-off: with no load (a scale of 1e-300) a converged 3x stretch
            # of a StVK beam (residual 1e-15 of its reactions) stalled above that floor.
            # The floor grows with the largest stress of the step's lifted start.
            P = body.material.pk1(body.deformation_gradients(objective.displacement(x)))
            stress = float(np.abs(P).max()) / (body.material.mu + body.material.lam)
            if stress > 1.0:
                steps = [replace(o, atol=o.atol * stress) for o in attempts]
        report = None
        if progress is not None:
            progress(f"load step to {target:.4f} of the load")

            def report(k: int, residual: float, alpha: float, scale: float = scale) -> None:
                progress(
                    f"  Newton {k}: residual {residual / scale:.3e} (relative), step {alpha:.3g}"
                )

        for opts in steps:
            try:
                result = newton_minimize(
                    objective, x, force_scale=scale, options=opts, factor=factor, callback=report
                )
                break
            except ConvergenceError as exc:
                failures += 1
                last = exc
                if progress is not None:
                    progress(f"  Newton failed ({str(exc).split(' (residual')[0]}); retrying")
        if result is None:
            step /= 2.0
            if step < 1.0 / max_substeps:
                raise ConvergenceError(
                    f"static solve failed at load fraction {target:.4f} even with increments"
                    f" of 1/{max_substeps} ({failures} Newton solves failed, line-search c2"
                    f" in {sorted({o.c2 for o in attempts})}); last:"
                    f" {str(last).split(' (residual history')[0]}",
                    last.history,
                ) from None
            continue
        x = result.x
        done = target
        if progress is not None:
            progress(f"  converged in {result.iterations} iterations at {done:.4f} of the load")
        step = min(2.0 * step, base_step)  # grow back after a hard stretch of the load
        factor = result.factor if hasattr(result, "factor") else factor
    return objective.displacement(x), result


class FullSimulator(Dynamics):
    """Full nonlinear FEM dynamics with the same `init_state` / `step` interface as
    `LinearSimulator`.

    Parameters
    ----------
    mesh : rest mesh.
    anchors : (k,) anchored node indices.
    material : hyperelastic material (see `nnwarp.fem.materials`).
    density : mass per unit volume.
    integrator, rayleigh, lumped_mass : see `Dynamics`.
    newton : Newton options; default an inexact Newton whose iterations first try the
        factorization they hold as a conjugate-gradient preconditioner
        (`nnwarp.solvers.newton.LAGGED`), to the same tolerance.
    project_hessian : project element tangents to PSD (see `ElasticBody`).
    damping : stiffness of the Rayleigh damping C = alpha M + beta K:
        "rest" (default): K0, the rest stiffness, as every other simulator here. K0 is
        not rotation invariant: once the body has turned, K0 (omega x x) is not zero,
        so finite rotations are damped as if they were strain, and a bending body creeps.
        "tangent": K(u_n), the tangent stiffness at the start of each step with every
        element's dP/dF projected to PSD (so C stays PSD and damping never adds energy).
        It does not resist rigid motion: at a stress-free pose turned by any rotation
        it annihilates rigid velocities. Costs one more tangent assembly a step.
    fixed_dofs : (j,) per-component constraints ``3 * node + component`` besides the
        anchors (`nnwarp.sim.setup.Body`); default none.
    prescribed : fixed DOFs that move (`nnwarp.sim.prescribed`; see `Dynamics`). Their
        coupling to the free DOFs through the damping uses the rest stiffness, also
        with ``damping="tangent"``.

    Attributes
    ----------
    last_result : the most recent step's NewtonResult (iterations, residuals, timings;
        its timings also hold "damping_tangent", the seconds of the step's projected
        tangent for ``damping="tangent"``, 0 otherwise).
    progress : called with a line of text per load step and Newton iteration of
        `static_solve` (`solve_static`); None (default): silent.
    """

    progress: Callable[[str], None] | None = None

    blas_threads = 1
    """Its Newton iterations are mostly solves with a held factorization: one BLAS thread
    is faster (`nnwarp.sim.threads`)."""

    def __init__(
        self,
        mesh: TetMesh,
        anchors: np.ndarray,
        material: object,
        density: float = DENSITY,
        integrator: Integrator | None = None,
        rayleigh: tuple[float, float] = RAYLEIGH,
        lumped_mass: bool = True,
        newton: NewtonOptions | None = None,
        project_hessian: bool = False,
        damping: str = "rest",
        fixed_dofs: np.ndarray | None = None,
        prescribed: PrescribedDisplacements | None = None,
    ) -> None:
        check_damping(damping)
        body = ElasticBody(mesh, material, anchors, density, project_hessian, fixed_dofs)
        super().__init__(body, integrator, rayleigh, lumped_mass, prescribed)
        self.damping = damping
        self.inertia = self.inertia_matrix()
        self.newton = newton or NewtonOptions(lagged=LAGGED)
        self.factor: Cholesky | None = None
        self.last_result: NewtonResult | None = None

    def rest_stiffness(self) -> sp.csr_matrix:
        lin = LinearElastic(self.body.material.mu, self.body.material.lam)
        return self.body.with_material(lin, project_hessian=False).stiffness()

    def damping_matrix(self, u: np.ndarray) -> sp.csr_matrix:
        """(f,f) Rayleigh damping matrix of a step from displacement u (n,3)."""
        if self.damping == "rest":
            return self.C
        return self.damped_inertia(self.body.stiffness(u, project=True))[0]

    def damping_operator(self, u: np.ndarray) -> sp.spmatrix:
        if self.damping == "rest":
            return self.C_op
        return self.damping_matrix(u)

    def step(self, state: State, forces: np.ndarray) -> State:
        """Advance one step; raises ConvergenceError (with history) if Newton fails."""
        f = check_forces(forces, self.mesh.n_nodes)
        check_state(state, self.mesh.n_nodes)
        u0, v0, a0 = self.free_state(state)
        C, inertia = self.C_op, self.inertia
        damping_s = 0.0
        if self.damping == "tangent":
            start = time.perf_counter()
            C, inertia = self.damped_inertia(self.body.stiffness(state.u, project=True))
            damping_s = time.perf_counter() - start
        b = self.integrator.inertial_rhs(self.M_op, C, u0, v0, a0)
        lift = None
        if self.prescribed is not None:  # (the damping coupling is the rest one's)
            b = b + self.coupling(state, stiffness=False)
            lift = self.prescribed.field(state.time + self.integrator.dt)
        objective = IncrementalPotential(self.body, self.assembler.restrict(f), inertia, b, lift)
        # Force scale of the relative tolerance: the external, elastic, inertial (M a0)
        # and damping (C v0) forces of the step's balance. The elastic term matters for a
        # body released from a deformed pose at rest with no load, where the others
        # vanish and only the absolute floor atol would be left, far below the round-off
        # of stiff (SI-unit) materials. (The inertial term was the momentum M v0 / dt, no
        # force of the balance: it loosened the tolerance 10-15 x on a swinging beam and
        # grew with a uniform velocity, so a boosted body deformed otherwise.)
        f_int = self.assembler.restrict(self.body.internal_forces(state.u))
        scale = (
            np.linalg.norm(self.assembler.restrict(f))
            + np.linalg.norm(self.M_op @ a0)
            + np.linalg.norm(C @ v0)
            + np.linalg.norm(f_int)
        )
        with one_blas_thread():  # mostly pre-factorized solves (`nnwarp.sim.threads`)
            result = newton_minimize(
                objective,
                u0 + self.integrator.dt * v0,
                force_scale=max(scale, 1e-300),
                options=with_round_off_floor(self.newton, self.body),
                factor=self.factor,
            )
        self.factor = getattr(result, "factor", self.factor)
        result.timings["damping_tangent"] = damping_s
        self.last_result = result
        return self.advance(state, (u0, v0, a0), result.x)

    def potential_energy(self, state: State) -> float:
        return self.body.energy(state.u)

    def static_solve(self, forces: np.ndarray) -> np.ndarray:
        """(n,3) the material's static equilibrium by Newton (`solve_static`), with the
        simulator's ``newton`` options but exact iterations (``lagged = 0``): they were
        ignored (rtol 1e-6 and 50 iterations whatever was asked)."""
        f = check_forces(forces, self.mesh.n_nodes)
        lift = None if self.prescribed is None else self.final_prescribed()
        options = replace(self.newton, lagged=0)
        with one_blas_thread():
            return solve_static(self.body, f, options=options, progress=self.progress, lift=lift)[0]


def build(setup: Setup, options: BuildOptions) -> FullSimulator:
    """The "full" method of `nnwarp.sim.registry`: full nonlinear FEM, the reference."""
    sim = FullSimulator(
        setup.mesh,
        setup.anchors,
        setup.body.constitutive(),
        setup.body.density,
        setup.stepping.make_integrator(),
        setup.stepping.rayleigh,
        damping=setup.stepping.damping,
        fixed_dofs=setup.body.fixed_dofs,
        prescribed=setup.body.moving,
    )
    sim.progress = options.progress
    return sim
