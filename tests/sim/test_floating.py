"""Free-floating NNWarp: the centre follows the rigid body, no sag in free fall, only a
centrifugal stretch when spinning, the body-frame step is the linear step for a zero
net, and a drop bounces and squashes on impact."""

import numpy as np
import pytest

from conftest import random_net
from nnwarp.errors import ParameterError
from nnwarp.mesh.generate import box_beam
from nnwarp.nn.nets import load_shipped_net
from nnwarp.nn.rotation import rotate_by_curl, rotations_from_curl
from nnwarp.nn.warp import WarpFrame
from nnwarp.sim.floating import FreeFloatingSimulator, central_tet
from nnwarp.sim.integrators import ImplicitEuler
from nnwarp.sim.linear import LinearSimulator
from nnwarp.sim.recording import FrameWriter
from nnwarp.sim.rigid import GroundPlane, RigidBody, rigid_properties
from nnwarp.sim.run import run_simulation
from nnwarp.sim.state import State

DT = 0.005
KW = dict(young=1e5, poisson=0.3, density=100.0, integrator=ImplicitEuler(DT), rayleigh=(2.0, 1e-3))
G = np.array([0.0, -9.81, 0.0])


@pytest.fixture(scope="module")
def cube():
    return box_beam(size=(0.4, 0.4, 0.4), resolution=(4, 4, 4), center=(0.1, 0.5, -0.2))


@pytest.fixture(scope="module")
def brick():
    """Anisotropic inertia, so a tumbling spin has a non-zero angular acceleration."""
    return box_beam(size=(0.6, 0.4, 0.3), resolution=(4, 3, 2), center=(0.0, 0.3, 0.0))


@pytest.fixture(scope="module")
def zero_net():
    return random_net(3, zero_output=True)


def _rotation(w):
    return rotations_from_curl(np.asarray(w, dtype=float)[None])[0]


def test_pins_the_tet_containing_the_mass_centre(cube, zero_net):
    sim = FreeFloatingSimulator(cube, zero_net, **KW)
    mass, centre, _ = rigid_properties(cube, 100.0)
    np.testing.assert_allclose(sim.centre, [0.1, 0.5, -0.2], atol=1e-12)
    assert sim.body.mass == pytest.approx(100.0 * 0.4**3, rel=1e-12) == mass
    corners = cube.X[cube.tets[sim.pinned_tet]]
    # The centre splits the pinned tet into four non-negative volumes summing to it.
    sub = []
    for i in range(4):
        c = corners.copy()
        c[i] = centre
        sub.append(np.linalg.det((c[1:] - c[0]).T) / 6.0)
    whole = np.linalg.det((corners[1:] - corners[0]).T) / 6.0
    assert min(sub) >= -1e-15 and sum(sub) == pytest.approx(whole)
    np.testing.assert_array_equal(sim.anchors, np.sort(cube.tets[sim.pinned_tet]))
    # A point outside the mesh gets the tet with the nearest centroid.
    far = np.array([5.0, 0.5, -0.2])
    k = central_tet(cube, far)
    d = np.linalg.norm(cube.X[cube.tets].mean(axis=1) - far, axis=1)
    assert d[k] == d.min()


def test_free_fall_follows_the_parabola_without_sagging(cube):
    sim = FreeFloatingSimulator(cube, load_shipped_net("neo-hookean"), **KW)
    c0, v0 = np.array([0.3, 2.0, 0.1]), np.array([0.5, 2.0, -0.3])
    state = sim.init_state(position=c0, velocity=v0)
    np.testing.assert_allclose(sim.mass_centre(state), c0, atol=1e-12)
    n = 40
    for k in range(1, n + 1):
        state = sim.step(state)
        t = k * DT
        c = sim.rigid_state(state).position
        exact = c0 + v0 * t + 0.5 * G * t**2
        # Symplectic Euler: exactly c0 + v0 t + g dt^2 k(k+1)/2, an O(dt) offset g t dt/2.
        np.testing.assert_allclose(c - exact, 0.5 * G * t * DT, atol=1e-12)
        np.testing.assert_allclose(sim.mass_centre(state), c, atol=1e-12)
        assert np.abs(state.aux["body_u"]).max() < 1e-12  # no sag in free fall
    assert np.linalg.norm(c - exact) <= 0.5 * 9.81 * n * DT * DT * (1 + 1e-9)
    # Every node moved with the centre; world velocities are the centre's.
    np.testing.assert_allclose(state.u, np.broadcast_to(c - sim.centre, state.u.shape), atol=1e-12)
    np.testing.assert_allclose(state.v, np.broadcast_to(v0 + G * n * DT, state.v.shape), atol=1e-9)
    assert state.time == pytest.approx(n * DT)


def test_spinning_body_only_stretches_centrifugally(cube, zero_net):
    # Strong mass damping: the body hinged at one small tet has a slow, soft mode.
    sim = FreeFloatingSimulator(cube, zero_net, **{**KW, "rayleigh": (20.0, 1e-3)})
    # About a principal axis (of the lumped masses the rigid body uses): a steady spin.
    axes = np.linalg.eigh(sim.body.inertia_body)[1]
    axis = axes[:, np.argmax(np.abs(axes[1]))]
    w = 12.0 * axis
    state = sim.init_state(angular_velocity=w)
    for _ in range(80):
        state = sim.step(state)
    rigid = sim.rigid_state(state)
    np.testing.assert_allclose(rigid.angular_velocity, w, atol=1e-10)
    np.testing.assert_allclose(rigid.rotation, _rotation(w * 80 * DT), atol=1e-10)
    u = state.aux["body_u"]
    # Quasi-static stretch of the centrifugal load m w^2 r_perp (body frame).
    p = sim.body_points
    f = sim.node_mass[:, None] * (-np.cross(w, np.cross(w, p)))
    reference = sim.inner.linear.static_solve(f)
    size = 0.4
    assert 1e-5 * size < np.abs(reference).max() < 1e-2 * size  # small
    err = np.linalg.norm(u - reference) / np.linalg.norm(reference)
    assert err < 0.03
    radial = p - np.outer(p @ axis, axis)
    far = np.linalg.norm(radial, axis=1) > 0.15
    far[sim.anchors] = False
    assert np.all(np.sum(u[far] * radial[far], axis=1) > 0)  # outwards
    # World positions are c + R (X - X_c + u_local).
    x = rigid.position + (p + u) @ rigid.rotation.T
    np.testing.assert_allclose(cube.X + state.u, x, atol=1e-13)


def test_zero_net_body_step_is_the_linear_step(brick, zero_net):
    sim = FreeFloatingSimulator(brick, zero_net, **KW)
    frame = WarpFrame(brick, sim.anchors)
    lin = LinearSimulator(
        brick,
        sim.anchors,
        force_rotation=lambda a, f: rotate_by_curl(frame.curl(a), f, transpose=True),
        **KW,
    )
    mass, centre, _ = rigid_properties(brick, 100.0)
    m, p = 100.0 * brick.node_volumes, brick.X - centre
    inertia = np.sum(m * np.sum(p * p, axis=1)) * np.eye(3) - (m[:, None] * p).T @ p
    rigid_ref = RigidBody(mass, inertia, G)  # of the lumped masses, the default
    forces = np.zeros((brick.n_nodes, 3))
    forces[np.argmax(brick.X[:, 0])] = [0.0, 3.0, 8.0]  # a push with a moment
    R0 = _rotation([0.3, -0.2, 0.5])
    state = sim.init_state(
        position=(0.0, 1.0, 0.0), rotation=R0, velocity=(0.2, 0.0, 0.0), angular_velocity=(2, 5, 1)
    )
    ref = lin.init_state()
    rigid = sim.rigid_state(state)
    alphas = []
    for _ in range(6):
        new = sim.step(state, forces)
        r_world = brick.X + state.u - rigid.position
        rigid = rigid_ref.step(rigid, DT, forces.sum(axis=0), np.cross(r_world, forces).sum(axis=0))
        after = sim.rigid_state(new)
        np.testing.assert_allclose(after.position, rigid.position, atol=1e-13)
        np.testing.assert_allclose(after.rotation, rigid.rotation, atol=1e-13)
        # Body-frame load: R^T f - m [R^T F/M + alpha x r + 2 w x v + w x (w x r)].
        R = rigid.rotation
        w_b = R.T @ rigid.angular_velocity
        a_b = R.T @ rigid.angular_acceleration
        r, v = p + ref.u, ref.v
        acc = (
            R.T @ forces.sum(axis=0) / mass
            + np.cross(a_b, r)
            + 2 * np.cross(w_b, v)
            + np.cross(w_b, np.cross(w_b, r))
        )
        ref = lin.step(ref, forces @ R - m[:, None] * acc)
        alphas.append(np.linalg.norm(a_b))
        scale = np.abs(ref.u).max()
        np.testing.assert_allclose(new.aux["body_u"], ref.u, atol=1e-12 * scale)
        np.testing.assert_allclose(new.aux["u_linear"], ref.u, atol=1e-12 * scale)
        state = new
    assert min(alphas) > 1.0 and scale > 1e-5  # the frame really tumbles and it deforms
    x = rigid.position + (p + state.aux["body_u"]) @ rigid.rotation.T
    np.testing.assert_allclose(brick.X + state.u, x, atol=1e-13)


def test_contact_load_is_balanced(cube, zero_net):
    ground = GroundPlane(point=(0, 0, 0), restitution=0.5, friction=0.3)
    sim = FreeFloatingSimulator(cube, zero_net, ground=ground, contact_radius=0.15, **KW)
    state = sim.init_state(
        position=(0.0, 0.27, 0.0), rotation=_rotation([0.3, 0.0, 0.2]), velocity=(0.5, -2, 0)
    )
    body_u = np.zeros((cube.n_nodes, 3))
    free, after, contacts = sim.rigid_step(sim.rigid_state(state), body_u, body_u)
    assert len(contacts) >= 1
    J = sum(c.impulse for c in contacts)
    assert J[1] > 0 and after.velocity[1] > free.velocity[1]
    P = sim.contact_load(after, body_u, contacts)
    scale = np.linalg.norm(J)
    # Self-equilibrated: no net force, no net moment (nothing for the pins to hold).
    np.testing.assert_allclose(P.sum(axis=0), 0.0, atol=1e-12 * scale)
    np.testing.assert_allclose(np.cross(sim.body_points, P).sum(axis=0), 0.0, atol=1e-12 * scale)
    # The patch is pushed into the body, the far side is thrown towards the ground.
    up = after.rotation.T @ ground.normal
    c = contacts[0].index
    d = np.linalg.norm(sim.body_points - sim.body_points[c], axis=1)
    assert P[d <= 0.15].sum(axis=0) @ up > 0.5 * J[1]
    assert P[d > 0.5].sum(axis=0) @ up < 0
    # Spread over a patch around the contact point, not put on one node.
    patch = np.linalg.norm(sim.body_points[sim.surface] - sim.body_points[c], axis=1) <= 0.15
    assert np.count_nonzero(patch) >= 4
    assert 0 < np.linalg.norm(P[c]) < 0.5 * scale


def test_drop_bounces_and_squashes_on_impact(cube):
    ground = GroundPlane(point=(0, 0, 0), restitution=0.6, friction=0.2)
    sim = FreeFloatingSimulator(
        cube,
        load_shipped_net("neo-hookean"),
        ground=ground,
        contact_radius=0.15,
        contact_duration=0.02,
        **KW,
    )
    assert sim.contact_steps == 4
    # A corner straight below the centre: the impulse has no lever arm, a clean bounce.
    a, b = -np.ones(3) / np.sqrt(3), np.array([0.0, -1.0, 0.0])
    axis = np.cross(a, b)
    tilt = _rotation(axis / np.linalg.norm(axis) * np.arccos(a @ b))
    low = ((cube.X - sim.centre) @ tilt.T)[:, 1].min()
    state = sim.init_state(position=(0.0, 0.2 - low, 0.0), rotation=tilt)
    vy, deform, lowest, contact = [], [], [], []
    for _ in range(100):
        state = sim.step(state)
        vy.append(sim.rigid_state(state).velocity[1])
        deform.append(np.linalg.norm(state.aux["body_u"], axis=1).max())
        lowest.append(sim.world_positions(state)[:, 1].min())
        contact.append(int(state.aux["contact_count"]))
    vy, deform, contact = np.array(vy), np.array(deform), np.array(contact)
    first = int(np.argmax(contact > 0))
    assert 30 < first < 45  # falls 0.2 m in 0.2 s
    assert deform[:first].max() < 1e-12  # no sag before the impact
    impact = -(vy[first - 1] - 9.81 * DT)
    assert impact == pytest.approx(np.sqrt(2 * 9.81 * 0.2), rel=0.05)
    # Bounces: the vertical velocity changes sign, by the restitution.
    assert vy[first] == pytest.approx(0.6 * impact, rel=1e-9)
    assert min(lowest) > -0.01 * 0.4  # never far below the plane
    # Squashes during the contact, and rings down in the flight that follows.
    peak = deform[first : first + 8].max()
    assert peak > 0.02 * 0.4
    again = first + 5 + int(np.argmax(contact[first + 5 :] > 0))
    assert again > first + 30
    assert deform[again - 1] < 0.1 * peak


def test_state_round_trip_and_run_simulation(cube, zero_net, tmp_path):
    ground = GroundPlane(restitution=0.5)
    sim = FreeFloatingSimulator(cube, zero_net, ground=ground, contact_duration=0.015, **KW)
    start = sim.init_state(position=(0.0, 0.25, 0.0), angular_velocity=(0.0, 0.0, 3.0))
    assert start.aux["contact_schedule"].shape == (2, cube.n_nodes, 3)
    writer = FrameWriter(cube, tmp_path, name="drop")
    zeros = np.zeros((cube.n_nodes, 3))
    result = run_simulation(sim, zeros, 40, writer=writer, state=start)
    assert result.frames == 40 and len(result.written) == 40
    budget = sim.kinetic_energy(start) + sim.body.mass * 9.81 * 0.25
    assert result.energy_budget == pytest.approx(budget, rel=1e-9)
    assert result.kinetic_energy.max() < result.energy_budget
    restored = State.from_arrays(result.state.as_arrays())
    a, b = sim.step(result.state), sim.step(restored)
    # Equal to round-off: the linear step reuses K u of the array it returned last.
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a.aux["contact_schedule"], b.aux["contact_schedule"])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(density=0.0), "density"),
        (dict(gravity=(0.0, -9.81)), "gravity"),
        (dict(ground="floor"), "ground"),
        (dict(contact_radius=-1.0), "contact_radius"),
        (dict(contact_duration=0.0), "contact_duration"),
        (dict(contact_iterations=0), "contact_iterations"),
        (dict(poisson=0.6), "Poisson"),
    ],
)
def test_bad_parameters_raise(cube, zero_net, kwargs, match):
    with pytest.raises(ParameterError, match=match):
        FreeFloatingSimulator(cube, zero_net, **{**KW, **kwargs})


def test_bad_states_and_forces_raise(cube, zero_net):
    sim = FreeFloatingSimulator(cube, zero_net, **KW)
    with pytest.raises(ParameterError, match="velocity"):
        sim.init_state(velocity=(1.0, 2.0))
    with pytest.raises(ParameterError, match="rotation"):
        sim.init_state(rotation=2 * np.eye(3))
    state = sim.init_state()
    with pytest.raises(ParameterError, match="forces"):
        sim.step(state, np.zeros((3, 3)))
    with pytest.raises(ParameterError, match="rigid"):
        sim.step(State.at_rest(cube.n_nodes))
    other = FreeFloatingSimulator(cube, zero_net, contact_duration=None, **KW)
    with pytest.raises(ParameterError, match="contact_schedule"):
        other.step(state)


def test_a_body_falling_from_its_reference_height_is_not_stopped_as_unstable():
    """Gravity is applied inside the simulator: its work went into no energy budget, and
    a box centred at the origin (the reference without a ground) read a budget of 1e-15 J
    and was stopped at frame 0; the same box 2 m up ran. Both run now, and the budget
    holds the kinetic energy gravity gave."""
    net = load_shipped_net("neo-hookean")
    runs = []
    for centre in [(0.0, 0.0, 0.0), (0.0, 2.0, 0.0)]:
        mesh = box_beam(size=(0.4, 0.4, 0.4), resolution=(3, 3, 3), center=centre)
        sim = FreeFloatingSimulator(
            mesh, net, young=1e5, density=100.0, integrator=ImplicitEuler(0.005)
        )
        runs.append(run_simulation(sim, np.zeros((mesh.n_nodes, 3)), 20, displacement_limit=None))
    low, high = runs
    assert low.frames == high.frames == 20
    np.testing.assert_allclose(low.kinetic_energy, high.kinetic_energy, rtol=1e-9)
    assert low.kinetic_energy[-1] <= low.energy_budget < 2 * low.kinetic_energy[-1] + 1


def test_a_newmark_run_starts_the_body_frame_with_its_consistent_acceleration():
    """`start_state` found no integrator on a free-floating body, so under Newmark its
    body frame started from acc = 0 (a couple on a free box: 4.3 % off a fine reference
    after 0.5 s at dt = 0.0025, against 3.2 % from the consistent start). It starts
    where the body-frame NNWarp's own consistent start puts it under the first step's
    body-frame load; implicit Euler's start is unchanged."""
    from nnwarp.sim.integrators import Newmark
    from nnwarp.sim.run import start_state

    mesh = box_beam((2.0, 0.5, 0.5), (8, 2, 2))
    F = np.zeros((mesh.n_nodes, 3))
    F[np.argmin(mesh.X[:, 0] + 1e-3 * mesh.X[:, 1]), 1] = 2.0
    F[np.argmax(mesh.X[:, 0] - 1e-3 * mesh.X[:, 1]), 1] = -2.0  # a couple
    net = load_shipped_net("neo-hookean")
    kw = dict(young=2e4, density=100.0, gravity=(0, 0, 0))
    sim = FreeFloatingSimulator(mesh, net, integrator=Newmark(0.005), **kw)
    rest = sim.init_state()
    s = start_state(sim, F)
    before, body = sim.rigid_state(rest), sim.body_state(rest)
    free, _, _ = sim.rigid_step(before, body.u, F)
    want = sim.inner.with_consistent_acceleration(body, sim.body_forces(before, free, body, F))
    np.testing.assert_array_equal(s.aux["body_acc"], want.acc)
    assert np.abs(s.aux["body_acc"]).max() > 1.0
    euler = FreeFloatingSimulator(mesh, net, integrator=ImplicitEuler(0.005), **kw)
    assert not np.abs(start_state(euler, F).aux["body_acc"]).any()
