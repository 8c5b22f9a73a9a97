"""A free-floating body with contact: `FloatingContactSimulator` wraps a
`nnwarp.sim.floating.FreeFloatingSimulator` (built without its own ground).

The free-floating body is a rigid frame (c, R) carrying a body-frame NNWarp deformation
u_l, a node at ``x = c + R (X - X_c + u_l)``. Contact acts on both parts, each with the
projection model of `nnwarp.contact` (the end of the step is moved out of the colliders,
and the velocity is the one that takes it there), in the order of the step:

1. **Rigid frame** (`nnwarp.contact.rigid.rigid_contact`). After the rigid step under
   gravity and the external loads, the surface nodes deformed as at the start of the
   step are tested against the colliders at the end pose; the frame's six velocities
   are projected, in its mass metric, so that every one ends on or outside (restitution
   ``e`` at an impact whose rebound is faster than ``rest_speed``, inelastic
   otherwise: `nnwarp.contact.rigid`), with Coulomb
   friction at the carrying contacts. A body at rest gets back exactly gravity's
   ``g dt`` each step: no hopping.
2. **Deformation.** Each carrying contact's impulse becomes the balanced load of
   `FreeFloatingSimulator.contact_load`: spread over the surface patch around it, with
   every node's share of the frame's velocity change taken off, so that it sums to zero
   in force and moment and deforms the body without moving it; spread over
   ``contact_duration``. At rest this load is the weight carried by the contact patch,
   so the body sags on the ground as it should.
3. **Deformation's contact** (`nnwarp.contact.response.ContactResponse`). The NNWarp
   step moves the surface; a node it takes inside a collider is put back on the surface
   (friction on the step's slide of the body-frame linear state, rotated to the world),
   and the correction, rotated into the body frame, goes to the local pose and to the
   linear state it warps (`nnwarp.contact.simulator.corrected_state`), as for an
   anchored NNWarp body.

So a node ends every step outside the colliders, the frame takes the momentum of the
contact, and the deformation takes only its balanced part plus the small projection of
step 3 (which the pinned tet absorbs, as `FreeFloatingSimulator` absorbs the loads'
imbalance).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from nnwarp.contact.colliders import Collider, as_colliders, first_inside
from nnwarp.contact.response import ContactReport, ContactResponse
from nnwarp.contact.rigid import RigidContactResult, find_contacts, rigid_contact
from nnwarp.contact.simulator import corrected_state
from nnwarp.errors import ParameterError, real_number
from nnwarp.sim.floating import FreeFloatingSimulator
from nnwarp.sim.linear import check_forces
from nnwarp.sim.simulator import built_in
from nnwarp.sim.state import State

__all__ = ["FloatingContactSimulator"]

DEFAULT_MARGIN = 0.01
"""Default contact margin, as a fraction of the mesh's bounding-sphere radius."""

PATCH_DECAY = 5.0
"""The patch load's weight falls as ``exp(-PATCH_DECAY d / contact_radius)`` with a
node's distance d from the collider (cut at contact_radius)."""

PATCH_REGULARIZATION = 0.1
"""Tikhonov weight (times total weight times contact_radius^2) of the patch's couple."""


class FloatingContactSimulator:
    """A free-floating body that meets static colliders (module docstring).

    Parameters
    ----------
    sim : the free-floating simulator, built with ``ground=None`` (its contact radius
        and duration shape the balanced load of step 2).
    colliders : static colliders (`nnwarp.contact.colliders`), each with its friction: a
        list of them, or a single collider.
    restitution : coefficient e in [0, 1] of the frame's impacts.
    rest_speed : rebound speed (m/s; e times the speed of the touch) below which a
        contact is inelastic; default ``2 |g| dt``, twice what gravity adds in one step.
    margin : gap (m) within which a surface node is a contact of the frame (it may close
        the gap, not cross it) and shares the patch load; default 1 % of the mesh's
        bounding-sphere radius.

    Attributes
    ----------
    last_rigid : the `RigidContactResult` of the last step.
    last : the `ContactReport` of the last step's deformation projection (step 3).
    max_depth : the deepest penetration met since `init_state` (frame or nodes), m.
    timings : seconds of "rigid", "contact" (steps 1 and 3), "forces", "nnwarp", "place".

    Other attributes (``mesh``, ``rigid_state``, ``kinetic_energy``, ...) are the
    wrapped simulator's; ``integrator`` is read-only (`built_in`).
    """

    integrator = built_in("integrator", lambda sim: sim.sim.integrator)

    def __init__(
        self,
        sim: FreeFloatingSimulator,
        colliders: Collider | Sequence[Collider],
        restitution: float = 0.5,
        rest_speed: float | None = None,
        margin: float | None = None,
    ) -> None:
        if not isinstance(sim, FreeFloatingSimulator):
            raise ParameterError(f"sim must be a FreeFloatingSimulator, got {type(sim).__name__}")
        if sim.ground is not None:
            raise ParameterError(
                "the free-floating simulator has its own ground (an impulse model):"
                " build it with ground=None and give the plane as a collider"
            )
        restitution = real_number(restitution, "restitution")
        if not 0.0 <= restitution <= 1.0:
            raise ParameterError(f"restitution must lie in [0, 1], got {restitution}")
        if rest_speed is None:
            rest_speed = 2.0 * float(np.linalg.norm(sim.gravity)) * sim.dt
        rest_speed = real_number(rest_speed, "rest_speed")
        if not (np.isfinite(rest_speed) and rest_speed >= 0.0):
            raise ParameterError(f"rest_speed must be finite and >= 0, got {rest_speed}")
        self.sim = sim
        self.restitution = restitution
        self.rest_speed = rest_speed
        if margin is None:
            margin = DEFAULT_MARGIN * float(sim.mesh.bounding_sphere[1])
        margin = real_number(margin, "margin")
        if not (np.isfinite(margin) and margin >= 0.0):
            raise ParameterError(f"margin must be finite and >= 0, got {margin}")
        self.margin = margin
        free = np.setdiff1d(sim.surface, sim.anchors)
        self.response = ContactResponse(as_colliders(colliders), free)
        self.timings = {k: 0.0 for k in ("rigid", "contact", "forces", "nnwarp", "place")}
        self.steps = 0
        self._reset()

    def _reset(self) -> None:
        self.last = ContactReport(np.zeros(0, dtype=np.int64), 0.0)
        self.last_rigid: RigidContactResult | None = None
        self.max_depth = 0.0

    @property
    def colliders(self) -> tuple[Collider, ...]:
        return self.response.colliders

    def __getattr__(self, name: str) -> Any:
        if name == "sim":  # not set yet (during __init__): no recursion
            raise AttributeError(name)
        return getattr(self.sim, name)

    def init_state(self, *args: Any, **kwargs: Any) -> State:
        """`FreeFloatingSimulator.init_state` (position, velocity, angular_velocity,
        rotation); resets the contact counters.

        Raises
        ------
        ParameterError
            If the body starts inside a collider (touching is fine): the first step's
            projection would throw it out at the depth over dt. Names the collider, how
            many surface nodes are inside and how deep.
        """
        self._reset()
        state = self.sim.init_state(*args, **kwargs)
        x = self.sim.world_positions(state)[self.sim.surface]
        tolerance = 1e-9 * 2.0 * float(self.sim.mesh.bounding_sphere[1])
        inside = first_inside(self.colliders, x, tolerance)
        if inside is not None:
            k, count, depth = inside
            raise ParameterError(
                f"init_state: the body starts inside collider #{k + 1}"
                f" ({type(self.colliders[k]).__name__}): {count} of {len(x)} surface nodes,"
                f" up to {depth:.3g} m deep; start it clear of the colliders (touching is"
                " fine)"
            )
        return state

    def step(self, state: State, forces: np.ndarray | None = None) -> State:
        """Advance one step (module docstring).

        Parameters
        ----------
        state : state at t (from `init_state` or `step`).
        forces : (n,3) external world nodal forces, N, gravity excluded; default none.

        Returns
        -------
        State at t + dt, with the arrays of `FreeFloatingSimulator`'s states
        (``contact_impulse`` and ``contact_count`` those of the frame's contacts).
        """
        sim = self.sim
        n = sim.mesh.n_nodes
        f = np.zeros((n, 3)) if forces is None else check_forces(forces, n)
        before = sim.rigid_state(state)
        body = sim.body_state(state)
        pending = sim.pending_forces(state)
        t0 = time.perf_counter()
        free, _, _ = sim.rigid_step(before, body.u, f)  # no ground: free == after
        t1 = time.perf_counter()
        surface = sim.surface
        hit = rigid_contact(
            sim.body,
            free,
            sim.body_points[surface] + body.u[surface],
            self.colliders,
            sim.dt,
            self.restitution,
            self.rest_speed,
            self.margin,
            start=before,
        )
        after = hit.state
        self.last_rigid = hit
        nodes, impulses = self._patch_impulses(after, body.u, hit)
        t2 = time.perf_counter()
        schedule = np.concatenate([pending, np.zeros((1, n, 3))])
        if nodes.size:
            load = np.zeros((n, 3))
            load[nodes] = impulses @ after.rotation  # R^T p: into the body frame
            schedule += sim.balance_load(load, body.u) / (sim.contact_steps * sim.dt)
        f_body = sim.body_forces(before, free, body, f) + schedule[0]
        sim.update_field(after.rotation)
        t3 = time.perf_counter()
        inner = sim.inner.step(body, f_body)
        t4 = time.perf_counter()
        inner = self._project(after, body, inner)
        t5 = time.perf_counter()
        u, v = sim.place(after, inner.u, inner.v)
        t6 = time.perf_counter()
        spent = (t1 - t0, (t2 - t1) + (t5 - t4), t3 - t2, t4 - t3, t6 - t5)
        for key, dt in zip(self.timings, spent, strict=True):
            self.timings[key] += dt
        self.steps += 1
        self.max_depth = max(self.max_depth, hit.depth, self.last.depth)
        aux = sim.pack_aux(after, inner, hit.impulse, hit.rows.size, schedule[1:])
        return State(u, v, (v - state.v) / sim.dt, after.time, aux)

    def _patch_impulses(
        self, rigid: Any, body_u: np.ndarray, hit: RigidContactResult
    ) -> tuple[np.ndarray, np.ndarray]:
        """(nodes (t,), impulses (t,3) world, N s): the frame's contact impulse spread
        over the contact patch.

        The rigid projection puts the impulse on the few contacts that carry the body
        (at most 7, and which ones changes from step to step at rest: a rigid body's
        support is statically indeterminate). The deformation needs a pressure over a
        patch instead: the surface nodes nearer to a collider than the simulator's
        ``contact_radius`` rho (at the pose after contact), weights
        ``w_j = a_j exp(-PATCH_DECAY max(d_j, 0) / rho)`` (a_j the node's boundary area,
        d_j its distance), so the load neither sits on one node at an impact on a tip
        nor flickers as nodes come and go. Node j takes
        ``p_j = w_j (F / sum w + beta x r'_j)``: the total impulse F by weight, and the
        impulses' moment about the patch's weighted centroid (r'_j the lever from it)
        as a couple, ``beta = (J + eps sum(w) rho^2 Id)^-1 moment`` with J the patch's
        weighted second moment; the Tikhonov term (eps = PATCH_REGULARIZATION) keeps a
        small or thin patch from huge opposed forces, and what moment it leaves out
        `FreeFloatingSimulator.balance_load` takes off all nodes.
        """
        empty = np.zeros(0, np.int64), np.zeros((0, 3))
        if not hit.rows.size:
            return empty
        sim = self.sim
        R = rigid.rotation
        rho = sim.contact_radius
        local = sim.body_points[sim.surface] + body_u[sim.surface]
        rows, d, _, _ = find_contacts(self.colliders, rigid.position + local @ R.T, rho)
        if not rows.size:
            return empty
        rows, which = np.unique(rows, return_inverse=True)
        near = np.full(rows.size, np.inf)
        np.minimum.at(near, which, d)
        w = sim.surface_area[rows] * np.exp(-PATCH_DECAY * np.maximum(near, 0.0) / rho)
        nodes = sim.surface[rows]
        r = local[rows] @ R.T
        F = hit.impulse
        carry = sim.surface[hit.rows]
        lever = (sim.body_points[carry] + body_u[carry]) @ R.T
        total = w.sum()
        centroid = w @ r / total
        rc = r - centroid
        # the moment about the patch's centroid, by a couple beta x r' over the patch;
        # regularized so a small or thin patch is not given huge opposed forces (the
        # moment it does not carry, `balance_load` takes off all nodes)
        moment = np.cross(lever - centroid, hit.impulses).sum(axis=0)
        J = np.eye(3) * float(w @ np.sum(rc * rc, axis=1)) - np.einsum("n,ni,nj->ij", w, rc, rc)
        beta = np.linalg.solve(J + PATCH_REGULARIZATION * total * rho**2 * np.eye(3), moment)
        return nodes, w[:, None] * (F / total + np.cross(beta, rc))

    def _project(self, rigid: Any, body: State, inner: State) -> State:
        """Step 3: the body-frame state ``inner`` with its nodes moved out of the
        colliders at the rigid pose."""
        sim = self.sim
        R = rigid.rotation
        x = rigid.position + (sim.body_points + inner.u) @ R.T
        slide = (inner.aux["u_linear"] - body.aux["u_linear"]) @ R.T
        delta, report = self.response.correct(x, slide)
        self.last = report
        if not report.active:
            return inner
        integrator = sim.inner.linear.integrator
        return corrected_state(sim.inner, integrator, body, inner, delta @ R, report.nodes)
