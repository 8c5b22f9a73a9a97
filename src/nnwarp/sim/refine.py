"""Refinement on demand: a few quasi-Newton iterations toward the nonlinear solution of
the same static problem or time step, with pre-factorized matrices only.

The problem is the minimization of the incremental potential (`nnwarp.sim.residual`)

    Phi(x) = Psi(x) - f^T x [+ 1/2 x^T A x - b^T x for a time step]

over the free DOFs x, whose gradient is minus the physics check's residual. The
iteration is L-BFGS (Nocedal and Wright 2006, Alg. 7.4, the two-loop recursion) whose
initial inverse Hessian is a constant, pre-factorized linear-elasticity matrix, as in
Liu, Bouaziz and Kavan 2017 ("Quasi-Newton methods for real-time simulation of
hyperelastic materials"), who use the rest-pose Hessian. Two changes make it work on
soft bodies under large rotations (measured in docs/results.md):

- the initial inverse Hessian is *rotated* per node, H0 g = R S^-1 R^T g with R =
  diag(R_i), R_i the rotation of the polar decomposition of node i's volume-averaged
  deformation gradient at the current iterate: the rest matrix describes a body in its
  rest orientation, and a rotated body's stiffness is close to R K R^T;
- S is shifted by the mass, S = K + sigma M. In a time step S is the step's own matrix
  (sigma = c_M, the integrator's M / h^2 term, already factorized). For a static
  problem sigma = c * lambda_1, lambda_1 the smallest eigenvalue of K phi = lambda M phi
  (the linear model's softest mode, found by inverse iteration), factorized once: the
  bare K^-1 sends the residual's smooth part into the soft bending modes far beyond what
  the rotated nonlinear body does, and the line search then trades the global shape for
  local energy.

- H0 is scaled by gamma = s^T y / y^T H0 y of the latest pair (s the step, y the change
  of the gradient), the preconditioned form of Nocedal and Wright's scaling (Eq. 7.20):
  the body's stiffness along the path, softened or stiffened by the deformation, against
  the rest matrix's. The product H0 y comes free: H0 g is kept at every iterate, and
  H0 y is the difference of two. A time step is not scaled: its matrix holds the
  inertia term M / h^2 and is close to the step's Hessian already, and scaled, a step of
  the tests' beam stalled at a relative residual of 7e-8 (unscaled, 1e-9).

Two more changes for static problems (2026-12-18; a time step does neither):

- the start's frames R are smoothed by one pass of node averaging (each node's averaged
  F taken again over the tets around it, `_NodeFrames.rotations`): a warped pose's
  per-node rotations are rough where the net moved neighbouring nodes apart, and a rough
  R makes H0 a poor model of the body;
- the line search tries the secant step alpha = g^T d / (g^T d - g1^T d) along d (at most
  4) once the unit step is taken and the slope there, g1^T d, is still above 0.35 of the
  first in size: the unit step fell far short of the minimum along d, or far past it,
  which the Armijo test alone lets through. It costs one more energy evaluation when
  tried (1.81 evaluations an iteration over the suite, against 1.56).

Over the generalization suite's 185 cases that do not buckle (10 iterations, the same
starts) the refined goal's misses went from 6 to 2, both the bunny at the 25 % level
near buckling (load factors 1.1 and 1.3); measured in docs/results.md.

With the scaling the static shift is c = 3 (it was 10 before). Measured, 10 iterations,
misses of the refined goal (2 % at the 5 and 10 % levels, 5 % at 25 %) on the
generalization suite's cases that do not buckle (docs/results.md): the 153 beam shapes
and table 3 (unscaled, c = 10), 2 (scaled, c = 10), 1 (scaled, c = 3: the table under
-z at 25 %, 5.1 %); the 9 big models under gravity 2, 3 and 1 (the bunny at 25 %).

No matrix is assembled or factorized per iteration: an iteration is one solve with the
existing factor and one or more elastic energy and force evaluations (O(elements): the
line search's trials); the frames' batched 3x3 polar decompositions (O(nodes)) are made
once, at the start (compiled where numba is installed, as are the frames' rotations of
each iteration's gradient: `nnwarp.sim.fused_frames`).

A backtracking (Armijo) line search on Phi keeps every iteration a descent step: the
energy never grows, and an iteration that finds no decrease stops the refinement
("stalled"). Near convergence Phi's change falls to its rounding (`ROUND_OFF`), where
the Armijo test flips on noise: a trial whose energy is within that of the start's is
then taken when its slope says it is not past the minimum along d (Hager and Zhang's
approximate Wolfe condition, 0.9 g^T d <= g1^T d <= -0.8 g^T d; Hager and Zhang 2005,
"A new conjugate gradient method with guaranteed descent and an efficient line
search"), so the energy may grow by round-off there; the search gives up once the
predicted change of a halved step is below the rounding.

The start is the lowest-energy one of the candidates a simulator offers (NNWarp's
warped pose, its force-rotated linear pose, ...): a warp that inverts
elements has a huge energy and is passed over for a safer start (other rules measured:
`nnwarp.sim.nnwarp.STATIC_STARTS`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from nnwarp.errors import ParameterError, is_count, is_number
from nnwarp.fem import fused
from nnwarp.fem.elements import gradient_operator
from nnwarp.fem.materials import NeoHookean
from nnwarp.sim import fused_frames
from nnwarp.sim.residual import PhysicsCheck
from nnwarp.sim.state import State
from nnwarp.sim.threads import one_blas_thread
from nnwarp.solvers.cholesky import Cholesky

__all__ = [
    "ESTIMATE_SHIFT",
    "REFINED_ESTIMATE_SHIFT",
    "RefineInfo",
    "RefineOptions",
    "Refiner",
    "polar_newton",
    "softest_eigenvalue",
]

Solve = Callable[[np.ndarray], np.ndarray]
"""A pre-factorized solve over the free DOFs, (f,) -> (f,)."""

ROUND_OFF = 100 * np.finfo(np.float64).eps
"""Relative size of Phi's round-off: once a line-search trial's predicted change
step * |g^T d| is at most this times |Phi|, the energy cannot tell a smaller step's
decrease from its rounding, and the search gives up (the refinement stalls) instead of
halving 20 times."""

ESTIMATE_SHIFT = 10.0
"""c of the static preconditioner K + c lambda_1 M of the error estimate (`Refiner.estimate`),
apart from the refinement's `RefineOptions.shift`: with c = 10 the estimate of the tests'
beam is within 0.5-2 x the true error of its linear and force-rotated poses (with c = 3,
2 x), and its Spearman rank correlation with the error over the generalization suite is
0.90 (docs/results.md)."""

REFINED_ESTIMATE_SHIFT = 0.0
"""c of the preconditioner of a *refined* pose's error estimate: the rest K alone.
A refinement (whose own preconditioner is shifted by `RefineOptions.shift`) leaves its
error along the directions the deformed body's tangent has softened against the rest
matrix (on the bunny at the 25 % level, 4 x: docs/results.md), where a shifted K is
stiffer still, so with `ESTIMATE_SHIFT` the estimate of a refined pose was 0.15 of its
error (median over the 35 refined poses of the generalization suite at more than 0.1 %
error; 0.06-2.0), and said 0.1 % of the dragon at the 25 % level 1.6 % off full FEM.
With K alone it is 1.0 of the error (0.39-6.2; the bunny at 25 %, 20 % off: 40 and
121 %), with the same rank correlation (Spearman 0.99 over the 90 refined poses).
Unrefined poses keep `ESTIMATE_SHIFT`: K alone over-estimates them 6-12 x (median)."""


@dataclass(frozen=True)
class RefineOptions:
    """How far to refine.

    Parameters
    ----------
    iterations : most quasi-Newton iterations a step or static solve gets (0: none).
    tol : stop once the relative residual is at most tol (0: run all iterations); the
        default 1e-6 is far below what the physics check flags and above round-off.
    history : L-BFGS memory (pairs kept).
    rotate : rotate the initial inverse Hessian per node (see the module docstring).
    shift : c of the static preconditioner's mass shift sigma = c lambda_1.
    scale : scale a static problem's initial inverse Hessian by gamma = s^T y / y^T H0 y
        of the latest pair (see the module docstring).
    secant : a static problem's line search tries the secant step along d once the unit
        step is taken and its slope is still above ``secant`` times the first in size
        (0: never; see the module docstring).
    smooth : passes of node averaging that smooth a static problem's frames R.
    retry : a static refinement whose refined pose's error estimate (the refined rule,
        `REFINED_ESTIMATE_SHIFT`) is above ``retry`` refines the next-lowest-energy
        start too, until one is at most ``retry`` or every start is refined, and keeps
        the pose of smallest estimate among those whose energy Phi is not above the
        first refinement's (0: never; a time step never retries). Applied by
        `nnwarp.sim.nnwarp.NNWarpSimulator.refine_static`, which owns the estimate.
    """

    iterations: int = 0
    tol: float = 1e-6
    history: int = 10
    rotate: bool = True
    shift: float = 3.0
    scale: bool = True
    secant: float = 0.35
    smooth: int = 1
    retry: float = 0.01

    def __post_init__(self) -> None:
        counts = (("iterations", 0), ("history", 1), ("smooth", 0))
        for name, low in counts:
            value = getattr(self, name)
            if not (is_count(value) and value >= low):
                raise ParameterError(f"refine {name} must be an integer >= {low}, got {value!r}")
        for name in ("tol", "shift", "retry"):
            value = getattr(self, name)
            if not (is_number(value) and value >= 0):
                raise ParameterError(f"refine {name} must be a number >= 0, got {value!r}")
        if not (is_number(self.secant) and 0 <= self.secant < 1):
            raise ParameterError(f"refine secant must be a number in [0, 1), got {self.secant!r}")
        for name in ("rotate", "scale"):  # (rotate="no" was taken as True)
            if not isinstance(getattr(self, name), bool | np.bool_):
                raise ParameterError(
                    f"refine {name} must be True or False, got {getattr(self, name)!r}"
                )

    @property
    def active(self) -> bool:
        """Whether any iteration is asked for."""
        return self.iterations > 0

    @classmethod
    def of(cls, value: RefineOptions | int | None) -> RefineOptions:
        """Options from an iteration count (None: no refinement)."""
        if isinstance(value, RefineOptions):
            return value
        return cls(iterations=0 if value is None else value)


@dataclass
class RefineInfo:
    """What one refinement did.

    Attributes
    ----------
    start : name of the start chosen.
    iterations : iterations taken (with a retry, summed over every start refined).
    residuals : relative residual at the start and after each iteration.
    energies : Phi at the start and after each iteration.
    evaluations : energy and force evaluations (line-search trials included; summed
        likewise).
    stalled : True when the line search found no decrease (the iterate is kept).
    seconds : wall time of the iterations (the frames and every iteration, from the chosen
        start on; the starts' evaluations and ``on_iteration`` excluded): an iteration's
        cost, apart from a step's set-up (summed likewise).
    retried : start name -> its refined pose's error estimate, for every start refined
        when the first one's estimate was above `RefineOptions.retry` (empty otherwise);
        ``start`` is the one kept.
    """

    start: str
    iterations: int = 0
    residuals: list[float] = field(default_factory=list)
    energies: list[float] = field(default_factory=list)
    evaluations: int = 0
    stalled: bool = False
    seconds: float = 0.0
    retried: dict[str, float] = field(default_factory=dict)


def polar_newton(F: np.ndarray, iterations: int = 4) -> np.ndarray:
    """Approximate rotational factors of F = R S by scaled Newton iterations
    R <- (g R + R^-T / g) / 2, g = |det R|^(-1/3) (Higham 1986), batched.

    Four iterations give R to ~1e-4 for stretches up to ~2; the result is orthogonal up
    to that error, which is all a preconditioner needs (an inverted F gives an improper
    orthogonal matrix).

    Parameters
    ----------
    F : (n,3,3) matrices, det F != 0.
    iterations : Newton iterations.

    Returns
    -------
    (n,3,3) near-orthogonal factors.
    """
    R = np.array(F, dtype=np.float64)
    for _ in range(iterations):
        a, b, c = R[:, :, 0], R[:, :, 1], R[:, :, 2]
        cof = np.stack([np.cross(b, c), np.cross(c, a), np.cross(a, b)], axis=2)
        det = np.einsum("ni,ni->n", a, cof[:, :, 0])
        det = np.where(np.abs(det) > 1e-300, det, 1e-300)
        g = np.abs(det) ** (-1.0 / 3.0)
        R = 0.5 * (g[:, None, None] * R + cof / (g * det)[:, None, None])
    return R


def softest_eigenvalue(solve: Solve, M: sp.spmatrix, n: int, iterations: int = 12) -> float:
    """Smallest eigenvalue lambda_1 of K phi = lambda M phi by inverse iteration.

    Parameters
    ----------
    solve : the pre-factorized K^-1, (f,) -> (f,).
    M : (f,f) mass matrix (or operator).
    n : f, the number of free DOFs.
    iterations : inverse iterations (the Rayleigh quotient converges like
        (lambda_1 / lambda_2)^(2k); a cantilever's lowest two modes are well apart).
    """
    x = np.random.default_rng(0).standard_normal(n)
    for _ in range(iterations):
        x = solve(M @ x)
        x /= np.linalg.norm(x)
    # Rayleigh quotient of y = K^-1 M x: y^T K y / y^T M y = y^T M x / y^T M y.
    y = solve(M @ x)
    My = M @ y
    return float(My @ x) / float(My @ y)


class _Objective:
    """Phi and its gradient over the free DOFs; the deformation gradients on demand.

    A Neo-Hookean body is evaluated by the fused compiled kernel of `nnwarp.fem.fused`
    when numba is installed (about 5 x faster on the dragon), else by two sparse
    products around the batched stress."""

    def __init__(self, check: PhysicsCheck) -> None:
        body = check.body
        self.body = body
        asm = body.assembler
        mesh = body.mesh
        G = gradient_operator(body.grads, mesh.tets, mesh.n_nodes)
        self.G = G[:, asm.free_dofs].tocsr()
        self.GT = self.G.T.tocsr()
        self.material = body.material
        self.fused = isinstance(body.material, NeoHookean) and fused.available()
        self.volumes = body.volumes
        self.vol9 = np.repeat(body.volumes, 9)
        self.evaluations = 0

    def deformation_gradients(self, x: np.ndarray) -> np.ndarray:
        """(m,3,3) F at free DOFs x (f,)."""
        F = (self.G @ x).reshape(-1, 3, 3)
        F[:, 0, 0] += 1.0
        F[:, 1, 1] += 1.0
        F[:, 2, 2] += 1.0
        return F

    def __call__(
        self, x: np.ndarray, f: np.ndarray, step: tuple[object, np.ndarray] | None
    ) -> tuple[float, np.ndarray, np.ndarray]:
        """(Phi, grad Phi (f,), x) at free DOFs x (f,); ``step`` is a time step's (A, b)
        (`PhysicsCheck.step_terms`), None for a static problem."""
        self.evaluations += 1
        if self.fused:
            asm = self.body.assembler
            psi, forces = fused.neo_hookean_energy_forces(
                asm.expand(x), self.body.mesh.tets, self.body.grads, self.volumes, self.material
            )
            e = psi - float(f @ x)
            g = asm.restrict(forces) - f
        else:
            F = self.deformation_gradients(x)
            psi, P = self.material.energy_and_pk1(F)
            e = float(self.volumes @ psi) - float(f @ x)
            g = self.GT @ (self.vol9 * P.ravel()) - f
        if step is not None:
            A, b = step
            Ax = A @ x
            e += 0.5 * float(x @ Ax) - float(b @ x)
            g += Ax - b
        return e, g, x


class _NodeFrames:
    """Per-node rotations from the volume-averaged deformation gradients of the tets.

    With numba installed (``compiled``) the averages, the polar factors and the
    rotations of a gradient run as the compiled kernels of `nnwarp.sim.fused_frames`,
    which give numpy's numbers (to round-off); on the dragon the frames with one
    smoothing pass took 3.3-3.8 ms against 7.3-7.9 ms, `apply` 0.055 ms against 0.71 ms."""

    def __init__(self, check: PhysicsCheck, compiled: bool | None = None) -> None:
        body = check.body
        mesh = body.mesh
        asm = body.assembler
        m = mesh.n_tets
        w = np.repeat(body.volumes / 4.0, 4)
        A = sp.csr_matrix(
            (w, (mesh.tets.ravel(), np.repeat(np.arange(m), 4))), shape=(mesh.n_nodes, m)
        )
        volume = np.asarray(A.sum(axis=1)).ravel()
        self.free_nodes = np.unique(asm.free_dofs // 3)
        A = (sp.diags(1.0 / np.maximum(volume, 1e-300)) @ A).tocsr()
        self.average = A[self.free_nodes].tocsr()
        self.node_average = A
        # one smoothing pass: each node's F averaged over its tets' node averages, (n,n)
        corners = sp.csr_matrix(
            (np.full(4 * m, 0.25), (np.repeat(np.arange(m), 4), mesh.tets.ravel())),
            shape=(m, mesh.n_nodes),
        )
        self.smoothing = (A @ corners).tocsr()
        # A node with some of its DOFs fixed is not rotated (its block stays identity).
        counts = np.bincount(asm.free_dofs // 3, minlength=mesh.n_nodes)
        self.whole = counts[self.free_nodes] == 3
        self.dof_index = np.searchsorted(asm.free_dofs, 3 * self.free_nodes[:, None] + np.arange(3))
        self.compiled = fused_frames.available() if compiled is None else bool(compiled)
        # the compiled `apply`'s blocks: the whole nodes' DOFs, -1 for a node not rotated
        self.rotated_dofs = np.where(self.whole[:, None], self.dof_index, -1).astype(np.int64)

    def rotations(self, F: np.ndarray, smooth: int = 0) -> np.ndarray:
        """(p,3,3) rotations of the p nodes with free DOFs, from tets' F (m,3,3): the
        polar factors of the volume-averaged F at each node, that average first smoothed
        ``smooth`` times (each node's taken over the tets around it of their corners')."""
        if self.compiled:
            times = fused_frames.sparse_times_matrices
            if smooth:
                Fn = times(self.node_average, F)
                for _ in range(smooth - 1):
                    Fn = times(self.smoothing, Fn)
                Fn = times(self.smoothing, Fn, self.free_nodes)
            else:
                Fn = times(self.average, F)
            return fused_frames.polar_newton(Fn, rotate=self.whole)
        if smooth:
            Fn = self.node_average @ F.reshape(len(F), 9)
            for _ in range(smooth):
                Fn = self.smoothing @ Fn
            Fn = Fn[self.free_nodes].reshape(-1, 3, 3)
        else:
            Fn = (self.average @ F.reshape(len(F), 9)).reshape(-1, 3, 3)
        R = polar_newton(Fn)
        R[~self.whole] = np.eye(3)
        return R

    def apply(self, R: np.ndarray, g: np.ndarray, transpose: bool) -> np.ndarray:
        """Rotate each free node's 3-vector of g (f,) by R_i (or R_i^T), R (p,3,3)."""
        if self.compiled:
            return fused_frames.rotate_blocks(R, g, self.rotated_dofs, transpose)
        out = g.copy()
        idx = self.dof_index[self.whole]
        blocks = g[idx]
        Rw = R[self.whole]
        sub = "nji,nj->ni" if transpose else "nij,nj->ni"
        out[idx] = np.einsum(sub, Rw, blocks)
        return out


class Refiner:
    """L-BFGS refinement of static poses and time steps (see the module docstring).

    Parameters
    ----------
    check : the physics check (material, mass, damping, integrator) to solve.
    solve_static : the static preconditioner's solve, (K + sigma M)^-1 (see
        `static_solver`), or None when only time steps are refined.
    solve_step : the step matrix's pre-factorized solve, (A + K)^-1, or None when only
        static problems are refined.
    options : `RefineOptions`.

    Attributes
    ----------
    last : the `RefineInfo` of the last refinement.
    """

    def __init__(
        self,
        check: PhysicsCheck,
        solve_static: Solve | None,
        solve_step: Solve | None = None,
        options: RefineOptions | None = None,
    ) -> None:
        self.check = check
        self.solve_static = solve_static
        self.solve_step = solve_step
        self.options = options or RefineOptions()
        self.objective = _Objective(check)
        self.frames = _NodeFrames(check)
        self.last: RefineInfo | None = None

    @staticmethod
    def static_solver(
        K: sp.spmatrix, M: sp.spmatrix, solve_K: Solve, shift: float, backend: str | None = None
    ) -> Solve:
        """(K + shift lambda_1 M)^-1 as a solve, factorized once (shift 0: K^-1 itself).

        Parameters
        ----------
        K, M : (f,f) rest stiffness and mass over the free DOFs.
        solve_K : K^-1 (pre-factorized), used to find lambda_1.
        shift : c of sigma = c lambda_1.
        backend : Cholesky backend.
        """
        if shift == 0.0:
            return solve_K
        lam1 = softest_eigenvalue(solve_K, M, K.shape[0])
        return Cholesky((K + (shift * lam1) * M).tocsc(), backend).solve

    def _precondition(self, g: np.ndarray, R: np.ndarray | None, solve: Solve) -> np.ndarray:
        if R is None:
            return solve(g)
        return self.frames.apply(R, solve(self.frames.apply(R, g, transpose=True)), False)

    def _line_search(
        self,
        x: np.ndarray,
        e: float,
        d: np.ndarray,
        slope: float,
        f: np.ndarray,
        step_terms: tuple[object, np.ndarray] | None,
        secant: float = 0.0,
    ) -> tuple[np.ndarray, float, np.ndarray] | None:
        """Backtracking from the unit step to the first that satisfies Armijo's condition
        (energy decrease >= 1e-4 of the predicted) or, where the energy change is within
        round-off, the approximate Wolfe slope test (module docstring); None after 20
        halvings, or once a step's predicted change is below the round-off.

        When the unit step is taken and the slope there, g1^T d, is still above
        ``secant`` times the first, g^T d, in size (the step fell far short of the
        minimum along d, or far past it), the secant step alpha = g^T d / (g^T d - g1^T d)
        (at most 4) is tried too and kept if its energy is lower: one more evaluation."""
        step = 1.0
        noise = ROUND_OFF * abs(e)  # Phi's rounding
        for _ in range(20):
            trial = x + step * d
            e1, g1, _ = self.objective(trial, f, step_terms)
            if np.isfinite(e1) and e1 <= e + 1e-4 * step * slope:
                break
            if np.isfinite(e1) and abs(e1 - e) <= noise:
                # Phi cannot tell: the slope can (Hager and Zhang's approximate Wolfe test)
                if 0.9 * slope <= float(g1 @ d) <= -0.8 * slope:
                    break
            if step * -slope <= noise:  # no smaller step is resolved
                return None
            step *= 0.5
        else:
            return None
        if secant and step == 1.0:
            slope1 = float(g1 @ d)
            if slope1 > slope and abs(slope1) > secant * abs(slope):
                alpha = min(slope / (slope - slope1), 4.0)
                x2 = x + alpha * d
                e2, g2, _ = self.objective(x2, f, step_terms)
                if np.isfinite(e2) and e2 < e1:
                    return x2, e2, g2
        return trial, e1, g1

    def _minimize(self, *args: object, **kwargs: object) -> tuple[np.ndarray, RefineInfo]:
        with one_blas_thread():
            return self._iterate(*args, **kwargs)

    def _iterate(
        self,
        starts: Mapping[str, np.ndarray],
        f: np.ndarray,
        b: tuple[object, np.ndarray] | None,
        scale: float,
        solve: Solve,
        options: RefineOptions,
        on_iteration: Callable[[np.ndarray], None] | None = None,
    ) -> tuple[np.ndarray, RefineInfo]:
        asm = self.check.body.assembler
        phi = self.objective
        phi.evaluations = 0
        e, name, x, g = self._by_energy(starts, f, b)[0]
        info = RefineInfo(start=name, energies=[e], residuals=[float(np.linalg.norm(g)) / scale])
        began, outside = time.perf_counter(), 0.0  # outside: on_iteration's time
        # a static problem's smoothed frames and secant step (a time step takes neither)
        smooth, secant = (options.smooth, options.secant) if b is None else (0, 0.0)
        pairs: list[tuple[np.ndarray, np.ndarray, np.ndarray, float]] = []  # s, y, H0 y, 1/s.y
        R = None
        step: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # s, y, z before it
        for _ in range(options.iterations):
            if info.residuals[-1] <= options.tol:
                break
            if options.rotate and R is None:  # the start's frames, kept: a constant H0
                R = self.frames.rotations(phi.deformation_gradients(x), smooth)
            z = self._precondition(g, R, solve)  # the iteration's one solve
            if step is not None:
                s, y, z_before = step
                sy = float(s @ y)
                if sy > 1e-12 * float(np.linalg.norm(s) * np.linalg.norm(y)):
                    pairs.append((s, y, z - z_before, 1.0 / sy))
                    if len(pairs) > options.history:
                        pairs.pop(0)
            # The two-loop recursion, its H0 q as H0 g - sum a_i H0 y_i (H0 is linear and
            # constant), so an iteration needs the solve of H0 g alone.
            q, r = g.copy(), z.copy()
            alphas = []
            for s, y, w, rho in reversed(pairs):
                a = rho * float(s @ q)
                alphas.append(a)
                q -= a * y
                r -= a * w
            if pairs and options.scale and b is None:  # static problems only
                s, y, w, _ = pairs[-1]
                r *= float(s @ y) / float(y @ w)
            for (s, y, _, rho), a in zip(pairs, reversed(alphas), strict=True):
                r += (a - rho * float(y @ r)) * s
            d = -r
            slope = float(g @ d)
            if not slope < 0.0:  # not a descent direction: restart from H0 alone
                pairs.clear()
                d = -z
                slope = float(g @ d)
                if not slope < 0.0:
                    info.stalled = True
                    break
            accepted = self._line_search(x, e, d, slope, f, b, secant)
            if accepted is None and pairs:  # the memory misleads: retry with H0 alone
                pairs.clear()
                d = -z
                slope = float(g @ d)
                accepted = self._line_search(x, e, d, slope, f, b, secant) if slope < 0.0 else None
            if accepted is None:
                info.stalled = True
                break
            x1, e1, g1 = accepted
            step = (x1 - x, g1 - g, z)
            x, e, g = x1, e1, g1
            info.iterations += 1
            info.energies.append(e)
            info.residuals.append(float(np.linalg.norm(g)) / scale)
            if on_iteration is not None:
                t = time.perf_counter()
                on_iteration(asm.expand(x))
                outside += time.perf_counter() - t
        info.seconds = time.perf_counter() - began - outside
        info.evaluations = phi.evaluations
        self.last = info
        return asm.expand(x), info

    def _by_energy(
        self, starts: Mapping[str, np.ndarray], f: np.ndarray, b: tuple | None
    ) -> list[tuple[float, str, np.ndarray, np.ndarray]]:
        """(Phi, name, x, gradient) of each start of finite energy, lowest Phi first."""
        asm = self.check.body.assembler
        out = []
        for name, u in starts.items():
            x = asm.restrict(np.asarray(u, dtype=np.float64))
            e, g, _ = self.objective(x, f, b)
            if np.isfinite(e):
                out.append((e, name, x, g))
        if not out:
            raise ParameterError("refine: no start has a finite energy")
        return sorted(out, key=lambda t: t[0])

    def static_order(self, starts: Mapping[str, np.ndarray], forces: np.ndarray) -> list[str]:
        """The names of the starts (n,3) of finite static energy under forces (n,3),
        lowest Phi first: the order a retry refines them in (`RefineOptions.retry`)."""
        f = self.check.body.assembler.restrict(forces)
        with one_blas_thread():
            return [name for _, name, _, _ in self._by_energy(starts, f, None)]

    def static_energy(self, u: np.ndarray, forces: np.ndarray) -> float:
        """Phi = W(u) - f . u of a static pose u (n,3) under forces (n,3): what a static
        refinement minimizes."""
        asm = self.check.body.assembler
        x = asm.restrict(np.asarray(u, dtype=np.float64))
        with one_blas_thread():
            return float(self.objective(x, asm.restrict(forces), None)[0])

    def estimate(self, u: np.ndarray, forces: np.ndarray, before: State | None = None) -> float:
        """A-posteriori error estimate of a pose: ||R S^-1 R^T r|| / ||u||.

        r is the pose's residual (static, or of the step from `before`), S the
        pre-factorized preconditioner (static: K + sigma M; step: A + K) and R the
        pose's node rotations: the displacement one refinement step from u would add,
        relative to u, without any reference solution. Over the generalization suite's
        beam shapes it ranks the true error with Spearman 0.87 where the plain residual
        norm reaches 0.02 (docs/results.md): the residual is dominated by local,
        high-frequency force imbalances that move the body little.

        Parameters
        ----------
        u : (n,3) displacement; forces : (n,3) external nodal forces.
        before : the state a step started from (None: a static pose).
        """
        solve = self.solve_static if before is None else self.solve_step
        if solve is None:
            raise ParameterError("this refiner has no preconditioner for that estimate")
        asm = self.check.body.assembler
        x = asm.restrict(np.asarray(u, dtype=np.float64))
        f = asm.restrict(forces)
        b = None if before is None else self.check.step_terms(before)
        with one_blas_thread():
            _, g, _ = self.objective(x, f, b)
            F = self.objective.deformation_gradients(x)
            z = self._precondition(g, self.frames.rotations(F), solve)
        return float(np.linalg.norm(z)) / max(float(np.linalg.norm(x)), 1e-300)

    def static(
        self,
        starts: Mapping[str, np.ndarray],
        forces: np.ndarray,
        options: RefineOptions | None = None,
        on_iteration: Callable[[np.ndarray], None] | None = None,
    ) -> tuple[np.ndarray, RefineInfo]:
        """Refine a static pose under external forces.

        Parameters
        ----------
        starts : name -> (n,3) candidate start; the lowest-energy one is used.
        forces : (n,3) external nodal forces.
        options : overrides the refiner's options.
        on_iteration : called with each iterate (n,3), e.g. for convergence curves.

        Returns
        -------
        u : (n,3) refined displacement; info : `RefineInfo`.
        """
        if self.solve_static is None:
            raise ParameterError("this refiner has no static preconditioner")
        f = self.check.body.assembler.restrict(forces)
        scale = max(float(np.linalg.norm(f)), 1e-300)
        return self._minimize(
            starts, f, None, scale, self.solve_static, options or self.options, on_iteration
        )

    def step(
        self,
        before: State,
        starts: Mapping[str, np.ndarray],
        forces: np.ndarray,
        options: RefineOptions | None = None,
    ) -> tuple[np.ndarray, RefineInfo]:
        """Refine the end-of-step displacement of a step from `before` (inertia and
        damping included); arguments and returns as `static`."""
        if self.solve_step is None:
            raise ParameterError("this refiner has no step solve")
        asm = self.check.body.assembler
        f = asm.restrict(forces)
        A, b = self.check.step_terms(before)
        scale = float(np.linalg.norm(f))
        if scale == 0.0:
            x0 = asm.restrict(next(iter(starts.values())))
            scale = float(np.linalg.norm(A @ x0 - b))
        return self._minimize(
            starts, f, (A, b), max(scale, 1e-300), self.solve_step, options or self.options
        )
