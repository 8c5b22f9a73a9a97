"""Any anchored-body simulator with contact: `ContactSimulator` wraps it.

The wrapped simulator steps as before (NNWarp and linear keep their one pre-factorized
matrix: contact never changes it), then the nodes that ended inside a collider are
pushed out by contact forces through the step's compliance, with Coulomb friction, so
the whole body answers them (`nnwarp.contact.compliance`, the default: the step's own
factor for linear, NNWarp and the warping baselines; for full FEM and co-rotational,
whose step matrix changes, the factor of their last step); ``response="projection"``
moves only those nodes (`nnwarp.contact.response.ContactResponse`). The state is then
made consistent with the corrected positions:

- linear, full FEM and every method whose state is (u, v, acc): u += delta; the contact
  nodes' moved components take backward differences from the step's start to the
  corrected u, v = (u1 - u0) / dt and acc = (v1 - v0) / dt (implicit Euler's own
  update), under every integrator, so a resting node has zero normal velocity (a
  component the correction leaves, a held one among them, keeps the step's own); the
  other nodes take the integrator's update of their corrected u. A
  contact is inelastic: Newmark's own update, v1 = 2 (u1 - u0) / dt - v0, gives a node
  held on a surface (u1 = u0) the velocity -v0, a two-step oscillation its trapezoidal
  rule never damps (a beam's NNWarp on a floor kept 0.6 J of it after 4 s, against
  4e-9 J under implicit Euler);
- NNWarp and the warping baselines (a linear state in ``aux`` warped into ``u``): the
  shown pose u gets delta, and so does the linear displacement a ("u_linear") it warps
  (the warp is the identity plus a small correction, so a node moved by delta in a moves
  by ~delta in u); the linear velocity and acceleration of the moved nodes follow from
  the same backward differences of a, and ``v``, ``acc`` the integrator's update of the
  warped pose
  (`nnwarp.sim.warped_dynamics.WarpedDynamics.warped_rates`).

Full FEM runs through the same wrapper, hence the same contact model, so a settled
NNWarp pose can be weighed against it.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from nnwarp.contact.colliders import Collider, as_colliders, first_inside
from nnwarp.contact.compliance import CompliantResponse
from nnwarp.contact.response import ContactReport, ContactResponse
from nnwarp.errors import ParameterError
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.sim.integrators import Integrator
from nnwarp.sim.linear import Dynamics, LinearSimulator
from nnwarp.sim.reduced import ReducedNNWarpSimulator
from nnwarp.sim.simulator import Simulator, built_in
from nnwarp.sim.state import State
from nnwarp.solvers.cholesky import Cholesky

__all__ = [
    "RESPONSES",
    "ContactSimulator",
    "contact_integrator",
    "contact_nodes",
    "contact_response",
    "corrected_state",
    "held_components",
    "StepSolve",
    "step_solve",
]

RESPONSES = ("compliance", "projection")
"""How `ContactSimulator` corrects a step: by contact forces through the step's
compliance (`nnwarp.contact.compliance`, the default), or by moving only the contact
nodes (`nnwarp.contact.response`, the body's rest left as the step put it; kept to
measure against)."""


def _body(sim: Simulator) -> Any:
    body = getattr(getattr(sim, "linear", sim), "body", None)
    if body is None:
        raise ParameterError(f"contact needs an anchored-body simulator, got {type(sim).__name__}")
    return body


def _driven_nodes(sim: Simulator) -> np.ndarray:
    """(p,) the nodes some of whose components a prescribed motion moves."""
    prescribed = getattr(getattr(sim, "linear", sim), "prescribed", None)
    if prescribed is None:
        return np.zeros(0, dtype=np.int64)
    return np.unique(np.asarray(prescribed.dofs, dtype=np.int64) // 3)


def contact_nodes(sim: Simulator) -> np.ndarray:
    """(k,) the boundary nodes of the simulator's mesh that are not held still: free in
    x, y and z, held in some components only (a roller, a symmetry plane: those sank
    through a floor when they were left out, 2 cm in 12 frames on a beam), or moved by a
    prescribed motion in all three (they cannot be pushed, but a motion that drives one
    into a collider is then reported, `ContactReport.remaining`, as one held in some
    components is; it went 0.6 m into a floor unsaid)."""
    mesh = sim.mesh
    anchored = np.zeros(mesh.n_nodes, dtype=bool)
    anchored[np.asarray(_body(sim).anchors, dtype=np.int64)] = True
    anchored[_driven_nodes(sim)] = False
    nodes = np.asarray(mesh.boundary_nodes, dtype=np.int64)
    return nodes[~anchored[nodes]]


def contact_integrator(sim: Simulator, name: str = "") -> Integrator:
    """The integrator of a simulator that contact can step (its dt and kinematics), or a
    `ParameterError` (prefixed ``name: ``) for one without, and for a modal-reduced one:
    its steps start from the modal coordinates in its state, which a contact correction
    of a few nodes does not reach (a beam sank 1.6 m through a floor)."""
    where = f"{name}: " if name else ""
    integrator = getattr(getattr(sim, "linear", sim), "integrator", None)
    if not hasattr(integrator, "update"):
        raise ParameterError(f"{where}contact cannot step {type(sim).__name__}: no integrator")
    if isinstance(sim, ReducedNNWarpSimulator):
        raise ParameterError(
            f"{where}contact cannot step a modal-reduced simulator (ReducedNNWarpSimulator):"
            " its steps start from modal coordinates, which a contact correction of a few"
            " nodes does not reach; use the full-space NNWarpSimulator"
        )
    return integrator


def held_components(sim: Simulator, nodes: np.ndarray) -> np.ndarray:
    """(k,3) bool: the components of nodes (k,) that the body's constraints hold
    (``partial_dofs``, and all three of an anchored node), which a contact correction
    leaves alone."""
    body = _body(sim)
    held = np.zeros((sim.mesh.n_nodes, 3), dtype=bool)
    held.reshape(-1)[np.asarray(body.partial_dofs, dtype=np.int64)] = True
    held[np.asarray(body.anchors, dtype=np.int64)] = True
    return held[np.asarray(nodes, dtype=np.int64)]


@dataclass(frozen=True)
class StepSolve:
    """The solve with a simulator's step matrix that contact forces go through.

    Attributes
    ----------
    solve : x = A^-1 b for b of shape (f,) or (f,m).
    free_dofs : (f,) the global DOFs ``3 * node + component`` that A is over.
    at : for a step matrix that changes from step to step, ``at(u)`` tells it the
        step's end displacement u (n,3) before a correction (the compliance is then
        formed again); None for a constant one.
    """

    solve: Callable[[np.ndarray], np.ndarray]
    free_dofs: np.ndarray
    at: Callable[[np.ndarray], None] | None = None


def step_solve(sim: Simulator) -> StepSolve | None:
    """The solve with a simulator's step matrix (`nnwarp.contact.compliance`):

    - linear, NNWarp and the warping baselines (``sim.linear``): the step's own constant
      factor of A = c_M M + c_C C + K0;
    - full FEM: the Hessian of the step's incremental potential at the step's end pose,
      c_M M + c_C C + K(u1) (element Hessians projected as its Newton's), refactored on
      the first correction of a step (its Newton keeps a lagged factor, the rest
      matrix's on a small load, which put a resting cube 0.6 % off its nonlinear
      equilibrium);
    - co-rotational: the factor its step used (``sim.factor``, its rotated stiffness);
    - None for a simulator with neither.
    """
    dynamics = getattr(sim, "linear", sim)
    if isinstance(dynamics, LinearSimulator):
        return StepSolve(dynamics.factor.solve, dynamics.assembler.free_dofs)
    if not isinstance(dynamics, Dynamics):
        return None
    held: dict[str, Any] = {}  # "u": the pose to factor at, "factor": its factor

    def rest_or(factor: Cholesky | None) -> Cholesky:
        if factor is not None:
            return factor
        if "rest" not in held:
            held["rest"] = Cholesky((dynamics.inertia_matrix() + dynamics.K0).tocsc())
        return held["rest"]

    if not hasattr(dynamics, "newton"):  # its step's own factor (co-rotational)
        return StepSolve(
            lambda b: rest_or(getattr(dynamics, "factor", None)).solve(b),
            dynamics.assembler.free_dofs,
            lambda u: None,  # nothing to tell it, but its factor changes every step
        )

    def at(u: np.ndarray) -> None:
        held["u"] = u

    def solve(b: np.ndarray) -> np.ndarray:
        u = held.pop("u", None)
        if u is not None:  # a new step: its Hessian at the end pose
            K = dynamics.body.stiffness(u, project=True)
            A = dynamics.assembler.linear_combination([(1.0, dynamics.inertia_matrix()), (1.0, K)])
            if "factor" in held:
                held["factor"].refactor(A.tocsc())
            else:
                held["factor"] = Cholesky(A.tocsc())
        return rest_or(held.get("factor")).solve(b)

    return StepSolve(solve, dynamics.assembler.free_dofs, at)


def contact_response(
    sim: Simulator, projection: ContactResponse, response: str = "compliance"
) -> ContactResponse | CompliantResponse:
    """The correction of a simulator's steps against static colliders: through the
    step's compliance (`nnwarp.contact.compliance`) where ``response`` is "compliance"
    and the simulator has a step matrix (`step_solve`), otherwise the node
    ``projection`` itself (both have ``correct(x1, slide)``)."""
    if response not in RESPONSES:
        raise ParameterError(f"response must be one of {RESPONSES}, got {response!r}")
    solve = step_solve(sim) if response == "compliance" else None
    if solve is None:
        return projection
    X = np.asarray(sim.mesh.X, dtype=np.float64)
    size = float(np.linalg.norm(X.max(axis=0) - X.min(axis=0)))
    return CompliantResponse(
        projection, solve.solve, solve.free_dofs, sim.mesh.n_nodes, size, solve.at
    )


def _checked_nodes(nodes: object, mesh: TetMesh) -> np.ndarray:
    """(k,) int64 node indices of ``mesh`` from ``nodes``; ParameterError naming the
    first bad one otherwise (a negative index is refused, not counted from the end)."""
    what = "nodes: the contact nodes must be a 1-D list of integer node indices"
    try:
        ids = np.asarray(nodes)
    except (TypeError, ValueError):
        raise ParameterError(what) from None
    if ids.ndim != 1 or (ids.size and ids.dtype.kind not in "iu"):
        raise ParameterError(f"{what}, got {ids.dtype} values of shape {ids.shape}")
    n = mesh.n_nodes
    bad = np.flatnonzero((ids < 0) | (ids >= n))
    if bad.size:
        raise ParameterError(
            f"nodes: contact node {ids[bad[0]]} (entry {bad[0]}) is outside [0, {n - 1}],"
            f" the nodes of {mesh.name} ({bad.size} such entries)"
        )
    return ids.astype(np.int64)


class ContactSimulator:
    """A simulator whose every step ends outside the colliders.

    Parameters
    ----------
    sim : the anchored-body simulator (linear, nnwarp, full, ... of
        `nnwarp.sim.registry`, on the CPU).
    colliders : static colliders (`nnwarp.contact.colliders`): a list of them, or a
        single collider (taken as a list of one).
    nodes : (k,) the nodes kept outside, integer indices in ``[0, n_nodes - 1]``
        (negative ones are refused); default `contact_nodes` (the boundary that is not
        anchored; a node's held components are left alone, `held_components`).
    response : "compliance" (default): contact forces through the step's compliance
        move the whole body (`nnwarp.contact.compliance`; `step_solve` gives the
        matrix); "projection": only the contact nodes are moved
        (`nnwarp.contact.response`), which at rest leaves the body loaded by the undone
        penetration (a cube sagged 5-9 x its static sag).

    Raises
    ------
    ParameterError
        If ``colliders`` is neither a collider nor a list of them, a node is not an
        integer index into the mesh, or a contact node lies inside a collider at rest;
        the message names it.

    Attributes
    ----------
    last : the `ContactReport` of the last step.
    max_depth : the deepest penetration removed since `init_state`.
    contact_steps : steps since `init_state` that moved some node.
    unresolved_steps : steps since `init_state` that left some node inside a collider
        (`ContactReport.remaining`; the first is warned about).
    max_remaining : how deep the deepest such node was.
    compliant : the `CompliantResponse` (its last contact forces ``forces`` on
        ``force_nodes``), or None under the node projection.

    Other attributes (``kinetic_energy``, ``linear``, ``refiner``, ...) are the wrapped
    simulator's; ``integrator`` and ``rayleigh`` are read-only (`built_in`).
    """

    integrator = built_in("integrator", lambda sim: sim._integrator)
    rayleigh = built_in("rayleigh", lambda sim: sim.sim.rayleigh)

    def __init__(
        self,
        sim: Simulator,
        colliders: Collider | Sequence[Collider],
        nodes: np.ndarray | None = None,
        response: str = "compliance",
    ) -> None:
        if isinstance(sim, ContactSimulator):
            raise ParameterError("the simulator already has contact")
        self._integrator: Integrator = contact_integrator(sim)
        self.sim = sim
        self.warped = hasattr(sim, "linear_state")
        colliders = as_colliders(colliders)
        nodes = contact_nodes(sim) if nodes is None else _checked_nodes(nodes, sim.mesh)
        self.response = ContactResponse(colliders, nodes, held_components(sim, nodes))
        self.X = np.asarray(sim.mesh.X, dtype=np.float64)
        self._check_clear(self.X[self.response.nodes])
        correction = contact_response(sim, self.response, response)
        self._correct = correction.correct
        self.compliant = correction if isinstance(correction, CompliantResponse) else None
        self.last = ContactReport(np.zeros(0, dtype=np.int64), 0.0)
        self.max_depth = 0.0
        self.contact_steps = 0
        self.unresolved_steps = 0
        self.max_remaining = 0.0

    def _check_clear(self, x: np.ndarray) -> None:
        """Refuse contact nodes (k,3) that lie inside a collider at rest (touching is
        fine): the first steps would push them out and crush the body."""
        size = float(np.linalg.norm(self.X.max(axis=0) - self.X.min(axis=0)))
        inside = first_inside(self.colliders, x, 1e-9 * size)
        if inside is not None:
            k, count, depth = inside
            raise ParameterError(
                f"the body lies inside collider #{k + 1} ({type(self.colliders[k]).__name__})"
                f" at rest: {count} of {len(x)} contact nodes, up to {depth:.3g} deep; move"
                " the body or the collider so that they only touch"
            )

    @property
    def colliders(self) -> tuple[Collider, ...]:
        return self.response.colliders

    @property
    def mesh(self) -> TetMesh:
        return self.sim.mesh

    def __getattr__(self, name: str) -> Any:
        if name == "sim":  # not set yet (during __init__): no recursion
            raise AttributeError(name)
        return getattr(self.sim, name)

    def init_state(self) -> State:
        self.max_depth, self.contact_steps = 0.0, 0
        self.unresolved_steps, self.max_remaining = 0, 0.0
        self.last = ContactReport(np.zeros(0, dtype=np.int64), 0.0)
        if self.compliant is not None:
            self.compliant.reset()
        return self.sim.init_state()

    def equilibrium(self, forces: np.ndarray) -> tuple[np.ndarray, bool]:
        raise ParameterError(
            "contact is resolved in time steps only: settle the body with frames"
            " (nnwarp simulate) instead of a static solve"
        )

    def close(self) -> None:
        self.sim.close()

    def step(self, state: State, forces: np.ndarray) -> State:
        """One step of the wrapped simulator, then the contact correction."""
        new = self.sim.step(state, forces)
        if self.warped:  # friction resists the slide of the linear state (see above)
            slide = new.aux["u_linear"] - self.sim.linear_state(state).u
        else:
            slide = new.u - state.u
        if self.compliant is not None:
            self.compliant.compliance.stepped(new.u)
        delta, report = self._correct(self.X + new.u, slide)
        self.last = report
        if report.remaining.size:
            self._left_inside(report)
        if not report.active:
            return new
        self.max_depth = max(self.max_depth, report.depth)
        self.contact_steps += 1
        return self._corrected(state, new, delta)

    def _left_inside(self, report: ContactReport) -> None:
        """Count a step that left contact nodes inside a collider; warn at the first."""
        self.unresolved_steps += 1
        self.max_remaining = max(self.max_remaining, report.remaining_depth)
        if self.unresolved_steps == 1:
            warnings.warn(
                f"contact left {report.remaining.size} node(s) up to"
                f" {report.remaining_depth:.3g} inside the colliders (first node"
                f" {report.remaining[0]}): caught between colliders that overlap, or held in"
                " the components that would free them; later steps are counted"
                " (ContactSimulator.unresolved_steps), not warned",
                stacklevel=3,
            )

    def _corrected(self, before: State, new: State, delta: np.ndarray) -> State:
        """The state ``new`` with positions moved by delta (n,3), kinematics consistent;
        a linear step told of the forces behind an exact compliance correction
        (`LinearSimulator.adopt_correction`), so its next step stays as cheap."""
        out = corrected_state(self.sim, self.integrator, before, new, delta, self.last.nodes)
        forces = None if self.compliant is None else self.compliant.nodal_forces
        linear = getattr(self.sim, "linear", self.sim)
        if forces is not None and isinstance(linear, LinearSimulator):
            key = "u_linear" if self.warped else None
            stepped = new.aux[key] if key else new.u
            linear.adopt_correction(stepped, out.aux[key] if key else out.u, forces)
        return out


def corrected_state(
    sim: Simulator,
    integrator: Integrator,
    before: State,
    new: State,
    delta: np.ndarray,
    rows: np.ndarray,
) -> State:
    """A step's end state ``new`` with its positions moved by delta, made consistent
    (module docstring): for a warped simulator (one with ``linear_state``) the linear
    state moves too.

    Parameters
    ----------
    sim : the simulator that stepped ``before`` to ``new``.
    integrator : its integrator (its dt gives the moved nodes' velocity and
        acceleration, by backward differences whatever the integrator: module docstring).
    before, new : the step's start and end states.
    delta : (n,3) the displacement correction.
    rows : (c,) the nodes in contact: their moved components take backward differences;
        the other nodes take the integrator's update of their corrected displacement
        (their step's own state where delta is zero on them).
    """

    # Only the components the correction moved: a held one (a roller's, a prescribed
    # motion's, all three of a node driven into a collider) keeps its motion's own rates.
    moved = delta[rows] != 0.0  # (c,3)

    # the rest of the body (moved by a correction through the step's compliance) takes
    # the integrator's own update, which is linear in u1
    zero = np.zeros_like(delta)
    dv, da = integrator.update(zero, zero, zero, delta)

    def kinematics(start: State, end: State, x: np.ndarray) -> tuple[np.ndarray, ...]:
        v, acc = end.v + dv, end.acc + da
        v_rows = (x[rows] - start.u[rows]) / integrator.dt
        acc_rows = (v_rows - start.v[rows]) / integrator.dt
        v[rows] = np.where(moved, v_rows, v[rows])
        acc[rows] = np.where(moved, acc_rows, acc[rows])
        return v, acc

    u = new.u + delta
    if not hasattr(sim, "linear_state"):
        v, acc = kinematics(before, new, u)
        return State(u, v, acc, new.time, dict(new.aux))
    lin0, lin1 = sim.linear_state(before), sim.linear_state(new)
    a = lin1.u + delta
    va, acca = kinematics(lin0, lin1, a)
    v, acc = sim.warped_rates(before, u, State(a, va, acca))
    aux = {**new.aux, "u_linear": a, "v_linear": va, "acc_linear": acca}
    return State(u, v, acc, new.time, aux)
