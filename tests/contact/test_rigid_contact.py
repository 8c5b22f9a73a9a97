"""The rigid frame's contact projection: one point is the classic impulse formula (the
ground plane's), a body resting on four corners gets back exactly gravity's g dt,
Coulomb friction takes mu times the normal impulse off a slide or sticks, and the
correction never pushes another point in."""

from __future__ import annotations

import numpy as np
import pytest

from nnwarp.contact.colliders import Plane, Sphere
from nnwarp.contact.rigid import find_contacts, rigid_contact
from nnwarp.errors import ParameterError
from nnwarp.mesh.generate import box_beam
from nnwarp.sim.rigid import GroundPlane, RigidBody, RigidState, rigid_properties

DT = 0.005
G = 9.81


@pytest.fixture(scope="module")
def body() -> tuple[RigidBody, np.ndarray]:
    """A 0.4 m brick (anisotropic inertia) and its 8 corners in body coordinates."""
    mesh = box_beam(size=(0.6, 0.4, 0.3), resolution=(1, 1, 1), center=(0.0, 0.0, 0.0))
    mass, centre, inertia = rigid_properties(mesh, 100.0)
    return RigidBody(mass, inertia, (0.0, -G, 0.0)), mesh.X - centre


def test_one_point_is_the_ground_planes_impulse(body):
    rigid, corners = body
    tilt = RigidState(np.zeros(3)).rotation  # identity; one corner low by a lever arm
    point = corners[:1]  # (-0.3, -0.2, -0.15): off the centre in x and z
    state = RigidState(
        position=(0.0, 0.19, 0.0),
        rotation=tilt,
        velocity=(0.3, -2.0, 0.1),
        angular_velocity=(0.5, -1.0, 2.0),
    )
    e = 0.6
    got = rigid_contact(rigid, state, point, [Plane([0, 0, 0], [0, 1, 0])], DT, restitution=e)
    ref = GroundPlane(restitution=e, friction=0.0).contact(rigid, state, point)
    assert got.rows.tolist() == [0]
    np.testing.assert_allclose(got.impulses[0], ref.impulse, rtol=1e-9)
    r = point[0]
    np.testing.assert_allclose(got.state.velocity, state.velocity + ref.impulse / rigid.mass)
    dw = rigid.inertia_world_inv(state) @ np.cross(r, ref.impulse)
    np.testing.assert_allclose(got.state.angular_velocity, state.angular_velocity + dw)
    # the point's normal velocity is -e times what it was
    v = got.state.velocity + np.cross(got.state.angular_velocity, r)
    v0 = state.velocity + np.cross(state.angular_velocity, r)
    assert v[1] == pytest.approx(-e * v0[1], rel=1e-9)


def test_resting_on_four_corners_gets_back_g_dt_exactly(body):
    rigid, corners = body
    # at rest on the plane at t, after the free step: v = -g dt, sunk by g dt^2
    state = RigidState(position=(0.0, 0.2 - G * DT**2, 0.0), velocity=(0.0, -G * DT, 0.0))
    got = rigid_contact(
        rigid, state, corners, [Plane([0, 0, 0], [0, 1, 0])], DT, restitution=0.5,
        rest_speed=2 * G * DT,
    )  # fmt: skip
    np.testing.assert_allclose(got.state.velocity, 0.0, atol=1e-12)
    np.testing.assert_allclose(got.state.angular_velocity, 0.0, atol=1e-12)
    assert got.state.position[1] == pytest.approx(0.2, abs=1e-12)  # on the plane, no hop
    assert got.impulse[1] == pytest.approx(rigid.mass * G * DT, rel=1e-9)
    assert got.depth == pytest.approx(G * DT**2)
    low = np.flatnonzero(corners[:, 1] < 0)
    assert got.touching.tolist() == low.tolist()  # the four lower corners


@pytest.mark.parametrize("slide", [0.005, 2.0])
def test_friction_sticks_or_takes_mu_times_the_normal_impulse(body, slide):
    rigid, corners = body
    mu = 0.5
    state = RigidState(position=(0.0, 0.2 - G * DT**2, 0.0), velocity=(slide, -G * DT, 0.0))
    plane = Plane([0, 0, 0], [0, 1, 0], friction=mu)
    got = rigid_contact(rigid, state, corners, [plane], DT)
    normal = got.impulse[1]
    assert normal == pytest.approx(rigid.mass * G * DT, rel=0.05)
    if slide < mu * G * DT:  # the cone holds it: the corners stop sliding
        v = got.state.velocity + np.cross(got.state.angular_velocity, corners[corners[:, 1] < 0])
        assert np.abs(v[:, 0]).max() < 1e-3 * slide
    else:  # slides on, slowed by mu g dt
        assert -got.impulse[0] == pytest.approx(mu * normal, rel=1e-6)
        assert got.state.velocity[0] == pytest.approx(slide - mu * G * DT, rel=1e-3)
    # nothing ends inside the plane (to the rotation's second order)
    x = got.state.world_points(corners)
    assert x[:, 1].min() > -1e-6


def test_two_colliders_and_nothing_pushed_in(body):
    rigid, corners = body
    ball = Sphere([0.3, -0.5, 0.0], 0.35)  # under the +x end
    plane = Plane([0, 0, 0], [0, 1, 0])
    state = RigidState(
        position=(0.0, 0.19, 0.0), velocity=(0.0, -1.5, 0.0), angular_velocity=(0.0, 0.0, 1.0)
    )
    got = rigid_contact(rigid, state, corners, [plane, ball], DT, restitution=0.3)
    x = got.state.world_points(corners)
    d_plane, _ = plane.signed_distance(x)
    d_ball, _ = ball.signed_distance(x)
    assert min(d_plane.min(), d_ball.min()) > -1e-3 * 0.6  # out of both, to first order
    assert got.impulse[1] > 0
    # no contact: the state comes back unchanged
    free = rigid_contact(rigid, RigidState(position=(0.0, 5.0, 0.0)), corners, [plane], DT)
    assert free.rows.size == 0 and free.state.position[1] == 5.0


def test_find_contacts_and_bad_input(body):
    rigid, corners = body
    x = np.array([[0.0, -0.1, 0.0], [0.0, 0.05, 0.0], [0.0, 1.0, 0.0]])
    rows, d, n, mu = find_contacts([Plane([0, 0, 0], [0, 1, 0], friction=0.2)], x, margin=0.1)
    assert rows.tolist() == [0, 1] and d.tolist() == pytest.approx([-0.1, 0.05])
    assert mu.tolist() == [0.2, 0.2] and np.allclose(n, [0, 1, 0])
    state = RigidState(np.zeros(3))
    with pytest.raises(ParameterError, match="restitution"):
        rigid_contact(rigid, state, corners, [], DT, restitution=1.5)
    with pytest.raises(ParameterError, match="rest_speed"):
        rigid_contact(rigid, state, corners, [], DT, rest_speed=-1.0)
    with pytest.raises(ParameterError, match="margin"):
        rigid_contact(rigid, state, corners, [], DT, margin=float("nan"))
