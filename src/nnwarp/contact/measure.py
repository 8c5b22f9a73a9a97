"""Figures of a contact run: penetration, popping, time to rest.

- `penetration`: the deepest any point lies inside any collider (the collider's signed
  distance, so a point on the surface has 0).
- `jump_ratio`: popping, as issue 22 states it ("no node jumps more than 3x its speed
  times dt in one frame"): for each node ``|x1 - x0| / (dt max(|v0|, |v1|))``, the
  frame's displacement over what its speed at either end of the frame would carry it;
  the larger of the two speeds, so a node that turns round (|v| ~ 0 at one end) is not
  a pop. Displacements below ``floor`` count as none (a body at rest, v ~ 1e-12).
- `rest_time`: the first time after which the kinetic energy stays below a fraction of
  a reference (the impact's).
- `static_on_floor`: the reference of a free body resting on a frictionless floor, a
  method's static pose with its base held on the floor (the Signorini solution where the
  whole base stays in contact).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from nnwarp.contact.colliders import Collider
from nnwarp.errors import ParameterError
from nnwarp.sim.registry import build
from nnwarp.sim.setup import Setup

__all__ = ["jump_ratio", "penetration", "rest_time", "static_on_floor"]


def penetration(colliders: Sequence[Collider], x: np.ndarray) -> float:
    """The deepest penetration (m, >= 0) of points x (n,3) into any of the colliders."""
    deepest = 0.0
    for collider in colliders:
        d, _ = collider.signed_distance(x)
        if d.size:
            deepest = max(deepest, float(-d.min()))
    return deepest


def jump_ratio(
    x0: np.ndarray, x1: np.ndarray, v0: np.ndarray, v1: np.ndarray, dt: float, floor: float
) -> float:
    """The largest popping ratio of one frame (module docstring).

    Parameters
    ----------
    x0, x1 : (n,3) world positions at the frame's start and end, m.
    v0, v1 : (n,3) world velocities there, m/s.
    dt : the frame's time step, s.
    floor : displacements (m) at or below it count as none.

    Returns
    -------
    max_i |x1_i - x0_i| / (dt max(|v0_i|, |v1_i|)) over the nodes that moved more than
    ``floor`` (0 when none did); inf for a node that moved with zero speed.
    """
    if not (dt > 0 and floor >= 0):
        raise ParameterError(f"need dt > 0 and floor >= 0, got dt={dt!r}, floor={floor!r}")
    jump = np.linalg.norm(np.asarray(x1) - np.asarray(x0), axis=1)
    speed = np.maximum(np.linalg.norm(v0, axis=1), np.linalg.norm(v1, axis=1))
    moved = jump > floor
    if not moved.any():
        return 0.0
    with np.errstate(divide="ignore"):
        return float(np.max(jump[moved] / (dt * speed[moved])))


def rest_time(
    times: np.ndarray, kinetic: np.ndarray, reference: float, fraction: float = 0.01
) -> float:
    """The first time after which the kinetic energy stays below ``fraction * reference``.

    Parameters
    ----------
    times : (k,) frame times, s, increasing.
    kinetic : (k,) kinetic energies at those times, J.
    reference : the energy it is measured against (e.g. just before the impact), J.
    fraction : the share of ``reference`` that counts as at rest.

    Returns
    -------
    The time of the first frame from which on every frame is below the threshold; inf
    when the last frame is not.
    """
    t, ke = np.asarray(times, dtype=float), np.asarray(kinetic, dtype=float)
    if t.shape != ke.shape or t.ndim != 1 or not t.size:
        raise ParameterError(
            f"times and kinetic must be equal 1-D arrays, got {t.shape}, {ke.shape}"
        )
    above = np.flatnonzero(ke >= fraction * reference)
    if not above.size:
        return float(t[0])
    if above[-1] == t.size - 1:
        return float("inf")
    return float(t[above[-1] + 1])


def static_on_floor(
    setup: Setup, base: np.ndarray, axis: int = 1, method: str = "linear"
) -> np.ndarray:
    """(n,3) the static pose of the body of ``setup`` under its loads by ``method``
    (`nnwarp.sim.registry`: "linear", "full", ...), with the nodes ``base`` (b,) held in
    component ``axis`` (the floor's normal) and free to spread along the floor, one of
    them pinned in the other two components and another in one, against the rigid
    motions (the pins carry no load: the loads are along the normal). It is the Signorini
    solution of a body on a frictionless floor where the whole base stays in contact,
    which a contact run at rest should reach."""
    X = setup.mesh.X
    base = np.asarray(base, dtype=np.int64)
    if base.size < 2:
        raise ParameterError(f"static_on_floor needs at least 2 base nodes, got {base.size}")
    others = [k for k in range(3) if k != axis]
    along = X[base][:, others]  # (b,2) the base nodes in the floor's plane
    centre = base[np.argmin(np.linalg.norm(along - along.mean(axis=0), axis=1))]
    side = base[np.argmax(X[base, others[0]])]
    fixed = np.concatenate(
        [3 * base + axis, [3 * centre + others[0], 3 * centre + others[1], 3 * side + others[1]]]
    )
    body = replace(setup.body, fixed_dofs=np.unique(np.concatenate([setup.body.fixed_dofs, fixed])))
    return build(method, replace(setup, body=body)).equilibrium(setup.forces())[0]
