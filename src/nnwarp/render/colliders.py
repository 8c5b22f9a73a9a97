"""Static colliders as triangle meshes, for renders and exports.

`collider_surface` gives any collider of `nnwarp.contact.colliders` as outward-oriented
triangles: a `Plane` as a square quad (two triangles) centred at the foot of a given
point (the body's centre) with a given half-size (an unbounded plane needs a size to be
drawn), a `Sphere` as a latitude-longitude sphere, a `Box` as its 12 triangles, a
`MeshCollider` as its own surface.
"""

from __future__ import annotations

import numpy as np

from nnwarp.contact.colliders import Box, Collider, MeshCollider, Plane, Sphere
from nnwarp.errors import ParameterError

__all__ = ["collider_surface"]

_BOX_FACES = np.array(
    [
        [0, 2, 1], [0, 3, 2],  # z = min (normal -z)
        [4, 5, 6], [4, 6, 7],  # z = max
        [0, 1, 5], [0, 5, 4],  # y = min
        [3, 7, 6], [3, 6, 2],  # y = max
        [0, 4, 7], [0, 7, 3],  # x = min
        [1, 2, 6], [1, 6, 5],  # x = max
    ],
    dtype=np.int64,
)  # fmt: skip


def _plane(plane: Plane, center: np.ndarray, half: float) -> tuple[np.ndarray, np.ndarray]:
    n = plane.normal
    # any unit vector not along n, then an orthonormal pair (t1, t2) with t1 x t2 = n
    helper = np.eye(3)[int(np.argmin(np.abs(n)))]
    t1 = np.cross(helper, n)
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    foot = center - float((center - plane.point) @ n) * n
    corners = np.array([-t1 - t2, t1 - t2, t1 + t2, -t1 + t2]) * half + foot
    return corners, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)


def _sphere(sphere: Sphere, rings: int) -> tuple[np.ndarray, np.ndarray]:
    segments = 2 * rings
    theta = np.linspace(0.0, np.pi, rings + 1)[1:-1]  # without the poles
    phi = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring = np.stack(
        [st * np.cos(phi), np.broadcast_to(ct, (len(theta), segments)), st * np.sin(phi)],
        axis=-1,
    ).reshape(-1, 3)
    V = np.vstack([[0.0, 1.0, 0.0], ring, [0.0, -1.0, 0.0]])
    bottom = len(V) - 1
    faces = []
    j = np.arange(segments)
    k = (j + 1) % segments
    faces.append(np.stack([np.zeros(segments, dtype=np.int64), 1 + k, 1 + j], axis=1))
    for r in range(len(theta) - 1):
        a, b = 1 + r * segments, 1 + (r + 1) * segments
        faces.append(np.stack([a + j, a + k, b + k], axis=1))
        faces.append(np.stack([a + j, b + k, b + j], axis=1))
    last = 1 + (len(theta) - 1) * segments
    faces.append(np.stack([np.full(segments, bottom), last + j, last + k], axis=1))
    return sphere.center + sphere.radius * V, np.vstack(faces).astype(np.int64)


def collider_surface(
    collider: Collider, center: np.ndarray, size: float, rings: int = 16
) -> tuple[np.ndarray, np.ndarray]:
    """A collider's surface as triangles, oriented outward (counter-clockwise seen from
    outside the solid).

    Parameters
    ----------
    collider : a `Plane`, `Sphere`, `Box` or `MeshCollider`.
    center : (3,) the point a plane's quad is centred at the foot of (the scene's centre).
    size : a plane's quad half-size, > 0 (e.g. the body's bounding-box diagonal).
    rings : a sphere's latitude rings (it has 2 rings segments around), >= 3.

    Returns
    -------
    V : (p,3) float64 vertices; F : (q,3) int64 triangles.

    Raises
    ------
    ParameterError
        On another kind of collider, a size <= 0 or rings < 3.
    """
    if not (np.isfinite(size) and size > 0):
        raise ParameterError(f"a plane's drawn half-size must be > 0, got {size!r}")
    if isinstance(collider, Plane):
        return _plane(collider, np.asarray(center, dtype=np.float64), float(size))
    if isinstance(collider, Sphere):
        if rings < 3:
            raise ParameterError(f"a sphere needs rings >= 3, got {rings}")
        return _sphere(collider, rings)
    if isinstance(collider, Box):
        lo, hi = collider.min, collider.max
        corners = np.array(
            [[lo[0], lo[1], lo[2]], [hi[0], lo[1], lo[2]], [hi[0], hi[1], lo[2]],
             [lo[0], hi[1], lo[2]], [lo[0], lo[1], hi[2]], [hi[0], lo[1], hi[2]],
             [hi[0], hi[1], hi[2]], [lo[0], hi[1], hi[2]]]
        )  # fmt: skip
        return corners, _BOX_FACES.copy()
    if isinstance(collider, MeshCollider):
        return np.array(collider.V), np.array(collider.F)
    raise ParameterError(f"cannot draw a collider of type {type(collider).__name__}")
