"""External force fields: gravity, directional, circular, point loads.

Every field turns into nodal forces through the lumped nodal volume (or mass), so it is
a body force that does not depend on the tessellation. Fields are small frozen
dataclasses; `nodal_forces(X, node_volume)` evaluates them at rest positions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nnwarp.errors import ParameterError


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64).reshape(3)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n == 0.0:
        raise ParameterError(f"{what} must be a finite non-zero 3-vector, got {v.tolist()}")
    return v / n


def _finite(x: float, what: str) -> float:
    x = float(x)
    if not np.isfinite(x):
        raise ParameterError(f"{what} must be finite, got {x}")
    return x


@dataclass(frozen=True)
class Gravity:
    """Gravity: f_i = density * V_i * g.

    Parameters
    ----------
    g : (3,) acceleration, default (0, -9.81, 0).
    density : mass per unit volume; None (the default): the body's, when the load is
        applied through `nnwarp.sim.setup.Setup.forces` (so the load and the mass
        agree), and 1 when `nodal_forces` is called on its own.
    """

    g: tuple[float, float, float] = (0.0, -9.81, 0.0)
    density: float | None = None

    def nodal_forces(self, X: np.ndarray, node_volume: np.ndarray) -> np.ndarray:
        """(n,3) nodal forces for rest positions X (n,3) and lumped volumes (n,)."""
        g = np.asarray(self.g, dtype=np.float64)
        if not np.all(np.isfinite(g)):
            raise ParameterError(f"gravity must be finite, got {self.g}")
        density = 1.0 if self.density is None else _finite(self.density, "density")
        return density * node_volume[:, None] * g[None, :]


@dataclass(frozen=True)
class DirectionalField:
    """A uniform body force per unit volume along a fixed direction.

    Parameters
    ----------
    direction : (3,) direction (normalized internally).
    magnitude : force per unit volume.
    """

    direction: tuple[float, float, float]
    magnitude: float = 1.0

    @property
    def unit_direction(self) -> np.ndarray:
        return _unit(self.direction, "force direction")

    def nodal_forces(self, X: np.ndarray, node_volume: np.ndarray) -> np.ndarray:
        e = self.unit_direction
        return _finite(self.magnitude, "force magnitude") * node_volume[:, None] * e[None, :]

    def scaled(self, magnitude: float) -> DirectionalField:
        return DirectionalField(self.direction, magnitude)

    @staticmethod
    def from_angles(alpha: float, beta: float, magnitude: float = 1.0) -> DirectionalField:
        """Direction e = [sin b cos a, cos b, sin b sin a] (paper, Sec. 3)."""
        e = (np.sin(beta) * np.cos(alpha), np.cos(beta), np.sin(beta) * np.sin(alpha))
        return DirectionalField(tuple(float(c) for c in e), magnitude)


@dataclass(frozen=True)
class CircularField:
    """A body force tangent to concentric circles about an axis.

    f(X) = magnitude * V_i * (d x r) / |r|, r the component of X - center orthogonal to
    the axis direction d. Nodes on the axis get no force.

    Parameters
    ----------
    center : (3,) a point on the axis.
    axis : (3,) axis direction.
    magnitude : force per unit volume.
    """

    center: tuple[float, float, float]
    axis: tuple[float, float, float]
    magnitude: float = 1.0

    @property
    def unit_axis(self) -> np.ndarray:
        return _unit(self.axis, "circular field axis")

    def radial(self, X: np.ndarray) -> np.ndarray:
        """(n,3) component of X - center orthogonal to the axis."""
        d = self.unit_axis
        r = X - np.asarray(self.center, dtype=np.float64)[None, :]
        return r - (r @ d)[:, None] * d[None, :]

    def nodal_forces(self, X: np.ndarray, node_volume: np.ndarray) -> np.ndarray:
        r = self.radial(X)
        t = np.cross(self.unit_axis[None, :], r)
        norm = np.linalg.norm(r, axis=1)
        safe = np.where(norm > 1e-12, norm, 1.0)
        t = np.where((norm > 1e-12)[:, None], t / safe[:, None], 0.0)
        return _finite(self.magnitude, "force magnitude") * node_volume[:, None] * t

    def scaled(self, magnitude: float) -> CircularField:
        return CircularField(self.center, self.axis, magnitude)


@dataclass(frozen=True)
class PointForces:
    """Forces on chosen nodes.

    Parameters
    ----------
    nodes : (k,) node indices.
    forces : (k,3) force on each node (or (3,) applied to every listed node).
    """

    nodes: np.ndarray
    forces: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def nodal_forces(self, X: np.ndarray, node_volume: np.ndarray) -> np.ndarray:
        nodes = np.asarray(self.nodes, dtype=np.int64).ravel()
        if nodes.size and (nodes.min() < 0 or nodes.max() >= len(X)):
            raise ParameterError(f"point-force node index out of range [0, {len(X) - 1}]")
        f = np.broadcast_to(np.asarray(self.forces, dtype=np.float64), (len(nodes), 3))
        if not np.all(np.isfinite(f)):
            raise ParameterError("point forces must be finite")
        out = np.zeros((len(X), 3))
        np.add.at(out, nodes, f)
        return out


ForceField = Gravity | DirectionalField | CircularField | PointForces


def total_nodal_forces(
    fields: list[ForceField], X: np.ndarray, node_volume: np.ndarray
) -> np.ndarray:
    """(n,3) sum of the nodal forces of several fields."""
    out = np.zeros_like(X, dtype=np.float64)
    for f in fields:
        out += f.nodal_forces(X, node_volume)
    return out
