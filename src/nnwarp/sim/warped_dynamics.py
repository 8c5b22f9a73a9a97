"""What every "linear step, then per-node warp" simulator shares.

NNWarp and the warping baselines (modal, rotation-strain) all advance a linear
simulator on its own and warp its displacement each step. The linear state is carried
in `State.aux` ("u_linear", "v_linear", "acc_linear"); `State.u` is the warped
displacement and `State.v`, `State.acc` its velocity and acceleration by the linear model's
integrator (`WarpedDynamics.warped_rates`). Subclasses implement `warp`.

The arrays of a stepped state are read-only: the next step reuses what it computed from
them by their identity (the curl of the linear pose, the rotated forces, K u), so an
edit in place would be stepped with stale values (measured: 13 % of a step) or, for
``u``, ignored (the warp comes from the linear state). To change a state, make a new
`State` with new arrays.
"""

from __future__ import annotations

import numbers
import time

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.sim import fused_step
from nnwarp.sim.dynamics_fix import DynamicsFix
from nnwarp.sim.linear import LinearSimulator, check_forces
from nnwarp.sim.simulator import built_in
from nnwarp.sim.state import State, check_pose, check_state
from nnwarp.sim.threads import blas_at_most

LINEAR_KEYS = ("u_linear", "v_linear", "acc_linear")
"""The keys of a warped state's ``aux`` that carry the linear simulator's state."""


class WarpedDynamics:
    """Base of simulators that warp a linear simulation.

    Parameters
    ----------
    linear : the linear simulator that advances the unwarped state.

    Attributes
    ----------
    timings : accumulated seconds of "solve" (linear step) and "warp" (with the dynamics
        fix's settling of the step) over `steps` steps.
    """

    blas_threads = 1
    """Its step is the linear model's pre-factorized solve plus per-node work: one BLAS
    thread is faster (`nnwarp.sim.threads`)."""

    dynamics_fix: DynamicsFix | None = None
    """A correction of the linear model's dynamics (`nnwarp.sim.dynamics_fix`); None: none."""

    integrator = built_in("integrator", lambda sim: sim.linear.integrator)
    rayleigh = built_in("rayleigh", lambda sim: sim.linear.rayleigh)

    def __init__(self, linear: LinearSimulator) -> None:
        self.linear = linear
        self.timings = {"solve": 0.0, "warp": 0.0}
        self.steps = 0

    @property
    def mesh(self) -> TetMesh:
        return self.linear.mesh

    @property
    def anchors(self) -> np.ndarray:
        return self.linear.body.anchors

    @property
    def partial_dofs(self) -> np.ndarray:
        """(p,) fixed DOFs ``3 * node + component`` of nodes that are not anchored."""
        return self.linear.body.partial_dofs

    def warp(self, a: np.ndarray) -> np.ndarray:
        """(n,3) warped displacement of a linear displacement a (n,3)."""
        raise NotImplementedError

    def warp_under(self, a: np.ndarray, forces: np.ndarray) -> np.ndarray:
        """The warp of a step's new linear pose a (n,3) under the step's validated forces
        (n,3): `warp` (a subclass may do more in the same pass, as NNWarp rotates the
        forces for the next step)."""
        return self.warp(a)

    def equilibrium(self, forces: np.ndarray) -> tuple[np.ndarray, bool]:
        """(n,3) the warp of the linear equilibrium K a = f, and True."""
        return self.warp(self.linear.static_solve(forces)), True

    def close(self) -> None:
        """Nothing to release (`nnwarp.sim.simulator.Simulator`)."""

    def init_state(self) -> State:
        """Body at rest, with the linear state in aux (arrays of their own). ``u`` and
        ``v`` are read-only: the step starts from the linear state in aux, so an edit of
        them would be ignored (to start elsewhere, fill aux, or make a `State` whose aux
        holds it; a writable array keys no cache, so an edit made after a step is seen)."""
        z = np.zeros((self.mesh.n_nodes, 3))
        u, v = z, z.copy()
        u.flags.writeable = v.flags.writeable = False
        return State(u, v, z.copy(), 0.0, self._aux(z.copy(), z.copy(), z.copy()))

    @staticmethod
    def _aux(a: np.ndarray, v: np.ndarray, acc: np.ndarray) -> dict[str, np.ndarray]:
        return {"u_linear": a, "v_linear": v, "acc_linear": acc}

    def linear_state(self, state: State) -> State:
        """The linear simulator's state carried inside a warped state (its arrays
        checked: a NaN in them stepped to an all-NaN state unsaid, a list or a missing
        aux failed inside the step)."""
        aux, n = state.aux, self.mesh.n_nodes
        try:
            arrays = [aux[k] for k in LINEAR_KEYS]
        except (KeyError, TypeError):
            raise ParameterError(
                f"state lacks the linear state (aux u_linear/v_linear/acc_linear); start from"
                f" {type(self).__name__}.init_state()"
            ) from None
        u, v, acc = (
            check_pose(a, n, f"state.aux[{k!r}]") for a, k in zip(arrays, LINEAR_KEYS, strict=True)
        )
        if isinstance(state.time, bool) or not isinstance(state.time, numbers.Real):
            raise ParameterError(f"state.time must be a number, got {state.time!r}")
        return State(u, v, acc, float(state.time))

    def step(self, state: State, forces: np.ndarray) -> State:
        """Advance one step under external nodal forces (n,3), on at most
        ``blas_threads`` BLAS threads (`nnwarp.sim.threads.blas_at_most`)."""
        with blas_at_most(self.blas_threads):
            return self._step(state, forces)

    def _step(self, state: State, forces: np.ndarray) -> State:
        f = check_forces(forces, self.mesh.n_nodes)
        check_state(state, self.mesh.n_nodes)
        t0 = time.perf_counter()
        latent = self.linear_state(state)
        fix = self.dynamics_fix
        extra = None if fix is None else fix.latent_forces(self.linear, state, latent)
        lin = self.linear.step_checked(latent, f, extra)  # f and the state checked here
        t1 = time.perf_counter()
        lin.u.flags.writeable = False  # before the warp: its caches key on this array
        u = self.warp_under(lin.u, f)
        kept: dict[str, np.ndarray] = {}
        if fix is not None:  # the warp sees lin.u only; the fix changes lin.v
            lin, kept = fix.settle(self.linear, state, latent, lin, extra, u, f)
        t2 = time.perf_counter()
        self.timings["solve"] += t1 - t0
        self.timings["warp"] += t2 - t1
        self.steps += 1
        v, acc = self.warped_rates(state, u, lin)
        for array in (u, v, acc, lin.u, lin.v, lin.acc):
            array.flags.writeable = False  # module docstring: the caches go by identity
        aux = self._aux(lin.u, lin.v, lin.acc)
        aux.update(kept)
        return State(u, v, acc, lin.time, aux)

    def warped_rates(
        self, state: State, u: np.ndarray, linear: State
    ) -> tuple[np.ndarray, np.ndarray]:
        """(v, acc) (n,3) of the warped body at its new pose u (n,3) after ``state``, the
        linear model being at ``linear`` (the step's new linear state: a, its velocity and
        acceleration), so that the physics check's inertia term (`nnwarp.sim.residual`)
        is the step's.

        Implicit Euler: its own update of the warped trajectory, v = (u - u0) / dt and
        a = (v - v0) / dt (before, the linear model's acceleration stood in for a). Under
        Newmark the same update of the warped trajectory (v1 = 2 (u1 - u0) / dt - v0 for
        the trapezoidal rule) gave an error in u, such as a node's warp jumping once as
        it left the net's coverage, a mode that never decays: after that jump the mirrored
        beam's tip velocity stayed 35 % off full FEM's and its acceleration swung +-200
        against -9. So a Newmark state's rates are the linear model's own plus the rates
        of the warp's correction c = u - a by backward differences: v = v_a + (c1 - c0) /
        dt, acc = acc_a + ((c1 - c0) / dt - (v0 - v_a0)) / dt, which forget a jump in one
        step. (With v = (u - u0) / dt alone, as before, the beam's accurate Newmark
        frames read a step residual of 0.97-1.84, linear elasticity's 5e-4-9e-3.)
        """
        integrator = self.linear.integrator
        dt = integrator.dt
        if integrator.name == "implicit-euler":
            return fused_step.backward_rates(u, state.u, state.v, dt)
        before = self.linear_state(state)
        rate = ((u - linear.u) - (state.u - before.u)) / dt  # of the correction
        acc = linear.acc + (rate - (state.v - before.v)) / dt
        return linear.v + rate, acc

    def with_consistent_acceleration(self, state: State, forces: np.ndarray) -> State:
        """The state with the linear model's Newmark start, acc = M^-1 (f - K a - C v)
        under its (rotated) forces (n,3), as its acceleration in aux and the warped one
        (the warp's correction adds its second rate, nothing at rest)."""
        f = check_forces(forces, self.mesh.n_nodes)
        latent = self.linear_state(state)
        if self.linear.force_rotation is not None:
            f = self.linear.force_rotation(latent.u, f)
        acc = self.linear.with_consistent_acceleration(latent, f).acc
        acc.flags.writeable = False  # as a stepped state's (module docstring)
        aux = {**(state.aux or {}), "acc_linear": acc}
        return State(state.u, state.v, acc, state.time, aux)

    def kinetic_energy(self, state: State) -> float:
        """0.5 v^T M v of the (warped) velocity, with the linear model's mass matrix."""
        return self.linear.kinetic_energy(state)
