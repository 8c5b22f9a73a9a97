"""Stepping any simulator for a number of frames, with blow-up detection and recording.

`run_simulation` is the one loop that steps a simulator (`nnwarp.sim.simulator.Simulator`:
every method of `nnwarp.sim.registry`) for every driver: scenes, `nnwarp compare`,
`nnwarp bench`, the demo. It steps under the BLAS thread count the simulator is fastest
with (`nnwarp.sim.threads`), times each step (and nothing else), calls an optional
``after_step`` hook (the physics check, a refinement, extra output), and after each step
checks the new state and stops with `SimulationError` when

- a displacement or velocity is not finite (NaN or infinity), or
- the kinetic energy exceeds ``energy_growth`` times the energy the body can hold: its
  initial kinetic plus potential energy (where the simulator reports them) plus the
  work the external forces have done, accumulated as ``sum_k |f_k . (u_{k+1} - u_k)|``.
  A passive, damped body never has more kinetic energy than that budget, so crossing it
  by orders of magnitude is an instability (e.g. an explicit integrator past its time
  step limit), not physics, or
- a node's displacement exceeds ``displacement_limit`` (default 10) times the model's
  size, the diagonal of its rest bounding box: a load far too large for the model (a
  linear or warped method then answers with huge, finite displacements at low kinetic
  energy, which the energy bound does not see). Bodies meant to travel far (free flight)
  pass ``displacement_limit=None``.

`BlowUpGuard` holds these checks.

Frames are written through a `FrameWriter` as they are computed; the frame that failed
is not written, and the PVD index always lists the frames written so far, also when the
run is interrupted (Ctrl-C) or fails.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nnwarp import compiled
from nnwarp.errors import ParameterError, SimulationError
from nnwarp.sim.recording import FrameWriter
from nnwarp.sim.simulator import Simulator
from nnwarp.sim.state import State
from nnwarp.sim.threads import step_threads

__all__ = ["AfterStep", "BlowUpGuard", "RunResult", "run_simulation"]

ForcesFn = Callable[[int, State], np.ndarray]
"""Forces of frame k: ``forces(k, state) -> (n,3)``, state the one before the step. Both
integrators balance the forces at the step's end, so a load that changes in time is
taken at ``state.time + dt`` (the step's end), not ``state.time``: a load one step late
keeps implicit Euler first order but makes Newmark first order too (a sine load on the
beam: 5.4e-3 against 2.0e-4 at 400 steps)."""

AfterStep = Callable[[int, State, State, np.ndarray], State | None]
"""``after_step(k, before, new, forces)``, called after frame k's step passed the checks:
may return a state that replaces ``new`` (e.g. a refined one), or None; may raise
`SimulationError` to end the run."""


@dataclass
class RunResult:
    """Outcome of `run_simulation`.

    Attributes
    ----------
    state : the state after the last frame.
    frames : number of frames computed.
    kinetic_energy : (frames,) kinetic energy after each frame.
    energy_budget : the bound's reference (initial energy plus external work) at the end.
    written : paths of the frames written (empty without a writer).
    seconds : (frames,) wall time of each ``sim.step`` call alone.
    """

    state: State
    frames: int
    kinetic_energy: np.ndarray
    energy_budget: float
    written: list[Path] = field(default_factory=list)
    seconds: np.ndarray = field(default_factory=lambda: np.zeros(0))


def _kinetic_energy(sim: object, state: State) -> float:
    """The simulator's own kinetic energy, or 0.5 |v|^2 (unit masses) if it has none."""
    fn = getattr(sim, "kinetic_energy", None)
    if fn is not None:
        return float(fn(state))
    return 0.5 * float(np.sum(np.square(state.v)))


def _potential_energy(sim: object, state: State) -> float:
    fn = getattr(sim, "potential_energy", None)
    return abs(float(fn(state))) if fn is not None else 0.0


def _frame_sums(
    u: np.ndarray, v: np.ndarray, u0: np.ndarray, f: np.ndarray, work: bool
) -> tuple[bool, float, int, float]:
    """One pass over a frame's (n,k) u, v, previous u0 and forces f: (whether u and v
    are finite, the largest |u_i|^2, its first node, f . (u - u0) if ``work`` else 0).
    ``x * 0`` is 0 for a finite x and NaN otherwise, so the finiteness test is a sum
    that vectorizes; the guard's numpy checks took 110-140 us a frame on the beam (a
    quarter of its step) and 0.7-0.8 ms on the dragon, most of it the row norms."""
    n, k = u.shape
    poison = 0.0
    worst = -1.0
    node = 0
    w = 0.0
    for i in range(n):
        s = 0.0
        for c in range(k):
            x = u[i, c]
            poison += x * 0.0 + v[i, c] * 0.0
            s += x * x
            if work:
                w += f[i, c] * (x - u0[i, c])
        if s > worst:
            worst = s
            node = i
    return poison == 0.0, worst, node, w


_frame_sums_compiled = (
    compiled.jit(cache=True, nogil=True)(_frame_sums) if compiled.available() else None
)


def _first_bad(a: np.ndarray) -> int:
    """Index of the first node (row) of a (n,3) array with a non-finite entry."""
    return int(np.flatnonzero(~np.isfinite(np.asarray(a).reshape(len(a), -1)).all(axis=1))[0])


def _sync_index(writer: FrameWriter) -> None:
    """Rewrite the PVD from the writer's entries, so it lists every frame written.

    An interrupt between a frame's VTU and its PVD update would otherwise leave the
    last written frame out of the index.
    """
    try:
        writer._write_pvd()  # the writer's own (atomic) index writer
    except OSError:  # pragma: no cover - keep the original error, not this one
        pass


class BlowUpGuard:
    """The checks `run_simulation` makes after every step (see the module docstring).

    Parameters
    ----------
    sim : the simulator; its ``kinetic_energy`` / ``potential_energy`` are used where it
        has them, and its ``mesh`` for the model's size.
    state : the initial state.
    energy_growth : stop when the kinetic energy exceeds this multiple of the energy
        budget; > 1, or None to leave the energy unchecked.
    displacement_limit : stop when a node's |u| exceeds this multiple of ``size``; > 0,
        or None for no limit.
    size : the model's size; default the diagonal of the rest bounding box of
        ``sim.mesh`` (without a mesh, no displacement limit).

    Attributes
    ----------
    budget : the energy bound's reference so far (initial energy plus external work).
    dragged : the largest kinetic energy of the body moving at a prescribed motion's
        speed so far (every velocity component at its fastest DOF's; the speed is the
        larger of the motion's rate and its increment over the step), added to the
        budget's reference: a motion's work through its reactions is not counted.
    """

    def __init__(
        self,
        sim: object,
        state: State,
        energy_growth: float | None = 1e3,
        displacement_limit: float | None = 10.0,
        size: float | None = None,
    ) -> None:
        if energy_growth is not None and not (math.isfinite(energy_growth) and energy_growth > 1):
            raise ParameterError(f"energy_growth must be a finite number > 1, got {energy_growth}")
        if displacement_limit is not None and not (
            math.isfinite(displacement_limit) and displacement_limit > 0
        ):
            raise ParameterError(
                f"displacement_limit must be a finite number > 0, got {displacement_limit}"
            )
        if size is not None and (
            isinstance(size, bool)
            or not isinstance(size, int | float | np.integer | np.floating)
            or not (math.isfinite(size) and size > 0)
        ):  # NaN turned the displacement limit off, a negative size made it negative
            raise ParameterError(f"size must be a finite number > 0, got {size!r}")
        mesh = getattr(sim, "mesh", None)
        if size is None and mesh is not None:
            X = np.asarray(mesh.X)
            size = float(np.linalg.norm(X.max(axis=0) - X.min(axis=0)))
        self.sim = sim
        self.energy_growth = energy_growth
        self.max_u = (
            None if displacement_limit is None or size is None else displacement_limit * size
        )
        self.displacement_limit = displacement_limit
        self.size = size
        self.budget = _kinetic_energy(sim, state) + _potential_energy(sim, state)
        # a prescribed motion's work (through its reactions) is not in the budget: the
        # body dragged at the motion's fastest speed so far stands for it (a twist with
        # no load had a budget of 0 and was stopped at frame 0 as unstable)
        motion = getattr(getattr(sim, "linear", sim), "prescribed", None)
        self._motion = motion if motion is not None and len(motion) else None
        self.dragged = 0.0
        self._drag_per_speed2 = 0.0  # the kinetic energy at a unit speed in every component
        if self._motion is not None:
            unit = State(state.u, np.ones(np.shape(state.v)), state.acc, state.time, state.aux)
            self._drag_per_speed2 = _kinetic_energy(sim, unit)

    def check(self, k: int, before: State, forces: np.ndarray, new: State) -> float:
        """Check frame k's new state; return its kinetic energy.

        Parameters
        ----------
        k : 0-based frame index (named in errors).
        before : the state the step started from.
        forces : (n,3) the step's external nodal forces.
        new : the state after the step.

        Raises
        ------
        SimulationError
            If the new state is not finite, its kinetic energy runs away, or a node's
            displacement passes the limit; the message names the node and the time.
        """
        internal = getattr(self.sim, "internal_work", None)  # loads it applies itself
        if internal is not None:
            self.budget += abs(float(internal(before, new)))
        if self._motion is not None:  # the step's own increment too: a motion done within
            # one step (ramp 0, the default, or ramp <= dt) has zero rates at the step's end
            speed = float(np.abs(self._motion.rates(new.time)[0]).max())
            if new.time > before.time:
                shift = self._motion.values(new.time) - self._motion.values(before.time)
                speed = max(speed, float(np.abs(shift).max()) / (new.time - before.time))
            self.dragged = max(self.dragged, speed**2 * self._drag_per_speed2)
        fast = self._sums(before, forces, new)
        if fast is not None and fast[0]:  # finite: the limit and the work from the pass
            _, worst, node, work = fast
            if self.max_u is not None and worst > self.max_u**2:
                self._too_far(k, new, node)
            if forces.shape == new.u.shape:
                self.budget += abs(work)
            return self._energy_check(k, new)
        for what, a in (("displacement", new.u), ("velocity", new.v)):
            if not np.all(np.isfinite(a)):
                node = _first_bad(a)
                raise SimulationError(
                    f"{what} of node {node} is not finite ({np.asarray(a)[node].tolist()});"
                    f" the simulation blew up at t = {new.time:.6g}",
                    frame=k,
                )
        if self.max_u is not None:
            norms = np.linalg.norm(np.asarray(new.u).reshape(len(new.u), -1), axis=1)
            node = int(np.argmax(norms))
            if norms[node] > self.max_u:
                self._too_far(k, new, node)
        if forces.shape == new.u.shape:
            self.budget += abs(float(np.sum(forces * (new.u - before.u))))
        return self._energy_check(k, new)

    @staticmethod
    def _sums(before: State, forces: np.ndarray, new: State) -> tuple | None:
        """`_frame_sums` compiled, for float64 (n,k) states (else None: numpy's checks)."""
        u, v, u0 = new.u, new.v, before.u
        if _frame_sums_compiled is None or not all(
            isinstance(x, np.ndarray) and x.dtype == np.float64 and x.ndim == 2 for x in (u, v, u0)
        ):
            return None
        if not (u.shape == v.shape == u0.shape):
            return None
        work = isinstance(forces, np.ndarray) and forces.shape == u.shape
        if work and forces.dtype != np.float64:
            return None
        return _frame_sums_compiled(u, v, u0, forces if work else u, work)

    def _too_far(self, k: int, new: State, node: int) -> None:
        """Raise the displacement-limit error for node ``node`` of frame k."""
        norm = float(np.linalg.norm(np.asarray(new.u)[node]))
        raise SimulationError(
            f"displacement of node {node} is {norm:.6g}, more than"
            f" {self.displacement_limit:g} x the model's size {self.size:.6g}"
            f" (bounding-box diagonal) at t = {new.time:.6g}; the simulation blew"
            " up (load far too large for the method?)",
            frame=k,
        )

    def _energy_check(self, k: int, new: State) -> float:
        """Frame k's kinetic energy, checked finite and against the energy budget."""
        ke = _kinetic_energy(self.sim, new)
        if not math.isfinite(ke):
            raise SimulationError(
                f"kinetic energy is not finite ({ke}) at t = {new.time:.6g}", frame=k
            )
        tiny = np.finfo(np.float64).tiny
        budget = self.budget + self.dragged
        if self.energy_growth is not None and ke > self.energy_growth * max(budget, tiny):
            what = "initial energy + external work"
            if self._motion is not None:
                what += " + the body moved at the prescribed motion's speed"
            raise SimulationError(
                f"kinetic energy {ke:.6e} exceeds {self.energy_growth:g} x the energy budget"
                f" {budget:.6e} ({what}) at t = {new.time:.6g};"
                " the simulation is unstable (time step too large?)",
                frame=k,
            )
        return ke


def start_state(sim: Simulator, forces: np.ndarray | Callable[[State], np.ndarray]) -> State:
    """``sim.init_state()``, at rest, with Newmark's consistent start where the simulator
    gives one (``with_consistent_acceleration``: linear, co-rotational, full FEM and the
    warped simulators' linear model): acc = M^-1 (f - f_int - C v) under the first
    frame's forces (n,3) (or ``forces(rest)``, called only then), not 0. Newmark keeps an
    error of a0 for good (its trapezoidal rule has no decay): full FEM's beam under
    gravity started from a0 = 0 at dt = 0.01 was 1.6 % off the consistent start at 0.5 s
    (0.41 % at dt = 0.0025, first order in dt). Implicit Euler does not use a0; its start
    is unchanged."""
    state = sim.init_state()
    integrator = getattr(sim, "integrator", None) or getattr(
        getattr(sim, "linear", None), "integrator", None
    )
    consistent = getattr(sim, "with_consistent_acceleration", None)
    if getattr(integrator, "name", None) != "newmark" or consistent is None:
        return state
    return consistent(state, forces(state) if callable(forces) else forces)


def run_simulation(
    sim: Simulator,
    forces: np.ndarray | ForcesFn,
    frames: int,
    writer: FrameWriter | None = None,
    energy_growth: float | None = 1e3,
    state: State | None = None,
    displacement_limit: float | None = 10.0,
    after_step: AfterStep | None = None,
    size: float | None = None,
    until: Callable[[int, State, State], bool] | None = None,
) -> RunResult:
    """Step a simulator for ``frames`` frames, checking every state, optionally recording.

    Parameters
    ----------
    sim : the simulator.
    forces : (n,3) nodal forces applied at every frame, or a callable
        ``forces(k, state)`` returning frame k's (n,3) forces, those at the step's end
        ``state.time + dt`` (`ForcesFn`).
    frames : number of steps, >= 0.
    writer : if given, each frame's displacement is written through it (a VTU per frame
        and the PVD index).
    energy_growth : stop when the kinetic energy exceeds this multiple of the energy
        budget (see the module docstring); > 1, or None to check finiteness only.
    state : initial state; default ``sim.init_state()`` (`start_state`: under Newmark with
        its consistent acceleration).
    displacement_limit : stop when a node's displacement exceeds this multiple of the
        model's size (the diagonal of ``sim.mesh``'s rest bounding box); > 0, or None
        for no limit (e.g. free flight).
    after_step : hook called after each checked step (`AfterStep`), outside the timing.
    size : the model's size for the displacement limit; default from ``sim.mesh``.
    until : ``until(k, before, new)``: stop after frame k when it returns True (e.g. a
        settled body); ``frames`` is then the most frames.

    Returns
    -------
    RunResult with the final state and the per-frame kinetic energy.

    Raises
    ------
    SimulationError
        When a state is not finite, the kinetic energy runs away or a displacement
        passes the limit; ``frame`` is the 0-based index of the failed frame, which is
        not written. Frames before it are kept and listed in the PVD.
    ParameterError
        On ``frames < 0``, ``energy_growth <= 1``, ``displacement_limit <= 0``,
        ``size <= 0``, or a ``sim`` or ``state`` of the wrong type.
    """
    if isinstance(frames, bool) or not (isinstance(frames, int | np.integer) and frames >= 0):
        raise ParameterError(f"frames must be an integer >= 0, got {frames!r}")
    if not (hasattr(sim, "step") and hasattr(sim, "init_state")):
        raise ParameterError(
            f"sim must be a simulator (nnwarp.sim.registry.build), got {type(sim).__name__}"
        )
    if state is None:  # (a callable's frame-0 forces are asked once more, under Newmark)
        state = start_state(sim, (lambda rest: forces(0, rest)) if callable(forces) else forces)
    elif not isinstance(state, State):  # an (n,3) array failed on "no attribute 'v'"
        raise ParameterError(
            f"state must be a State (sim.init_state() or a step's), got {type(state).__name__}"
        )
    guard = BlowUpGuard(sim, state, energy_growth, displacement_limit, size)
    forces_of: ForcesFn = forces if callable(forces) else (lambda k, s, f=forces: f)
    energies: list[float] = []
    seconds: list[float] = []
    written: list[Path] = []
    try:
        with step_threads(sim):  # the BLAS threads its step is fastest with
            for k in range(int(frames)):
                f = np.asarray(forces_of(k, state), dtype=np.float64)
                t0 = time.perf_counter()
                new = sim.step(state, f)
                seconds.append(time.perf_counter() - t0)
                energies.append(guard.check(k, state, f, new))
                if after_step is not None:
                    replaced = after_step(k, state, new, f)
                    new = new if replaced is None else replaced
                done = until is not None and until(k, state, new)
                state = new
                if writer is not None:
                    written.append(writer.write(state.time, state.u))
                if done:
                    break
    except BaseException:
        # Failure or Ctrl-C: keep what was written, and an index that lists all of it.
        if writer is not None and writer.entries:
            _sync_index(writer)
        raise
    return RunResult(
        state, len(energies), np.asarray(energies), guard.budget, written, np.asarray(seconds)
    )
