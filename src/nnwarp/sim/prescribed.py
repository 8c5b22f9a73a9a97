"""Prescribed displacements: constrained DOFs that move (a pulled end, a twisted end).

A `Motion` says where a set of nodes goes: a translation and a rotation about an axis,
reached after ``ramp`` seconds and held afterwards. `Prescribed` applies it to chosen
nodes and components, and `PrescribedDisplacements` gathers the prescribed DOFs of a
body and their values at any time. The simulators hold those DOFs at the values of the
time they step to (`nnwarp.sim.linear.Dynamics`), and a static solve at the final ones.

On the free DOFs f of a body with prescribed DOFs p and values g, the step's equations
``A_ff u_f + A_fp g = b_f`` put the coupling to the right-hand side: with a lumped mass
and Rayleigh damping that is ``-(c_C beta + 1) K_fp g1 + beta K_fp (c_C g0 + ...)``,
the integrator's own inertial terms of the prescribed DOFs (`Dynamics.coupling`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.mesh.anchors import component_dofs


def _vector3(value: Sequence[float], name: str) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ParameterError(f"{name} must be 3 finite numbers, got {value!r}")
    return v


def rotation_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3,3) rotation by ``angle`` radians about the unit vector ``axis`` (Rodrigues)."""
    k = np.asarray(axis, dtype=np.float64)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx)


@dataclass(frozen=True)
class Motion:
    """Displacement of rest points X as a function of time: the points turn by
    ``angle`` radians about the axis through ``center`` and then shift by
    ``translation``; both grow linearly from zero at t = 0 to full at t = ``ramp`` and
    hold afterwards.

    Parameters
    ----------
    translation : (3,) final shift.
    axis : (3,) rotation axis (normalized here); needed when ``angle`` is not zero.
    angle : final rotation angle, radians.
    center : (3,) a point on the rotation axis.
    ramp : seconds to reach the final motion, >= 0; 0: applied in the first step. At
        t = 0 the motion is always zero, so a body starts at rest.
    """

    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] | None = None
    angle: float = 0.0
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ramp: float = 0.0

    def __post_init__(self) -> None:
        for name in ("translation", "center"):
            value = _vector3(getattr(self, name), name)
            object.__setattr__(self, name, tuple(float(c) for c in value))
        if not (math.isfinite(self.angle) and math.isfinite(self.ramp) and self.ramp >= 0):
            raise ParameterError(
                f"a motion needs a finite angle and a ramp >= 0 s, got {self.angle}, {self.ramp}"
            )
        if self.angle != 0.0:
            if self.axis is None:
                raise ParameterError("a rotating motion needs an axis")
            axis = _vector3(self.axis, "axis")
            norm = float(np.linalg.norm(axis))
            if norm == 0.0:
                raise ParameterError("the rotation axis must not be zero")
            object.__setattr__(self, "axis", tuple(float(c) / norm for c in axis))

    def fraction(self, time: float) -> float:
        """How much of the motion is applied at ``time`` (0 at t <= 0, 1 from ``ramp``)."""
        if time <= 0.0:
            return 0.0
        if self.ramp == 0.0:
            return 1.0
        return min(time / self.ramp, 1.0)

    def rates(self, X: np.ndarray, time: float) -> tuple[np.ndarray, np.ndarray]:
        """(k,3), (k,3) velocity and acceleration of rest points X (k,3) at ``time``:
        during the ramp (0 < t < ramp) the fraction grows at 1 / ramp, so the shift moves
        at translation / ramp and the turned points p = R (X - c) at w = angle / ramp
        about the axis k (v = w k x p, a = w^2 k x (k x p)); at rest before it and held
        after it (from t = ramp on), both are zero."""
        X = np.asarray(X, dtype=np.float64)
        v, a = np.zeros_like(X), np.zeros_like(X)
        if self.ramp == 0.0 or not 0.0 < time < self.ramp:
            return v, a
        s = self.fraction(time)
        v += np.asarray(self.translation) / self.ramp
        if self.angle != 0.0:
            k, c = np.asarray(self.axis), np.asarray(self.center)
            w = self.angle / self.ramp
            p = (X - c) @ rotation_matrix(k, s * self.angle).T
            kp = np.cross(k, p)
            v += w * kp
            a += w * w * np.cross(k, kp)
        return v, a

    def displacement(self, X: np.ndarray, time: float | None = None) -> np.ndarray:
        """(k,3) displacement of rest points X (k,3) at ``time`` (None: the final one)."""
        s = 1.0 if time is None else self.fraction(time)
        X = np.asarray(X, dtype=np.float64)
        u = np.broadcast_to(s * np.asarray(self.translation), X.shape).copy()
        if self.angle != 0.0 and s > 0.0:
            c = np.asarray(self.center)
            R = rotation_matrix(np.asarray(self.axis), s * self.angle)
            u += (X - c) @ R.T + c - X
        return u


@dataclass(frozen=True)
class Prescribed:
    """A motion applied to some nodes' chosen components.

    Parameters
    ----------
    nodes : (k,) node indices.
    components : the moved components, ``"xyz"`` (default) or e.g. ``"x"``; the
        others stay free.
    motion : where the nodes go.
    """

    nodes: np.ndarray
    motion: Motion
    components: str = "xyz"


class PrescribedDisplacements:
    """The prescribed DOFs of a body and their values in time.

    Parameters
    ----------
    X : (n,3) rest positions.
    items : the `Prescribed` motions; no DOF may be prescribed twice.

    Attributes
    ----------
    dofs : (p,) sorted DOFs ``3 * node + component``.
    """

    def __init__(self, X: np.ndarray, items: Sequence[Prescribed]) -> None:
        X = np.asarray(X, dtype=np.float64)
        n = len(X)
        self.items = tuple(items)
        parts = []
        for i, item in enumerate(self.items):
            nodes = np.asarray(item.nodes)
            if nodes.ndim != 1 or not nodes.size or not np.issubdtype(nodes.dtype, np.integer):
                raise ParameterError(f"prescribed motion #{i + 1}: nodes must be a 1-D index array")
            if nodes.min() < 0 or nodes.max() >= n:
                raise ParameterError(
                    f"prescribed motion #{i + 1}: node {int(nodes.max())} is not one of {n}"
                )
            parts.append(component_dofs(nodes, item.components))
        dofs = np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)
        unique, counts = np.unique(dofs, return_counts=True)
        if np.any(counts > 1):
            dof = int(unique[counts > 1][0])
            raise ParameterError(
                f"DOF {dof} (node {dof // 3}, component {'xyz'[dof % 3]}) is prescribed by"
                " two motions"
            )
        self.dofs = unique.astype(np.int64)
        self._X = X
        self._parts = parts  # each item's DOFs, sorted
        self._slots = [np.searchsorted(self.dofs, part) for part in parts]

    def __len__(self) -> int:
        return len(self.dofs)

    def values(self, time: float | None = None) -> np.ndarray:
        """(p,) the prescribed DOFs' displacements at ``time`` (None: the final ones)."""
        out = np.zeros(len(self.dofs))
        for item, slots, dofs in zip(self.items, self._slots, self._parts, strict=True):
            u = item.motion.displacement(self._X[dofs // 3], time)
            out[slots] = u[np.arange(len(dofs)), dofs % 3]
        return out

    def rates(self, time: float) -> tuple[np.ndarray, np.ndarray]:
        """(p,), (p,) the prescribed DOFs' velocities and accelerations at ``time``
        (`Motion.rates`)."""
        v, a = np.zeros(len(self.dofs)), np.zeros(len(self.dofs))
        for item, slots, dofs in zip(self.items, self._slots, self._parts, strict=True):
            vi, ai = item.motion.rates(self._X[dofs // 3], time)
            rows, cols = np.arange(len(dofs)), dofs % 3
            v[slots], a[slots] = vi[rows, cols], ai[rows, cols]
        return v, a

    def field(self, time: float | None = None) -> np.ndarray:
        """(n,3) zero except at the prescribed DOFs, which hold their values at ``time``."""
        out = np.zeros(3 * len(self._X))
        out[self.dofs] = self.values(time)
        return out.reshape(-1, 3)
