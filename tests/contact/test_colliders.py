"""Signed distances and normals of the colliders against analytic values, the normals
against central differences of the distance, and libigl's mesh distance against the
analytic shapes it approximates."""

from __future__ import annotations

import numpy as np
import pytest

from nnwarp.contact.colliders import Box, MeshCollider, Plane, Sphere
from nnwarp.errors import MeshError, ParameterError

RNG = np.random.default_rng(7)


def _fd_gradient(collider, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    g = np.zeros_like(x)
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        g[:, k] = (collider.signed_distance(x + e)[0] - collider.signed_distance(x - e)[0]) / (
            2 * h
        )
    return g


def test_plane_distance_is_the_height_along_the_unit_normal():
    plane = Plane([0.0, -1.3, 0.0], [0.0, 2.0, 0.0])
    x = RNG.normal(size=(50, 3))
    d, n = plane.signed_distance(x)
    np.testing.assert_allclose(d, x[:, 1] + 1.3, atol=1e-14)
    np.testing.assert_allclose(n, np.tile([0.0, 1.0, 0.0], (50, 1)))
    tilted = Plane([1.0, 0.0, 0.0], [1.0, 1.0, 0.0])
    d, _ = tilted.signed_distance(np.array([[1.0, 1.0, 5.0], [0.0, 0.0, 0.0]]))
    np.testing.assert_allclose(d, [1 / np.sqrt(2), -1 / np.sqrt(2)])


def test_sphere_distance_and_closest_point():
    ball = Sphere([1.0, 2.0, 3.0], 0.5)
    x = ball.center + RNG.normal(size=(40, 3))
    d, n = ball.signed_distance(x)
    np.testing.assert_allclose(d, np.linalg.norm(x - ball.center, axis=1) - 0.5)
    closest = x - d[:, None] * n
    np.testing.assert_allclose(np.linalg.norm(closest - ball.center, axis=1), 0.5)
    d0, n0 = ball.signed_distance(ball.center[None])
    assert d0[0] == -0.5 and np.linalg.norm(n0[0]) == pytest.approx(1.0)


def test_box_distance_at_known_points():
    box = Box([0.0, 0.0, 0.0], [2.0, 1.0, 1.0])
    x = np.array(
        [
            [1.0, 0.5, 0.5],  # centre: 0.5 from the y and z faces
            [1.9, 0.5, 0.5],  # 0.1 inside the +x face
            [3.0, 0.5, 0.5],  # 1 outside the +x face
            [3.0, 2.0, 0.5],  # outside an edge: sqrt(1 + 1)
            [-1.0, -1.0, -1.0],  # outside a corner: sqrt(3)
        ]
    )
    d, n = box.signed_distance(x)
    np.testing.assert_allclose(d, [-0.5, -0.1, 1.0, np.sqrt(2), np.sqrt(3)])
    np.testing.assert_allclose(n[1], [1.0, 0.0, 0.0])
    np.testing.assert_allclose(n[3], [1 / np.sqrt(2), 1 / np.sqrt(2), 0.0])
    np.testing.assert_allclose(n[4], -np.ones(3) / np.sqrt(3))


@pytest.mark.parametrize(
    "collider",
    [
        Plane([0.1, -0.2, 0.3], [0.3, 1.0, -0.2]),
        Sphere([0.2, 0.1, -0.1], 0.8),
        Box([-0.7, -0.4, -0.5], [0.6, 0.5, 0.4]),
    ],
    ids=["plane", "sphere", "box"],
)
def test_normal_is_the_gradient_of_the_distance_and_points_to_the_surface(collider):
    x = RNG.uniform(-1.5, 1.5, size=(200, 3))
    d, n = collider.signed_distance(x)
    g = _fd_gradient(collider, x)
    # the box's distance has kinks on its medial surfaces: keep points clear of them
    ok = np.linalg.norm(g, axis=1) > 1 - 1e-6
    assert ok.mean() > 0.9
    np.testing.assert_allclose(n[ok], g[ok], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    surface = collider.signed_distance(x - d[:, None] * n)[0]
    np.testing.assert_allclose(surface, 0.0, atol=1e-12)


def test_bounds_contain_the_solid():
    for c in (Sphere([0.0, 0.0, 0.0], 1.0), Box([-1.0, 0.0, 0.0], [1.0, 2.0, 3.0])):
        lo, hi = c.bounds()
        x = RNG.uniform(-4, 4, size=(2000, 3))
        inside = c.signed_distance(x)[0] < 0
        assert np.all((x[inside] >= lo) & (x[inside] <= hi))
    assert Plane([0.0, 0.0, 0.0], [0.0, 1.0, 0.0]).bounds() is None


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: Plane([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]), "normal must not be zero"),
        (lambda: Sphere([0.0, 0.0, 0.0], 0.0), "radius"),
        (lambda: Box([0.0, 0.0, 0.0], [1.0, 0.0, 1.0]), "min must be below max"),
        (lambda: Plane([0.0, 0.0], [0.0, 1.0, 0.0]), "plane point"),
        (lambda: Sphere([0.0, 0.0, 0.0], 1.0, friction=-0.1), "friction"),
        # strings were a TypeError of math.isfinite or a ValueError of numpy's float()
        (lambda: Plane([0.0, 0.0, 0.0], [0.0, 1.0, 0.0], friction="a"), "friction .* got 'a'"),
        (lambda: Sphere([0.0, 0.0, 0.0], "1"), "sphere radius .* got '1'"),
        (lambda: Box([0.0, 0.0, 0.0], "xyz"), "box max .* got 'xyz'"),
    ],
)
def test_bad_geometry_is_refused_by_name(make, message):
    with pytest.raises(ParameterError, match=message):
        make()


def test_mesh_collider_of_a_box_surface_equals_the_box():
    pytest.importorskip("igl")
    trimesh = pytest.importorskip("trimesh")
    surface = trimesh.creation.box(extents=(2.0, 1.0, 1.0))
    mesh = MeshCollider(surface.vertices, surface.faces, friction=0.3)
    box = Box([-1.0, -0.5, -0.5], [1.0, 0.5, 0.5])
    x = RNG.uniform(-1.5, 1.5, size=(300, 3))
    d_mesh, n_mesh = mesh.signed_distance(x)
    d_box, n_box = box.signed_distance(x)
    np.testing.assert_allclose(d_mesh, d_box, atol=1e-12)
    clear = np.linalg.norm(_fd_gradient(box, x), axis=1) > 1 - 1e-6
    np.testing.assert_allclose(n_mesh[clear], n_box[clear], atol=1e-9)
    assert mesh.friction == 0.3


def test_mesh_collider_of_an_icosphere_approximates_the_ball():
    pytest.importorskip("igl")
    trimesh = pytest.importorskip("trimesh")
    ico = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    mesh = MeshCollider(ico.vertices, ico.faces)
    x = RNG.normal(size=(300, 3)) * 0.8
    d, n = mesh.signed_distance(x)
    r = np.linalg.norm(x, axis=1)
    # the flat faces lie inside the sphere by at most the sagitta of an edge (~0.005)
    np.testing.assert_allclose(d, r - 1.0, atol=6e-3)
    assert np.all(np.sign(d[np.abs(r - 1) > 0.01]) == np.sign(r - 1)[np.abs(r - 1) > 0.01])
    away = r > 0.3
    assert np.min(np.sum(n[away] * x[away], axis=1) / r[away]) > 0.95


def test_mesh_collider_refuses_an_open_surface():
    pytest.importorskip("trimesh")
    import trimesh

    box = trimesh.creation.box()
    with pytest.raises(MeshError):
        MeshCollider(box.vertices, box.faces[:-1])


def test_mesh_collider_refuses_inward_or_mixed_triangles():
    pytest.importorskip("trimesh")
    import trimesh

    box = trimesh.creation.box()
    # inward: every point outside the box would be "inside" the solid
    with pytest.raises(MeshError, match="face inward"):
        MeshCollider(box.vertices, box.faces[:, ::-1])
    mixed = np.array(box.faces)
    mixed[0] = mixed[0, ::-1]
    with pytest.raises(MeshError, match="not oriented alike"):
        MeshCollider(box.vertices, mixed)
