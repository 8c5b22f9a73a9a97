"""The contact response through the step's compliance: contact forces found with the
pre-factorized matrix of the step, so the whole body answers them.

`nnwarp.contact.response` puts the nodes that ended a step inside a collider back on its
surface and leaves the rest of the body where the step put it: the neighbours keep their
response to a penetration that was undone, and at rest the body carries a spurious load
about as large as the reaction (a cube sagged 5-9 x its static sag, docs/contact.md).
Here the correction is the response of the step itself to contact forces. A step solves
A u1 = b with the constant matrix A = c_M M + c_C C + K of the integrator (the matrix a
linear or NNWarp step already holds factored); forces r on the contact nodes change u1
by A^-1 P^T r, so

    du = A^-1 P^T r,   W = P A^-1 P^T   (3c,3c) the Delassus operator,

with P the (3c,f) rows of each contact's frame (its normal n and two tangents), and r
(c,3) the contacts' forces in those frames, found by the discrete Signorini-Coulomb
conditions of the step (Moreau's time-stepping; Jean 1999, "The non-smooth contact
dynamics method"):

- normal: the gap after the correction g = d + n . du >= 0, r_n >= 0, g r_n = 0;
- friction: the tangential slide of the step s_t + du_t is 0 where |r_t| <= mu r_n
  (sticking), and r_t = -mu r_n s / |s| opposes it otherwise (sliding).

They are solved by projected Gauss-Seidel over the contacts (`GAUSS_SEIDEL_SWEEPS`). A
node pushed into a collider by the correction (a corner the body turned into the floor)
joins the contacts and the problem is solved again, up to `response.SWEEPS` times, at
the current positions (a curved collider's normals are taken again there). A node left
inside by more than the solves' round-off (`SOLVE_SLACK`) is then removed by the node
projection of `nnwarp.contact.response`, which also reports nodes it cannot free.

At rest the contact forces are the floor's reaction and the body stands in the static
equilibrium of the step's linear model: a 2^3 cube on a plane sags -1.937e-3 against
-1.937e-3 of the static solution with its base held on the floor.

A^-1's columns are formed per contact node (three solves, batched) and kept
(`StepCompliance`), so a body at rest pays no solve for W, and du is a product with the
kept columns (a solve where they would be too many, `STACKED_ENTRIES`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from nnwarp import compiled
from nnwarp.contact.response import ROUND_OFF, SWEEPS, ContactReport, ContactResponse
from nnwarp.sim.threads import blas_at_most

__all__ = [
    "COLUMN_CACHE_BYTES",
    "GAUSS_SEIDEL_SWEEPS",
    "CompliantResponse",
    "ContactSet",
    "StepCompliance",
    "contact_displacements",
    "contact_frames",
    "solve_contacts",
]

GAUSS_SEIDEL_SWEEPS = 3000
"""Sweeps of projected Gauss-Seidel over the contacts at most in one solve; it stops
earlier when no sweep moves any contact node by more than the tolerance."""

POSITION_TOL = 1e-12
"""Gauss-Seidel stops when a sweep moves no contact node by more than this times the
body's size (the bounding-box diagonal): what it leaves inside is then within the node
projection's round-off (`response.ROUND_OFF`), and the projection that follows has
nothing to do."""

SOLVE_SLACK = 1e-10
"""A contact node left less than this times the body's size inside a collider after the
correction is not projected: the step's solves with a float32 factor (1e-7 relative)
close the gaps to about that (the dragon's 3.4e-10 m of 5.5), and projecting it every
step cost 2 ms and the linear step's kept stiffness product (`adopt_correction`)."""

COLUMN_CACHE_BYTES = 256 * 2**20
"""The kept columns of A^-1 (one node's three) are dropped and formed again when they
would take more memory than this."""

STACKED_ENTRIES = 2_000_000
"""`StepCompliance` keeps the last block's columns side by side, and answers forces on
its nodes by a product with them, while they have at most this many entries (f x 3c:
the beam's 1,875 DOFs with 45 contact rows are 84,375); a bigger set is answered by a
solve, which is then the cheaper of the two."""

_jit = compiled.jit(cache=True, nogil=True, error_model="numpy")


def contact_frames(normals: np.ndarray) -> np.ndarray:
    """(c,3,3) orthonormal frames whose columns are the normal n and two tangents, for
    unit normals (c,3)."""
    n = np.asarray(normals, dtype=np.float64)
    # the cross product with the world axis least aligned with n: never degenerate
    least = np.argmin(np.abs(n), axis=1)
    t1 = np.zeros_like(n)
    for k in range(3):  # n x e_k = (n_(k+2), -n_(k+1)) in components (k+1, k+2)
        on = least == k
        t1[on, (k + 1) % 3] = n[on, (k + 2) % 3]
        t1[on, (k + 2) % 3] = -n[on, (k + 1) % 3]
    t1 /= np.sqrt(np.sum(t1 * t1, axis=1))[:, None]
    t2 = n[:, [1, 2, 0]] * t1[:, [2, 0, 1]] - n[:, [2, 0, 1]] * t1[:, [1, 2, 0]]
    return np.stack([n, t1, t2], axis=2)


class StepCompliance:
    """Blocks of A^-1, the inverse of a step's system matrix, on a body's contact nodes,
    and its response to forces on them.

    A node's three columns of A^-1 are formed on its first contact (batched solves) and
    kept (`COLUMN_CACHE_BYTES`); the block of the last set of nodes is kept too, and, while
    it is small (`STACKED_ENTRIES`), its columns side by side, so the response to the
    contact forces is a product instead of a solve.

    Parameters
    ----------
    solve : the solve x = A^-1 b of the step's factor, for b of shape (f,) or (f,m).
    free_dofs : (f,) the global DOFs ``3 * node + component`` that A is over, in its order.
    n_nodes : nodes of the mesh.
    at : for a step matrix that changes from step to step (full FEM's Hessian), the hook
        that tells it the step's end displacement (`nnwarp.contact.simulator.StepSolve`):
        `stepped` then passes it on and drops what was kept; None for a constant one.
    """

    def __init__(
        self,
        solve: Callable[[np.ndarray], np.ndarray],
        free_dofs: np.ndarray,
        n_nodes: int,
        at: Callable[[np.ndarray], None] | None = None,
    ) -> None:
        self._solve = solve
        self._at = at
        self.changes = at is not None
        self.free_dofs = np.asarray(free_dofs, dtype=np.int64)
        self.n_nodes = int(n_nodes)
        self.where = np.full(3 * self.n_nodes, -1, dtype=np.int64)
        self.where[self.free_dofs] = np.arange(self.free_dofs.size)
        self._columns: dict[int, np.ndarray] = {}  # node -> (f,3), zero for a held component
        # the last block: (its nodes' bytes, (3c,3c), (f,3c) its columns or None)
        self._block: tuple[bytes, np.ndarray, np.ndarray | None] | None = None

    def stepped(self, u: np.ndarray) -> None:
        """The simulator took a step to displacement u (n,3): where its matrix changes,
        it is told u, and the kept columns and block, of the old matrix, are dropped."""
        if self._at is not None:
            self._at(u)
            self._columns = {}
            self._block = None

    def _dofs(self, nodes: np.ndarray) -> np.ndarray:
        """(3c,) the free-DOF positions of the nodes' components, -1 where held."""
        return self.where[(3 * np.asarray(nodes, dtype=np.int64)[:, None] + np.arange(3)).ravel()]

    def _columns_of(self, nodes: np.ndarray) -> list[np.ndarray]:
        """A^-1's columns (f,3) of each node's three components."""
        missing = [int(j) for j in np.unique(nodes) if int(j) not in self._columns]
        if missing:
            per_node = self.free_dofs.size * 3 * 8
            if per_node * (len(self._columns) + len(missing)) > COLUMN_CACHE_BYTES:
                keep = set(int(j) for j in nodes)
                self._columns = {j: c for j, c in self._columns.items() if j in keep}
            dofs = self._dofs(np.asarray(missing))
            live = np.flatnonzero(dofs >= 0)
            solved = np.zeros((self.free_dofs.size, dofs.size))
            if live.size:
                unit = np.zeros((self.free_dofs.size, live.size))
                unit[dofs[live], np.arange(live.size)] = 1.0
                x = np.asarray(self._solve(unit), dtype=np.float64).reshape(-1, live.size)
                solved[:, live] = x
            for i, j in enumerate(missing):
                self._columns[j] = solved[:, 3 * i : 3 * i + 3]
        return [self._columns[int(j)] for j in nodes]

    def block(self, nodes: np.ndarray) -> np.ndarray:
        """(3c,3c) the block of A^-1 between the nodes' (c,) components, in world axes (a
        node may repeat: one in two colliders); zero rows and columns for held ones."""
        nodes = np.asarray(nodes, dtype=np.int64)
        key = nodes.tobytes()
        if self._block is None or self._block[0] != key:  # the same contacts: kept
            columns = self._columns_of(nodes)
            dofs = self._dofs(nodes)
            live = dofs >= 0
            C = np.zeros((dofs.size, dofs.size))
            small = self.free_dofs.size * dofs.size <= STACKED_ENTRIES
            stacked = np.concatenate(columns, axis=1) if small else None
            if stacked is not None:
                C[live] = stacked[dofs[live]]
            else:
                for k, column in enumerate(columns):
                    C[live, 3 * k : 3 * k + 3] = column[dofs[live]]
            self._block = (key, C, stacked)
        return self._block[1]

    def displacement(self, nodes: np.ndarray, forces: np.ndarray) -> np.ndarray:
        """(n,3) A^-1's response to world forces (c,3) on the nodes (c,): the product with
        the kept columns where they are those of ``nodes``, one solve otherwise."""
        nodes = np.asarray(nodes, dtype=np.int64)
        out = np.zeros(3 * self.n_nodes)
        kept = self._block
        if kept is not None and kept[2] is not None and kept[0] == nodes.tobytes():
            out[self.free_dofs] = kept[2] @ np.asarray(forces, dtype=np.float64).ravel()
            return out.reshape(-1, 3)
        b = np.zeros(3 * self.n_nodes)
        np.add.at(b, (3 * nodes[:, None] + np.arange(3)).ravel(), forces.ravel())
        with blas_at_most(1):  # one solve of a step: one thread is faster (nnwarp.sim.threads)
            out[self.free_dofs] = np.asarray(self._solve(b[self.free_dofs]), dtype=np.float64)
        return out.reshape(-1, 3)


@_jit
def _gauss_seidel(
    W: np.ndarray, b: np.ndarray, mu: np.ndarray, r: np.ndarray, tol: float, sweeps: int
) -> int:
    """Projected Gauss-Seidel on the contacts' Signorini-Coulomb conditions (module
    docstring): W (3c,3c) the Delassus operator in the contacts' frames (normal first),
    b (3c,) each contact's gap and tangential slide before the correction, mu (c,) their
    friction, r (3c,) the forces, updated in place from the start given. Returns the
    sweeps it took (``sweeps + 1`` when it did not reach ``tol``, a move in metres)."""
    c = mu.shape[0]
    for sweep in range(sweeps):
        biggest = 0.0
        for j in range(c):
            J = 3 * j
            w00 = W[J, J]
            if not w00 > 0.0:  # a contact its held components keep from moving
                continue
            y0 = b[J]
            y1 = b[J + 1]
            y2 = b[J + 2]
            for k in range(3 * c):
                rk = r[k]
                y0 += W[J, k] * rk
                y1 += W[J + 1, k] * rk
                y2 += W[J + 2, k] * rk
            rn = max(0.0, r[J] - y0 / w00)
            dn = rn - r[J]
            r[J] = rn
            y1 += W[J + 1, J] * dn
            y2 += W[J + 2, J] * dn
            move = abs(dn) * w00
            if mu[j] > 0.0:
                a11 = W[J + 1, J + 1]
                a12 = W[J + 1, J + 2]
                a22 = W[J + 2, J + 2]
                eps = 1e-12 * (a11 + a22) + 1e-300
                a11 += eps
                a22 += eps
                det = a11 * a22 - a12 * a12
                t1 = r[J + 1] - (a22 * y1 - a12 * y2) / det
                t2 = r[J + 2] - (a11 * y2 - a12 * y1) / det
                limit = mu[j] * rn
                length = (t1 * t1 + t2 * t2) ** 0.5
                if length > limit:
                    scale = limit / length
                    t1 *= scale
                    t2 *= scale
                d1 = t1 - r[J + 1]
                d2 = t2 - r[J + 2]
                r[J + 1] = t1
                r[J + 2] = t2
                move = max(move, abs(a11 * d1 + a12 * d2), abs(a12 * d1 + a22 * d2))
            biggest = max(biggest, move)
        if biggest <= tol:
            return sweep + 1
    return sweeps + 1


@dataclass(frozen=True)
class ContactSet:
    """c contacts of a step, linearized at the current positions, and the body nodes
    each pushes (e entries): a node on a static collider is one entry of weight 1; a node
    of one body on a triangle of another is four, the node's (+1) and the triangle's
    vertices' (-w_k, its closest point's barycentric coordinates), so each contact's
    force acts on both bodies, equal and opposite.

    Attributes
    ----------
    gap : (c,) the normal gap the forces must close to >= 0, less what the current
        correction already did (``d - n . du``).
    normal : (c,3) unit normals, from the obstacle toward the node.
    slide : (c,3) the step's relative motion that friction resists.
    friction : (c,) Coulomb coefficients.
    body, node, contact : (e,) the entries' body, node (of that body) and contact.
    weight : (e,) the entries' weights.
    """

    gap: np.ndarray
    normal: np.ndarray
    slide: np.ndarray
    friction: np.ndarray
    body: np.ndarray
    node: np.ndarray
    contact: np.ndarray
    weight: np.ndarray

    @classmethod
    def of_nodes(
        cls, gap: np.ndarray, normal: np.ndarray, slide: np.ndarray, friction: np.ndarray,
        nodes: np.ndarray,
    ) -> ContactSet:  # fmt: skip
        """c contacts of one body's nodes (c,) on static colliders."""
        c = len(nodes)
        return cls(
            gap, normal, slide, friction, np.zeros(c, dtype=np.int64),
            np.asarray(nodes, dtype=np.int64), np.arange(c), np.ones(c),
        )  # fmt: skip

    def relative(self, displacements: Sequence[np.ndarray]) -> np.ndarray:
        """(c,3) each contact's relative displacement: the weighted sum of its entries'
        rows of the bodies' displacements (each (n_b,3))."""
        out = np.zeros((len(self.gap), 3))
        for b, du in enumerate(displacements):
            on = self.body == b
            np.add.at(out, self.contact[on], self.weight[on, None] * du[self.node[on]])
        return out


def solve_contacts(
    contacts: ContactSet,
    compliances: Sequence[StepCompliance],
    tol: float,
    start: np.ndarray | None = None,
    cache: dict | None = None,
) -> tuple[np.ndarray, int]:
    """The contacts' forces (c,3), in world axes, that meet the discrete Signorini-Coulomb
    conditions through the bodies' step compliances (module docstring), and the
    Gauss-Seidel sweeps it took.

    Parameters
    ----------
    contacts : the contacts and the nodes they push.
    compliances : each body's `StepCompliance`, in the order of ``contacts.body``.
    tol : the move in metres below which a sweep ends the solve.
    start : (c,3) world forces to start from (the last step's, at rest); default zero.
    cache : a dict kept by the caller, where the frames and the Delassus operator of the
        last call are kept and taken again while the entries and the normals are the
        same (a body at rest on planes); None: formed every call.
    """
    c = len(contacts.gap)
    R, W = _delassus(contacts, compliances, cache)
    b = np.empty((c, 3))
    b[:, 0] = contacts.gap
    b[:, 1:] = np.einsum("cij,ci->cj", R[:, :, 1:], contacts.slide)
    r = np.zeros(3 * c) if start is None else np.einsum("cij,ci->cj", R, start).ravel()
    sweeps = _gauss_seidel(W, b.ravel(), contacts.friction, r, tol, GAUSS_SEIDEL_SWEEPS)
    return np.einsum("cij,cj->ci", R, r.reshape(c, 3)), sweeps


def _delassus(
    contacts: ContactSet, compliances: Sequence[StepCompliance], cache: dict | None
) -> tuple[np.ndarray, np.ndarray]:
    """(R (c,3,3) the contacts' frames, W (3c,3c) the Delassus operator in them)."""
    parts = (contacts.body, contacts.node, contacts.contact, contacts.weight, contacts.normal)
    key = b"".join(np.ascontiguousarray(a).tobytes() for a in parts)
    if cache is not None and cache.get("key") == key:
        return cache["R"], cache["W"]
    c = len(contacts.gap)
    R = contact_frames(contacts.normal)  # (c,3,3)
    W = np.zeros((3 * c, 3 * c))
    for b, compliance in enumerate(compliances):
        on = np.flatnonzero(contacts.body == b)
        if not on.size:
            continue
        C = compliance.block(contacts.node[on])  # (3e,3e) world
        G = np.zeros((3 * on.size, 3 * c))  # entry displacement per contact-frame force
        rows = 3 * np.arange(on.size)[:, None, None] + np.arange(3)[None, :, None]
        cols = 3 * contacts.contact[on][:, None, None] + np.arange(3)[None, None, :]
        G[rows, cols] = contacts.weight[on, None, None] * R[contacts.contact[on]]
        W += G.T @ C @ G
    W = 0.5 * (W + W.T)
    if cache is not None:
        cache.update(key=key, R=R, W=W)
    return R, W


def contact_displacements(
    contacts: ContactSet, compliances: Sequence[StepCompliance], forces: np.ndarray
) -> list[np.ndarray]:
    """Each body's (n_b,3) response to the contacts' world forces (c,3), one solve a body
    that some contact pushes (zeros for the others)."""
    out = []
    for b, compliance in enumerate(compliances):
        on = contacts.body == b
        if not on.any():
            out.append(np.zeros((compliance.n_nodes, 3)))
            continue
        push = contacts.weight[on, None] * forces[contacts.contact[on]]
        out.append(compliance.displacement(contacts.node[on], push))
    return out


class CompliantResponse:
    """Contact forces through the step's compliance (module docstring), then the node
    projection for what round-off leaves.

    Parameters
    ----------
    projection : the node projection over the same colliders and candidate nodes (its
        ``nodes`` are the candidates).
    solve, free_dofs : the step's factor solve and the DOFs it is over (`StepCompliance`).
    n_nodes : nodes of the mesh.
    size : the body's size (its bounding-box diagonal), the scale of the tolerance.
    at : the step matrix's hook where it changes from step to step (`StepCompliance`);
        the caller calls ``compliance.stepped(u)`` after each step.

    Attributes
    ----------
    sweeps : Gauss-Seidel sweeps of the last correction's last solve.
    forces : (c,3) the last correction's contact forces in world axes, on ``force_nodes``.
    nodal_forces : (n,3) those forces on the mesh's nodes where the last correction was
        exactly the step's answer to them (no projection after it), else None.
    """

    def __init__(
        self,
        projection: ContactResponse,
        solve: Callable[[np.ndarray], np.ndarray],
        free_dofs: np.ndarray,
        n_nodes: int,
        size: float,
        at: Callable[[np.ndarray], None] | None = None,
    ) -> None:
        self.projection = projection
        self.compliance = StepCompliance(solve, free_dofs, n_nodes, at)
        self.size = float(size)
        self.tol = POSITION_TOL * self.size
        self.sweeps = 0
        self.force_nodes = np.zeros(0, dtype=np.int64)
        self.forces = np.zeros((0, 3))
        self._last: dict[tuple[int, int], np.ndarray] = {}  # warm start: pair -> force
        self._cache: dict = {}  # the last Delassus operator (`solve_contacts`)
        self.nodal_forces: np.ndarray | None = None

    @property
    def colliders(self) -> tuple:
        return self.projection.colliders

    def reset(self) -> None:
        """Forget the last step's contacts and forces (a new run)."""
        self._last = {}
        self.force_nodes = np.zeros(0, dtype=np.int64)
        self.forces = np.zeros((0, 3))
        self.nodal_forces = None

    def _inside(self, x: np.ndarray, tol: float, with_depths: bool = False) -> tuple:
        """(collider, candidate row) pairs of the candidates at x (k,3) more than
        ``tol`` inside a collider, and the deepest depth (0 when none); with
        ``with_depths`` also each pair's depth."""
        pairs, depth, depths = [], 0.0, []
        for i, collider in enumerate(self.colliders):
            hit = self.projection.inside(collider, x, tol)
            if hit is not None:
                pairs += [(i, int(row)) for row in hit[0]]
                depth = max(depth, float(-hit[1].min()))
                depths += (-hit[1]).tolist()
        return (pairs, depth, depths) if with_depths else (pairs, depth)

    def correct(self, x1: np.ndarray, slide: np.ndarray) -> tuple[np.ndarray, ContactReport]:
        """The correction of a step's end positions x1 (n,3), with friction on the step's
        slide (n,3) (`ContactResponse.correct`): (delta (n,3) to add to the step's
        displacement, everywhere on the body, and the report, whose nodes are those that
        carry a contact force or were projected)."""
        cand = self.projection.nodes
        delta = np.zeros_like(np.asarray(x1, dtype=np.float64))
        self.nodal_forces = None
        if self.compliance.changes:  # (the caller told it the step: `StepCompliance.stepped`)
            self._cache.clear()
        if not cand.size:
            return delta, ContactReport(cand, 0.0)
        p1 = np.array(x1[cand], dtype=np.float64)
        s = np.array(slide[cand], dtype=np.float64)
        # a node within round-off of the surface counts as on it, as in the projection's
        # later sweeps (`response.ROUND_OFF`); Gauss-Seidel goes below that, so the
        # projection after it has nothing to do (at the size's 1e-12 alone it left the
        # dragon's contacts 2-5e-12 inside, and the projection then ran every step: 2 ms)
        round_off = ROUND_OFF * (1.0 + float(np.abs(p1).max()))
        tol = min(self.tol, 0.5 * round_off)
        pairs, depth = self._inside(p1, 0.0)
        known = set(pairs)  # the last step's contacts stay until their force lets go
        pairs += [q for q in self._last if q not in known]
        if not pairs:
            return delta, ContactReport(np.zeros(0, dtype=np.int64), 0.0)
        slop = self.tol
        du = np.zeros_like(p1)
        du_all = delta
        force = np.zeros((0, 3))
        for sweep in range(SWEEPS):
            force = self._solve_pairs(pairs, p1, s, du, tol)
            rows = np.array([k for _, k in pairs])
            du_all = self.compliance.displacement(cand[rows], force)
            du = du_all[cand]
            known = set(pairs)
            inside, _, depths = self._inside(p1 + du, 0.0, with_depths=True)
            added = [q for q, e in zip(inside, depths, strict=True) if e > slop and q not in known]
            if not added or sweep == SWEEPS - 1:  # (the last: the projection takes the rest)
                break
            pairs = pairs + added
        rows = np.array([k for _, k in pairs])
        pushing = np.linalg.norm(force, axis=1) > 0
        self._last = {q: f for q, f, on in zip(pairs, force, pushing, strict=True) if on}
        self.force_nodes, self.forces = cand[rows[pushing]], force[pushing]
        # a float32 factor's solves (the step's, 1e-7 relative) leave the contacts up to
        # about 1e-10 of the size inside (the dragon: 3.4e-10 m of 5.5): that much is left
        slack = max(round_off, SOLVE_SLACK * self.size)
        if all(e <= slack for e in depths):
            nodal = np.zeros_like(delta)
            np.add.at(nodal, cand[rows], force)
            self.nodal_forces = nodal
            return du_all, ContactReport(cand[rows[pushing]], depth)
        cleanup, report = self.projection.correct(x1 + du_all, np.zeros_like(x1))
        nodes = np.union1d(cand[rows[pushing]], report.nodes)
        out = ContactReport(nodes, depth, report.remaining, report.remaining_depth)
        return du_all + cleanup, out

    def _solve_pairs(
        self,
        pairs: list[tuple[int, int]],
        p1: np.ndarray,
        s: np.ndarray,
        du: np.ndarray,
        tol: float,
    ) -> np.ndarray:
        """(c,3) world forces on the pairs' nodes that meet the contact conditions,
        linearized at the positions p1 + du (k,3) of the candidates, to the move ``tol``."""
        which = np.array(pairs, dtype=np.int64)  # (c,2) collider, candidate row
        rows = which[:, 1]
        d = np.empty(len(pairs))
        n = np.empty((len(pairs), 3))
        mu = np.empty(len(pairs))
        for i, collider in enumerate(self.colliders):
            mine = np.flatnonzero(which[:, 0] == i)
            if mine.size:
                d[mine], n[mine] = collider.signed_distance(p1[rows[mine]] + du[rows[mine]])
                mu[mine] = collider.friction
        gap = d - np.einsum("ij,ij->i", n, du[rows])  # less what du already did
        nodes = self.projection.nodes[rows]
        contacts = ContactSet.of_nodes(gap, n, s[rows], mu, nodes)
        start = np.array([self._last.get(q, (0.0, 0.0, 0.0)) for q in pairs])
        force, self.sweeps = solve_contacts(contacts, [self.compliance], tol, start, self._cache)
        return force
