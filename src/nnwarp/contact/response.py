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

Colliders are processed one after another, so a node in a corner between two of them
ends outside both. The simulator (`nnwarp.contact.simulator`) then gives the corrected
positions velocities and accelerations by the integrator's own update, so a node that
rests on a surface has zero normal velocity and the body settles without hopping.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from nnwarp.contact.colliders import Collider
from nnwarp.errors import ParameterError

__all__ = ["ContactReport", "ContactResponse"]


@dataclass(frozen=True)
class ContactReport:
    """What one `ContactResponse.correct` call did.

    Attributes
    ----------
    nodes : (c,) the nodes it moved, sorted.
    depth : the deepest penetration it removed (>= 0; 0 when no node was inside).
    """

    nodes: np.ndarray
    depth: float

    @property
    def active(self) -> bool:
        return bool(self.nodes.size)


class ContactResponse:
    """Projection of penetrating nodes onto the colliders' surfaces, with friction.

    Parameters
    ----------
    colliders : the static colliders.
    nodes : (k,) the candidate nodes (e.g. the boundary nodes that are not fixed).
    """

    def __init__(self, colliders: Sequence[Collider], nodes: np.ndarray) -> None:
        self.colliders = tuple(colliders)
        for i, c in enumerate(self.colliders):
            if not isinstance(c, Collider):
                raise ParameterError(f"collider #{i + 1} is not a Collider: {type(c).__name__}")
        nodes = np.asarray(nodes)
        if nodes.ndim != 1 or (nodes.size and not np.issubdtype(nodes.dtype, np.integer)):
            raise ParameterError(
                f"contact nodes must be a 1-D array of node indices, got {nodes!r}"
            )
        self.nodes = np.unique(nodes.astype(np.int64))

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
        for collider in self.colliders:
            box = collider.bounds()
            rows = np.arange(len(cand))
            if box is not None:  # outside its bounding box, no point is inside it
                inside = np.all((p1 >= box[0]) & (p1 <= box[1]), axis=1)
                rows = rows[inside]
            if not rows.size:
                continue
            d, n = collider.signed_distance(p1[rows])
            hit = d < 0
            if not hit.any():
                continue
            rows, d, n = rows[hit], d[hit], n[hit]
            depth = max(depth, float(-d.min()))
            step = -d[:, None] * n
            mu = collider.friction
            if mu > 0:
                s = moved_by[rows]
                s_t = s - np.sum(s * n, axis=1, keepdims=True) * n
                length = np.linalg.norm(s_t, axis=1)
                scale = np.minimum(1.0, mu * (-d) / np.maximum(length, 1e-300))
                step -= scale[:, None] * s_t
            p1[rows] += step
            moved_by[rows] += step  # a later collider sees what this one left
            moved.append(rows)
        if not moved:
            return delta, ContactReport(np.zeros(0, dtype=np.int64), 0.0)
        rows = np.unique(np.concatenate(moved))
        delta[cand[rows]] = p1[rows] - x1[cand[rows]]
        return delta, ContactReport(cand[rows], depth)
