"""Colliders drawn as triangle meshes: closed and outward where the solid is bounded,
on the collider's surface (tests/render/test_export.py: carried by the exports; named apart from
tests/contact/test_colliders.py, which pytest would take for the same module)."""

from __future__ import annotations

import numpy as np
import pytest

from nnwarp.contact.colliders import Box, MeshCollider, Plane, Sphere
from nnwarp.errors import ParameterError
from nnwarp.render.colliders import collider_surface


def _volume(V: np.ndarray, F: np.ndarray) -> float:
    """The enclosed volume by the divergence theorem (> 0 for outward triangles)."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.sum(np.einsum("ij,ij->i", a, np.cross(b, c))) / 6.0)


def test_sphere_and_box_are_closed_outward_and_on_the_surface():
    sphere = Sphere([1.0, -2.0, 0.5], 0.7)
    V, F = collider_surface(sphere, np.zeros(3), 1.0, rings=24)
    np.testing.assert_allclose(np.linalg.norm(V - sphere.center, axis=1), 0.7, atol=1e-12)
    # an inscribed polyhedron: just under 4/3 pi r^3, and positive (outward)
    assert 0.98 < _volume(V, F) / (4 / 3 * np.pi * 0.7**3) < 1.0
    MeshCollider(V, F)  # closed and manifold, or MeshError
    box = Box([-1.0, -3.0, -1.0], [2.0, -1.0, 0.5])
    V, F = collider_surface(box, np.zeros(3), 1.0)
    assert np.isclose(_volume(V, F), 3 * 2 * 1.5)
    d, _ = box.signed_distance(V)
    np.testing.assert_allclose(d, 0.0, atol=1e-12)
    MeshCollider(V, F)


def test_plane_is_a_quad_on_the_plane_facing_its_normal_around_the_point():
    plane = Plane([0.0, -1.3, 0.0], [0.0, 2.0, 0.0])
    V, F = collider_surface(plane, np.array([0.5, 4.0, -1.0]), 10.0)
    assert V.shape == (4, 3) and F.shape == (2, 3)
    np.testing.assert_allclose(V[:, 1], -1.3)
    np.testing.assert_allclose(V.mean(axis=0), [0.5, -1.3, -1.0], atol=1e-12)
    normals = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    assert np.all(normals[:, 1] > 0) and np.allclose(normals[:, [0, 2]], 0)
    np.testing.assert_allclose(np.abs(V - V.mean(axis=0)).max(), 10.0)
    with pytest.raises(ParameterError, match="half-size must be > 0"):
        collider_surface(plane, np.zeros(3), 0.0)
