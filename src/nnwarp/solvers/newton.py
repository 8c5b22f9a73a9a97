"""Newton's method with a strong-Wolfe line search for minimizing an FEM energy.

Each iteration solves H(x) d = -g(x) with a sparse Cholesky factorization and searches
along d (`nnwarp.solvers.linesearch.wolfe_line_search`). The Hessian keeps one sparsity
pattern for the whole solve, so the symbolic analysis (fill-reducing ordering) is done
once and every later iteration repeats only the numeric factorization; a caller that
solves many similar problems (time steps) passes the factorization back in to skip even
that first analysis.

When H is not positive definite (Cholesky fails) the method factors H + tau I instead,
with tau a multiple of the mean absolute diagonal of H grown tenfold until the
factorization succeeds (Nocedal & Wright, *Numerical Optimization*, 2nd ed., Alg. 3.3),
which turns d into a descent direction between Newton's and gradient descent's.

With ``NewtonOptions.lagged = k > 0`` an iteration first tries to solve H d = -g by at
most k conjugate-gradient iterations preconditioned with the factorization it already
holds (an earlier iteration's or time step's Hessian: a lagged factor), to the forcing
tolerance ||H d + g|| <= eta ||g||, eta = min(0.1, ||g|| / ||g_0||) (an inexact Newton
method; Eisenstat and Walker 1996, "Choosing the forcing terms in an inexact Newton
method": it stays superlinear as eta shrinks with the residual). Only when CG does not
get there, or meets non-positive curvature, is the current H factorized. A numeric
factorization of a large model costs many triangular solves (the dragon: about 220 ms
against 11 ms), so most iterations of a time step then cost a few solves and Hessian
products. The convergence test on ||g|| is unchanged, so the solution is as accurate.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import scipy.sparse as sp

from nnwarp.errors import ConvergenceError, FactorizationError, ParameterError, is_count
from nnwarp.solvers.cholesky import Cholesky
from nnwarp.solvers.linesearch import wolfe_line_search

__all__ = ["ATOL", "LAGGED", "NewtonObjective", "NewtonOptions", "NewtonResult", "newton_minimize"]

# Below this many units of round-off in the energy, the predicted decrease g.d cannot be
# verified by comparing energies, so the full Newton step is taken unchecked.
_ROUNDOFF_ULPS = 100.0
# Halvings (at most) of the Armijo backtracking fallback.
_MAX_BACKTRACKS = 60


class NewtonObjective(Protocol):
    """What `newton_minimize` needs from an energy; x is always an (n,) float64 array."""

    def energy(self, x: np.ndarray) -> float:
        """Energy E(x), a float."""
        ...

    def gradient(self, x: np.ndarray) -> np.ndarray:
        """Gradient of E at x, shape (n,)."""
        ...

    def energy_gradient(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """E(x) and its gradient, shape (n,), from one pass over the elements."""
        ...

    def hessian(self, x: np.ndarray) -> sp.sparray | sp.spmatrix:
        """Hessian of E at x, sparse (n,n), with the same sparsity pattern at every x."""
        ...


ATOL = 1e-10
"""`NewtonOptions.atol` where neither the options nor the caller set one."""


@dataclass(frozen=True)
class NewtonOptions:
    """Tolerances and limits of `newton_minimize`.

    Attributes
    ----------
    rtol : converged when ||g|| <= rtol * force_scale (force_scale given by the caller,
        e.g. the norm of the external forces).
    atol : absolute floor of the tolerance: converged when ||g|| <= max(atol, rtol *
        force_scale), in the units of the gradient (force). None (default): `ATOL`,
        except where the caller knows the problem's round-off: full FEM
        (`nnwarp.sim.full`) puts in the body's `ElasticBody.force_round_off`, since a
        fixed floor in force units is a different share of every problem (1e-10 took
        u = 0 as converged for any load below 1e-4 N, and lies below the round-off of
        a stiff material in SI units).
    max_iter : most Newton iterations (Hessian factorizations with their line search).
    c1, c2 : strong Wolfe constants of the line search, 0 < c1 < c2 < 1.
    regularization : first diagonal shift, relative to the mean absolute diagonal of H,
        tried when the Cholesky factorization of H fails; multiplied by 10 on each new
        failure.
    max_regularization : largest relative shift tried before giving up.
    lagged : most preconditioned conjugate-gradient iterations an iteration tries with
        the factorization it holds before factorizing its own Hessian (see the module
        docstring); 0 (default, exact Newton): factorize every iteration. Full FEM's
        time steps use `LAGGED` (`nnwarp.sim.full.FullSimulator`).
    """

    rtol: float = 1e-6
    atol: float | None = None
    max_iter: int = 50
    c1: float = 1e-4
    c2: float = 0.9
    regularization: float = 1e-6
    max_regularization: float = 1e8
    lagged: int = 0

    def __post_init__(self) -> None:
        # (an infinite tolerance took any start as converged after 0 iterations)
        finite = math.isfinite(self.rtol) and (self.atol is None or math.isfinite(self.atol))
        if not (finite and self.rtol >= 0.0 and (self.atol is None or self.atol >= 0.0)):
            raise ParameterError(
                "NewtonOptions: rtol and atol must be finite and >= 0, got"
                f" {self.rtol}, {self.atol}"
            )
        if self.rtol == 0.0 and self.atol == 0.0:
            raise ParameterError("NewtonOptions: rtol and atol cannot both be 0")
        if not (is_count(self.max_iter) and self.max_iter >= 0):
            raise ParameterError(
                f"NewtonOptions: max_iter must be an int >= 0, got {self.max_iter}"
            )
        if not 0.0 < self.c1 < self.c2 < 1.0:
            raise ParameterError(
                f"NewtonOptions: need 0 < c1 < c2 < 1, got c1={self.c1}, c2={self.c2}"
            )
        if not (is_count(self.lagged) and self.lagged >= 0):
            raise ParameterError(f"NewtonOptions: lagged must be an int >= 0, got {self.lagged}")
        if not 0.0 < self.regularization <= self.max_regularization < math.inf:
            raise ParameterError(
                "NewtonOptions: need 0 < regularization <= max_regularization < inf, got "
                f"{self.regularization}, {self.max_regularization}"
            )


@dataclass
class NewtonResult:
    """Outcome of `newton_minimize`.

    Attributes
    ----------
    x : (n,) minimizer found.
    energy : E(x).
    iterations : Newton iterations taken.
    history : gradient norms ||g|| at x0, x1, ..., x (iterations + 1 floats).
    converged : whether ||g|| met the tolerance (always True for a returned result,
        since failure raises `ConvergenceError`; kept for callers that store results).
    timings : accumulated seconds: "assembly" (every energy, gradient and Hessian call,
        line search included) split into "hessian" (the Hessian calls) and "energy"
        (energy and gradient evaluations), "factorization" (Cholesky, with
        regularization retries, and the Hessian's conversion for it), "solve"
        (triangular solves), "cg" (conjugate-gradient solves with a lagged factor,
        `NewtonOptions.lagged`, their triangular solves included), "linesearch"
        (line-search work other than energy evaluations), "total".
    step_lengths : accepted step length of each iteration.
    shifts : relative diagonal shift of each iteration (0.0 where H was factored as is).
    evaluations : energy(-gradient) evaluations, line searches included.
    factor : the Cholesky factorization of the last Hessian, to pass as ``factor`` to
        the next call for the same pattern (None if no Hessian was factored).
    factorizations : numeric factorizations made (regularization retries included).
    cg_iterations : conjugate-gradient iterations of each iteration solved with a lagged
        factor (`NewtonOptions.lagged`).
    """

    x: np.ndarray
    energy: float
    iterations: int
    history: list[float]
    converged: bool
    timings: dict[str, float]
    step_lengths: list[float] = field(default_factory=list)
    shifts: list[float] = field(default_factory=list)
    evaluations: int = 0
    factor: Cholesky | None = None
    factorizations: int = 0
    cg_iterations: list[int] = field(default_factory=list)


class _Clock:
    """Accumulates seconds per phase; `assembly` is kept apart from the line search."""

    def __init__(self) -> None:
        self.seconds = {
            "assembly": 0.0,
            "hessian": 0.0,
            "energy": 0.0,
            "factorization": 0.0,
            "solve": 0.0,
            "cg": 0.0,
            "linesearch": 0.0,
        }

    def add(self, phase: str, start: float) -> None:
        """Add the seconds since start to phase; "hessian" and "energy" count as assembly."""
        dt = time.perf_counter() - start
        self.seconds[phase] += dt
        if phase in ("hessian", "energy"):
            self.seconds["assembly"] += dt


class _Ray:
    """phi(alpha) = E(x + alpha d) and phi'(alpha) = g(x + alpha d) . d for the search.

    Remembers the last point evaluated, usually the accepted one, so that its gradient
    need not be computed again.
    """

    def __init__(
        self, objective: NewtonObjective, x: np.ndarray, d: np.ndarray, clock: _Clock
    ) -> None:
        self.objective, self.x, self.d, self.clock = objective, x, d, clock
        self.last_alpha = math.nan
        self.last_energy = math.nan
        self.last_grad = np.full_like(x, np.nan)

    def __call__(self, alpha: float) -> tuple[float, float]:
        start = time.perf_counter()
        energy, grad = self.objective.energy_gradient(self.x + alpha * self.d)
        self.clock.add("energy", start)
        self.last_alpha = alpha
        self.last_energy = float(energy)
        self.last_grad = np.asarray(grad, dtype=np.float64)
        return self.last_energy, float(self.last_grad @ self.d)


def _with_diagonal(H: sp.sparray | sp.spmatrix, shift: float) -> sp.csc_matrix:
    """H + shift * I as a CSC matrix whose pattern is pattern(H) plus the diagonal.

    Explicit zeros are kept (scipy's sparse addition would drop them), so the pattern
    does not depend on the values and the symbolic analysis stays valid. A CSR H is
    symmetric (`NewtonObjective`), so its arrays are taken as the CSC arrays of
    H^T = H, without a conversion (20 ms on the dragon's 1.5M entries); H is never
    changed.
    """
    if sp.issparse(H) and H.format == "csr":
        # (the pattern is shared only where sum_duplicates below leaves it as it is: it
        # sorted an unsorted pattern in place, under the caller's values)
        shared = H.has_canonical_format
        indices = H.indices if shared else H.indices.copy()
        indptr = H.indptr if shared else H.indptr.copy()
        A = sp.csc_matrix((np.array(H.data, dtype=np.float64), indices, indptr), H.shape)
    else:
        A = sp.csc_matrix(H, dtype=np.float64, copy=True)
    if A.shape[0] != A.shape[1]:
        raise ParameterError(f"Hessian must be square, got shape {A.shape}")
    A.sum_duplicates()
    n = A.shape[0]
    cols = np.repeat(np.arange(n), np.diff(A.indptr))
    on_diagonal = np.flatnonzero(A.indices == cols)
    if on_diagonal.size == n:
        A.data[on_diagonal] += shift
        return A
    C = A.tocoo()
    diag = np.arange(n)
    A = sp.csc_matrix(
        (
            np.concatenate([C.data, np.full(n, shift)]),
            (np.concatenate([C.row, diag]), np.concatenate([C.col, diag])),
        ),
        shape=(n, n),
    )
    A.sum_duplicates()
    return A


def newton_minimize(
    objective: NewtonObjective,
    x0: np.ndarray,
    force_scale: float,
    options: NewtonOptions = NewtonOptions(),  # noqa: B008 - frozen, hence safe to share
    factor: Cholesky | None = None,
    callback: Callable[[int, float, float], None] | None = None,
) -> NewtonResult:
    """Minimize a smooth energy with Newton's method and a strong-Wolfe line search.

    Parameters
    ----------
    objective : object with ``energy(x)``, ``gradient(x)``, ``energy_gradient(x)`` and
        ``hessian(x)`` (see `NewtonObjective`); the Hessian is a sparse (n,n) matrix,
        symmetric and (nearly) positive definite, with the same pattern at every x.
    x0 : (n,) starting point.
    force_scale : scale of the gradient (force) for the relative tolerance, e.g.
        ||f_ext||; >= 0.
    options : tolerances and limits.
    factor : a `Cholesky` whose symbolic analysis was done for this Hessian pattern
        plus its diagonal (e.g. ``NewtonResult.factor`` of an earlier call); when None,
        the first iteration analyzes the pattern and later ones only refactor. (If the
        very first factorization fails, the retry with a shift analyzes again, since a
        failed `Cholesky` constructor leaves nothing to refactor.)
    callback : called after each iteration with (iteration, ||g||, step length), e.g.
        for a progress line; None: silent.

    Returns
    -------
    NewtonResult
        Minimizer, residual history, timings and the reusable factorization.

    Raises
    ------
    ConvergenceError
        After ``options.max_iter`` iterations without convergence, when neither the
        Wolfe line search nor Armijo backtracking finds a decrease, or when no diagonal
        shift up to ``options.max_regularization`` makes H positive definite. Its
        ``history`` holds the gradient norms so far.
    ParameterError
        If x0 is not a finite (n,) array, force_scale < 0, or E or g is not finite at x0.
    """
    start_total = time.perf_counter()
    x = np.array(x0, dtype=np.float64)
    if x.ndim != 1 or not np.all(np.isfinite(x)):
        raise ParameterError(f"x0 must be a finite (n,) array, got shape {x.shape}")
    if not (math.isfinite(force_scale) and force_scale >= 0.0):
        raise ParameterError(f"force_scale must be finite and >= 0, got {force_scale}")
    if factor is not None and factor.n != x.size:
        raise ParameterError(f"factor is for n={factor.n} unknowns, x0 has {x.size}")
    tol = max(ATOL if options.atol is None else options.atol, options.rtol * force_scale)
    clock = _Clock()

    start = time.perf_counter()
    energy, grad = objective.energy_gradient(x)
    clock.add("energy", start)
    energy, grad = float(energy), np.asarray(grad, dtype=np.float64)
    if grad.shape != x.shape:
        raise ParameterError(f"gradient has shape {grad.shape}, x0 has {x.shape}")
    if not (math.isfinite(energy) and np.all(np.isfinite(grad))):
        raise ParameterError("energy or gradient is not finite at x0")
    evaluations = 1
    history = [float(np.linalg.norm(grad))]
    step_lengths: list[float] = []
    shifts: list[float] = []
    last_shift = 0.0
    pattern: tuple[np.ndarray, np.ndarray] | None = None
    factorizations = 0
    cg_iterations: list[int] = []

    def fail(message: str) -> ConvergenceError:
        return ConvergenceError(
            f"Newton: {message} after {len(history) - 1} iterations, residual "
            f"{history[-1]:.3e}, tolerance {tol:.3e}",
            history,
        )

    for iteration in range(options.max_iter + 1):
        if history[-1] <= tol:
            clock.seconds["total"] = time.perf_counter() - start_total
            return NewtonResult(
                x=x,
                energy=energy,
                iterations=iteration,
                history=history,
                converged=True,
                timings=clock.seconds,
                step_lengths=step_lengths,
                shifts=shifts,
                evaluations=evaluations,
                factor=factor,
                factorizations=factorizations,
                cg_iterations=cg_iterations,
            )
        if iteration == options.max_iter:
            break

        start = time.perf_counter()
        H = objective.hessian(x)
        clock.add("hessian", start)

        direction: np.ndarray | None = None
        if options.lagged and factor is not None:
            start = time.perf_counter()
            eta = min(0.1, history[-1] / max(history[0], 1e-300))
            direction, steps = _lagged_solve(H, grad, factor.solve, eta, options.lagged)
            clock.add("cg", start)
            if direction is not None:
                cg_iterations.append(steps)
                shifts.append(0.0)
        if direction is None:
            # Factor H, or H + tau I when H is not positive definite.
            start = time.perf_counter()
            base = _with_diagonal(H, 0.0)
            if pattern is None:
                pattern = (base.indptr, base.indices)
                if factor is not None and not factor.same_pattern(base):
                    # (it was taken as indefiniteness: 15 shifted refactorizations, then
                    # "Hessian not positive definite")
                    raise ParameterError(
                        "the factor passed to newton_minimize was analysed for another"
                        " sparsity pattern than the objective's Hessian; pass factor=None"
                    )
            elif not (
                np.array_equal(base.indptr, pattern[0]) and np.array_equal(base.indices, pattern[1])
            ):
                raise ParameterError(
                    f"objective.hessian changed its sparsity pattern at iteration {iteration}"
                )
            diag_scale = float(np.mean(np.abs(base.diagonal()))) or 1.0
            shift = 0.0
            reason = ""
            clock.add("factorization", start)
            while direction is None:
                start = time.perf_counter()
                A = base if shift == 0.0 else _with_diagonal(base, shift * diag_scale)
                try:
                    factorizations += 1
                    if factor is None:
                        factor = Cholesky(A)
                    else:
                        factor.refactor(A)
                    clock.add("factorization", start)
                    start = time.perf_counter()
                    d = -factor.solve(grad)
                    clock.add("solve", start)
                    slope = float(grad @ d)
                    if np.all(np.isfinite(d)) and slope < 0.0:
                        direction = d
                        break
                    reason = f"step is not a descent direction (g.d = {slope:.3e})"
                except FactorizationError as exc:
                    clock.add("factorization", start)
                    reason = str(exc)
                if shift == 0.0:
                    shift = max(options.regularization, last_shift / 10.0)
                else:
                    shift = 10.0 * shift
                if shift > options.max_regularization:
                    raise fail(
                        "Hessian not positive definite even with diagonal shift "
                        f"{options.max_regularization:.1e} * mean|diag H| ({reason})"
                    )
            last_shift = shift
            shifts.append(shift)

        slope = float(grad @ direction)
        ray = _Ray(objective, x, direction, clock)
        start = time.perf_counter()
        assembly_before = clock.seconds["assembly"]
        if -slope <= _ROUNDOFF_ULPS * np.finfo(np.float64).eps * abs(energy):
            # Predicted decrease lost in the energy's round-off: comparing energies says
            # nothing, and convergence is judged on the gradient anyway.
            alpha = 1.0
            phi_at_one, _ = ray(alpha)
            evaluations += 1
            accepted = math.isfinite(phi_at_one) and bool(np.all(np.isfinite(ray.last_grad)))
        else:
            search = wolfe_line_search(ray, energy, slope, alpha0=1.0, c1=options.c1, c2=options.c2)
            evaluations += search.evaluations
            accepted = search.strong_wolfe
            alpha = search.alpha
        if not accepted or alpha != 1.0:
            # Near the solution FEM energies carry round-off (eps * mu * volume per
            # element, summed) above the predicted decrease g.d, so the energy-based
            # searches see noise and return tiny steps. The Newton step itself is then
            # exact: accept it when it cuts the residual tenfold (quadratic convergence).
            start_full = time.perf_counter()
            e_full, g_full = objective.energy_gradient(x + direction)
            clock.add("energy", start_full)
            evaluations += 1
            if (
                np.all(np.isfinite(g_full))
                and np.linalg.norm(g_full) <= _FULL_STEP_RESIDUAL_CUT * history[-1]
                and _full_step_descends(objective, x, direction, energy, slope, e_full, g_full)
            ):
                alpha, accepted = 1.0, True
                ray.last_alpha, ray.last_energy = 1.0, float(e_full)
                ray.last_grad = np.asarray(g_full, dtype=np.float64)
        if not accepted:
            alpha, tries = _backtrack(objective, x, direction, energy, slope, options.c1, clock)
            evaluations += tries
            if alpha is None:
                clock.seconds["linesearch"] += (
                    time.perf_counter() - start - (clock.seconds["assembly"] - assembly_before)
                )
                raise fail("neither the Wolfe line search nor backtracking found a decrease")
            ray.last_alpha = math.nan
        clock.seconds["linesearch"] += (
            time.perf_counter() - start - (clock.seconds["assembly"] - assembly_before)
        )

        x = x + alpha * direction
        step_lengths.append(alpha)
        if ray.last_alpha == alpha:
            energy, grad = ray.last_energy, ray.last_grad
        else:
            start = time.perf_counter()
            energy, grad = objective.energy_gradient(x)
            clock.add("energy", start)
            energy, grad = float(energy), np.asarray(grad, dtype=np.float64)
            evaluations += 1
        if not np.all(np.isfinite(grad)):
            raise fail(f"gradient is not finite after step alpha={alpha:.3e}")
        history.append(float(np.linalg.norm(grad)))
        if callback is not None:
            callback(iteration + 1, history[-1], alpha)

    clock.seconds["total"] = time.perf_counter() - start_total
    raise fail(f"no convergence within max_iter={options.max_iter}")


_FULL_STEP_RESIDUAL_CUT = 0.1


def _full_step_descends(
    objective: NewtonObjective,
    x: np.ndarray,
    d: np.ndarray,
    energy: float,
    slope: float,
    e_full: float,
    g_full: np.ndarray,
) -> bool:
    """Whether the full step x + d (n,) lowers the energy, judged without comparing
    energies where they do not show it: an energy at or below the start's is enough;
    otherwise Simpson's rule on the slopes along d, (g0.d + 4 g(x + d/2).d + g1.d) / 6,
    must be a decrease (gradients carry no energy round-off, and the rule is exact for
    a cubic energy). Without it a step that cut the residual tenfold was taken uphill,
    onto a maximum (E 0 -> 0.5, reported converged)."""
    if e_full <= energy:
        return True
    g_mid = objective.gradient(x + 0.5 * d)
    change = (slope + 4.0 * float(g_mid @ d) + float(g_full @ d)) / 6.0
    return bool(np.isfinite(change) and change <= 0.0)


LAGGED = 10
"""`NewtonOptions.lagged` of full FEM's time steps: with it the dragon's frame took 234
against 549 ms (3 inexact iterations with no factorization against 2 exact ones; poses
equal to 1e-8, `benchmarks/nonlinear.py`), a static solve 1.0-1.4 x less."""


def _lagged_solve(
    H: sp.sparray | sp.spmatrix,
    grad: np.ndarray,
    precondition: Callable[[np.ndarray], np.ndarray],
    eta: float,
    most: int,
) -> tuple[np.ndarray | None, int]:
    """Preconditioned conjugate gradients on H d = -g from d = 0.

    Parameters
    ----------
    H : (n,n) sparse Hessian; grad : (n,) gradient g.
    precondition : r -> M^-1 r, a lagged factorization's solve.
    eta : forcing term: stop once ||H d + g|| <= eta ||g||.
    most : most iterations.

    Returns
    -------
    (d, iterations), or (None, iterations) when CG meets non-positive curvature, a
    non-finite value, or does not reach eta within ``most`` iterations. Every CG iterate
    of a positive definite H is a descent direction (g.d < 0).
    """
    r = -grad
    target = eta * float(np.linalg.norm(grad))
    z = precondition(r)
    p = z.copy()
    rz = float(r @ z)
    d = np.zeros_like(grad)
    for k in range(1, most + 1):
        Hp = H @ p
        curvature = float(p @ Hp)
        if not (curvature > 0.0 and math.isfinite(curvature) and rz > 0.0):
            return None, k
        alpha = rz / curvature
        d += alpha * p
        r -= alpha * Hp
        if float(np.linalg.norm(r)) <= target:
            return (d, k) if np.all(np.isfinite(d)) else (None, k)
        z = precondition(r)
        rz_next = float(r @ z)
        p = z + (rz_next / rz) * p
        rz = rz_next
    return None, most


def _backtrack(
    objective: NewtonObjective,
    x: np.ndarray,
    d: np.ndarray,
    energy: float,
    slope: float,
    c1: float,
    clock: _Clock,
) -> tuple[float | None, int]:
    """Armijo backtracking from alpha = 1, by safeguarded quadratic interpolation.

    Returns the first step with E(x + alpha d) <= E(x) + c1 alpha slope (None when
    `_MAX_BACKTRACKS` reductions find none) and the number of energy evaluations.
    """
    alpha = 1.0
    for tries in range(1, _MAX_BACKTRACKS + 1):
        start = time.perf_counter()
        trial = float(objective.energy(x + alpha * d))
        clock.add("energy", start)
        if math.isfinite(trial) and trial <= energy + c1 * alpha * slope:
            return alpha, tries
        # Minimizer of the quadratic through E(x), slope and the trial, kept in
        # [0.1, 0.5] * alpha so the step shrinks at least twofold but not too fast.
        excess = trial - energy - slope * alpha
        guess = -slope * alpha * alpha / (2.0 * excess) if math.isfinite(excess) else 0.0
        alpha = min(max(guess, 0.1 * alpha), 0.5 * alpha)
    return None, _MAX_BACKTRACKS
