"""The contact response: nodes that ended a step inside a collider are put back on its
surface, with Coulomb friction on what they slid.

This is a position-level projection after the step (the "constraint projection" of
position-based dynamics), applied to the body's boundary nodes that are free in x, y
and z. For a node at x1 (after the step, from x0) inside a collider (d < 0, normal n):

- normal part: x1 += -d n, which puts it on the surface (``x - d n`` is the closest
  surface point, `nnwarp.contact.colliders`);
- friction: the step's tangential slide s_t = (x1 - x0) - ((x1 - x0) . n) n is undone
  up to mu |d| (a discrete Coulomb cone: the tangential correction is at most mu times
  the normal one, both being impulses times dt / m): ``x1 -= min(1, mu |d| / |s_t|) s_t``,
  so a node sticks where |s_t| <= mu |d| and slides, slowed, otherwise.

Colliders are processed one after another, in sweeps over all of them until no node is
inside any (at most `SWEEPS`): pushed out of one collider, a node may land in another
(a block sunk into the floor, two overlapping spheres), which one pass left it inside
(2 cm deep in the floor, 0.14 in a sphere). A node held in some components (a roller, a
symmetry plane) is moved in its free components only; one still inside after the last
sweep is reported (`ContactReport.remaining`). The simulator (`nnwarp.contact.simulator`)
then gives the corrected positions velocities and accelerations by the integrator's own
update, so a node that rests on a surface has zero normal velocity and the body settles
without hopping.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from nnwarp.contact.colliders import Collider
from nnwarp.errors import ParameterError

__all__ = ["SWEEPS", "ContactReport", "ContactResponse"]

ROUND_OFF = 1e-12
"""After the first sweep, a node less than this times (1 + its largest coordinate) inside a
collider counts as on its surface: a push out of one sphere into another ends within
round-off of the first (7e-14 inside), which is no penetration to sweep again or report."""

HELD_NORMAL = 1e-3
"""A held node moves along the free part m of the normal n, by -d / (n . m) so that it
reaches the surface of a plane; where n . m is below this (the normal lies in its held
components, 88 degrees or more) it cannot leave, and stays (reported)."""

SWEEPS = 8
"""Sweeps over the colliders at most in one correction: a node pushed out of one into
another is pushed out again in the next sweep (a corner of two planes or a block on the
floor settles in two; a node between two overlapping spheres in a few more)."""


@dataclass(frozen=True)
class ContactReport:
    """What one `ContactResponse.correct` call did.

    Attributes
    ----------
    nodes : (c,) the nodes it moved, sorted.
    depth : the deepest penetration it removed (>= 0; 0 when no node was inside).
    remaining : (e,) the nodes still inside a collider after the last sweep (a node
        whose held components keep it in, or one caught between colliders), sorted.
    remaining_depth : how deep the deepest of those is (0 when none is).
    """

    nodes: np.ndarray
    depth: float
    remaining: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    remaining_depth: float = 0.0

    @property
    def active(self) -> bool:
        return bool(self.nodes.size)


class ContactResponse:
    """Projection of penetrating nodes onto the colliders' surfaces, with friction.

    Parameters
    ----------
    colliders : the static colliders.
    nodes : (k,) the candidate nodes (e.g. the boundary nodes that are not anchored).
    held : (k,3) bool, the components of each candidate that its constraints hold (a
        roller's, a symmetry plane's), which the correction leaves alone; None: none.
    """

    def __init__(
        self, colliders: Sequence[Collider], nodes: np.ndarray, held: np.ndarray | None = None
    ) -> None:
        self.colliders = tuple(colliders)
        for i, c in enumerate(self.colliders):
            if not isinstance(c, Collider):
                raise ParameterError(f"collider #{i + 1} is not a Collider: {type(c).__name__}")
        nodes = np.asarray(nodes)
        if nodes.ndim != 1 or (nodes.size and not np.issubdtype(nodes.dtype, np.integer)):
            raise ParameterError(
                f"contact nodes must be a 1-D array of node indices, got {nodes!r}"
            )
        self.nodes, first = np.unique(nodes.astype(np.int64), return_index=True)
        self.free: np.ndarray | None = None  # (k,3) float, 0 on held components
        if held is not None:
            held = np.asarray(held, dtype=bool)
            if held.shape != (len(nodes), 3):
                raise ParameterError(
                    f"held must be ({len(nodes)},3) bool, one row a contact node, got {held.shape}"
                )
            if held[first].any():
                self.free = (~held[first]).astype(np.float64)

    def correct(self, x1: np.ndarray, slide: np.ndarray) -> tuple[np.ndarray, ContactReport]:
        """The correction of a step's end positions.

        Parameters
        ----------
        x1 : (n,3) world positions at the end of the step.
        slide : (n,3) the step's motion that friction resists: x1 - x0, or (for a warped
            simulator) the step of the linear state it warps.

        Returns
        -------
        delta : (n,3) what to add to x1 (zero on nodes not in contact).
        report : the nodes moved and the deepest penetration.
        """
        delta = np.zeros_like(np.asarray(x1, dtype=np.float64))
        moved: list[np.ndarray] = []
        depth = 0.0
        if not self.nodes.size:
            return delta, ContactReport(self.nodes, depth)
        cand = self.nodes
        p1 = np.array(x1[cand], dtype=np.float64)
        moved_by = np.array(slide[cand], dtype=np.float64)
        # after the first sweep a node within round-off of a surface counts as on it
        slop = ROUND_OFF * (1.0 + float(np.abs(p1).max()))
        for sweep in range(SWEEPS):
            inside = False
            for collider in self.colliders:
                hit = self._push_out(collider, p1, moved_by, slop if sweep else 0.0)
                if hit is None:
                    continue
                rows, d = hit
                depth = max(depth, float(-d.min()))
                moved.append(rows)
                inside = True
            if not inside:
                break
        remaining, deepest = (
            self._still_inside(p1, slop) if inside else (np.zeros(0, np.int64), 0.0)
        )
        if not moved:
            return delta, ContactReport(np.zeros(0, dtype=np.int64), 0.0)
        rows = np.unique(np.concatenate(moved))
        delta[cand[rows]] = p1[rows] - x1[cand[rows]]
        return delta, ContactReport(cand[rows], depth, cand[remaining], deepest)

    def inside(
        self, collider: Collider, p: np.ndarray, slop: float
    ) -> tuple[np.ndarray, ...] | None:
        """(rows, d, n) of the candidates at p (k,3) more than ``slop`` inside
        ``collider``, or None."""
        box = collider.bounds()
        rows = np.arange(len(p))
        if box is not None:  # outside its bounding box, no point is inside it
            rows = rows[np.all((p >= box[0]) & (p <= box[1]), axis=1)]
        if not rows.size:
            return None
        d, n = collider.signed_distance(p[rows])
        hit = d < -slop
        if not hit.any():
            return None
        return rows[hit], d[hit], n[hit]

    def _push_out(
        self, collider: Collider, p1: np.ndarray, moved_by: np.ndarray, slop: float
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """Put the candidates at p1 (k,3) more than ``slop`` inside ``collider`` on its
        surface with friction on their slide moved_by (k,3), both updated in place
        (module docstring); (rows, d) of those it moved, or None."""
        found = self.inside(collider, p1, slop)
        if found is None:
            return None
        rows, d, n = found
        if self.free is None:
            step = -d[:, None] * n
        else:  # along the normal's free part m, as far as takes the node to the surface
            m = n * self.free[rows]
            along = np.sum(n * m, axis=1)
            reach = np.where(along > HELD_NORMAL, -d / np.maximum(along, HELD_NORMAL), 0.0)
            step = reach[:, None] * m
        mu = collider.friction
        if mu > 0:
            s = moved_by[rows]
            s_t = s - np.sum(s * n, axis=1, keepdims=True) * n
            length = np.linalg.norm(s_t, axis=1)
            scale = np.minimum(1.0, mu * (-d) / np.maximum(length, 1e-300))
            friction = scale[:, None] * s_t
            step -= friction if self.free is None else friction * self.free[rows]
        p1[rows] += step
        moved_by[rows] += step  # a later collider sees what this one left
        return rows, d

    def _still_inside(self, p: np.ndarray, slop: float) -> tuple[np.ndarray, float]:
        """(rows, deepest depth) of the candidates at p (k,3) more than ``slop`` inside
        some collider."""
        rows, deepest = [], 0.0
        for collider in self.colliders:
            found = self.inside(collider, p, slop)
            if found is not None:
                rows.append(found[0])
                deepest = max(deepest, float(-found[1].min()))
        return (np.unique(np.concatenate(rows)) if rows else np.zeros(0, np.int64)), deepest
