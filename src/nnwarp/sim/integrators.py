"""Time integrators written as incremental potentials.

Both integrators reduce one step to minimizing, over the end-of-step displacement u,

    Phi(u) = 1/2 u^T (c_M M + c_C C) u - b^T u + Psi(u) - f_ext^T u,

with Psi the elastic energy. For linear elasticity (Psi = u^T K u / 2) this is the
single linear solve (c_M M + c_C C + K) u = f_ext + b, whose matrix is constant; for a
nonlinear material it is minimized by Newton's method. The coefficients (c_M, c_C) are
fixed by the time step, and b collects the previous state's inertial terms.

Implicit Euler: v1 = (u1 - u0)/h, M (v1 - v0)/h + C v1 + f_int(u1) = f_ext, so
c_M = 1/h^2, c_C = 1/h, b = M (u0 + h v0)/h^2 + C u0/h.

Newmark (beta, gamma), average acceleration by default (1/4, 1/2):
u~ = u0 + h v0 + h^2 (1/2 - beta) a0, v* = v0 + h (1 - gamma) a0,
a1 = (u1 - u~)/(beta h^2), v1 = v* + h gamma a1, so
c_M = 1/(beta h^2), c_C = gamma/(beta h), b = c_M M u~ + c_C C u~ - C v*.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from nnwarp.errors import ParameterError


def _check_dt(dt: float) -> float:
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0:
        raise ParameterError(f"time step must be positive, got {dt}")
    return dt


@dataclass(frozen=True)
class ImplicitEuler:
    """Backward Euler; unconditionally stable and numerically dissipative."""

    dt: float = 0.01
    name = "implicit-euler"

    def __post_init__(self) -> None:
        _check_dt(self.dt)

    def coefficients(self) -> tuple[float, float]:
        """(c_M, c_C) of the effective matrix c_M M + c_C C + K."""
        return 1.0 / self.dt**2, 1.0 / self.dt

    def inertial_rhs(
        self, M: sp.spmatrix, C: sp.spmatrix, u0: np.ndarray, v0: np.ndarray, a0: np.ndarray
    ) -> np.ndarray:
        """b for free-DOF vectors u0, v0, a0 (f,)."""
        h = self.dt
        return M @ (u0 + h * v0) / h**2 + C @ u0 / h

    def update(
        self, u0: np.ndarray, v0: np.ndarray, a0: np.ndarray, u1: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(v1, a1) from the new displacement u1."""
        v1 = (u1 - u0) / self.dt
        return v1, (v1 - v0) / self.dt


@dataclass(frozen=True)
class Newmark:
    """Newmark-beta; beta = 1/4, gamma = 1/2 (trapezoidal) conserves energy when undamped."""

    dt: float = 0.01
    beta: float = 0.25
    gamma: float = 0.5
    name = "newmark"

    def __post_init__(self) -> None:
        _check_dt(self.dt)
        if not (0 < self.beta <= 0.5 and 0 <= self.gamma <= 1):
            raise ParameterError(f"Newmark needs 0 < beta <= 1/2, 0 <= gamma <= 1, got {self}")

    def coefficients(self) -> tuple[float, float]:
        h, b, g = self.dt, self.beta, self.gamma
        return 1.0 / (b * h**2), g / (b * h)

    def _predictors(
        self, u0: np.ndarray, v0: np.ndarray, a0: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        h = self.dt
        u_pred = u0 + h * v0 + h**2 * (0.5 - self.beta) * a0
        v_pred = v0 + h * (1.0 - self.gamma) * a0
        return u_pred, v_pred

    def inertial_rhs(
        self, M: sp.spmatrix, C: sp.spmatrix, u0: np.ndarray, v0: np.ndarray, a0: np.ndarray
    ) -> np.ndarray:
        cM, cC = self.coefficients()
        u_pred, v_pred = self._predictors(u0, v0, a0)
        return cM * (M @ u_pred) + C @ (cC * u_pred - v_pred)

    def update(
        self, u0: np.ndarray, v0: np.ndarray, a0: np.ndarray, u1: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        u_pred, v_pred = self._predictors(u0, v0, a0)
        a1 = (u1 - u_pred) / (self.beta * self.dt**2)
        return v_pred + self.dt * self.gamma * a1, a1


Integrator = ImplicitEuler | Newmark


def integrator_by_name(name: str, dt: float) -> Integrator:
    """ "implicit-euler" (also "euler", "be") or "newmark"."""
    key = name.lower().replace("_", "-")
    if key in ("implicit-euler", "euler", "be", "backward-euler"):
        return ImplicitEuler(dt)
    if key == "newmark":
        return Newmark(dt)
    raise ParameterError(f"unknown integrator {name!r}; choose 'implicit-euler' or 'newmark'")
