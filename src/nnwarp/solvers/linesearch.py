"""Line search for the strong Wolfe conditions.

Along a descent direction d from x, let phi(alpha) = E(x + alpha d), so that
phi'(alpha) = grad E(x + alpha d) . d. A step alpha satisfies the strong Wolfe
conditions when

    phi(alpha) <= phi(0) + c1 alpha phi'(0)          (sufficient decrease, Armijo)
    |phi'(alpha)| <= c2 |phi'(0)|                     (curvature)

with 0 < c1 < c2 < 1. The search is Algorithm 3.5 (bracketing) with Algorithm 3.6 (zoom)
of J. Nocedal and S. J. Wright, *Numerical Optimization*, 2nd ed., Springer 2006,
Section 3.5. Trial steps inside a bracket come from the cubic Hermite interpolant of
both end points (N&W eq. 3.59), or from the quadratic through phi(lo), phi'(lo) and
phi(hi) when the cubic is unusable, and from bisection whenever an interpolated step
falls too close to an end of the bracket.

phi and phi' are evaluated together by one callable, since for an FEM energy both come
from the same deformation gradients.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from nnwarp.errors import ParameterError

__all__ = ["LineSearchResult", "wolfe_line_search"]

# An interpolated trial must lie at least this fraction of the bracket width away from
# either end; otherwise the bracket may shrink too slowly and we bisect instead.
_SAFEGUARD = 0.1


@dataclass(frozen=True)
class LineSearchResult:
    """Outcome of `wolfe_line_search`.

    Attributes
    ----------
    alpha : accepted step length. On failure, the evaluated step with the lowest phi
        that satisfies sufficient decrease, or 0.0 when none does.
    phi : phi(alpha).
    dphi : phi'(alpha), the directional derivative at alpha.
    evaluations : number of calls to ``phi_and_dphi``.
    strong_wolfe : whether ``alpha`` satisfies both strong Wolfe conditions.
    message : why the search stopped.
    """

    alpha: float
    phi: float
    dphi: float
    evaluations: int
    strong_wolfe: bool
    message: str


def _cubic_minimizer(a: float, fa: float, ga: float, b: float, fb: float, gb: float) -> float:
    """Minimizer of the cubic with values fa, fb and slopes ga, gb at a, b (N&W eq. 3.59).

    Returns NaN when the cubic has no minimizer (or the data are not finite).
    """
    d1 = ga + gb - 3.0 * (fa - fb) / (a - b)
    disc = d1 * d1 - ga * gb
    if not math.isfinite(disc) or disc < 0.0:
        return math.nan
    d2 = math.copysign(math.sqrt(disc), b - a)
    denom = gb - ga + 2.0 * d2
    if denom == 0.0:
        return math.nan
    return b - (b - a) * (gb + d2 - d1) / denom


def _quadratic_minimizer(a: float, fa: float, ga: float, b: float, fb: float) -> float:
    """Minimizer of the quadratic with value fa and slope ga at a and value fb at b.

    Returns NaN when the quadratic is not convex (or the data are not finite).
    """
    h = b - a
    curvature = (fb - fa - ga * h) / (h * h)
    if not math.isfinite(curvature) or curvature <= 0.0:
        return math.nan
    return a - ga / (2.0 * curvature)


def _trial_step(lo: float, f_lo: float, g_lo: float, hi: float, f_hi: float, g_hi: float) -> float:
    """Next trial inside the bracket between lo and hi, safeguarded by bisection."""
    left, right = min(lo, hi), max(lo, hi)
    margin = _SAFEGUARD * (right - left)
    inner_left, inner_right = left + margin, right - margin
    if math.isfinite(f_hi):
        if math.isfinite(g_hi):
            t = _cubic_minimizer(lo, f_lo, g_lo, hi, f_hi, g_hi)
            if inner_left <= t <= inner_right:
                return t
        t = _quadratic_minimizer(lo, f_lo, g_lo, hi, f_hi)
        if inner_left <= t <= inner_right:
            return t
    return 0.5 * (lo + hi)


def wolfe_line_search(
    phi_and_dphi: Callable[[float], tuple[float, float]],
    phi0: float,
    dphi0: float,
    alpha0: float = 1.0,
    c1: float = 1e-4,
    c2: float = 0.9,
    max_iter: int = 30,
    alpha_max: float = 1e10,
) -> LineSearchResult:
    """Find a step length satisfying the strong Wolfe conditions.

    Bracketing (Nocedal & Wright, Algorithm 3.5) followed by zoom (Algorithm 3.6). The
    first trial is ``alpha0``; when it already satisfies both conditions it is returned
    after a single evaluation, which is the usual case for a Newton step with
    ``alpha0 = 1``.

    Parameters
    ----------
    phi_and_dphi : callable alpha -> (phi(alpha), phi'(alpha)), both floats. A trial
        where either value is not finite (e.g. an inverted element) is treated as a
        failed sufficient-decrease test, so the search backs off from it.
    phi0 : phi(0).
    dphi0 : phi'(0); must be negative (d a descent direction).
    alpha0 : first trial step, > 0.
    c1 : sufficient-decrease constant, 0 < c1 < c2.
    c2 : curvature constant, c1 < c2 < 1. Small values ask for a near-exact minimizer
        of phi; 0.9 is the usual choice for Newton and quasi-Newton methods.
    max_iter : most evaluations of ``phi_and_dphi``, bracketing and zoom together.
    alpha_max : largest step the bracketing phase may try.

    Returns
    -------
    LineSearchResult
        ``strong_wolfe`` tells whether the conditions hold at ``alpha``; when they do
        not (budget spent, bracket collapsed, ``alpha_max`` reached), ``message`` says
        why and ``alpha`` is the best sufficient-decrease step seen, or 0.0.

    Raises
    ------
    ParameterError
        If ``dphi0 >= 0`` (not a descent direction), phi0 or dphi0 is not finite, or a
        constant is outside its range.
    """
    if not (math.isfinite(phi0) and math.isfinite(dphi0)):
        raise ParameterError(f"phi0 and dphi0 must be finite, got phi0={phi0}, dphi0={dphi0}")
    if dphi0 >= 0.0:
        raise ParameterError(
            f"not a descent direction: dphi0 = {dphi0:.6e} >= 0 (the line search needs phi'(0) < 0)"
        )
    if not 0.0 < c1 < c2 < 1.0:
        raise ParameterError(f"need 0 < c1 < c2 < 1, got c1={c1}, c2={c2}")
    if not (math.isfinite(alpha0) and 0.0 < alpha0 <= alpha_max):
        raise ParameterError(f"need 0 < alpha0 <= alpha_max, got alpha0={alpha0}")
    if max_iter < 1:
        raise ParameterError(f"max_iter must be >= 1, got {max_iter}")

    armijo_slope = c1 * dphi0
    curvature_bound = -c2 * dphi0
    evaluations = 0
    best = (0.0, float(phi0), float(dphi0))

    def evaluate(alpha: float) -> tuple[float, float]:
        nonlocal evaluations, best
        f, g = phi_and_dphi(alpha)
        f, g = float(f), float(g)
        evaluations += 1
        if math.isfinite(f) and math.isfinite(g) and f <= phi0 + alpha * armijo_slope:
            if f < best[1]:
                best = (alpha, f, g)
        return f, g

    def acceptable_decrease(alpha: float, f: float, g: float) -> bool:
        return math.isfinite(f) and math.isfinite(g) and f <= phi0 + alpha * armijo_slope

    def done(alpha: float, f: float, g: float) -> LineSearchResult:
        return LineSearchResult(alpha, f, g, evaluations, True, "strong Wolfe conditions hold")

    def failed(reason: str) -> LineSearchResult:
        alpha, f, g = best
        return LineSearchResult(alpha, f, g, evaluations, False, reason)

    def zoom(
        lo: float, f_lo: float, g_lo: float, hi: float, f_hi: float, g_hi: float
    ) -> LineSearchResult:
        # Invariants (N&W Alg. 3.6): lo has the lowest phi among sufficient-decrease
        # steps seen, and g_lo * (hi - lo) < 0, so a Wolfe step lies between them.
        while True:
            if evaluations >= max_iter:
                return failed(f"no strong Wolfe step within max_iter={max_iter} evaluations")
            if abs(hi - lo) <= 4.0 * math.ulp(max(abs(lo), abs(hi))):
                return failed(f"bracket collapsed at alpha={lo:.6e} (phi is too noisy there)")
            t = _trial_step(lo, f_lo, g_lo, hi, f_hi, g_hi)
            f, g = evaluate(t)
            if not acceptable_decrease(t, f, g) or f >= f_lo:
                hi, f_hi, g_hi = t, f, g
                continue
            if abs(g) <= curvature_bound:
                return done(t, f, g)
            if g * (hi - lo) >= 0.0:
                hi, f_hi, g_hi = lo, f_lo, g_lo
            lo, f_lo, g_lo = t, f, g

    prev, f_prev, g_prev = 0.0, float(phi0), float(dphi0)
    alpha = float(alpha0)
    while True:
        if evaluations >= max_iter:
            return failed(f"no bracket within max_iter={max_iter} evaluations")
        f, g = evaluate(alpha)
        if not acceptable_decrease(alpha, f, g) or (evaluations > 1 and f >= f_prev):
            return zoom(prev, f_prev, g_prev, alpha, f, g)
        if abs(g) <= curvature_bound:
            return done(alpha, f, g)
        if g >= 0.0:
            return zoom(alpha, f, g, prev, f_prev, g_prev)
        if alpha >= alpha_max:
            return failed(f"phi still decreasing at alpha_max={alpha_max:.3e}")
        prev, f_prev, g_prev = alpha, f, g
        alpha = min(2.0 * alpha, alpha_max)
