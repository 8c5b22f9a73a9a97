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

``"warp-energy"`` (`DynamicsFix.rescale`) is the same warped mass s M taken as the
Lagrangian's, without the lagged force: the shown body's kinetic energy

    T = 1/2 u'^T M u' = s K,    K = 1/2 a'^T M a' the linear model's,

changes in a step by what the linear model's own step changed K by (the work of its
elastic, external and damping forces), less the mass damping that the warped body has
beyond the linear model's, ``d (2 alpha (s - 1) K dt)`` (d = ``damping_gain``):

    T_1 = T_0 + (K_1 - K_0) - d alpha (s_1 - 1) a'^T M a' dt,

and the linear velocity is scaled after the step so that s_1 K_1 = T_1 (T is carried in
``aux["fix_T"]``; s_1 from the step's own finite-difference velocities, clamped to
[1, s_max]). With s constant this is the linear model with the mass s M; where the warp
expands the motion (s rising along the swing) it slows the linear model as a mass
m(a) = J^T M J does. Undamped, T + V is conserved exactly (V the linear model's
potential), so the linear model's energy K + V = T / s + V never exceeds its start and
nothing is lost over a run (no energy guard, no cap). At rest a' = 0 and nothing
changes: a static problem's settled pose is the same. The damping gain d = 1 is the
warped body's own mass damping alpha u'^T M u'; the default `ENERGY_DAMPING` = 1.2 was
picked on the swinging beam (docs/results.md, Dynamics: d = 0 ... 1.5 measured). The
beta part (the body's beta u'^T K(u) u') is left to the linear model's beta K0: with the
net's per-node velocities it over-damps (measured, docs). O(nodes) a step: two
diagonal-mass products.

``"warp-energy-sqrt"`` is the same with the mass sqrt(s) M (T = sqrt(s) K; the damping
term as above): the Lagrangian of a warp J = sqrt(s) R (a stretch times the per-node
rotation) whose latent forces are R^T (f - f_int(u)) has the mass s M and the force
sqrt(s) R^T (...), i.e. the linear model's accelerations divided by sqrt(s). Measured
(docs/results.md, Dynamics): better than "warp-energy" on the T's drop and release, on
the `nnwarp isomorphism` box and on the beam's release; worse on the soft swinging beam's
drop, whose frequency needs the whole s.

``"warp-energy-turn"`` (`DEFAULT_FIX`, what ``"auto"`` gives on the CPU) takes the
exponent p of the mass s^p M from how far the body has turned against its load: the
load's turn

    chi = 1 - f . R(a)^T f / f . f

(R(a) the per-node rotations NNWarp rotates the load by, cached from its warp of the
step), p = 0.5 + 0.5 min(1, chi / chi_ref)^q (chi_ref = `TURN_REFERENCE` = 0.3, q =
`TURN_POWER` = 1.5): the Lagrangian's sqrt(s) while the load is not turned, the whole s
once the body hangs far round in its load, where the force rotation supplies much of the
stiffness (on the soft swinging beam half of it; chi reaches 0.5 there) and the large
swing is stiffer than the Lagrangian's assumption f_int(W(a)) ~ R K0 a. The damping gain
is `ENERGY_DAMPING` under a load and `FREE_DAMPING` = 0 in a free vibration (no load):
measured on the beam's release from a loaded pose, the extra mass damping over-damps
there (d = 1.2: 6.2% mean error, decrement +10%; d = 0: 2.6%, -1%; plain NNWarp 3.5%).
chi_ref, q and the two gains are fitted on five runs (the soft beam's gravity drop and
its release, the `nnwarp isomorphism` T, Y and box with both shipped nets;
docs/results.md, Dynamics), not derived; the margins are small (the goal run's frequency
+0.8% of the 1% asked, the T net on the isomorphism box 9.2% of the 10%). A free
vibration is told from a drop by the load's presence only. Under a step whose load
changes, p and d follow the load of that step. Cost over "warp-energy": the load's
rotation at the step's linear pose (its curl cached by the warp: O(nodes)) and two dot
products (0.1-0.6 ms a frame on the dragon, measured).

``"auto"`` (the default of `nnwarp.sim.simulator.BuildOptions`, ``nnwarp compare``,
``nnwarp simulate``, scenes, ``nnwarp isomorphism`` and benchmarks/dynamics.py) is
`DEFAULT_FIX` on the CPU and "none" on a torch device (`nnwarp.sim.nnwarp_torch`, whose
step has no fix): no default run is refused. The same fix serves both damping models:
against the rest-damped (K0) reference no fix comes near the tangent one's figures
(measured: 35-44% on the isomorphism shapes for every energy fix and for none), and
"warp-inertia", which helps there on the beam (12% against 24%), reaches 81% on the Y
with the T net. Not the best fix everywhere: on ``nnwarp evaluate``'s dynamic run (the
authors' beam at E = 1e4) it gives 8.5% where "warp-inertia" gives 4.2% and
"warp-energy-sqrt" 5.2% (the paper's NNWarp 11.7%).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.sim import fused_step
from nnwarp.sim.linear import plain_diagonal
from nnwarp.sim.setup import check_damping
from nnwarp.sim.state import State

__all__ = [
    "AUTO",
    "DEFAULT_FIX",
    "DYNAMICS_FIXES",
    "DYNAMICS_FIX_CHOICES",
    "DynamicsFix",
    "kinetic_ratio",
    "load_turn",
    "resolve_fix",
]

DYNAMICS_FIXES = (
    "none",
    "rayleigh",
    "warp-inertia",
    "warp-energy",
    "warp-energy-sqrt",
    "warp-energy-turn",
)
"""Names of `DynamicsFix`."""

AUTO = "auto"
"""The default choice: `DEFAULT_FIX` on the CPU, "none" on a torch device (`resolve_fix`)."""

DYNAMICS_FIX_CHOICES = (AUTO, *DYNAMICS_FIXES)
"""What ``BuildOptions.dynamics_fix``, ``nnwarp compare/simulate/isomorphism
--dynamics-fix`` and a scene's ``[method] dynamics_fix`` take."""

DEFAULT_FIX = "warp-energy-turn"
"""The fix "auto" gives on the CPU (module docstring; measured in docs/results.md,
Dynamics)."""


def resolve_fix(name: str | None, on_device: bool = False) -> str:
    """The `DYNAMICS_FIXES` name a choice stands for: "auto" (and None) is
    `DEFAULT_FIX`, or "none" on a torch device; any other name is itself."""
    name = AUTO if name is None else str(name).strip().lower()
    if name == AUTO:
        return "none" if on_device else DEFAULT_FIX
    return name


INERTIA_LIMIT = 0.5
"""The largest lagged inertia coefficient c = g (s - 1) applied: the explicit term
M a_1 + c M a_0 is unstable for c >= 1 (its characteristic root is -c)."""


TURN_REFERENCE = 0.3
"""chi_ref of "warp-energy-turn": the load's turn at which its mass exponent reaches 1."""

TURN_POWER = 1.5
"""q of "warp-energy-turn"'s exponent ``0.5 + 0.5 min(1, chi / chi_ref)^q``."""

ENERGY_DAMPING = 1.2
"""The damping gain d of "warp-energy": the share of the warped body's extra mass damping
alpha (s - 1) a'^T M a' applied (1: all of it; measured on the beam for d = 0 ... 1.5,
docs/results.md, Dynamics)."""

FREE_DAMPING = 0.0
"""The damping gain of "warp-energy-turn" in a step without a load (a free vibration)."""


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
    name : a `DYNAMICS_FIXES` name: "none", "rayleigh" (alpha M scaled by s),
        "warp-inertia" (alpha M and the inertia scaled by s), "warp-energy" (the
        warped body's kinetic energy carried, `rescale`), "warp-energy-sqrt" (the
        same with the mass sqrt(s) M) or "warp-energy-turn" (the mass s^p M, p from
        the load's turn; `DEFAULT_FIX`). "auto" is resolved by `of`, not here.
    inertia_gain : g, the share of the inertia term applied, in [0, 1].
    damping_gain : d of the warp-energy fixes, the share of the warped body's extra mass
        damping applied, >= 0 ("warp-energy-turn": under a load).
    max_ratio : s_max, the largest ratio used, >= 1.
    damping : the body's damping model, "rest" or "tangent" (`nnwarp.sim.setup`).
    turn_reference, turn_power : chi_ref > 0 and q > 0 of "warp-energy-turn"'s exponent.
    free_damping_gain : "warp-energy-turn"'s d in a step without a load, >= 0.

    Raises
    ------
    ParameterError
        On an unknown name or a value out of range.
    """

    name: str = "none"
    inertia_gain: float = 1.0
    max_ratio: float = 10.0
    damping_gain: float = ENERGY_DAMPING
    damping: str = "tangent"
    turn_reference: float = TURN_REFERENCE
    turn_power: float = TURN_POWER
    free_damping_gain: float = FREE_DAMPING

    def __post_init__(self) -> None:
        if self.name not in DYNAMICS_FIXES:
            raise ParameterError(
                f"unknown dynamics fix {self.name!r}; choose from {', '.join(DYNAMICS_FIXES)}"
            )
        if not (0.0 <= self.inertia_gain <= 1.0):
            raise ParameterError(f"inertia_gain must be in [0, 1], got {self.inertia_gain}")
        if not (math.isfinite(self.damping_gain) and self.damping_gain >= 0.0):
            raise ParameterError(f"damping_gain must be a number >= 0, got {self.damping_gain}")
        for key in ("turn_reference", "turn_power"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0.0):
                raise ParameterError(f"{key} must be a number > 0, got {value}")
        if not (math.isfinite(self.free_damping_gain) and self.free_damping_gain >= 0.0):
            raise ParameterError(
                f"free_damping_gain must be a number >= 0, got {self.free_damping_gain}"
            )
        if not (math.isfinite(self.max_ratio) and self.max_ratio >= 1.0):
            raise ParameterError(f"max_ratio must be a finite number >= 1, got {self.max_ratio}")
        check_damping(self.damping)

    @classmethod
    def of(
        cls, value: DynamicsFix | str | None, damping: str = "tangent", on_device: bool = False
    ) -> DynamicsFix:
        """A `DynamicsFix` from itself, or from a `DYNAMICS_FIX_CHOICES` name (None and
        "auto": `resolve_fix`) for a body with this damping model."""
        if isinstance(value, DynamicsFix):
            return value
        return cls(resolve_fix(value, on_device), damping=damping)

    @property
    def active(self) -> bool:
        return self.name != "none"

    @property
    def turns_load(self) -> bool:
        """Whether the fix rotates the step's load at its new pose ("warp-energy-turn"'s
        `load_turn`)."""
        return self.name == "warp-energy-turn"

    @property
    def mass_exponent(self) -> float:
        """p of the warped mass s^p M of "warp-energy" (1) and "warp-energy-sqrt" (0.5);
        "warp-energy-turn"'s at no turn of the load (0.5, `turn_exponent`)."""
        return 1.0 if self.name == "warp-energy" else 0.5

    def turn_weight(self, chi: float) -> float:
        """w of "warp-energy-turn" at the load's turn chi: ``min(1, chi / chi_ref)^q``
        (chi_ref = `turn_reference`, q = `turn_power`); 0 for NaN or chi <= 0."""
        if not math.isfinite(chi) or chi <= 0.0:
            return 0.0
        return min(1.0, chi / self.turn_reference) ** self.turn_power

    def exponent_and_gain(
        self, linear: object, a: np.ndarray, load: np.ndarray | None
    ) -> tuple[float, float]:
        """(p, d), the mass exponent and damping gain of the warp-energy fixes at the
        linear displacement a (n,3) under the load (n,3): "warp-energy-turn"'s from the
        load's turn (`load_turn`, `turn_weight`; ``free_damping_gain`` without a load)."""
        if not self.turns_load:
            return self.mass_exponent, self.damping_gain
        chi = load_turn(linear, a, load)
        d = self.damping_gain if math.isfinite(chi) else self.free_damping_gain
        return 0.5 + 0.5 * self.turn_weight(chi), d

    def latent_forces(self, linear: object, warped: State, latent: State) -> np.ndarray | None:
        """(n,3) forces on the linear model for the step from these states, or None.

        Parameters
        ----------
        linear : the `nnwarp.sim.linear.LinearSimulator` that advances the linear model
            (its assembler, ``M_op`` and ``rayleigh`` are used).
        warped : the warped body's state (``v``: its velocity, (n,3)).
        latent : the linear model's state (``v``, ``acc``: (n,3)).
        """
        if not self.active or self.name.startswith("warp-energy"):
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
        u: np.ndarray | None = None,
        load: np.ndarray | None = None,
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
        u : (n,3) the warp of ``after.u``: "warp-energy" is `rescale`d with it.
        load : (n,3) the step's external forces (before the force rotation): the load's
            turn of "warp-energy-turn".

        Where the kinetic energy is too small to take the work out of (a turning point),
        the rest is carried to the next steps (``aux["fix_debt"]``).

        Returns
        -------
        The settled linear state, and ``{"fix_forces": forces, "fix_debt": ...}`` for the
        next step's ``aux`` (empty without forces and debt).
        """
        if self.name.startswith("warp-energy"):
            if u is None:
                raise ParameterError("warp-energy settles a step with its warp: pass u=")
            return self.rescale(linear, warped, before, after, u, load)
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

    def rescale(
        self,
        linear: object,
        warped: State,
        before: State,
        after: State,
        u: np.ndarray,
        load: np.ndarray | None = None,
    ) -> tuple[State, dict[str, np.ndarray]]:
        """The "warp-energy" update (module docstring): the linear model's state after a
        step, its free velocity scaled so that the warped body's kinetic energy s^p K
        (p = `mass_exponent`) is the carried T.

        Parameters
        ----------
        linear : the `nnwarp.sim.linear.LinearSimulator`.
        warped : the warped state the step started from (``u``; ``aux["fix_T"]``: the
            carried T, default the linear model's kinetic energy K_0; ``aux["fix_K"]``:
            the linear kinetic energy the last step left. Where the state's K_0 differs
            from it, something outside the step changed the linear velocity, e.g.
            contact (`nnwarp.contact.simulator.corrected_state`), and T is scaled by
            K_0 / fix_K with it: the fix would otherwise put back the energy that contact
            took out).
        before, after : the linear model's states before and after the (plain) step.
        u : (n,3) the warp of ``after.u``.
        load : (n,3) the step's external forces, for "warp-energy-turn" (None: no load).

        Returns
        -------
        The settled linear state, and ``{"fix_T": T_1, "fix_K": K_1}`` for the next
        step's ``aux``.
        """
        p, d = self.exponent_and_gain(linear, after.u, load)
        dt = linear.integrator.dt
        da, du, v0, v1 = _step_norms(linear)(after.u, before.u, u, warped.u, before.v, after.v)
        ka = da / dt**2  # a'^T M a' of the step's own velocity
        s = du / dt**2 / ka if ka > 0 else math.nan
        s = 1.0 if not math.isfinite(s) else min(max(s, 1.0), self.max_ratio)
        k0, k1 = 0.5 * v0, 0.5 * v1
        aux = warped.aux or {}
        t0 = float(np.asarray(aux["fix_T"])) if "fix_T" in aux else k0
        if "fix_K" in aux:  # the linear velocity changed since (contact, a reset): T too
            left = float(np.asarray(aux["fix_K"]))
            t0 = t0 * k0 / left if left > 0 else t0 + k0
        lost = d * linear.rayleigh[0] * (s - 1.0) * ka * dt
        t1 = max(t0 + (k1 - k0) - lost, 0.0)
        if not k1 > 0:
            return after, {"fix_T": np.asarray(0.0), "fix_K": np.asarray(0.0)}
        v = after.v * math.sqrt(t1 / (s**p * k1))
        if linear.prescribed is not None:  # a prescribed motion keeps its velocity
            fixed = np.ones(v.size, dtype=bool)
            fixed[linear.assembler.free_dofs] = False
            v.reshape(-1)[fixed] = np.asarray(after.v).reshape(-1)[fixed]
        kept = {"fix_T": np.asarray(t1), "fix_K": np.asarray(t1 / s**p)}  # K after the scaling
        return State(after.u, v, after.acc, after.time, after.aux), kept


def load_turn(linear: object, a: np.ndarray, load: np.ndarray | None) -> float:
    """chi = 1 - f . R(a)^T f / f . f: how far the linear model's force rotation at the
    linear displacement a (n,3) turns the load f (n,3) away from itself (0: not at all,
    2: reversed); NaN without a load or a force rotation.

    NNWarp's rotation of the step at ``a`` is cached by its warp of ``a``, so this is an
    O(nodes) rotation and two dot products."""
    rotate = getattr(linear, "force_rotation", None)
    if load is None or rotate is None:
        return math.nan
    f = np.asarray(load, dtype=np.float64)
    ff = float(np.vdot(f, f))
    if not ff > 0:
        return math.nan
    return 1.0 - float(np.vdot(f, np.asarray(rotate(a, f), dtype=np.float64))) / ff


def _step_norms(linear: object) -> object:
    """``(a1, a0, u1, u0, v0, v1) -> (da^T M da, du^T M du, v0^T M v0, v1^T M v1)`` over
    the free DOFs of (n,3) nodal vectors (da = a1 - a0, du = u1 - u0), with the linear
    model's mass (cached on ``linear``): for a plain lumped mass a weighted sum over all
    DOFs (zero weight on the fixed ones), in one compiled pass where numba is installed
    (`nnwarp.sim.fused_step.mass_norms`); else (a consistent mass, a lumped one with a
    low-rank added mass) restricted products with ``M_op``. A low-rank added mass took
    the lumped path, whose ``M.diagonal()`` raised TypeError (and whose sums would have
    left the added mass out)."""
    cached = getattr(linear, "_fix_step_norms", None)
    if cached is not None:
        return cached
    asm, M = linear.assembler, linear.M_op
    diagonal = plain_diagonal(M)
    if diagonal is not None:
        m = np.ascontiguousarray(asm.expand(diagonal).reshape(-1))
        if fused_step.available():

            def norms(*x: np.ndarray) -> tuple[float, ...]:
                return fused_step.mass_norms(m, *x)

            linear._fix_step_norms = norms
            return norms

        def norm(x: np.ndarray) -> float:
            x = np.asarray(x, dtype=np.float64).reshape(-1)
            return float(np.dot(m * x, x))
    else:

        def norm(x: np.ndarray) -> float:
            r = asm.restrict(x)
            return float(r @ (M @ r))

    def norms(
        a1: np.ndarray,
        a0: np.ndarray,
        u1: np.ndarray,
        u0: np.ndarray,
        v0: np.ndarray,
        v1: np.ndarray,
    ) -> tuple[float, ...]:
        return norm(a1 - a0), norm(u1 - u0), norm(v0), norm(v1)

    linear._fix_step_norms = norms
    return norms
