"""Free-floating deformable bodies: NNWarp in the frame of a rigid body.

Luo et al. 2020 (Sec. 4) simulate an unanchored body by pinning
the tet nearest its mass centre and running NNWarp in the non-inertial frame of a rigid
body that carries the whole mass. Here the rigid body is `nnwarp.sim.rigid.RigidBody`
(Newton-Euler under gravity, optionally bouncing on a `GroundPlane`), and the body frame
has its origin at the rest mass centre ``X_c`` and the mesh's rest axes. With the rigid
pose (c, R) and the local (body-frame) NNWarp displacement ``u_l``, a node is at

    x = c + R (X - X_c + u_l).

One step from t to t + dt (dt is the integrator's):

1. **Rigid body.** The total external force ``F = sum f_i`` and torque
   ``tau = sum (x_i - c) x f_i`` (at the start-of-step positions) drive one
   `RigidBody.step`, gravity included. If there is a ground, contact is then resolved by
   `GroundPlane.resolve` on the *deformed* surface nodes, ``X - X_c + u_l`` with the
   local displacement of the start of the step, up to ``contact_iterations`` times
   (one contact point per call); each call's impulse ``J`` (world) is recorded.
2. **Loads in the body frame.** With R the end-of-step rotation, every node gets
   ``R^T f_i`` (the external force) and the fictitious forces of the frame
   (`nnwarp.sim.frames.inertial_forces`, Barbic and Zhao 2011) with the
   pre-contact end-of-step angular velocity ``omega = R^T w'``, the step's mean angular
   acceleration ``alpha = R^T (w' - w) / dt`` and, for the translation term,
   ``R^T (a_0 - g) = R^T F / M``: the nodes' own weight ``m_i R^T g`` cancels the
   ``-m_i R^T g`` part of the frame's acceleration exactly, so gravity is folded in
   analytically (a freely falling body does not sag). Node positions and velocities in
   these forces are the local ones at t.
   **Contact** adds a balanced impulse per node (`contact_load`): each contact's
   ``R^T J`` spread over the surface nodes within ``contact_radius`` of its contact
   point (weighted by surface area), and on every node the impulsive change of the
   frame's motion that this patch load gives the lumped masses, ``-m_i (dv + dw x r_i)``
   (``dv`` = force / M, ``dw`` = lumped inertia^-1 moment; close to the rigid body's
   own velocity jumps, but computed from the load so that it sums to zero in force and
   moment exactly: an imbalance would spin the body about its small pinned tet). So it
   deforms the body (the patch is pushed in, the rest is thrown towards the ground)
   without moving it. It acts as a force spread evenly over ``contact_steps`` steps
   (``contact_duration``; default 0.02 s; None: the step of the impact alone); the steps still
   to come are carried in ``aux["contact_schedule"]``. An impulse applied in one step
   gives a deformation that grows as dt shrinks (a force ``J / dt``): a fixed duration
   of a few hundredths of a second is the dt-independent choice. Measured on a soft
   0.4 m cube (E = 100 kPa, 100 kg/m^3) landing on a corner at 2.2 m/s, peak local
   |u| at dt = 10, 5, 2.5 ms: 0.19, 0.30, 0.40 m in one step; 0.10, 0.11, 0.12 m
   over 20 ms.
3. **NNWarp** advances the local state one step in the body frame, clamped at the four
   pinned nodes (an `NNWarpSimulator` of the rest mesh). The static features
   (potential, digression) follow the load's direction in the body frame: the ground's
   inward normal ``-R^T n`` (what an impact presses along), else gravity ``R^T g``.
4. **World state.** ``u = c + R (X - X_c + u_l) - X`` and
   ``v = v_c + w x R (X - X_c + u_l) + R v_l``.

Choices where the paper is silent: the coupling is one-way (the rigid body keeps its
rest inertia, by default that of the lumped nodal masses, and its rest mass centre;
the deformation's own momentum is absorbed by the pins,
which carry only the small imbalance of the loads above, since these sum to ~0 about the
mass centre); contact is found on the deformed surface of the start of the step, so the
lowest node can end a step below the plane by that step's change of the local
deformation (an impact pushes the contact patch *in*, so in practice it ends above);
the rigid contact model is `GroundPlane`'s (impulses, no resting contact: a body at
rest on the plane keeps hopping by ``O(g dt^2)``).
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.fem.loads import DirectionalField
from nnwarp.fem.materials import check_gravity
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.mlp import MLP
from nnwarp.sim.frames import inertial_forces
from nnwarp.sim.linear import check_forces
from nnwarp.sim.nnwarp import NNWarpSimulator
from nnwarp.sim.rigid import Contact, GroundPlane, RigidBody, RigidState, rigid_properties
from nnwarp.sim.simulator import built_in
from nnwarp.sim.state import State

__all__ = ["FreeFloatingSimulator", "central_tet"]

RIGID_PREFIX = "rigid_"
"""Prefix of the rigid state's arrays (`RigidState.as_arrays`) in `State.aux`."""

BODY_KEYS = ("body_u", "body_v", "body_acc", "u_linear", "v_linear", "acc_linear")
"""The body-frame NNWarp state in `State.aux`: local warped displacement, velocity and
acceleration, and the linear state NNWarp warps."""

RIGID_INERTIA = ("lumped", "exact")
"""Inertia tensors the rigid body can use (see `FreeFloatingSimulator`)."""

DEFAULT_CONTACT_RADIUS = 0.1
"""Default contact patch radius, as a fraction of the mesh's bounding-sphere radius."""


def central_tet(mesh: TetMesh, point: np.ndarray) -> int:
    """The tet containing a point (the first, if it lies on a shared face), else the tet
    whose centroid is nearest.

    Parameters
    ----------
    mesh : the mesh.
    point : (3,) position in mesh coordinates, m.

    Returns
    -------
    Index of the tet.

    Raises
    ------
    ParameterError
        If ``point`` is not a finite 3-vector.
    """
    p = np.asarray(point, dtype=np.float64)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ParameterError(f"point must be a finite 3-vector, got {np.shape(point)}")
    corners = mesh.X[mesh.tets]  # (m,4,3)
    edges = np.swapaxes(corners[:, 1:] - corners[:, :1], 1, 2)  # (m,3,3), columns
    lam = np.linalg.solve(edges, (p - corners[:, 0])[:, :, None])[:, :, 0]
    bary = np.concatenate([1.0 - lam.sum(axis=1, keepdims=True), lam], axis=1)
    inside = np.flatnonzero(bary.min(axis=1) >= -1e-12)
    if inside.size:
        return int(inside[0])
    return int(np.argmin(np.linalg.norm(corners.mean(axis=1) - p, axis=1)))


def _lumped_inertia(mass: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(3,3) inertia ``sum m (|r|^2 I - r r^T)`` of point masses (n,) at r (n,3)."""
    return float(mass @ np.sum(r * r, axis=1)) * np.eye(3) - np.einsum("n,ni,nj->ij", mass, r, r)


def _surface_areas(mesh: TetMesh) -> tuple[np.ndarray, np.ndarray]:
    """Surface nodes (k,) and their lumped boundary areas (k,) (a third of each face's)."""
    faces = mesh.boundary_faces
    X = mesh.X
    area = 0.5 * np.linalg.norm(
        np.cross(X[faces[:, 1]] - X[faces[:, 0]], X[faces[:, 2]] - X[faces[:, 0]]), axis=1
    )
    node_area = np.bincount(faces.ravel(), np.repeat(area / 3.0, 3), minlength=mesh.n_nodes)
    nodes = np.unique(faces)
    return nodes, node_area[nodes]


class FreeFloatingSimulator:
    """An unanchored body: NNWarp in the frame of a rigid body (module docstring), with
    the `init_state()` / `step(state, forces)` interface of the other simulators.

    States hold the world displacement of every node in ``u`` (so `run_simulation` and
    `FrameWriter` work unchanged) and, in ``aux``, the rigid state (``rigid_*``, see
    `RigidState.as_arrays`), the body-frame NNWarp state (`BODY_KEYS`), and the step's
    total contact impulse ``contact_impulse`` (3,) (world, N s), number of contacts
    ``contact_count`` and the contact forces still to come ``contact_schedule``
    (contact_steps - 1, n, 3) (body frame, N).

    Parameters
    ----------
    mesh : rest mesh, m; the pinned tet is the one containing its mass centre.
    net : the per-node network, e.g. ``load_shipped_net("neo-hookean")``.
    young, density : Young's modulus (Pa) and density (kg/m^3) of the elastic model;
        the density also gives the rigid body's mass and inertia (`rigid_properties`).
    rayleigh : (alpha, beta) damping of the elastic model (default none).
    gravity : (3,) gravitational acceleration, m/s^2. Applied by the simulator: do not
        pass gravity in ``forces`` as well.
    ground : a `GroundPlane` to bounce on, or None for free flight.
    contact_radius : radius (m) of the patch of surface nodes around a contact point
        that takes its impulse; default 0.1 of the bounding-sphere radius. The contact
        node itself always belongs to its patch.
    contact_iterations : most ground contact points resolved per step (>= 1).
    contact_duration : seconds over which a contact's balanced load acts on the
        deformable part (rounded to whole steps, at least one); default 0.02 s, which
        keeps the impact's deformation independent of dt; None: one step.
    rigid_inertia : "lumped" (default): the rigid body's inertia is that of the lumped
        nodal masses, the mass distribution the fictitious forces act on, so an external
        torque's Euler forces balance it in the body frame; "exact": the continuum
        inertia of `rigid_properties` (on a coarse mesh the lumped one is larger, 12% for
        a cube of 4^3 cells, 3% for 8^3, and the pins then take the difference). Mass
        and mass centre are the same either way. On a Kuhn-split box the lumped masses
        are not mirror-symmetric, so "lumped" has products of inertia and a spin about a
        symmetry axis precesses (4.5 degrees in 2 s on a 4^3 cube); the mirrored split
        has none (docs/simulators.md).
    options : `NNWarpSimulator`'s other arguments (poisson, integrator, lumped_mass,
        backend, on_extrapolation, net_dtype); the integrator's dt is also the rigid
        body's, and the fictitious and contact forces use the lumped nodal masses
        whatever ``lumped_mass`` is.

    Attributes
    ----------
    body : the `RigidBody` (mass, inertia about the mass centre in mesh axes, gravity).
    centre : (3,) rest mass centre ``X_c``, m.
    pinned_tet : index of the pinned tet; ``anchors`` (4,) are its nodes.
    body_points : (n,3) rest positions in body coordinates ``X - X_c``, m.
    node_mass : (n,) lumped nodal masses, kg.
    surface : (k,) surface node indices (the contact candidates).
    contact_steps : number of steps a contact's load is spread over.
    inner : the body-frame `NNWarpSimulator`.
    timings : accumulated seconds of "rigid" (rigid step and contact), "forces" (body
        loads), "nnwarp" (the inner step) and "place" (to the world), over `steps` steps.

    Raises
    ------
    ParameterError
        On a non-TetMesh mesh, a non-positive density, a bad gravity vector, a ground
        that is not a `GroundPlane`, a non-positive contact radius or duration, fewer
        than one contact iteration, an unknown ``rigid_inertia``, and whatever
        `NNWarpSimulator` rejects.
    """

    def __init__(
        self,
        mesh: TetMesh,
        net: MLP,
        young: float = 1e5,
        density: float = 1000.0,
        rayleigh: tuple[float, float] = (0.0, 0.0),
        gravity: tuple[float, float, float] | np.ndarray = (0.0, -9.81, 0.0),
        ground: GroundPlane | None = None,
        *,
        contact_radius: float | None = None,
        contact_iterations: int = 4,
        contact_duration: float | None = 0.02,
        rigid_inertia: str = "lumped",
        **options: Any,
    ) -> None:
        if not isinstance(mesh, TetMesh):
            raise ParameterError(f"mesh must be a TetMesh, got {type(mesh).__name__}")
        if ground is not None and not isinstance(ground, GroundPlane):
            raise ParameterError(
                f"ground must be a GroundPlane or None, got {type(ground).__name__}"
            )
        if not (isinstance(contact_iterations, int | np.integer) and contact_iterations >= 1):
            raise ParameterError(
                f"contact_iterations must be an integer >= 1, got {contact_iterations!r}"
            )
        check_gravity(gravity)  # (1e31 ran; 1e200 was "force direction must be non-zero")
        radius = float(mesh.bounding_sphere[1])
        if contact_radius is None:
            contact_radius = DEFAULT_CONTACT_RADIUS * radius
        contact_radius = float(contact_radius)
        if not (np.isfinite(contact_radius) and contact_radius > 0.0):
            raise ParameterError(
                f"contact_radius must be finite and positive, got {contact_radius}"
            )
        if contact_duration is not None:
            contact_duration = float(contact_duration)
            if not (np.isfinite(contact_duration) and contact_duration > 0.0):
                raise ParameterError(
                    f"contact_duration must be finite and positive, got {contact_duration}"
                )
        if rigid_inertia not in RIGID_INERTIA:
            raise ParameterError(
                f"rigid_inertia must be one of {', '.join(RIGID_INERTIA)}, got {rigid_inertia!r}"
            )
        mass, centre, inertia = rigid_properties(mesh, density)
        if rigid_inertia == "lumped":
            inertia = _lumped_inertia(float(density) * mesh.node_volumes, mesh.X - centre)
        self.rigid_inertia = rigid_inertia
        self.mesh = mesh
        self.body = RigidBody(mass, inertia, gravity)
        self.ground = ground
        self.contact_radius = contact_radius
        self.contact_iterations = int(contact_iterations)
        self.centre = centre
        self.pinned_tet = central_tet(mesh, centre)
        self.anchors = np.sort(mesh.tets[self.pinned_tet])
        self.body_points = mesh.X - centre
        self._field_direction = self._load_direction(np.eye(3))
        field = DirectionalField(tuple(self._field_direction))
        self.inner = NNWarpSimulator(
            mesh, self.anchors, net, young=young, density=density, rayleigh=rayleigh,
            field=field, **options,
        )  # fmt: skip
        self.dt = float(self.inner.linear.integrator.dt)
        self.contact_steps = (
            1 if contact_duration is None else max(1, round(contact_duration / self.dt))
        )
        self.node_mass = float(density) * mesh.node_volumes
        self.surface, self.surface_area = _surface_areas(mesh)
        self.timings = {"rigid": 0.0, "forces": 0.0, "nnwarp": 0.0, "place": 0.0}
        self.steps = 0

    @property
    def net(self) -> MLP:
        return self.inner.net

    @property
    def gravity(self) -> np.ndarray:
        """(3,) gravitational acceleration, m/s^2."""
        return self.body.gravity

    @property
    def guard_stats(self) -> dict[str, object]:
        """Coverage counters of the inner NNWarp step (see `NNWarpSimulator`)."""
        return self.inner.guard_stats

    # -- states ---------------------------------------------------------------------

    def init_state(
        self,
        position: np.ndarray | None = None,
        velocity: np.ndarray | None = None,
        angular_velocity: np.ndarray | None = None,
        rotation: np.ndarray | None = None,
    ) -> State:
        """The undeformed body in a rigid pose and motion.

        Parameters
        ----------
        position : (3,) world position of the mass centre, m; default the rest one.
        velocity : (3,) velocity of the mass centre, m/s; default 0.
        angular_velocity : (3,) world angular velocity, rad/s; default 0.
        rotation : (3,3) world-from-body rotation; default the identity (rest axes).

        Returns
        -------
        State at t = 0 with the world displacement ``c + R (X - X_c) - X`` and the
        rigid-body velocity of each node.

        Raises
        ------
        ParameterError
            On a wrong shape or non-finite entry (naming the parameter) or a rotation
            that is not orthonormal.
        """
        rigid = RigidState(
            position=self.centre if position is None else position,
            rotation=np.eye(3) if rotation is None else rotation,
            velocity=np.zeros(3) if velocity is None else velocity,
            angular_velocity=np.zeros(3) if angular_velocity is None else angular_velocity,
        )
        inner = self.inner.init_state()
        self.update_field(rigid.rotation)
        u, v = self.place(rigid, inner.u, inner.v)
        pending = np.zeros((self.contact_steps - 1, self.mesh.n_nodes, 3))
        aux = self.pack_aux(rigid, inner, np.zeros(3), 0, pending)
        return State(u, v, np.zeros_like(u), 0.0, aux)

    @staticmethod
    def pack_aux(
        rigid: RigidState, inner: State, impulse: np.ndarray, count: int, pending: np.ndarray
    ) -> dict[str, np.ndarray]:
        """A state's ``aux`` (class docstring) from the rigid state, the body-frame NNWarp
        state, the step's total world impulse (3,), its number of contacts and the
        contact forces still to come (contact_steps - 1, n, 3)."""
        aux = {f"{RIGID_PREFIX}{k}": a for k, a in rigid.as_arrays().items()}
        aux.update(body_u=inner.u, body_v=inner.v, body_acc=inner.acc, **inner.aux)
        aux["contact_impulse"] = np.asarray(impulse, dtype=np.float64)
        aux["contact_count"] = np.array(count, dtype=np.int64)
        aux["contact_schedule"] = pending
        return aux

    def rigid_state(self, state: State) -> RigidState:
        """The rigid body's state carried in ``state.aux``.

        Raises
        ------
        ParameterError
            If the state lacks it (not made by this simulator).
        """
        n = len(RIGID_PREFIX)
        arrays = {k[n:]: a for k, a in state.aux.items() if k.startswith(RIGID_PREFIX)}
        try:
            return RigidState.from_arrays(arrays)
        except KeyError as e:
            raise ParameterError(
                f"state lacks the rigid array {RIGID_PREFIX}{e.args[0]};"
                " start from FreeFloatingSimulator.init_state()"
            ) from None

    def body_state(self, state: State) -> State:
        """The body-frame NNWarp state (local u, v, acc; the linear state in aux).

        Raises
        ------
        ParameterError
            If the state lacks it (not made by this simulator).
        """
        aux = state.aux
        missing = [k for k in BODY_KEYS if k not in aux]
        if missing:
            raise ParameterError(
                f"state lacks the body-frame array {missing[0]!r};"
                " start from FreeFloatingSimulator.init_state()"
            )
        linear = {k: aux[k] for k in BODY_KEYS[3:]}
        return State(aux["body_u"], aux["body_v"], aux["body_acc"], state.time, linear)

    # -- the step, in its parts -----------------------------------------------------

    def rigid_step(
        self, rigid: RigidState, body_u: np.ndarray, forces: np.ndarray
    ) -> tuple[RigidState, RigidState, list[Contact]]:
        """Advance the rigid body one step and resolve ground contact (step 1).

        Parameters
        ----------
        rigid : rigid state at t.
        body_u : (n,3) local displacement at t, m (places the nodes and contact points).
        forces : (n,3) external world nodal forces, N (gravity excluded).

        Returns
        -------
        free : the rigid state at t + dt before contact.
        after : the rigid state at t + dt after contact.
        contacts : the contacts resolved (``index`` a mesh node; world impulses in N s;
            points and lever arms from the deformed surface).
        """
        r = (self.body_points + body_u) @ rigid.rotation.T
        F = forces.sum(axis=0)
        tau = np.cross(r, forces).sum(axis=0)
        free = after = self.body.step(rigid, self.dt, F, tau)
        contacts: list[Contact] = []
        if self.ground is not None:
            points = self.body_points[self.surface] + body_u[self.surface]
            for _ in range(self.contact_iterations):
                contact = self.ground.contact(self.body, after, points)
                after = self.ground.resolve(self.body, after, points)
                if contact is None:
                    break
                contacts.append(replace(contact, index=int(self.surface[contact.index])))
        return free, after, contacts

    def contact_load(
        self, after: RigidState, body_u: np.ndarray, contacts: list[Contact]
    ) -> np.ndarray:
        """(n,3) body-frame nodal impulses (N s) of the step's contacts, self-equilibrated.

        Each contact impulse ``R^T J`` is spread over the surface nodes within
        ``contact_radius`` of its contact point (area weights), and every node takes
        ``-m_i (dv + dw x r_i)``, the impulsive change of the frame's motion that this
        patch load gives the lumped masses (``dv`` its force over M, ``dw`` its moment
        about the deformed mass centre through the lumped inertia), so the load sums to
        zero in force and in moment (to round-off).

        Parameters
        ----------
        after : the rigid state after contact (its rotation is used).
        body_u : (n,3) local displacement the contact points were taken from, m.
        contacts : from `rigid_step`.
        """
        n = self.mesh.n_nodes
        out = np.zeros((n, 3))
        if not contacts:
            return out
        R = after.rotation
        p = self.body_points[self.surface] + body_u[self.surface]
        for c in contacts:
            q = self.body_points[c.index] + body_u[c.index]
            near = np.linalg.norm(p - q, axis=1) <= self.contact_radius
            near |= self.surface == c.index
            w = self.surface_area[near]
            out[self.surface[near]] += (w / w.sum())[:, None] * (R.T @ c.impulse)
        return self.balance_load(out, body_u)

    def balance_load(self, load: np.ndarray, body_u: np.ndarray) -> np.ndarray:
        """(n,3) a body-frame nodal load (n,3) plus ``-m_i (dv + dw x r_i)``, the change
        of the frame's motion it gives the lumped masses (`contact_load`), so that the
        sum is zero in force and in moment about the deformed mass centre.

        Parameters
        ----------
        load : (n,3) body-frame nodal impulses or forces.
        body_u : (n,3) local displacement (the lever arms are ``X - X_c + body_u``), m.
        """
        n = self.mesh.n_nodes
        m = self.node_mass
        r = self.body_points + body_u
        r = r - m @ r / m.sum()
        dv = load.sum(axis=0) / m.sum()
        dw = np.linalg.solve(_lumped_inertia(m, r), np.cross(r, load).sum(axis=0))
        return load + inertial_forces(m, r, np.zeros((n, 3)), dv, 0.0, dw)

    def body_forces(
        self, before: RigidState, free: RigidState, body: State, forces: np.ndarray
    ) -> np.ndarray:
        """(n,3) smooth loads of the body-frame NNWarp step, N: the external forces and
        the fictitious forces of the frame without the contact jumps (step 2 of the
        module docstring; `contact_load` adds those).

        Parameters
        ----------
        before, free : rigid states at t and at t + dt before contact.
        body : body-frame state at t (`body_state`).
        forces : (n,3) external world nodal forces, N (gravity excluded).
        """
        R = free.rotation
        relative = forces.sum(axis=0) / self.body.mass  # a_0 - g, gravity folded in
        omega = R.T @ free.angular_velocity
        alpha = R.T @ (free.angular_velocity - before.angular_velocity) / self.dt
        return forces @ R + inertial_forces(
            self.node_mass, self.body_points + body.u, body.v, R.T @ relative, omega, alpha
        )

    def place(
        self, rigid: RigidState, body_u: np.ndarray, body_v: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """World displacement and velocity of the nodes (step 4).

        Parameters
        ----------
        rigid : rigid pose and motion.
        body_u, body_v : (n,3) local displacement (m) and velocity (m/s).

        Returns
        -------
        u : (n,3) world displacement ``c + R (X - X_c + u_l) - X``, m.
        v : (n,3) world velocity ``v_c + w x R (X - X_c + u_l) + R v_l``, m/s.
        """
        R = rigid.rotation
        r = (self.body_points + body_u) @ R.T
        u = rigid.position + r - self.mesh.X
        v = rigid.velocity + np.cross(rigid.angular_velocity, r) + body_v @ R.T
        return u, v

    def _load_direction(self, R: np.ndarray) -> np.ndarray:
        """Body-frame direction of the static features' field (module docstring)."""
        if self.ground is not None:
            return -(R.T @ self.ground.normal)
        g = self.body.gravity
        norm = float(np.linalg.norm(g))
        return R.T @ (g / norm) if norm > 0.0 else np.array([0.0, -1.0, 0.0])

    def update_field(self, R: np.ndarray) -> None:
        """Point the static features' field along the load direction at rotation R (3,3)."""
        d = self._load_direction(R)
        if not np.array_equal(d, self._field_direction):
            self._field_direction = d
            self.inner.set_field(DirectionalField(tuple(d)))

    def step(self, state: State, forces: np.ndarray | None = None) -> State:
        """Advance one step.

        Parameters
        ----------
        state : state at t (from `init_state` or `step`).
        forces : (n,3) external world nodal forces, N, held over the step; gravity is
            applied by the simulator and must not be included. Default none.

        Returns
        -------
        State at t + dt (see the class docstring for its arrays).

        Raises
        ------
        ParameterError
            On forces of the wrong shape or not finite, or a state not made by this
            simulator.
        """
        n = self.mesh.n_nodes
        f = np.zeros((n, 3)) if forces is None else check_forces(forces, n)
        before = self.rigid_state(state)
        body = self.body_state(state)
        pending = self.pending_forces(state)
        t0 = time.perf_counter()
        free, after, contacts = self.rigid_step(before, body.u, f)
        t1 = time.perf_counter()
        schedule = np.concatenate([pending, np.zeros((1, n, 3))])
        if contacts:
            load = self.contact_load(after, body.u, contacts)
            schedule += load / (self.contact_steps * self.dt)
        f_body = self.body_forces(before, free, body, f) + schedule[0]
        self.update_field(after.rotation)
        t2 = time.perf_counter()
        inner = self.inner.step(body, f_body)
        t3 = time.perf_counter()
        u, v = self.place(after, inner.u, inner.v)
        t4 = time.perf_counter()
        for key, dt in zip(self.timings, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
            self.timings[key] += dt
        self.steps += 1
        impulse = sum((c.impulse for c in contacts), np.zeros(3))
        aux = self.pack_aux(after, inner, impulse, len(contacts), schedule[1:])
        return State(u, v, (v - state.v) / self.dt, after.time, aux)

    integrator = built_in(
        "integrator",
        lambda sim: sim.inner.linear.integrator,
        "The body-frame NNWarp's integrator (`nnwarp.sim.run.start_state` reads its name).",
    )

    def with_consistent_acceleration(self, state: State, forces: np.ndarray | None) -> State:
        """``state`` with the body-frame NNWarp's Newmark start: its acceleration under the
        first step's body-frame load (the world ``forces`` (n,3) and gravity turned into
        the frame, with the frame's inertia), as `nnwarp.sim.run.start_state` gives the
        other simulators. It started from 0: a couple on a free box at dt = 0.0025 was
        4.3 % off a fine reference after 0.5 s, against 3.2 % from this start."""
        n = self.mesh.n_nodes
        f = np.zeros((n, 3)) if forces is None else check_forces(forces, n)
        before = self.rigid_state(state)
        body = self.body_state(state)
        pending = self.pending_forces(state)
        free, _, _ = self.rigid_step(before, body.u, f)
        f_body = self.body_forces(before, free, body, f) + (pending[0] if len(pending) else 0.0)
        started = self.inner.with_consistent_acceleration(body, f_body)
        aux = {**state.aux, **started.aux, "body_acc": started.acc}
        return State(state.u, state.v, state.acc, state.time, aux)

    def pending_forces(self, state: State) -> np.ndarray:
        """(k-1,n,3) contact forces still to apply in the next steps (body frame, N)."""
        shape = (self.contact_steps - 1, self.mesh.n_nodes, 3)
        pending = state.aux.get("contact_schedule")
        if pending is None or np.shape(pending) != shape:
            raise ParameterError(
                f"state's contact_schedule must have shape {shape}"
                f" (got {None if pending is None else np.shape(pending)});"
                " start from this FreeFloatingSimulator's init_state()"
            )
        return np.asarray(pending, dtype=np.float64)

    # -- diagnostics ----------------------------------------------------------------

    def world_positions(self, state: State) -> np.ndarray:
        """(n,3) world node positions ``X + u``, m."""
        return self.mesh.X + state.u

    def mass_centre(self, state: State) -> np.ndarray:
        """(3,) world mass centre of the deformed nodes (lumped masses), m."""
        return self.node_mass @ self.world_positions(state) / self.node_mass.sum()

    def kinetic_energy(self, state: State) -> float:
        """World kinetic energy ``sum m_i |v_i|^2 / 2`` with the lumped masses, J."""
        return 0.5 * float(self.node_mass @ np.sum(state.v**2, axis=1))

    def internal_work(self, before: State, after: State) -> float:
        """The work gravity, which this simulator applies itself, did over a step, J:
        M g . (c1 - c0) of the mass centre's move. `run_simulation`'s energy guard adds it
        to the budget as it adds the work of the forces passed in: without it a body whose
        mass centre starts at the reference height (the origin, without a ground: a
        box_beam) had a budget of 1e-15 J and was stopped as unstable at frame 0. Over a
        ground it is 0: `potential_energy` is then measured from the ground, so the budget
        holds at the start all that gravity can give above it."""
        if self.ground is not None:
            return 0.0
        c0 = self.rigid_state(before).position
        c1 = self.rigid_state(after).position
        return self.body.mass * float(self.body.gravity @ (c1 - c0))

    def potential_energy(self, state: State) -> float:
        """Elastic energy of the linear state plus the gravitational energy
        ``-M g . (c - p_0)``, J, with p_0 the ground's point (the world origin without a
        ground). `run_simulation` takes this at the start as the energy the body holds.
        """
        linear = self.inner.linear_state(self.body_state(state))
        elastic = self.inner.linear.potential_energy(linear)
        ref = self.ground.point if self.ground is not None else np.zeros(3)
        c = self.rigid_state(state).position
        return elastic - self.body.mass * float(self.body.gravity @ (c - ref))
