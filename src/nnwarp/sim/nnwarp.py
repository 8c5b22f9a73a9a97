"""The NNWarp simulator: a pre-factorized linear step warped per node by a tiny net.

Each step (Luo et al. 2020, Sec. 3):

1. rotate each node's external force back to its rest orientation with the rotation
   R_i = exp([w_i]_x) of the current linear displacement (Eq. 6);
2. one pre-factorized linear solve advances the linear state (a, v_a);
3. per-node features of the new a (7 numbers, rotation-aligned, see `nnwarp.nn.warp`);
4. one batched MLP call gives the aligned corrections y_i (made exactly zero at zero
   displacement, see `nnwarp.nn.warp`);
5. u_i = a_i + r Q_i^T y_i;
6. optionally (``refine``), a few quasi-Newton iterations on the step's own nonlinear
   residual, with the pre-factorized matrix (`nnwarp.sim.refine`).

`residual` and `static_residual` give the physics check of a pose against the material
the net was trained for (`nnwarp.sim.residual`).

The linear state evolves on its own (the correction does not feed back), so the state
carries it in `aux` ("u_linear", "v_linear", "acc_linear"); `State.u` is the warped
displacement and `State.v`, `State.acc` its velocity and acceleration by the linear
model's integrator (`WarpedDynamics.warped_rates`).
"""

from __future__ import annotations

import warnings
import weakref
from collections.abc import Callable
from typing import Any

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.fem.loads import ForceField, Gravity
from nnwarp.fem.materials import Material, canonical_material, material_by_name, material_class
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn import fused as fused_kernels
from nnwarp.nn.mlp import MLP
from nnwarp.nn.netfile import coverage
from nnwarp.nn.nets import load_shipped_net
from nnwarp.nn.rotation import rotate_by_curl
from nnwarp.nn.warp import WarpFrame
from nnwarp.sim import fused_step
from nnwarp.sim.guard import CoverageGuard
from nnwarp.sim.linear import LinearSimulator, check_forces
from nnwarp.sim.refine import (
    ESTIMATE_SHIFT,
    REFINED_ESTIMATE_SHIFT,
    RefineInfo,
    RefineOptions,
    Refiner,
)
from nnwarp.sim.repair import RepairInfo, RepairOptions, repair_inversions
from nnwarp.sim.residual import PhysicsCheck, Residual, physics_check
from nnwarp.sim.setup import DAMPING, POISSON, YOUNG, Setup, check_damping
from nnwarp.sim.simulator import BuildOptions
from nnwarp.sim.state import State, check_pose
from nnwarp.sim.threads import one_blas_thread
from nnwarp.sim.warped_dynamics import WarpedDynamics

FIXED_POINT_GROWTH = 2.0
"""`NNWarpSimulator.rotated_fixed_point`'s safeguard: a move of the fixed-point iteration
after which the next step would be longer than this many times the current one is not
taken."""

FIXED_POINT_FLOOR = 1e-6
"""A fixed point's ``converged`` holds where its last relative step is at most
``max(tol, FIXED_POINT_FLOOR)``: a float32 net's warp carries relative noise near 1e-7,
so the default tol of 1e-9 is never reached, and a fixed point settled at that noise is
converged. (It was ``1e3 tol``: at tol 1e-3, a step of 0.31 read converged.)"""

STATIC_STARTS = ("nnwarp", "rotated", "linear")
"""The starts of a static refinement (`NNWarpSimulator.static_starts`; `Refiner.static`
refines the lowest-energy one): the warped pose, the force-rotated linear pose of Eq. 6
and the linear pose. Other rules were measured on the generalization suite's 185 cases
that do not buckle (the method of `benchmarks/refine_starts.py`; docs/results.md, "A
second round of repair, and where a static refinement should start"), the goal's misses
after ten / three / one iterations: lowest energy 9 / 53 / 85; the smooth poses only
(rotated, linear) 7 / 102 / 142, best at ten and far worse at few iterations, where a
good warped pose is the better start; the smallest error estimate 8 / 53 / 89, but the
relative estimate ranks a far-stretched start first (its displacement is large), which
the energy does not. So the energy stays."""


def _weak_hook(method: Callable) -> Callable:
    """A callable that calls a bound method without keeping its object alive.

    The linear model's force rotation is NNWarp's own method; held directly, it would tie
    the simulator and its linear model into a reference cycle, which only the cyclic
    garbage collector frees: a loop building simulators on the dragon then held about
    1.4 GB more a case (the generalization suite reached 18 GB of the machine's 24)."""
    ref = weakref.WeakMethod(method)

    def call(*args: np.ndarray) -> np.ndarray:
        bound = ref()
        if bound is None:
            raise ParameterError(
                "the NNWarp simulator that owns this linear model is gone; keep it alive"
                " while its linear model steps"
            )
        return bound(*args)

    return call


def _keyable(a: np.ndarray) -> np.ndarray | None:
    """``a`` where it can key a cache by identity (read-only: a stepped state's), else
    None: a writable array may be edited in place after it was warped (an in-place fill
    of `init_state`'s aux, ``warp(a)`` then ``a *= -1``), and its cached curl and rotated
    forces would then be stale (measured: a step's velocity 5.3 % off, rotated forces 6 %
    off)."""
    return None if a.flags.writeable else a


class NNWarpSimulator(WarpedDynamics):
    """Linear simulation plus the per-node neural warp, with the `step(state, forces)`
    interface of the other simulators.

    Parameters
    ----------
    mesh : rest mesh.
    anchors : (k,) anchored node indices: the nodes NNWarp's features measure distance
        to. Per-component constraints (``fixed_dofs`` in ``linear``) and prescribed
        motions (``prescribed``) are held by the linear engine and keep its values after
        the warp; a body with only those (no fully anchored node) is refused, its
        features would have no anchor.
    net : trained network (numpy inference).
    field : the force field whose direction defines the potential and digression
        features (default gravity); change it with `set_field`.
    on_extrapolation : what to do with nodes whose inputs leave the net's training
        coverage: "clamp" (default) clamps them into it, "warn" evaluates the net
        unclamped and warns once per run, "fallback" warps them by modal warping
        instead of the net; all three count them (see `nnwarp.sim.guard`).
    net_dtype : precision of the network evaluation; np.float32 halves its cost (outputs
        differ from float64 by ~1e-7 relative), np.float64 (default) is exact.
    frame : the per-node warp operators; default `WarpFrame(mesh, anchors)`. The
        substructured simulator passes a frame whose scale and static features are
        per domain.
    refine : quasi-Newton iterations after each step (an int, or `RefineOptions`; default
        none): toward the implicit step's nonlinear solution under `material`, with
        the step's pre-factorized matrix (see `nnwarp.sim.refine`).
    fused : run the per-node work (curl, force rotation, features, both net batches,
        clamping, warp back) in the compiled kernels of `nnwarp.nn.fused`, one pass over
        the nodes: None (default) when numba is installed, True to require them, False
        for the numpy path. Both give the same poses (to round-off in float64, about
        1e-7 relative in float32).
    repair : repair the inverted elements of static poses (`quasi_static`,
        `equilibrium`, `refine_static`) by a nonlinear solve of `material` around them
        (`nnwarp.sim.repair`): True (default, its default options), False, or
        `RepairOptions`. A pose with no element below J = 0.1 is left as it is; time
        steps are not repaired.
    factorize : factorize the step's matrix now (default); False: on the first step (a
        simulator built for static solves, `nnwarp.sim.simulator.BuildOptions.static`).
    material : the nonlinear material of the physics check and of the refinement;
        default the net's own (its metadata's ``material``) with this young / poisson.
    damping : the stiffness of the Rayleigh damping in the physics check and the
        refinement, "rest" (K0, default) or "tangent" (the projected tangent at each
        step's start, as full FEM's with ``damping="tangent"``); the linear model
        itself always damps with K0.
    linear : `LinearSimulator`'s arguments for the linear model: young, poisson (also a
        feature), density, integrator, rayleigh, lumped_mass, backend, added_mass.

    Attributes
    ----------
    timings : accumulated seconds of "solve" (rotation + linear step), "warp" (features
        + net + warp back) over `steps` steps.
    coverage : (lo, hi) per-feature training range from the net's metadata; inputs are
        clamped into it (see `WarpFrame.correction`).
    extrapolated : number of nodes outside coverage in the last step.
    guard : the `CoverageGuard`; `guard_stats` gives its counters.
    per_node : the `FusedWarp` of the fused path, None on the numpy path.
    last_refine : the `RefineInfo` of the last refined step or static solve (else None).
    last_repair : the `RepairInfo` of the last static pose's repair (else None).
    """

    steps_full_space = True
    """Whether `step` runs the full-space linear step (whose matrix is then factorized at
    construction); a reduced subclass sets False."""

    def __init__(
        self,
        mesh: TetMesh,
        anchors: np.ndarray,
        net: MLP,
        *,
        field: ForceField | None = None,
        on_extrapolation: str = "clamp",
        net_dtype: type = np.float64,
        frame: WarpFrame | None = None,
        refine: RefineOptions | int | None = None,
        material: Material | None = None,
        damping: str = DAMPING,
        fused: bool | None = None,
        repair: RepairOptions | bool = True,
        factorize: bool = True,
        **linear: Any,
    ) -> None:
        self.damping = check_damping(damping)
        if np.size(linear.get("fixed_dofs", [])) and not np.size(anchors):
            raise ParameterError(
                f"NNWarp on {mesh.name}: its features measure the distance to fully anchored"
                " nodes, and this body has only per-component constraints; anchor some"
                " nodes in x, y and z, or use another method (linear, corotational, full)"
            )
        if not isinstance(net, MLP):  # None or a name failed on "no attribute 'n_inputs'"
            raise ParameterError(
                "net must be an MLP (nnwarp.nn.nets.load_shipped_net(name) or a trained net's"
                f" load_net(path)), got {net!r}"
            )
        if net.n_inputs != 7 or net.n_outputs != 3:
            raise ParameterError(f"NNWarp needs a 7 -> 3 network, got {net.layer_sizes}")
        self.net = net
        self.net_dtype = np.dtype(net_dtype).type
        if self.net_dtype not in (np.float32, np.float64):
            raise ParameterError(f"net_dtype must be float32 or float64, got {net_dtype}")
        meta = net.metadata or {}
        self.coverage = coverage(meta, net.n_inputs)
        self.guard = CoverageGuard(self.coverage, on_extrapolation)
        self.extrapolated = 0
        self.frame = frame if frame is not None else WarpFrame(mesh, anchors)
        if fused and not fused_kernels.available():
            raise ParameterError("fused=True needs numba (the 'fast' extra); it is not installed")
        use_fused = fused_kernels.available() if fused is None else bool(fused)
        self.per_node = (
            fused_kernels.FusedWarp(self.frame, net, self.net_dtype) if use_fused else None
        )
        # (a, w): the curl of the last warped linear pose, reused by the next step's
        # force rotation, which needs the curl of that very array.
        self._curl_cache: tuple[np.ndarray, np.ndarray] | None = None
        self._rotated_cache: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._steady_load = False  # the last rotation's forces were the one before's
        young, poisson = linear.get("young", YOUNG), linear.get("poisson", POISSON)
        linear = LinearSimulator(
            mesh,
            anchors,
            **linear,
            force_rotation=_weak_hook(self._rotate_forces),
            factorize=self.steps_full_space and factorize,
        )
        super().__init__(linear)
        self.poisson = float(poisson)
        self.young = float(young)
        self.set_field(field or Gravity())
        self.refine = RefineOptions.of(refine)
        if self.refine.active and linear.prescribed is not None:
            raise ParameterError(
                "refine does not support prescribed displacements yet; run NNWarp unrefined"
                " or full FEM"
            )
        trained = meta.get("material")
        if material is not None and trained is not None:
            cls = material_class(str(trained).replace("_", "-"))
            if cls is not None and type(material) is not cls:  # (said by the registry's
                # build only: the constructor took a StVK net for a Neo-Hookean body)
                body = canonical_material(type(material).__name__)
                warnings.warn(
                    f"the net was trained for {trained!r}, the body is {body!r}: the warp is"
                    f" {trained}'s (load_shipped_net({body!r}) is the body's own)",
                    stacklevel=2,
                )
        if material is None:
            name = meta.get("material")
            if name is None and self.refine.active:
                raise ParameterError(
                    "refine needs the material: the net's metadata names none, pass material="
                )
            material = material_by_name(name, young, poisson) if name is not None else None
        self.material = material
        self.repair = RepairOptions.of(repair)
        self.last_repair: RepairInfo | None = None
        self._physics: PhysicsCheck | None = None
        self._refiner: Refiner | None = None
        self._static_solves: dict[float, object] = {}  # shift -> (K + shift lambda_1 M)^-1
        self.last_refine: RefineInfo | None = None
        # (u, forces, estimate) of the last static refinement's pose, where its retry
        # measured it (`refine_static`)
        self._refined_estimate: tuple[np.ndarray, np.ndarray, float] | None = None

    def set_field(self, field: ForceField) -> None:
        """Recompute the field-dependent features (potential, digression) for a field."""
        self.field = field
        self.static = self.frame.static(field, self.poisson)

    def _rotate_forces(self, a: np.ndarray, f: np.ndarray) -> np.ndarray:
        """R(a)^T f (n,3), Eq. 6's force rotation at the linear pose a (n,3).

        The curl of the pose warped last is reused, and so is the last result for the
        same pose and equal forces: the dynamics fix turns the load at the step's new
        pose (`nnwarp.sim.dynamics_fix.load_turn`), which is the next step's rotation
        (0.6 ms a frame on the dragon), and so is the rotation the fused warp made beside
        the curl (`warp_under`). The result is read-only. The forces are compared with a
        copy kept of the ones rotated (`fused_step.same_values`)."""
        done = self._rotated_cache
        f = np.asarray(f, dtype=np.float64)
        # a load equal to the last one rotated: the next step's likely is too (`warp_under`)
        self._steady_load = done is not None and fused_step.same_values(done[1], f)
        if self._steady_load and done[0] is a:
            return done[2]
        cache = self._curl_cache
        fast = self.per_node
        if cache is not None and cache[0] is a:
            w = cache[1]
        else:
            w = self.frame.curl(a) if fast is None else fast.curl(a)
        if fast is None:
            fr = rotate_by_curl(w, f, transpose=True)
        else:
            fr = fast.rotate(w, f, transpose=True)
        fr.flags.writeable = False
        self._rotated_cache = (_keyable(a), np.array(f), fr)
        return fr

    @property
    def on_extrapolation(self) -> str:
        return self.guard.policy

    @property
    def guard_stats(self) -> dict[str, object]:
        """Coverage counters since the last `init_state` (see `CoverageGuard.stats`)."""
        return self.guard.stats

    def init_state(self) -> State:
        """Body at rest; also starts a new run of the coverage guard's counters."""
        self.guard.reset()
        return super().init_state()

    # -- the physics check and the refinement ----------------------------------------
    @property
    def physics(self) -> PhysicsCheck:
        """The physics check against `material` (built on first use)."""
        if self._physics is None:
            if self.material is None:
                raise ParameterError("no material to check against: pass material=")
            self._physics = physics_check(self, self.material)
        return self._physics

    @property
    def refiner(self) -> Refiner:
        """The refiner of steps and static poses (built on first use; its static
        preconditioner is factorized on the first static refinement)."""
        if self._refiner is None:
            linear = self.linear  # its step factor, made on a step's first refinement
            self._refiner = Refiner(
                self.physics, None, lambda b: linear.factor.solve(b), self.refine
            )
        return self._refiner

    def residual(self, before: State, after: State, forces: np.ndarray) -> Residual:
        """Physics check of the step from `before` to `after` (inertia and damping in)."""
        return self.physics.step(before, after.u, forces)

    def static_residual(self, u: np.ndarray, forces: np.ndarray) -> Residual:
        """Physics check of a static pose u (n,3) under forces (n,3)."""
        return self.physics.static(u, forces)

    def step(self, state: State, forces: np.ndarray) -> State:
        """Advance one step under external nodal forces (n,3); refined when asked."""
        if not self.refine.active:
            return super().step(state, forces)
        with one_blas_thread():  # the whole refined step (see `one_blas_thread`)
            out = super().step(state, forces)
            dt = self.linear.integrator.dt
            starts = {"nnwarp": out.u, "predictor": state.u + dt * state.v}
            u, self.last_refine = self.refiner.step(state, starts, forces, self.refine)
        return self.with_refined_pose(state, out, u)

    def with_refined_pose(self, before: State, new: State, u: np.ndarray) -> State:
        """The step ``before`` -> ``new`` with its pose refined to u (n,3): the velocity
        and acceleration of the step the refinement solved, its integrator's own update
        from ``before`` (implicit Euler: v = (u - u0) / dt), and ``new``'s linear state."""
        v, acc = self.linear.integrator.update(before.u, before.v, before.acc, u)
        return State(u, v, acc, new.time, new.aux)

    def static_preconditioner(self, shift: float | None = None) -> Refiner:
        """The refiner with its static preconditioner K + shift lambda_1 M factorized
        (once per shift, each kept; default the ``refine`` options' shift)."""
        shift = self.refine.shift if shift is None else float(shift)
        refiner = self.refiner
        if shift not in self._static_solves:
            lin = self.linear
            lin.static_solve(np.zeros((self.mesh.n_nodes, 3)))  # factorizes K once
            self._static_solves[shift] = Refiner.static_solver(
                lin.K, lin.M, lin._static_factor.solve, shift, lin.backend
            )
        refiner.solve_static = self._static_solves[shift]
        return refiner

    def static_error_estimate(
        self, u: np.ndarray, forces: np.ndarray, refined: bool = False
    ) -> float:
        """The a-posteriori relative error estimate of a static pose u (n,3) under
        forces (n,3) (`Refiner.estimate`), with the preconditioner of shift
        `ESTIMATE_SHIFT`, or `REFINED_ESTIMATE_SHIFT` where u is a refinement's output
        (``refined``; `refine_static`, or `equilibrium` with ``refine`` active): a refined
        pose's error lies where the shifted preconditioner under-reports it 7 x.

        NaN where the body has prescribed displacements: the estimate's residual is taken
        over the free DOFs with the fixed ones at zero, so it read 2.97 at full FEM's
        exact equilibrium of the twisted beam (1.2e-13 without the twist)."""
        if self.linear.prescribed is not None:
            return float("nan")
        check_forces(forces, self.mesh.n_nodes)
        check_pose(u, self.mesh.n_nodes, "the pose")
        known = self._refined_estimate
        if refined and known is not None and known[0] is u and known[1] is forces:
            return known[2]  # the retry measured this very pose (`refine_static`)
        shift = REFINED_ESTIMATE_SHIFT if refined else ESTIMATE_SHIFT
        with one_blas_thread():
            return self.static_preconditioner(shift).estimate(u, forces)

    def refine_static(
        self,
        starts: dict[str, np.ndarray],
        forces: np.ndarray,
        options: RefineOptions | int | None = None,
        on_iteration: Callable[[np.ndarray], None] | None = None,
    ) -> np.ndarray:
        """Refine a static pose toward the material's equilibrium.

        Parameters
        ----------
        starts : name -> (n,3) candidate starts (e.g. `static_starts`); the lowest-energy
            one is used (`Refiner.static`).
        forces : (n,3) external nodal forces.
        options : iterations or `RefineOptions`; default the simulator's ``refine``.
        on_iteration : called with each iterate (n,3).

        Returns
        -------
        (n,3) refined displacement, its inverted elements repaired (``repair``: a few
        iterations from a far start can leave some, as on the bunny under gravity at
        the generalization suite's 25 % level: 5 tets, 0 after the repair);
        `last_refine` says what was done, `last_repair` what the repair did.

        Where the refined pose's error estimate (``refined=True``) is above the options'
        ``retry`` (default 0.01), the next-lowest-energy start is refined too, until one
        is at most ``retry`` or every start is refined, and the pose of smallest estimate
        whose energy is not above the first refinement's is kept (`RefineInfo.retried`).
        Measured on the generalization suite's 185 cases that do not buckle, ten
        iterations a start, against the lowest-energy start alone (docs/results.md): 13
        cases closer to full FEM (the bunny under gravity at 25 % 19.8 -> 12.1 %, along
        the diagonal 20.0 -> 10.1 %, the dragon under +x at 25 % 1.6 -> 0.8 %), none
        farther, 1.18 starts refined a case on average. The energy bound changed none of
        the stable beam-shape cases at 25 % nor the bunny's; on a soft beam with one,
        two and three iterations a start it keeps poses 36 / 13 / 8.3 % off full FEM
        where the estimate alone kept 28.5 / 32.5 / 20.5 % (unrefined 11 %).
        """
        options = self.refine if options is None else RefineOptions.of(options)
        if options.active and self.linear.prescribed is not None:  # (refine_static was
            # not guarded: `solve --method auto --refine` zeroed the turned end face)
            raise ParameterError(
                "refine does not support prescribed displacements yet; run NNWarp unrefined"
                " or full FEM"
            )
        check_forces(forces, self.mesh.n_nodes)  # (an IndexError in the assembly, or "no
        for name, start in starts.items():  # start has a finite energy" for NaN forces)
            check_pose(start, self.mesh.n_nodes, f"refine start {name!r}")
        self._refined_estimate = None
        with one_blas_thread():
            u, info, repair = self._refine_from(starts, forces, options, on_iteration)
            if options.active and options.retry > 0 and len(starts) > 1:
                u, info, repair, estimate = self._retried(
                    starts, forces, options, on_iteration, u, info, repair
                )
                # kept for `static_error_estimate(u, forces, refined=True)` of this pose,
                # which every caller asks next (it was computed twice)
                self._refined_estimate = (u, forces, estimate)
        self.last_refine, self.last_repair = info, repair
        return u

    def _retried(
        self,
        starts: dict[str, np.ndarray],
        forces: np.ndarray,
        options: RefineOptions,
        on_iteration: Callable[[np.ndarray], None] | None,
        u: np.ndarray,
        info: RefineInfo,
        repair: RepairInfo | None,
    ) -> tuple[np.ndarray, RefineInfo, RepairInfo | None, float]:
        """`refine_static`'s retry (`RefineOptions.retry`) after its first refinement
        (u, info, repair): the same triple for the pose of smallest estimate, its info's
        counts and seconds summed over every start refined, ``retried`` filled, and that
        pose's estimate."""
        estimate = self.static_error_estimate(u, forces, refined=True)
        if estimate <= options.retry:
            return u, info, repair, estimate
        tried = {info.start: estimate}
        infos = [info]
        best = (estimate, u, info, repair)
        # a pose above the first's energy is never kept: after few iterations from a far
        # start the estimate can rank a worse pose first (K = 1: Phi 477 against the
        # first's 88, 28.5 % off full FEM against the unrefined 11 %)
        ceiling = self.refiner.static_energy(u, forces)
        for name in self.refiner.static_order(starts, forces):
            if name in tried:
                continue
            u, info, repair = self._refine_from({name: starts[name]}, forces, options, on_iteration)
            infos.append(info)
            tried[name] = self.static_error_estimate(u, forces, refined=True)
            if tried[name] < best[0] and self.refiner.static_energy(u, forces) <= ceiling:
                best = (tried[name], u, info, repair)
            if tried[name] <= options.retry:
                break
        estimate, u, info, repair = best
        info.iterations = sum(i.iterations for i in infos)
        info.evaluations = sum(i.evaluations for i in infos)
        info.seconds = sum(i.seconds for i in infos)
        info.retried = tried
        return u, info, repair, estimate

    def _refine_from(
        self,
        starts: dict[str, np.ndarray],
        forces: np.ndarray,
        options: RefineOptions,
        on_iteration: Callable[[np.ndarray], None] | None,
    ) -> tuple[np.ndarray, RefineInfo, RepairInfo | None]:
        """One refinement from the lowest-energy of ``starts``, repaired: (u (n,3), its
        `RefineInfo`, the repair's info or the last one when none ran)."""
        refiner = self.static_preconditioner(options.shift)
        u, info = refiner.static(starts, forces, options, on_iteration)
        repair = self.last_repair
        if self.repair is not None and self.material is not None:
            u, repair = repair_inversions(self.physics.body, u, forces, self.repair)
        return u, info, repair

    def warp(self, a: np.ndarray) -> np.ndarray:
        """(n,3) warped displacement for a linear displacement a (n,3)."""
        return self._warp(a, None)

    def warp_under(self, a: np.ndarray, forces: np.ndarray) -> np.ndarray:
        """`warp` of a step's new linear pose a (n,3) under its validated forces (n,3):
        the fused warp also rotates the forces back at a, in its pass over the nodes,
        which is the rotation the dynamics fix's load turn and the next step under the
        same forces ask `_rotate_forces` for (cached; beam: 10-30 us a frame). It does
        so where that rotation will be asked for: under the load turn, or a load that
        was the same in the last two rotations (not the substructured inner step, whose
        frame forces change every step)."""
        fix = self.dynamics_fix
        wanted = (fix is not None and fix.turns_load) or self._steady_load
        return self._warp(a, forces if self.per_node is not None and wanted else None)

    def _warp(self, a: np.ndarray, forces: np.ndarray | None) -> np.ndarray:
        guard = self.guard
        if self.per_node is not None:
            out = self.per_node(
                a, self.static.array, guard.coverage, guard.clamp_range is not None, forces
            )
            u, w, flags = out[:3]
            self._curl_cache = (_keyable(a), w)
            if forces is not None:
                rotated = out[3]
                rotated.flags.writeable = False
                self._rotated_cache = (_keyable(a), np.array(forces), rotated)
            outside = guard.record_flags(flags, ignore=self.anchors)
        else:
            w = self.frame.curl(a)
            self._curl_cache = (_keyable(a), w)
            x, Q = self.frame.inputs(a, self.static, w)
            y = self.frame.correction(self.net, x, guard.clamp_range, self.net_dtype)
            outside = guard.record_flags(guard.flags(x), ignore=self.anchors)
            u = self.frame.warp(Q, a, y)
        self.extrapolated = int(np.count_nonzero(outside))
        u = guard.apply_fallback(u, a, w, outside)
        # the fixed DOFs (anchors' and partial ones) keep the linear state's values: zero,
        # or a prescribed motion's
        fixed = self.linear.assembler.fixed_dofs
        u.reshape(-1)[fixed] = a.reshape(-1)[fixed]
        return u

    def equilibrium(self, forces: np.ndarray) -> tuple[np.ndarray, bool]:
        """(n,3) NNWarp's static pose (`quasi_static`, refined by ``refine``) and whether
        its fixed point converged."""
        u, _, info = self.quasi_static(forces)
        return u, bool(info["converged"])

    def quasi_static(
        self,
        forces: np.ndarray,
        a0: np.ndarray | None = None,
        iterations: int = 300,
        tol: float = 1e-9,
        refine: RefineOptions | int | None = None,
    ) -> tuple[np.ndarray, np.ndarray, dict]:
        """Static NNWarp pose: the fixed point a = K^-1 R(a)^T f (`rotated_fixed_point`),
        then the warp, its inverted elements repaired (``repair``); optionally refined
        toward the material's static equilibrium.

        Parameters
        ----------
        forces, a0, iterations, tol : the fixed point's, as in `rotated_fixed_point`.
        refine : quasi-Newton iterations after the warp (int or `RefineOptions`; default
            the simulator's ``refine``), started from the lowest-energy of the warped
            pose, the force-rotated linear pose a and the linear pose K^-1 f
            (`STATIC_STARTS`).

        Returns
        -------
        u : (n,3) warped (and refined) displacement.
        a : (n,3) the linear displacement it warps.
        info : {"iterations", "residual", "omega", "converged", "rejected" (moves the
            safeguard did not take)}, "repair" (the
            `RepairInfo`) when repaired, "refine" (the `RefineInfo`) when refined.
        """
        f = check_forces(forces, self.mesh.n_nodes)
        with one_blas_thread():  # solves between compiled passes (`nnwarp.sim.threads`)
            return self._quasi_static(f, a0, iterations, tol, refine)

    def _quasi_static(
        self,
        f: np.ndarray,
        a0: np.ndarray | None,
        iterations: int,
        tol: float,
        refine: RefineOptions | int | None,
    ) -> tuple[np.ndarray, np.ndarray, dict]:
        """`quasi_static` under checked forces f (n,3)."""
        a, info = self.rotated_fixed_point(f, a0, iterations, tol)
        u = self.warp(a)
        if self.repair is not None and self.material is not None:
            u, self.last_repair = repair_inversions(self.physics.body, u, f, self.repair)
            info["repair"] = self.last_repair
        options = self.refine if refine is None else RefineOptions.of(refine)
        if options.active:
            u = self.refine_static(self.static_starts(f, a, u), f, options)
            info["refine"] = self.last_refine
        return u, a, info

    def static_starts(
        self, forces: np.ndarray, a: np.ndarray | None = None, u: np.ndarray | None = None
    ) -> dict[str, np.ndarray]:
        """The starts of a static refinement (`STATIC_STARTS`): name -> (n,3) pose, the
        warped pose u (when given), the force-rotated linear pose a (the fixed point of
        `rotated_fixed_point`, solved here when not given) and the linear pose K^-1 f."""
        f = check_forces(forces, self.mesh.n_nodes)
        if a is None:
            a, _ = self.rotated_fixed_point(f)
        a = check_pose(a, self.mesh.n_nodes, "the rotated start a")  # (kept as given)
        out = {} if u is None else {"nnwarp": check_pose(u, self.mesh.n_nodes, "the pose u")}
        return {**out, "rotated": a, "linear": self.linear.static_solve(f)}

    def rotated_fixed_point(
        self,
        forces: np.ndarray,
        a0: np.ndarray | None = None,
        iterations: int = 300,
        tol: float = 1e-9,
    ) -> tuple[np.ndarray, dict]:
        """The linear displacement of static NNWarp: the fixed point a = K^-1 R(a)^T f
        of Eq. 6's force rotation (the "rotated" baseline's pose).

        The iteration is under-relaxed, a <- a + omega (K^-1 R(a)^T f - a), with omega
        halved (down to 1/32) whenever a step fails to shrink by 10%: the plain
        iteration (omega = 1) falls into a period-2 oscillation at large loads. It is
        also safeguarded: a move after which the fixed-point step K^-1 R(a)^T f - a
        would be more than `FIXED_POINT_GROWTH` times longer is not taken, omega is
        halved (down to 1/1024) and the move retried from the same a. Without it a
        body pulled away from its anchors could be thrown off the branch connected to
        rest in the first steps, to a spurious fixed point whose rotations exceed 2 pi
        (the twisted beam pulled along -x at the suite's 25 % level: |a| 14.8 x the
        linear pose's, 1,120 % off full FEM; safeguarded 24.5 %, linear 24.7 %).

        Parameters
        ----------
        forces : (n,3) applied nodal forces.
        a0 : (n,3) start (e.g. the pose at a smaller load); default rest.
        iterations : most iterations.
        tol : stop when the relative step is below tol; ``converged`` where the last one
            is at most ``max(tol, FIXED_POINT_FLOOR)``.

        Returns
        -------
        a : (n,3) the fixed point.
        info : {"iterations", "residual", "omega", "converged", "rejected" (moves the
            safeguard did not take)}.
        """
        f = check_forces(forces, self.mesh.n_nodes)
        a = np.zeros_like(f) if a0 is None else np.array(a0, dtype=np.float64)

        def fixed_point_step(a: np.ndarray) -> np.ndarray:
            return self.linear.static_solve(self._rotate_forces(a, f)) - a

        with one_blas_thread():  # solves between compiled passes (`nnwarp.sim.threads`)
            return safeguarded_fixed_point(fixed_point_step, a, iterations, tol)


def safeguarded_fixed_point(
    fixed_point_step: Callable[[np.ndarray], np.ndarray],
    a: np.ndarray,
    iterations: int = 300,
    tol: float = 1e-9,
) -> tuple[np.ndarray, dict]:
    """The under-relaxed, safeguarded iteration of `NNWarpSimulator.rotated_fixed_point`
    (see there), for any fixed-point step a -> K^-1 R(a)^T f - a (n,3) -> (n,3), from a
    (n,3); also the training poses' (`nnwarp.data.poses.fixed_point_pose`).

    Returns
    -------
    a : (n,3) the fixed point.
    info : {"iterations", "residual", "omega", "converged", "rejected"}.
    """
    omega, previous, change, done, rejected = 1.0, np.inf, np.inf, 0, 0
    step = fixed_point_step(a)
    for _ in range(iterations):
        done += 1
        change = float(np.linalg.norm(step)) / max(float(np.linalg.norm(a + step)), 1e-300)
        if change > 0.9 * previous and omega > 1.0 / 32:
            omega *= 0.5
        previous = change
        if change <= tol:
            a = a + omega * step
            break
        length = FIXED_POINT_GROWTH * float(np.linalg.norm(step))
        while True:  # the safeguard
            trial = a + omega * step
            next_step = fixed_point_step(trial)
            if float(np.linalg.norm(next_step)) <= length or omega <= 1.0 / 1024:
                break
            omega *= 0.5
            rejected += 1
        a, step = trial, next_step
    info = {
        "iterations": done,
        "residual": change,
        "omega": omega,
        "converged": change <= max(tol, FIXED_POINT_FLOOR),
        "rejected": rejected,
    }
    return a, info


NET_DTYPES = {"float32": np.float32, "float64": np.float64}
"""`nnwarp.sim.simulator.BuildOptions.net_dtype` names."""


def net_dtype(options: BuildOptions) -> type:
    """The numpy type of ``options.net_dtype``; `ParameterError` on another name."""
    if options.net_dtype not in NET_DTYPES:
        raise ParameterError(
            f"net_dtype must be one of {', '.join(NET_DTYPES)}, got {options.net_dtype!r}"
        )
    return NET_DTYPES[options.net_dtype]


def build(setup: Setup, options: BuildOptions) -> NNWarpSimulator:
    """The "nnwarp" method of `nnwarp.sim.registry`: NNWarp with ``options.net``
    (default the shipped net of the body's material), refined by ``options.refine``; a
    net trained for another material than the body's is warned."""
    # (a net trained for another material is warned by the constructor)
    return _build(setup, options, options.net, options.refine, options.repair)


def build_rotated(setup: Setup, options: BuildOptions) -> NNWarpSimulator:
    """The "rotated" method of `nnwarp.sim.registry`: NNWarp's force-rotated linear step
    (Eq. 6) with a zero net, what the net's correction is added to."""
    net = options.net if options.net is not None else load_shipped_net(setup.body.material)
    return _build(setup, options, net.zeroed(), 0, repair=False)  # the bare baseline


def _build(
    setup: Setup, options: BuildOptions, net: MLP | None, refine: int, repair: bool = True
) -> NNWarpSimulator:
    dtype = net_dtype(options)
    body = setup.body
    return NNWarpSimulator(
        setup.mesh,
        setup.anchors,
        net if net is not None else load_shipped_net(body.material),
        **setup.linear_model(options.backend),
        factor_dtype=options.solve_dtype,
        field=setup.feature_field(),
        net_dtype=dtype,
        refine=refine,
        material=body.constitutive(),
        damping=setup.stepping.damping,
        repair=repair,
        factorize=not options.static,
    )
