"""Static colliders: the geometry a body can hit.

A collider answers one question, `Collider.signed_distance`: for world points x (m,3),
the signed distance d (m,) to its surface, negative inside, and the unit outward normal
n (m,3) with ``x - d n`` the closest surface point. Each also carries its Coulomb
friction coefficient and, where it is bounded, an axis-aligned box outside of which no
point can be inside it (`Collider.bounds`), so a contact response can skip far nodes.

- `Plane`: d = (x - p) . n, the half-space below the plane is solid.
- `Sphere`: d = |x - c| - r.
- `Box`: the axis-aligned box [min, max]; outside, the distance to the box, inside, minus
  the distance to the nearest face (the exact signed distance of a box).
- `MeshCollider`: a closed triangle surface, by libigl's signed distance
  (``igl.signed_distance`` with the pseudonormal sign test of Baerentzen and Aanaes,
  the ``contact`` extra); the surface must be closed and manifold for the sign to mean
  inside.
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from nnwarp.errors import MeshError, ParameterError
from nnwarp.mesh.surface import check_closed_manifold, enclosed_volume, read_surface

__all__ = [
    "Box",
    "Collider",
    "MeshCollider",
    "Plane",
    "Sphere",
    "as_colliders",
    "check_friction",
    "first_inside",
]


def _is_real(value: object) -> bool:
    """Whether ``value`` is a real number (no bool, no string): math.isfinite's TypeError
    on a string became a ParameterError naming the parameter."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def check_friction(friction: float) -> float:
    """A Coulomb coefficient >= 0 as float, or ParameterError."""
    if not (_is_real(friction) and math.isfinite(friction) and friction >= 0):
        raise ParameterError(f"friction must be a finite number >= 0, got {friction!r}")
    return float(friction)


def _vec3(v: object, what: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):  # e.g. a string: numpy's own message named nothing
        a = np.full(0, np.nan)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ParameterError(f"{what} must be 3 finite numbers, got {v!r}")
    a.setflags(write=False)
    return a


def _check_outward(V: np.ndarray, F: np.ndarray, name: str) -> None:
    """Raise MeshError unless the closed surface (V (p,3), F (q,3)) has its triangles
    oriented alike and outward: with them inward, libigl's sign makes all of space
    outside the surface the solid."""
    directed = F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    edges, counts = np.unique(directed, axis=0, return_counts=True)
    if (counts > 1).any():
        a, b = edges[np.argmax(counts > 1)]
        raise MeshError(
            f"{name}: edge ({a}, {b}) runs the same way in two triangles: the triangles are"
            " not oriented alike (all must be counter-clockwise seen from outside)"
        )
    volume = enclosed_volume(V, F, signed=True)
    if not volume > 0:
        raise MeshError(
            f"{name}: the triangles face inward (enclosed volume {volume:.3g}); reverse"
            " their vertex order so that they are counter-clockwise seen from outside"
        )


def _points(x: np.ndarray) -> np.ndarray:
    p = np.asarray(x, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ParameterError(f"points must have shape (m, 3), got {p.shape}")
    return p


@runtime_checkable
class Collider(Protocol):
    """What every collider offers (see the module docstring).

    Attributes
    ----------
    friction : Coulomb coefficient mu >= 0 of contact with it.
    """

    friction: float

    def signed_distance(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(d (m,), n (m,3)) for points x (m,3): signed distance (< 0 inside) and unit
        outward normal, ``x - d n`` the closest surface point."""
        ...

    def bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(lo (3,), hi (3,)) a box containing the solid, or None when unbounded."""
        ...


def as_colliders(colliders: object) -> tuple[Collider, ...]:
    """A collider or a list of them, as a tuple of colliders.

    Raises
    ------
    ParameterError
        If ``colliders`` is neither a collider nor a list of them, or an entry is not a
        collider; names it.
    """
    if isinstance(colliders, Collider):
        return (colliders,)
    if not isinstance(colliders, Iterable) or isinstance(colliders, str | bytes | dict):
        raise ParameterError(
            f"colliders: must be a collider or a list of colliders, got {type(colliders).__name__}"
        )
    out = tuple(colliders)
    for i, c in enumerate(out):
        if not isinstance(c, Collider):
            raise ParameterError(f"collider #{i + 1} is not a Collider: {type(c).__name__}")
    return out


def first_inside(
    colliders: Sequence[Collider], x: np.ndarray, tolerance: float
) -> tuple[int, int, float] | None:
    """The first collider that points x (k,3) lie inside deeper than ``tolerance`` (so
    touching is fine): (its index, how many points are that deep, the deepest depth), or
    None when every point is clear of every collider."""
    for k, collider in enumerate(colliders):
        d, _ = collider.signed_distance(x)
        depth = float(-d.min()) if d.size else 0.0
        if depth > tolerance:
            return k, int(np.sum(d < -tolerance)), depth
    return None


@dataclass(frozen=True)
class Plane:
    """The half-space below a plane: solid where (x - point) . normal < 0.

    Parameters
    ----------
    point : (3,) a point of the plane.
    normal : (3,) its outward normal (normalized here; not zero).
    friction : Coulomb coefficient.
    """

    point: np.ndarray
    normal: np.ndarray
    friction: float = 0.0

    def __post_init__(self) -> None:
        p, n = _vec3(self.point, "plane point"), _vec3(self.normal, "plane normal")
        length = float(np.linalg.norm(n))
        if length == 0:
            raise ParameterError("plane normal must not be zero")
        n = n / length
        n.setflags(write=False)
        object.__setattr__(self, "point", p)
        object.__setattr__(self, "normal", n)
        object.__setattr__(self, "friction", check_friction(self.friction))

    def signed_distance(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = _points(x)
        d = (p - self.point) @ self.normal
        return d, np.broadcast_to(self.normal, p.shape).copy()

    def bounds(self) -> None:
        return None


@dataclass(frozen=True)
class Sphere:
    """A solid ball.

    Parameters
    ----------
    center : (3,) its centre.
    radius : its radius, > 0.
    friction : Coulomb coefficient.
    """

    center: np.ndarray
    radius: float
    friction: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vec3(self.center, "sphere center"))
        r = self.radius
        if not (_is_real(r) and math.isfinite(r) and r > 0):
            raise ParameterError(f"sphere radius must be a finite number > 0, got {r!r}")
        object.__setattr__(self, "radius", float(r))
        object.__setattr__(self, "friction", check_friction(self.friction))

    def signed_distance(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = _points(x) - self.center
        length = np.linalg.norm(r, axis=1)
        n = np.zeros_like(r)
        n[:, 1] = 1.0  # the centre itself: any direction is as near; take +y
        ok = length > 0
        n[ok] = r[ok] / length[ok, None]
        return length - self.radius, n

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.center - self.radius, self.center + self.radius


@dataclass(frozen=True)
class Box:
    """A solid axis-aligned box.

    Parameters
    ----------
    min, max : (3,) its lowest and highest corners, min < max in every component.
    friction : Coulomb coefficient.
    """

    min: np.ndarray
    max: np.ndarray
    friction: float = 0.0

    def __post_init__(self) -> None:
        lo, hi = _vec3(self.min, "box min"), _vec3(self.max, "box max")
        if not np.all(lo < hi):
            raise ParameterError(
                f"box min must be below max in x, y and z, got min {lo.tolist()}, max {hi.tolist()}"
            )
        object.__setattr__(self, "min", lo)
        object.__setattr__(self, "max", hi)
        object.__setattr__(self, "friction", check_friction(self.friction))

    def signed_distance(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = _points(x)
        center, half = 0.5 * (self.min + self.max), 0.5 * (self.max - self.min)
        r = p - center
        q = np.abs(r) - half  # > 0 along the axes where the point is out of the slab
        side = np.where(r < 0, -1.0, 1.0)
        out = np.maximum(q, 0.0)
        out_len = np.linalg.norm(out, axis=1)
        d = np.empty(len(p))
        n = np.zeros_like(p)
        outside = out_len > 0
        d[outside] = out_len[outside]
        n[outside] = side[outside] * out[outside] / out_len[outside, None]
        inside = ~outside  # on or in the box: the nearest face
        axis = np.argmax(q[inside], axis=1)
        rows = np.flatnonzero(inside)
        d[inside] = q[rows, axis]
        n[rows, axis] = side[rows, axis]
        return d, n

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.min, self.max


@dataclass(frozen=True, eq=False)
class MeshCollider:
    """A solid bounded by a closed triangle surface (static).

    Parameters
    ----------
    V : (p,3) vertex positions.
    F : (q,3) triangles, oriented outward (counter-clockwise seen from outside).
    friction : Coulomb coefficient.
    name : the surface's name in messages (its file).

    Raises
    ------
    MeshError
        On a surface that is not closed and manifold, or whose triangles are not all
        oriented outward (the sign of the distance would not tell inside from outside).
    """

    V: np.ndarray
    F: np.ndarray
    friction: float = 0.0
    name: str = "mesh collider"
    _box: tuple[np.ndarray, np.ndarray] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        V = np.ascontiguousarray(self.V, dtype=np.float64)
        F = np.ascontiguousarray(self.F, dtype=np.int64)
        if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or not len(F):
            raise ParameterError(
                f"{self.name}: needs V (p,3) and F (q,3) triangles, got {V.shape}, {F.shape}"
            )
        if F.min() < 0 or F.max() >= len(V):
            raise ParameterError(f"{self.name}: a triangle indexes a vertex that is not in V")
        check_closed_manifold(V, F, self.name)
        _check_outward(V, F, self.name)
        object.__setattr__(self, "V", V)
        object.__setattr__(self, "F", F)
        object.__setattr__(self, "friction", check_friction(self.friction))
        object.__setattr__(self, "_box", (V.min(axis=0), V.max(axis=0)))

    @staticmethod
    def from_file(path: str | os.PathLike[str], friction: float = 0.0) -> MeshCollider:
        """The collider of a surface file (OBJ/OFF/STL/PLY, `nnwarp.mesh.surface`)."""
        V, F = read_surface(path)
        return MeshCollider(V, F, friction, str(path))

    def signed_distance(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        try:
            import igl  # the contact extra (libigl)
        except ImportError as exc:  # pragma: no cover - depends on the install
            raise ParameterError(
                f"{self.name}: mesh colliders need libigl: pip install 'nnwarp[contact]'"
            ) from exc
        p = _points(x)
        if not len(p):
            return np.zeros(0), np.zeros((0, 3))
        kind = igl.SignedDistanceType.SIGNED_DISTANCE_TYPE_PSEUDONORMAL
        d, face, closest, _ = igl.signed_distance(p, self.V, self.F, kind)
        # x - d n = closest: n = (x - closest) / d; on the surface, the face normal
        n = np.empty_like(p)
        far = np.abs(d) > 1e-12
        n[far] = (p[far] - closest[far]) / d[far, None]
        if not far.all():
            tri = self.V[self.F[face[~far]]]
            normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            n[~far] = normal / np.linalg.norm(normal, axis=1, keepdims=True)
        return np.asarray(d, dtype=np.float64), n

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self._box
