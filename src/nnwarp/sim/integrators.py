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

import math
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from nnwarp.errors import ParameterError, real_number

DT_RANGE = (1e-12, 1e12)
"""Time steps (s) an integrator takes: 1 / dt^2 stays finite (1e-200 divided by zero)."""


def _check_dt(integrator: object) -> None:
    """Keep the integrator's dt as a float in `DT_RANGE`: it was checked on a converted
    copy and kept as given ('0.01' failed later with a TypeError, an array made the
    state's time an array)."""
    dt = real_number(integrator.dt, "time step dt")
    if not (np.isfinite(dt) and DT_RANGE[0] <= dt <= DT_RANGE[1]):
        raise ParameterError(
            f"time step dt must be a number in [{DT_RANGE[0]:g}, {DT_RANGE[1]:g}] (seconds),"
            f" got {integrator.dt!r}"
        )
    object.__setattr__(integrator, "dt", dt)


@dataclass(frozen=True)
class ImplicitEuler:
    """Backward Euler; unconditionally stable and numerically dissipative."""

    dt: float = 0.01
    name = "implicit-euler"

    def __post_init__(self) -> None:
        _check_dt(self)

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
        _check_dt(self)
        beta = real_number(self.beta, "Newmark beta")
        gamma = real_number(self.gamma, "Newmark gamma")
        if not (0 < beta <= 0.5 and 0.5 <= gamma <= 1):
            # gamma < 1/2 damps negatively: unstable at every dt (gamma 0.2 reached
            # max |u| 3.7e25 in 2 s)
            raise ParameterError(
                f"Newmark needs 0 < beta <= 1/2 and 1/2 <= gamma <= 1, got beta={self.beta!r},"
                f" gamma={self.gamma!r}"
            )
        if beta < gamma / 2:
            # stable only for omega dt below 1 / sqrt(gamma / 2 - beta) (beta 0.05 reached
            # 1.6e184 at dt 0.01): unconditionally stable from beta >= gamma / 2
            warnings.warn(
                f"Newmark beta={beta:g} < gamma/2={gamma / 2:g} is only conditionally stable:"
                f" every mode needs omega dt < {1 / math.sqrt(gamma / 2 - beta):.3g}; beta ="
                " 1/4, gamma = 1/2 (the default) is stable at any dt",
                stacklevel=3,
            )
        object.__setattr__(self, "beta", beta)
        object.__setattr__(self, "gamma", gamma)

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
