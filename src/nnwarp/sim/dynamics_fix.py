"""Dynamics that follow the nonlinear body: a warp-consistent inertia for NNWarp's
linear model (issue 19; the paper's under-damping limitation, Sec. 6 and Fig. 15).

NNWarp advances a linear model a(t) and shows its warp u = W(a). The linear model's
energies track the nonlinear body's closely (measured on the swinging beam: its
kinetic energy 1/2 a'^T M a' and strain energy 1/2 a^T K a are within a few percent of
full FEM's), but the warp moves faster than the linear model: the warped body's
velocity u' = J a' (J = dW/da) is larger than a' once the beam bends far, so the body
it shows carries more kinetic energy than the linear model that is damped, and its
inertia and mass damping alpha M u' are those of a lighter body. In the linear model's
coordinates the nonlinear body's mass is J^T M J, not M.

The fix approximates J^T M J by s M, with s the ratio of the two kinetic energies,

    s = (u'^T M u') / (a'^T M a'),    clamped to [1, s_max],

recomputed every step from the warped and the linear velocity (O(nodes) with the lumped
mass), and applies the difference from M on the right-hand side, with the previous
step's linear velocity and acceleration, so the pre-factorized matrix stays:

    f_latent = -(s_C - 1) C a' - g (s - 1) M a'',

added to the linear model's (already rotated) forces. The damping ratio s_C follows the
body's damping model (`nnwarp.sim.setup.Stepping.damping`):

- "tangent" (the step's tangent stiffness, which does not damp rigid rotation): only
  the mass part is scaled, C a' -> alpha M a' and s_C = s (the body's alpha M u' in the
  linear model's coordinates);
- "rest" (K0 damping, which damps a finite rotation as if it were strain): s_C is the
  ratio of the dissipation the body has at the warped velocity to the linear model's,
  ``(u'^T C u') / (a'^T C a')`` with C = alpha M + beta K0 (two stiffness-sized
  products a step, like the step's own right-hand side).

``"rayleigh"`` applies the damping term only: the paper's suggestion of adjusting the
Rayleigh coefficients dynamically (alpha_eff = s_C alpha). ``"warp-inertia"`` applies
both, with the inertia gain g = 1 (the whole s M; measured on the beam and the T for g in
0.3-1, docs/results.md, Dynamics).

Energy: a mass that changes from step to step, applied with a one-step lag, can pump
energy into the linear model (measured: +60% over 1,000 undamped Newmark steps). So
`DynamicsFix.settle` takes the work the latent forces did on each step, where positive,
out of the linear model's kinetic energy (carried to the next steps at a turning point,
whose kinetic energy is too small to take it from), and the lagged inertia coefficient
g (s - 1) is capped at `INERTIA_LIMIT` (the explicit M a_1 + c M a_0 is unstable for
c >= 1). The fix then only removes energy, but for a step at a turning point now and then
(measured: 1 step of 1,000 rises by 0.04%): an undamped run loses energy it would keep
(a 12 x 2 x 2 box, undamped Newmark at 1/30 s: 63% of it over 1,000 free steps).

Both terms vanish at rest (a' = 0), so a static problem's settled pose is unchanged
(tests/sim/test_dynamics_fix.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.sim.setup import check_damping
from nnwarp.sim.state import State

__all__ = ["DYNAMICS_FIXES", "DynamicsFix", "kinetic_ratio"]

DYNAMICS_FIXES = ("none", "rayleigh", "warp-inertia")
"""Names of `DynamicsFix` (``BuildOptions.dynamics_fix``, ``nnwarp compare
--dynamics-fix``)."""


INERTIA_LIMIT = 0.5
"""The largest lagged inertia coefficient c = g (s - 1) applied: the explicit term
M a_1 + c M a_0 is unstable for c >= 1 (its characteristic root is -c)."""


def kinetic_ratio(M: object, v_warped: np.ndarray, v_linear: np.ndarray) -> float:
    """``(u'^T M u') / (a'^T M a')``: the warped body's kinetic energy over the linear
    model's; NaN when the linear model is at rest.

    Parameters
    ----------
    M : (f,f) mass operator over the free DOFs (anything with ``@``).
    v_warped, v_linear : (f,) free-DOF velocities of the warped body and the linear model.
    """
    ka = float(v_linear @ (M @ v_linear))
    if not ka > 0:
        return math.nan
    return float(v_warped @ (M @ v_warped)) / ka


@dataclass(frozen=True)
class DynamicsFix:
    """A correction of a warped simulator's linear dynamics (module docstring).

    Parameters
    ----------
    name : a `DYNAMICS_FIXES` name: "none", "rayleigh" (alpha M scaled by s) or
        "warp-inertia" (alpha M and the inertia scaled by s).
    inertia_gain : g, the share of the inertia term applied, in [0, 1].
    max_ratio : s_max, the largest ratio used, >= 1.
    damping : the body's damping model, "rest" or "tangent" (`nnwarp.sim.setup`).

    Raises
    ------
    ParameterError
        On an unknown name or a value out of range.
    """

    name: str = "none"
    inertia_gain: float = 1.0
    max_ratio: float = 10.0
    damping: str = "tangent"

    def __post_init__(self) -> None:
        if self.name not in DYNAMICS_FIXES:
            raise ParameterError(
                f"unknown dynamics fix {self.name!r}; choose from {', '.join(DYNAMICS_FIXES)}"
            )
        if not (0.0 <= self.inertia_gain <= 1.0):
            raise ParameterError(f"inertia_gain must be in [0, 1], got {self.inertia_gain}")
        if not (math.isfinite(self.max_ratio) and self.max_ratio >= 1.0):
            raise ParameterError(f"max_ratio must be a finite number >= 1, got {self.max_ratio}")
        check_damping(self.damping)

    @classmethod
    def of(cls, value: DynamicsFix | str | None, damping: str = "tangent") -> DynamicsFix:
        """A `DynamicsFix` from itself, or from a name (None: "none") for a body with
        this damping model."""
        if isinstance(value, DynamicsFix):
            return value
        return cls("none" if value is None else str(value).strip().lower(), damping=damping)

    @property
    def active(self) -> bool:
        return self.name != "none"

    def latent_forces(self, linear: object, warped: State, latent: State) -> np.ndarray | None:
        """(n,3) forces on the linear model for the step from these states, or None.

        Parameters
        ----------
        linear : the `nnwarp.sim.linear.LinearSimulator` that advances the linear model
            (its assembler, ``M_op`` and ``rayleigh`` are used).
        warped : the warped body's state (``v``: its velocity, (n,3)).
        latent : the linear model's state (``v``, ``acc``: (n,3)).
        """
        if not self.active:
            return None
        asm = linear.assembler
        M = linear.M_op
        va, vu = asm.restrict(latent.v), asm.restrict(warped.v)
        s = kinetic_ratio(M, vu, va)
        if not math.isfinite(s):
            return None
        s = min(max(s, 1.0), self.max_ratio)
        alpha, beta = linear.rayleigh
        Mva = M @ va
        if self.damping == "rest" and beta:
            Kva = linear.K @ va
            lost = alpha * float(va @ Mva) + beta * float(va @ Kva)
            true = alpha * float(vu @ (M @ vu)) + beta * float(vu @ (linear.K @ vu))
            s_c = min(max(true / lost, 1.0), self.max_ratio) if lost > 0 else 1.0
            x = (s_c - 1.0) * (alpha * Mva + beta * Kva)
        else:
            x = (s - 1.0) * alpha * Mva
        if self.name == "warp-inertia" and self.inertia_gain and s > 1.0:
            c = min(self.inertia_gain * (s - 1.0), INERTIA_LIMIT)
            inertia = c * (M @ asm.restrict(latent.acc))
            x = x + inertia
        return asm.expand(-x)

    def settle(
        self,
        linear: object,
        warped: State,
        before: State,
        after: State,
        forces: np.ndarray | None,
    ) -> tuple[State, dict[str, np.ndarray]]:
        """The linear model's state after a step with latent forces, with the energy those
        forces put into it, if positive, taken out of its kinetic energy (the velocity
        scaled): the fix never adds energy to the linear model.

        The energy ``E = 1/2 v^T M v + 1/2 a^T K a`` of a step changes by the work of its
        forces: ``e_1 . da`` under implicit Euler (less its numerical dissipation), and
        ``(e_0 + e_1) / 2 . da`` under Newmark's average acceleration, whose step also
        carries the previous step's forces e_0 in the acceleration it starts from.

        Parameters
        ----------
        linear : the `nnwarp.sim.linear.LinearSimulator`.
        warped : the warped state the step started from (its ``aux["fix_forces"]``: the
            previous step's latent forces, if any).
        before, after : the linear model's states before and after the step.
        forces : (n,3) the step's latent forces, or None.

        Where the kinetic energy is too small to take the work out of (a turning point),
        the rest is carried to the next steps (``aux["fix_debt"]``).

        Returns
        -------
        The settled linear state, and ``{"fix_forces": forces, "fix_debt": ...}`` for the
        next step's ``aux`` (empty without forces and debt).
        """
        from nnwarp.sim.integrators import Newmark

        aux = warped.aux or {}
        previous = aux.get("fix_forces")
        debt = float(np.asarray(aux.get("fix_debt", 0.0)))
        kept: dict[str, np.ndarray] = {} if forces is None else {"fix_forces": forces}
        if isinstance(linear.integrator, Newmark):
            parts = [e for e in (previous, forces) if e is not None]
            e = 0.5 * sum(parts) if parts else None
        else:
            e = forces
        asm = linear.assembler
        if e is not None:
            debt += max(0.0, float(asm.restrict(e) @ asm.restrict(after.u - before.u)))
        if not debt > 0:
            return after, kept
        v = asm.restrict(after.v)
        kinetic = 0.5 * float(v @ (linear.M_op @ v))
        taken = min(debt, kinetic)
        if debt > taken:  # a turning point: the rest is taken out of the next steps
            kept["fix_debt"] = np.asarray(debt - taken)
        scale = math.sqrt(max(0.0, 1.0 - taken / kinetic)) if kinetic > 0 else 0.0
        return State(after.u, after.v * scale, after.acc, after.time, after.aux), kept
