"""Several bodies in one run, and contact between them.

`MultiBodySimulator` steps b anchored-body simulators (linear, nnwarp, full, ... of
`nnwarp.sim.registry`) with the same time step over one `State` whose arrays are the
bodies' stacked (body 0's n_0 nodes first), so the run loop, the frame writer and the
exports treat the scene as one mesh (`MultiBodySimulator.mesh`, the bodies' meshes side
by side). Each body's ``aux`` arrays are kept under ``"<i>/<key>"``.

After every body stepped, every boundary node p of body i inside body j's *deformed*
boundary surface, at signed distance d < 0 from its closest point q = sum_k w_k x_k on
triangle (x_1, x_2, x_3) (barycentric w, outward normal n of j there; libigl's
``igl.signed_distance`` with the pseudonormal sign, the surface rebuilt from the current
positions), is a contact. By default (``response="compliance"``) its force pushes p
(weight +1) and the triangle's vertices (-w_k) through each body's step compliance, and
the forces of all contacts, between bodies and on the static colliders, are found in one
problem on the discrete Signorini-Coulomb conditions (`nnwarp.contact.compliance`):
equal and opposite on the two bodies, with the whole of each body answering them. A
contact that carried a force stays in the next step's problem until its force lets go.
The nodes that round-off leaves inside a static collider are then projected out.

With ``response="projection"`` (before) the contact is a position-level projection with
the bodies' lumped nodal masses, node against triangle (the PBD contact constraint):

    lambda = -d / (a + sum_k w_k^2 b_k),   dp = a lambda n,   dx_k = -b_k w_k lambda n,

a = 1/m_p and b_k = 1/m_k the inverse masses (0 on anchored or partially fixed nodes),
so the separation is split by mass and the correction carries no net momentum between
free nodes. Coulomb friction undoes the relative tangential slide s_t of p against q
up to mu |d| (``min(1, mu |d| / |s_t|) s_t``, split with the same weights), the slide
being the step's motion (for a warped simulator, that of its linear state, as in
`nnwarp.contact.simulator`). The ordered pairs (i, j) are swept ``iterations`` times;
a broad phase skips pairs whose bounding boxes are apart and nodes outside the other
surface's box. The static colliders then act on each body by the node projection.

Either way each body's state is made consistent by `corrected_state` (NNWarp keeps its
one factorization).

Only nodes are tested against triangles (both ways), as for static colliders: an edge
crossing an edge with no node inside is not seen.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from nnwarp.contact.colliders import Collider, as_colliders, check_friction
from nnwarp.contact.compliance import (
    POSITION_TOL,
    ContactSet,
    StepCompliance,
    contact_displacements,
    solve_contacts,
)
from nnwarp.contact.response import SWEEPS, ContactResponse
from nnwarp.contact.simulator import (
    RESPONSES,
    contact_integrator,
    contact_nodes,
    corrected_state,
    held_components,
    step_solve,
)
from nnwarp.errors import ParameterError
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.sim.residual import Residual
from nnwarp.sim.simulator import Simulator
from nnwarp.sim.state import State

__all__ = ["MultiBodyCheck", "MultiBodySimulator", "combined_mesh", "surface_distance"]


def _compliance(sim: Simulator) -> StepCompliance | None:
    """A body's step compliance, or None for a simulator without a step matrix
    (`nnwarp.contact.simulator.step_solve`)."""
    solve = step_solve(sim)
    if solve is None:
        return None
    return StepCompliance(solve.solve, solve.free_dofs, sim.mesh.n_nodes, solve.at)


def combined_mesh(meshes: Sequence[TetMesh], name: str | None = None) -> TetMesh:
    """The meshes side by side as one mesh: nodes stacked in order, tets renumbered.

    Parameters
    ----------
    meshes : b >= 1 meshes with n_0, ..., n_{b-1} nodes.
    name : the result's name; default the names joined by ``+``.
    """
    X = np.vstack([m.X for m in meshes])
    first = np.cumsum([0, *(m.n_nodes for m in meshes)])[:-1]
    tets = np.vstack([m.tets + o for m, o in zip(meshes, first, strict=True)])
    return TetMesh(X, tets, name=name or "+".join(m.name for m in meshes))


def _surface(mesh: TetMesh) -> tuple[np.ndarray, np.ndarray]:
    """(s,) surface nodes and (f,3) outward triangles indexing them."""
    faces = np.asarray(mesh.boundary_faces, dtype=np.int64)
    used = np.unique(faces)
    remap = np.full(mesh.n_nodes, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return used, remap[faces]


def surface_distance(
    p: np.ndarray, V: np.ndarray, F: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Points against a closed triangle surface, by libigl.

    Parameters
    ----------
    p : (m,3) query points.
    V : (s,3) the surface's vertices; F : (f,3) its outward triangles.

    Returns
    -------
    d : (m,) signed distance, < 0 inside.
    n : (m,3) unit outward normal at the closest point (``p - d n`` is that point).
    face : (m,) the closest triangle.
    w : (m,3) the closest point's barycentric coordinates in it.
    """
    try:
        import igl  # the contact extra (libigl)
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ParameterError(
            "body-body contact needs libigl: pip install 'nnwarp[contact]'"
        ) from exc
    kind = igl.SignedDistanceType.SIGNED_DISTANCE_TYPE_PSEUDONORMAL
    d, face, closest, _ = igl.signed_distance(p, V, F, kind)
    d = np.asarray(d, dtype=np.float64)
    face = np.asarray(face, dtype=np.int64)
    tri = V[F[face]]  # (m,3,3)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n = normal / np.linalg.norm(normal, axis=1, keepdims=True)
    far = np.abs(d) > 1e-12
    n[far] = (p[far] - closest[far]) / d[far, None]
    # barycentric coordinates of the closest point (Ericson, Real-Time Collision Det. 3.4)
    e0, e1, r = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], closest - tri[:, 0]
    d00, d01, d11 = (e0 * e0).sum(1), (e0 * e1).sum(1), (e1 * e1).sum(1)
    d20, d21 = (r * e0).sum(1), (r * e1).sum(1)
    den = d00 * d11 - d01 * d01
    w1 = (d11 * d20 - d01 * d21) / den
    w2 = (d00 * d21 - d01 * d20) / den
    w = np.clip(np.stack([1.0 - w1 - w2, w1, w2], axis=1), 0.0, 1.0)
    w /= w.sum(axis=1, keepdims=True)
    return d, n, face, w


@dataclass
class _Part:
    """What the contact needs of one body (module docstring)."""

    sim: Simulator
    integrator: Any
    warped: bool
    X: np.ndarray  # (n,3) rest positions
    rows: slice  # its nodes in the stacked arrays
    surface: np.ndarray  # (s,) surface nodes
    faces: np.ndarray  # (f,3) triangles indexing ``surface``
    inv_mass: np.ndarray  # (n,) 1/m, 0 where fixed
    response: ContactResponse  # static colliders: the node projection
    compliance: StepCompliance | None  # A^-1 on its contact nodes (the default response)


class MultiBodySimulator:
    """Several anchored bodies stepped together, with contact between them.

    Parameters
    ----------
    sims : b >= 1 simulators (each with an integrator, on the CPU), of bodies placed
        where they are in the world; the same time step.
    densities : (b,) their mass densities, kg/m^3, each > 0 (the nodal masses of the
        split).
    colliders : static colliders every body is kept out of: a list, or one collider.
    friction : Coulomb mu of each body against the others, (b,) or one for all; a pair
        takes sqrt(mu_i mu_j).
    iterations : sweeps over the ordered body pairs each step.
    names : the bodies' names in messages; default ``body 1`` ...

    Attributes
    ----------
    mesh : the bodies' meshes side by side (`combined_mesh`).
    max_depth : the deepest body-body penetration removed since `init_state`.
    contact_steps : steps since `init_state` with body-body contact.
    """

    def __init__(
        self,
        sims: Sequence[Simulator],
        densities: Sequence[float],
        colliders: Collider | Sequence[Collider] = (),
        friction: float | Sequence[float] = 0.0,
        iterations: int = 4,
        names: Sequence[str] | None = None,
        response: str = "compliance",
    ) -> None:
        if response not in RESPONSES:
            raise ParameterError(f"response must be one of {RESPONSES}, got {response!r}")
        sims = list(sims)
        if not sims:
            raise ParameterError("a multi-body run needs at least one body")
        if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
            raise ParameterError(f"iterations must be an integer >= 1, got {iterations!r}")
        self.names = (
            list(names) if names is not None else [f"body {i + 1}" for i in range(len(sims))]
        )
        if np.ndim(densities) != 1 or len(densities) != len(sims):
            raise ParameterError(f"need {len(sims)} densities, got {densities!r}")
        for name, rho in zip(self.names, densities, strict=False):
            real = isinstance(rho, int | float | np.number) and not isinstance(rho, bool)
            if not (real and np.isfinite(rho) and rho > 0):
                raise ParameterError(
                    f"{name}: density must be a finite number > 0 (kg/m^3), got {rho!r}"
                )
        colliders = as_colliders(colliders)
        mus = [friction] * len(sims) if np.isscalar(friction) else list(friction)  # type: ignore[list-item]
        if len(mus) != len(sims):
            raise ParameterError(f"need {len(sims)} friction coefficients, got {len(mus)}")
        self.friction = np.array([check_friction(m) for m in mus])
        self.iterations = iterations
        self.dt = None
        self.parts: list[_Part] = []
        start = 0
        for sim, rho, name in zip(sims, densities, self.names, strict=True):
            integrator = contact_integrator(sim, name)
            if self.dt is None:
                self.dt = integrator.dt
            elif not np.isclose(integrator.dt, self.dt, rtol=1e-12):
                raise ParameterError(f"{name}: time step {integrator.dt} differs from {self.dt}")
            mesh = sim.mesh
            n = mesh.n_nodes
            nodes = contact_nodes(sim)
            held = held_components(sim, nodes)
            free = np.zeros(n, dtype=bool)  # the body-body push moves nodes free in x, y, z
            free[nodes[~held.any(axis=1)]] = True
            interior = np.ones(n, dtype=bool)
            interior[mesh.boundary_nodes] = False
            inv = np.where(free | interior, 1.0 / (rho * mesh.node_volumes), 0.0)
            surface, faces = _surface(mesh)
            self.parts.append(
                _Part(
                    sim,
                    integrator,
                    hasattr(sim, "linear_state"),
                    np.asarray(mesh.X, dtype=np.float64),
                    slice(start, start + n),
                    surface,
                    faces,
                    inv,
                    ContactResponse(colliders, nodes, held),
                    _compliance(sim) if response == "compliance" else None,
                )
            )
            start += n
        self.colliders = tuple(colliders)
        self.compliant = all(p.compliance is not None for p in self.parts)
        self.mesh = combined_mesh([p.sim.mesh for p in self.parts])
        X = self.mesh.X
        self.tol = POSITION_TOL * float(np.linalg.norm(X.max(axis=0) - X.min(axis=0)))
        self._last: dict[tuple, np.ndarray] = {}  # warm start: contact key -> force
        self.blas_threads = getattr(sims[0], "blas_threads", None)
        self.max_depth = 0.0
        self.contact_steps = 0
        self.contact_nodes = np.zeros(0, dtype=np.int64)  # the last step's (stacked rows)

    # ---------------------------------------------------------------- state stacking
    def split(self, state: State) -> list[State]:
        """The bodies' own states of a stacked state."""
        out = []
        for i, p in enumerate(self.parts):
            prefix = f"{i}/"
            aux = {k[len(prefix) :]: v for k, v in state.aux.items() if k.startswith(prefix)}
            r = p.rows
            out.append(State(state.u[r], state.v[r], state.acc[r], state.time, aux))
        return out

    def stack(self, states: Sequence[State]) -> State:
        """One state of the bodies' states (`split`'s inverse)."""
        aux = {f"{i}/{k}": v for i, s in enumerate(states) for k, v in s.aux.items()}
        return State(
            np.vstack([s.u for s in states]),
            np.vstack([s.v for s in states]),
            np.vstack([s.acc for s in states]),
            states[0].time,
            aux,
        )

    @property
    def integrator(self) -> Any:
        """The bodies' integrator (a scene's bodies share the scene's): the first Newmark
        one where they differ, so that `nnwarp.sim.run.start_state` asks for the
        consistent start (`with_consistent_acceleration`), which each body then takes
        under its own integrator."""
        newmark = [p.integrator for p in self.parts if p.integrator.name == "newmark"]
        return newmark[0] if newmark else self.parts[0].integrator

    def with_consistent_acceleration(self, state: State, forces: np.ndarray) -> State:
        """``state`` (stacked) with each Newmark body's consistent acceleration under its
        rows of ``forces`` (N,3) (its simulator's ``with_consistent_acceleration``), as a
        body run alone starts (`nnwarp.sim.run.start_state`): the bodies of a Newmark
        scene started from a0 = 0, a body alone 4.8 % off its own run after 20 frames."""
        forces = np.asarray(forces, dtype=np.float64)
        states = []
        for p, body in zip(self.parts, self.split(state), strict=True):
            consistent = getattr(p.sim, "with_consistent_acceleration", None)
            if p.integrator.name == "newmark" and consistent is not None:
                body = consistent(body, forces[p.rows])
            states.append(body)
        return self.stack(states)

    def linear_displacement(self, state: State) -> np.ndarray | None:
        """(N,3) the linear displacement the warped bodies warp (their aux "u_linear"),
        beside the other bodies' own displacement, as a single body's frames carry it
        ("linear_displacement"); None when no body is warped."""
        if not any(p.warped for p in self.parts):
            return None
        return np.vstack(
            [
                s.aux["u_linear"] if p.warped else s.u
                for p, s in zip(self.parts, self.split(state), strict=True)
            ]
        )

    # ---------------------------------------------------------------- Simulator
    def init_state(self) -> State:
        self.max_depth, self.contact_steps = 0.0, 0
        self._last = {}  # no contact carried over from another run
        return self.stack([p.sim.init_state() for p in self.parts])

    def equilibrium(self, forces: np.ndarray) -> tuple[np.ndarray, bool]:
        raise ParameterError(
            "bodies in contact are resolved in time steps only, not by a static solve"
        )

    def close(self) -> None:
        for p in self.parts:
            p.sim.close()

    def kinetic_energy(self, state: State) -> float:
        """The bodies' kinetic energies summed, J."""
        total = 0.0
        for p, s in zip(self.parts, self.split(state), strict=True):
            fn = getattr(p.sim, "kinetic_energy", None)
            total += float(fn(s)) if fn is not None else 0.5 * float(np.sum(s.v**2))
        return total

    def step(self, state: State, forces: np.ndarray) -> State:
        """One step of every body under its rows of forces (N,3), then contact."""
        before = self.split(state)
        new = [p.sim.step(s, forces[p.rows]) for p, s in zip(self.parts, before, strict=True)]
        x, slide = [], []
        for p, s0, s1 in zip(self.parts, before, new, strict=True):
            x.append(p.X + s1.u)
            if p.warped:
                slide.append(s1.aux["u_linear"] - p.sim.linear_state(s0).u)
            else:
                slide.append(s1.u - s0.u)
        delta = [np.zeros_like(xi) for xi in x]
        if self.compliant:
            depth, pushed = self._push(x, slide, delta)
            slide = [np.zeros_like(xi) for xi in x]  # what is left is round-off
        else:
            depth = self._resolve(x, slide, delta)
            pushed = [np.flatnonzero(np.any(d != 0, axis=1)) for d in delta]
        if depth > 0:
            self.max_depth = max(self.max_depth, depth)
            self.contact_steps += 1
        out, touched = [], []
        for i, p in enumerate(self.parts):
            d, r = p.response.correct(x[i], slide[i])
            delta[i] += d
            rows = np.union1d(pushed[i], r.nodes)
            if rows.size:
                out.append(corrected_state(p.sim, p.integrator, before[i], new[i], delta[i], rows))
                touched.append(p.rows.start + rows)
            else:
                out.append(new[i])
        self.contact_nodes = np.concatenate(touched) if touched else np.zeros(0, dtype=np.int64)
        return self.stack(out)

    # ---------------------------------------------------------------- contact
    def _found(self, x: Sequence[np.ndarray], tol: float) -> tuple[list[tuple], float]:
        """The contact keys of the bodies at positions x (each (n_b,3)) more than ``tol``
        inside: ("c", body, collider, node) on a static collider, ("b", i, node, j) a
        node of body i inside body j; and the deepest body-body depth (0 when none)."""
        keys, deepest = [], 0.0
        for i, p in enumerate(self.parts):
            cand = p.response.nodes
            for k, collider in enumerate(self.colliders):
                hit = p.response.inside(collider, x[i][cand], tol)
                if hit is not None:
                    keys += [("c", i, k, int(node)) for node in cand[hit[0]]]
            for j in range(len(self.parts)):
                if j != i and (found := self._hits(i, j, x)) is not None:
                    inside = found[1] < -tol
                    keys += [("b", i, int(node), j) for node in found[0][inside]]
                    if inside.any():
                        deepest = max(deepest, float(-found[1].min()))
        return keys, deepest

    def _contact_set(
        self, keys: list[tuple], x: Sequence[np.ndarray], du: Sequence[np.ndarray],
        slide: Sequence[np.ndarray],
    ) -> ContactSet:  # fmt: skip
        """The contacts of ``keys`` (`_found`) linearized at the positions x + du."""
        xc = [xi + di for xi, di in zip(x, du, strict=True)]
        c = len(keys)
        d, n, s, mu = np.empty(c), np.empty((c, 3)), np.empty((c, 3)), np.empty(c)
        entries: list[tuple[np.ndarray, ...]] = []  # (body, node, contact, weight)
        groups: dict[tuple, list[int]] = {}
        for q, key in enumerate(keys):
            groups.setdefault((key[0], key[1], key[3] if key[0] == "b" else key[2]), []).append(q)
        for (kind, i, other), members in groups.items():
            q = np.array(members)
            nodes = np.array([keys[m][2 if kind == "b" else 3] for m in members])
            one = np.ones(len(q))
            entries.append((np.full(len(q), i), nodes, q, one))
            if kind == "c":
                collider = self.colliders[other]
                d[q], n[q] = collider.signed_distance(xc[i][nodes])
                s[q], mu[q] = slide[i][nodes], collider.friction
                continue
            b = self.parts[other]
            d[q], n[q], face, w = surface_distance(xc[i][nodes], xc[other][b.surface], b.faces)
            tri = b.surface[b.faces[face]]  # (m,3)
            s[q] = slide[i][nodes] - np.einsum("ck,ckj->cj", w, slide[other][tri])
            mu[q] = np.sqrt(self.friction[i] * self.friction[other])
            entries.append((np.full(tri.size, other), tri.ravel(), np.repeat(q, 3), -w.ravel()))
        body, node, contact, weight = (np.concatenate(e) for e in zip(*entries, strict=True))
        contacts = ContactSet(d, n, s, mu, body, node, contact, weight)
        done = np.einsum("ij,ij->i", n, contacts.relative(du))
        return replace(contacts, gap=d - done)

    def _push(
        self, x: list[np.ndarray], slide: list[np.ndarray], delta: list[np.ndarray]
    ) -> tuple[float, list[np.ndarray]]:
        """Contact forces through the bodies' step compliances, body-body and static
        together (`nnwarp.contact.compliance`): x and delta (each (n_b,3)) are moved in
        place; the deepest body-body depth met, and each body's nodes that carry a
        contact force."""
        keys, deepest = self._found(x, 0.0)
        # the last step's contacts stay until their force lets go: dropped as soon as a
        # node ended a step outside, two NNWarp beams chattered in a two-step cycle (18
        # and 12 contacts, kinetic energy stuck at 1.3e-2 J; 1e-11 J kept)
        known = set(keys)
        keys += [k for k in self._last if k not in known]
        pushed = [np.zeros(0, dtype=np.int64) for _ in self.parts]
        if not keys:
            return 0.0, pushed
        compliances = [p.compliance for p in self.parts]
        for p, xi in zip(self.parts, x, strict=True):
            p.compliance.stepped(xi - p.X)
        du = [np.zeros_like(xi) for xi in x]
        for sweep in range(SWEEPS):
            contacts = self._contact_set(keys, x, du, slide)
            start = np.array([self._last.get(k, (0.0, 0.0, 0.0)) for k in keys])
            force, _ = solve_contacts(contacts, compliances, self.tol, start)
            du = contact_displacements(contacts, compliances, force)
            if sweep == SWEEPS - 1:
                break  # what is still inside, the projection takes
            known = set(keys)
            moved = [a + b for a, b in zip(x, du, strict=True)]
            added = [k for k in self._found(moved, self.tol)[0] if k not in known]
            if not added:
                break
            keys = keys + added
        on = np.linalg.norm(force, axis=1) > 0
        self._last = {k: f for k, f, live in zip(keys, force, on, strict=True) if live}
        carried = on[contacts.contact] & (contacts.weight != 0)
        for i in range(len(self.parts)):
            x[i] += du[i]
            delta[i] += du[i]
            pushed[i] = np.unique(contacts.node[carried & (contacts.body == i)])
        return deepest, pushed

    def _hits(self, i: int, j: int, x: Sequence[np.ndarray]) -> tuple[np.ndarray, ...] | None:
        """Body i's surface nodes inside body j: (nodes, d, n, triangle nodes (c,3), w)."""
        a, b = self.parts[i], self.parts[j]
        p_all = x[i][a.surface]
        V = x[j][b.surface]
        lo, hi = V.min(axis=0), V.max(axis=0)
        if np.any(p_all.max(axis=0) < lo) or np.any(p_all.min(axis=0) > hi):
            return None  # broad phase: the boxes are apart
        near = np.all((p_all >= lo) & (p_all <= hi), axis=1)
        if not near.any():
            return None
        nodes = a.surface[near]
        d, n, face, w = surface_distance(x[i][nodes], V, b.faces)
        hit = d < 0
        if not hit.any():
            return None
        return nodes[hit], d[hit], n[hit], b.surface[b.faces[face[hit]]], w[hit]

    def _resolve(
        self, x: list[np.ndarray], slide: list[np.ndarray], delta: list[np.ndarray]
    ) -> float:
        """Separate the bodies in place (module docstring); the deepest depth met."""
        deepest = 0.0
        b = len(self.parts)
        for _ in range(self.iterations):
            moved = False
            for i in range(b):
                for j in range(b):
                    if i == j:
                        continue
                    found = self._hits(i, j, x)
                    if found is None:
                        continue
                    nodes, d, n, tri, w = found
                    deepest = max(deepest, float(-d.min()))
                    mu = float(np.sqrt(self.friction[i] * self.friction[j]))
                    a_inv = self.parts[i].inv_mass[nodes]  # (c,)
                    b_inv = self.parts[j].inv_mass[tri]  # (c,3)
                    den = a_inv + np.sum(w**2 * b_inv, axis=1)
                    ok = den > 0
                    if not ok.any():
                        continue
                    nodes, d, n, tri, w = nodes[ok], d[ok], n[ok], tri[ok], w[ok]
                    a_inv, b_inv, den = a_inv[ok], b_inv[ok], den[ok]
                    # the relative correction: -d n (normal), minus tau (friction)
                    rel = -d[:, None] * n
                    if mu > 0:
                        s = slide[i][nodes] - np.einsum("ck,ckj->cj", w, slide[j][tri])
                        s_t = s - np.sum(s * n, axis=1, keepdims=True) * n
                        length = np.linalg.norm(s_t, axis=1)
                        scale = np.minimum(1.0, mu * (-d) / np.maximum(length, 1e-300))
                        rel -= scale[:, None] * s_t
                    # each constraint moves its node and its triangle's vertices by
                    # opposite momenta, summed where several nodes push one vertex (the
                    # vertex side alone was averaged over them, PBD's constraint count:
                    # two free cubes left a collision with 3.2 x their momentum; both
                    # sides scaled by the count instead let the beam sink 0.7 % L into
                    # the pad and full FEM's slide off it)
                    share = rel / den[:, None]
                    dp = a_inv[:, None] * share
                    dx = -(b_inv * w)[:, :, None] * share[:, None, :]  # (c,3,3)
                    acc = np.zeros_like(x[j])
                    np.add.at(acc, tri.ravel(), dx.reshape(-1, 3))
                    for arr, add in ((x, dp), (delta, dp), (slide, dp)):
                        np.add.at(arr[i], nodes, add)
                    for arr in (x, delta, slide):
                        arr[j] += acc
                    moved = True
            if not moved:
                break
        return deepest

    def penetration(self, state: State, colliders: bool = True) -> float:
        """The deepest any body's surface node lies inside another body (or a static
        collider, with ``colliders``) at a state, m (>= 0)."""
        x = [p.X + s.u for p, s in zip(self.parts, self.split(state), strict=True)]
        deepest = 0.0
        for i in range(len(self.parts)):
            for j in range(len(self.parts)):
                if i != j and (found := self._hits(i, j, x)) is not None:
                    deepest = max(deepest, float(-found[1].min()))
            for c in self.colliders if colliders else ():
                d, _ = c.signed_distance(x[i][self.parts[i].surface])
                deepest = max(deepest, float(-d.min()))
        return deepest


class MultiBodyCheck:
    """The physics check (`nnwarp.sim.residual`) of each body of a `MultiBodySimulator`,
    as one `Residual` of the stacked state.

    Parameters
    ----------
    sim : the multi-body simulator.
    checks : one check per body (``step(before, u, forces) -> Residual``).
    """

    def __init__(self, sim: MultiBodySimulator, checks: Sequence[Any]) -> None:
        if len(checks) != len(sim.parts):
            raise ParameterError(f"need {len(sim.parts)} checks, got {len(checks)}")
        self.sim = sim
        self.checks = list(checks)

    def step(
        self, before: State, u: np.ndarray, forces: np.ndarray, exclude: np.ndarray | None = None
    ) -> Residual:
        """The combined residual: norms and scales summed in squares, nodal stacked,
        inverted elements summed, the smallest det F; the stacked nodes ``exclude`` (k,)
        are left out, as one body's check leaves them (the contact nodes, whose forces the
        check does not know: a scene read 30-53 with [[bodies]], 20-36 without)."""
        parts = []
        for p, c, s in zip(self.sim.parts, self.checks, self.sim.split(before), strict=True):
            own = None
            if exclude is not None:
                own = exclude[(exclude >= p.rows.start) & (exclude < p.rows.stop)] - p.rows.start
            parts.append(c.step(s, u[p.rows], forces[p.rows], exclude=own))
        norm = float(np.sqrt(sum(r.norm**2 for r in parts)))
        scale = float(np.sqrt(sum(r.scale**2 for r in parts)))
        round_off = float(np.sqrt(sum((r.floor * r.scale) ** 2 for r in parts)))
        return Residual(
            norm / scale if scale > 0 else 0.0,
            norm,
            scale,
            np.concatenate([r.nodal for r in parts]),
            int(sum(r.inverted for r in parts)),
            float(min(r.min_j for r in parts)),
            round_off / scale if scale > 0 else 0.0,
        )
