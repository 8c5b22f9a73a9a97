"""External loads: body force fields (gravity, directional, circular), point loads and
surface loads (traction, pressure).

Every body field turns into nodal forces through the lumped nodal volume (or mass), so
it is a body force that does not depend on the tessellation. Fields are small frozen
dataclasses; `nodal_forces(X, node_volume)` evaluates them at rest positions.

Surface loads (`Traction`, `Pressure`) act on the boundary triangles whose three
corners satisfy a predicate such as ``"x > 47.9"``; a triangle of rest area A carries
the force t A (dead load: fixed in direction and size, evaluated at rest), a third of it
on each corner. They need the mesh's boundary faces, so they are evaluated by
`mesh_forces(mesh)`; `load_forces(load, mesh)` evaluates any load on a mesh.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.fem.assembly import indices
from nnwarp.fem.materials import (
    check_body_force,
    check_density,
    check_force,
    check_gravity,
    check_traction,
    finite_number,
)
from nnwarp.mesh.anchors import parse_predicate
from nnwarp.mesh.tetmesh import TetMesh


def _vector(v: object, what: str) -> np.ndarray:
    """v as a (3,) float64 array; ParameterError naming ``what`` for anything else (a
    2-vector, a number, a string)."""
    try:
        a = None if isinstance(v, str) else np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != (3,):
        raise ParameterError(f"{what} must be a 3-vector, got {v!r}")
    return a


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    """v (3,) over its length; scaled by its largest entry first, so that a huge but
    finite vector (1e308) has a direction, not an overflowing norm."""
    v = _vector(v, what)
    top = np.abs(v).max()
    if not np.isfinite(top) or top == 0.0:
        raise ParameterError(f"{what} must be a finite non-zero 3-vector, got {v.tolist()}")
    v = v / top
    return v / np.linalg.norm(v)


def _magnitude(x: float) -> float:
    """A body force field's magnitude: a finite number, its size at most
    `nnwarp.fem.materials.MAX_BODY_FORCE`."""
    x = finite_number(x, "force magnitude")
    check_body_force(x, "force magnitude")
    return x


@dataclass(frozen=True)
class Gravity:
    """Gravity: f_i = density * V_i * g.

    Parameters
    ----------
    g : (3,) acceleration, default (0, -9.81, 0); where forces are made
        (`nodal_forces`) at most `nnwarp.fem.materials.MAX_GRAVITY` long (any finite g
        has a direction, `unit_direction`).
    density : mass per unit volume (> 0, at most `nnwarp.fem.materials.MAX_DENSITY`);
        None (the default): the body's, when the load is applied through
        `nnwarp.sim.setup.Setup.forces` (so the load and the mass agree), and 1 when
        `nodal_forces` is called on its own.
    """

    g: tuple[float, float, float] = (0.0, -9.81, 0.0)
    density: float | None = None

    @property
    def unit_direction(self) -> np.ndarray:
        """(3,) g over its length (NNWarp's features take it as the load's direction)."""
        return _unit(self.g, "gravity g")

    @property
    def load_direction(self) -> np.ndarray:
        """(3,) the unit direction the forces point along: g's."""
        return self.unit_direction

    def nodal_forces(self, X: np.ndarray, node_volume: np.ndarray) -> np.ndarray:
        """(n,3) nodal forces for rest positions X (n,3) and lumped volumes (n,)."""
        g = _vector(self.g, "gravity g")
        check_gravity(g)
        density = 1.0 if self.density is None else self.density
        check_density(density, "gravity's density")  # -1 flipped it, 1e300 overflowed
        return float(density) * node_volume[:, None] * g[None, :]


@dataclass(frozen=True)
class DirectionalField:
    """A uniform body force per unit volume along a fixed direction.

    Parameters
    ----------
    direction : (3,) direction (normalized internally).
    magnitude : force per unit volume, its size at most
        `nnwarp.fem.materials.MAX_BODY_FORCE`.
    """

    direction: tuple[float, float, float]
    magnitude: float = 1.0

    @property
    def unit_direction(self) -> np.ndarray:
        """(3,) ``direction`` over its length (the forces are ``magnitude`` times it)."""
        return _unit(self.direction, "force direction")

    @property
    def load_direction(self) -> np.ndarray:
        """(3,) the unit direction the forces point along: `unit_direction`, turned
        over by a negative ``magnitude`` (NNWarp's features take it: ``(d, -M)`` and
        ``(-d, M)`` are one load, and gave poses 8-137 % apart)."""
        e = self.unit_direction
        return -e if finite_number(self.magnitude, "force magnitude") < 0.0 else e

    def nodal_forces(self, X: np.ndarray, node_volume: np.ndarray) -> np.ndarray:
        e = self.unit_direction
        return _magnitude(self.magnitude) * node_volume[:, None] * e[None, :]

    def scaled(self, magnitude: float) -> DirectionalField:
        return DirectionalField(self.direction, magnitude)

    @staticmethod
    def from_angles(alpha: float, beta: float, magnitude: float = 1.0) -> DirectionalField:
        """Direction e = [sin b cos a, cos b, sin b sin a] (paper, Sec. 3)."""
        e = (np.sin(beta) * np.cos(alpha), np.cos(beta), np.sin(beta) * np.sin(alpha))
        return DirectionalField(tuple(float(c) for c in e), magnitude)


ON_AXIS = 1e-12
"""A node whose distance from a circular field's axis is below this times the largest
node's is on the axis and gets no force (its direction is round-off)."""


@dataclass(frozen=True)
class CircularField:
    """A body force tangent to concentric circles about an axis.

    f(X) = magnitude * V_i * (d x r) / |r|, r the component of X - center orthogonal to
    the axis direction d. Nodes on the axis get no force.

    Parameters
    ----------
    center : (3,) a point on the axis.
    axis : (3,) axis direction.
    magnitude : force per unit volume, its size at most
        `nnwarp.fem.materials.MAX_BODY_FORCE`.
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
        center = _vector(self.center, "circular field center")
        if not np.isfinite(center).all():  # NaN radii gave every node a zero force
            raise ParameterError(
                f"circular field center must be a finite 3-vector, got {center.tolist()}"
            )
        r = X - center[None, :]
        return r - (r @ d)[:, None] * d[None, :]

    def nodal_forces(self, X: np.ndarray, node_volume: np.ndarray) -> np.ndarray:
        r = self.radial(X)
        t = np.cross(self.unit_axis[None, :], r)
        norm = np.linalg.norm(r, axis=1)
        # on the axis within round-off of the body's radii (an absolute 1e-12 m gave no
        # force to any node of a body in units where it is under a picometre across)
        off = norm > ON_AXIS * float(norm.max(initial=0.0))
        t = np.where(off[:, None], t / np.where(off, norm, 1.0)[:, None], 0.0)
        return _magnitude(self.magnitude) * node_volume[:, None] * t

    def scaled(self, magnitude: float) -> CircularField:
        return CircularField(self.center, self.axis, magnitude)


@dataclass(frozen=True)
class PointForces:
    """Forces on chosen nodes.

    Parameters
    ----------
    nodes : (k,) node indices (integers: for a mask, ``np.flatnonzero(mask)``).
    forces : (k,3) force on each node (or (3,) applied to every listed node), each at
        most `nnwarp.fem.materials.MAX_FORCE` long.
    """

    nodes: np.ndarray
    forces: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def nodal_forces(self, X: np.ndarray, node_volume: np.ndarray) -> np.ndarray:
        nodes = indices(self.nodes, len(X), "point-force node")  # 1.7 was node 1
        f = np.asarray(self.forces, dtype=np.float64)
        if f.shape not in ((3,), (len(nodes), 3)):
            raise ParameterError(
                f"point forces must have shape ({len(nodes)}, 3) or (3,), got {f.shape}"
            )
        f = np.broadcast_to(f, (len(nodes), 3))
        if not np.all(np.isfinite(f)):
            raise ParameterError("point forces must be finite")
        for node, force in zip(nodes, f, strict=True):
            check_force(force, f"point force on node {node}")
        out = np.zeros((len(X), 3))
        np.add.at(out, nodes, f)
        return out


def surface_faces(mesh: TetMesh, where: str, what: str) -> np.ndarray:
    """(k,3) boundary triangles (outward-oriented) whose three corners satisfy `where`.

    Raises
    ------
    ParameterError
        If the predicate does not parse or selects no boundary triangle; names `what`.
    """
    try:
        inside = parse_predicate(where)(np.asarray(mesh.X))
    except ParameterError as exc:
        raise ParameterError(f"{what}: {exc}") from None
    faces = mesh.boundary_faces
    chosen = faces[inside[faces].all(axis=1)]
    if not len(chosen):
        raise ParameterError(
            f"{what}: where = {where!r} selects no boundary triangle of {mesh.name}"
            f" ({int(inside.sum())} nodes match; a triangle needs all three corners to)"
        )
    return chosen


def _face_vectors(mesh: TetMesh, faces: np.ndarray) -> np.ndarray:
    """(k,3) area-weighted outward normals A n of triangles (k,3) at rest."""
    X = np.asarray(mesh.X)
    a, b, c = X[faces[:, 0]], X[faces[:, 1]], X[faces[:, 2]]
    return 0.5 * np.cross(b - a, c - a)


def _lump(n_nodes: int, faces: np.ndarray, face_forces: np.ndarray) -> np.ndarray:
    """(n,3) nodal forces: each triangle's force (k,3) split equally over its corners."""
    out = np.zeros((n_nodes, 3))
    for corner in range(3):
        np.add.at(out, faces[:, corner], face_forces / 3.0)
    return out


class _SurfaceLoad:
    """Shared by the surface loads: they need the mesh, not only positions."""

    def nodal_forces(self, X: np.ndarray, node_volume: np.ndarray) -> np.ndarray:
        raise ParameterError(
            f"{type(self).__name__} is a surface load: it needs the mesh's boundary faces;"
            " evaluate it with mesh_forces(mesh) or load_forces(load, mesh)"
        )


@dataclass(frozen=True)
class Traction(_SurfaceLoad):
    """A uniform traction (force per rest area) on boundary triangles.

    Parameters
    ----------
    where : predicate on rest positions choosing the loaded triangles (all three
        corners must satisfy it), e.g. ``"x > 47.9"`` (`nnwarp.mesh.anchors.parse_predicate`).
    traction : (3,) force per unit area (Pa), a dead load, at most
        `nnwarp.fem.materials.MAX_TRACTION` long.
    """

    where: str
    traction: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def mesh_forces(self, mesh: TetMesh) -> np.ndarray:
        """(n,3) nodal forces: t A / 3 on each corner of each loaded triangle."""
        t = np.asarray(self.traction, dtype=np.float64)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise ParameterError(f"traction must be a finite 3-vector, got {self.traction}")
        check_traction(t)
        faces = surface_faces(mesh, self.where, "traction")
        area = np.linalg.norm(_face_vectors(mesh, faces), axis=1)
        return _lump(mesh.n_nodes, faces, area[:, None] * t[None, :])


@dataclass(frozen=True)
class Pressure(_SurfaceLoad):
    """A uniform pressure on boundary triangles, along their rest normals.

    Parameters
    ----------
    where : predicate choosing the loaded triangles (as `Traction`).
    pressure : force per unit area (Pa); positive pushes into the body (-p n A on a
        triangle of outward normal n and area A: a fluid's pressure), negative pulls;
        its size at most `nnwarp.fem.materials.MAX_TRACTION`.
    """

    where: str
    pressure: float = 0.0

    def mesh_forces(self, mesh: TetMesh) -> np.ndarray:
        """(n,3) nodal forces: -p A n / 3 on each corner of each loaded triangle."""
        p = finite_number(self.pressure, "pressure")
        check_traction(p, "pressure")
        faces = surface_faces(mesh, self.where, "pressure")
        return _lump(mesh.n_nodes, faces, -p * _face_vectors(mesh, faces))


ForceField = Gravity | DirectionalField | CircularField | PointForces | Traction | Pressure

SURFACE_LOADS = (Traction, Pressure)
"""The loads evaluated on the mesh's boundary faces (`load_forces`)."""


def load_forces(load: ForceField, mesh: TetMesh) -> np.ndarray:
    """(n,3) nodal forces of any load on a mesh at rest (body fields through the lumped
    nodal volumes, surface loads through the boundary triangles)."""
    if isinstance(load, SURFACE_LOADS):
        return load.mesh_forces(mesh)
    return load.nodal_forces(mesh.X, mesh.node_volumes)
