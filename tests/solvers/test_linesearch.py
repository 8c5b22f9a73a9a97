"""Tests of the strong-Wolfe line search (Nocedal & Wright, Algorithms 3.5 and 3.6)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nnwarp.errors import ParameterError
from nnwarp.solvers.linesearch import LineSearchResult, wolfe_line_search


def quadratic(a: float, b: float):
    """phi(alpha) = a alpha^2 / 2 + b alpha, minimized at alpha = -b / a."""

    def phi_and_dphi(alpha: float) -> tuple[float, float]:
        return 0.5 * a * alpha * alpha + b * alpha, a * alpha + b

    return phi_and_dphi


def rosenbrock(p: np.ndarray) -> tuple[float, np.ndarray]:
    x, y = p
    f = 100.0 * (y - x * x) ** 2 + (1.0 - x) ** 2
    g = np.array([-400.0 * x * (y - x * x) - 2.0 * (1.0 - x), 200.0 * (y - x * x)])
    return f, g


def assert_strong_wolfe(res: LineSearchResult, phi0: float, dphi0: float, c1: float, c2: float):
    assert res.strong_wolfe
    assert res.alpha > 0.0
    assert res.phi <= phi0 + c1 * res.alpha * dphi0
    assert abs(res.dphi) <= c2 * abs(dphi0)


@pytest.mark.parametrize("alpha_star", [0.3, 5.0, 0.01])
def test_quadratic_exact_minimizer_when_c2_small(alpha_star: float) -> None:
    # The cubic interpolant of a quadratic is the quadratic itself, so the first
    # interpolated trial is the exact minimizer.
    phi = quadratic(1.0 / alpha_star, -1.0)
    res = wolfe_line_search(phi, 0.0, -1.0, c1=1e-10, c2=1e-8)
    assert res.strong_wolfe
    assert res.alpha == pytest.approx(alpha_star, rel=1e-10)
    assert abs(res.dphi) <= 1e-8


def test_full_step_accepted_with_one_evaluation() -> None:
    res = wolfe_line_search(quadratic(1.0, -1.0), 0.0, -1.0)
    assert res.alpha == 1.0
    assert res.evaluations == 1
    assert res.strong_wolfe


@pytest.mark.parametrize("c2", [0.9, 0.1])
def test_strong_wolfe_on_rosenbrock_slices(c2: float) -> None:
    rng = np.random.default_rng(7)
    for _ in range(50):
        p = rng.uniform(-2.0, 2.0, size=2)
        f0, g0 = rosenbrock(p)
        d = -g0 / np.linalg.norm(g0)  # unit steepest descent: alpha=1 is far too long
        dphi0 = float(g0 @ d)

        def phi_and_dphi(alpha: float, p=p, d=d) -> tuple[float, float]:
            f, g = rosenbrock(p + alpha * d)
            return f, float(g @ d)

        res = wolfe_line_search(phi_and_dphi, f0, dphi0, c2=c2)
        assert_strong_wolfe(res, f0, dphi0, 1e-4, c2)
        assert res.evaluations <= 30


def test_ascent_direction_rejected() -> None:
    with pytest.raises(ParameterError, match="not a descent direction"):
        wolfe_line_search(quadratic(1.0, 1.0), 0.0, 1.0)
    with pytest.raises(ParameterError, match="not a descent direction"):
        wolfe_line_search(quadratic(1.0, 0.0), 0.0, 0.0)


@pytest.mark.parametrize(
    "kwargs", [{"c1": 0.5, "c2": 0.4}, {"c2": 1.0}, {"alpha0": 0.0}, {"max_iter": 0}]
)
def test_bad_constants_rejected(kwargs: dict) -> None:
    with pytest.raises(ParameterError):
        wolfe_line_search(quadratic(1.0, -1.0), 0.0, -1.0, **kwargs)


def test_backs_off_from_non_finite_values() -> None:
    # Past alpha = 0.5 the energy is undefined (like an inverted element).
    inner = quadratic(1.0, -1.0)

    def phi_and_dphi(alpha: float) -> tuple[float, float]:
        return (math.inf, math.nan) if alpha > 0.5 else inner(alpha)

    res = wolfe_line_search(phi_and_dphi, 0.0, -1.0, alpha0=1.0, c2=0.9)
    assert_strong_wolfe(res, 0.0, -1.0, 1e-4, 0.9)
    assert res.alpha <= 0.5


def test_budget_exhausted_reports_failure() -> None:
    # phi decreases linearly for ever: no step satisfies the curvature condition.
    res = wolfe_line_search(lambda a: (-a, -1.0), 0.0, -1.0, max_iter=5)
    assert not res.strong_wolfe
    assert res.evaluations == 5
    assert "max_iter" in res.message
    assert res.alpha == 16.0  # best sufficient-decrease step seen
