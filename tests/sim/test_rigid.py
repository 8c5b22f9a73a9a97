"""Rigid body: exact mass properties, Newton-Euler stepping, ground-plane impulses."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from nnwarp.errors import ConvergenceError, ParameterError
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.sim.rigid import GroundPlane, RigidBody, RigidState, rigid_properties

G = 9.81
# An asymmetric body spun near its unstable middle axis: the hardest torque-free case.
I_ASYM = np.diag([1.0, 2.0, 3.0])
W_ASYM = np.array([0.1, 3.0, 0.2])


def sphere_points(radius: float, n: int) -> np.ndarray:
    """(n,3) Fibonacci points on a sphere about the origin."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1.0 - 2.0 * i / n)
    theta = np.pi * (1.0 + 5.0**0.5) * i
    return radius * np.c_[np.cos(theta) * np.sin(phi), np.cos(phi), np.sin(theta) * np.sin(phi)]


def reference_properties(mesh: TetMesh, density: float):
    """Per-tet loop with the 4-point degree-2 tet rule (exact for x x^T)."""
    a, b = 0.5854101966249685, 0.1381966011250105
    bary = np.full((4, 4), b) + np.eye(4) * (a - b)
    mass, first, second = 0.0, np.zeros(3), np.zeros((3, 3))
    for tet, vol in zip(mesh.tets, mesh.volumes, strict=True):
        for q in bary @ mesh.X[tet]:
            w = density * vol / 4.0
            mass += w
            first += w * q
            second += w * np.outer(q, q)
    c = first / mass
    Cc = second - mass * np.outer(c, c)
    return mass, c, np.trace(Cc) * np.eye(3) - Cc


# ---------------------------------------------------------------- mass properties


def test_box_inertia_matches_analytic():
    a, b, c, rho = 3.0, 2.0, 1.0, 2.5
    mesh = box_beam(size=(a, b, c), resolution=(3, 2, 2), center=(1.0, -2.0, 4.0))
    m, centre, inertia = rigid_properties(mesh, rho)
    m_exact = rho * a * b * c
    assert m == pytest.approx(m_exact, rel=1e-13)
    np.testing.assert_allclose(centre, [1.0, -2.0, 4.0], atol=1e-13)
    expected = m_exact / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    np.testing.assert_allclose(inertia, expected, atol=1e-12 * m_exact * a * a)


def test_properties_match_quadrature_reference_on_irregular_mesh():
    mesh = box_beam(size=(2.0, 1.0, 1.0), resolution=(3, 2, 2))
    rng = np.random.default_rng(0)
    mesh = mesh.with_positions(mesh.X + 0.06 * rng.standard_normal(mesh.X.shape))
    m, c, inertia = rigid_properties(mesh, 3.0)
    m_ref, c_ref, i_ref = reference_properties(mesh, 3.0)
    assert m == pytest.approx(m_ref, rel=1e-13)
    np.testing.assert_allclose(c, c_ref, atol=1e-13)
    np.testing.assert_allclose(inertia, i_ref, atol=1e-12)
    # Not a box any more: off-diagonal products of inertia appear.
    assert np.abs(inertia - np.diag(np.diag(inertia))).max() > 1e-4


def test_properties_invariant_under_rigid_motion():
    mesh = box_beam(size=(2.0, 1.0, 0.5), resolution=(2, 2, 1))
    Q = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_matrix()
    shift = np.array([100.0, -40.0, 7.0])
    moved = mesh.with_positions(mesh.X @ Q.T + shift)
    m0, c0, i0 = rigid_properties(mesh, 1.5)
    m1, c1, i1 = rigid_properties(moved, 1.5)
    assert m1 == pytest.approx(m0, rel=1e-12)
    np.testing.assert_allclose(c1, Q @ c0 + shift, atol=1e-11)
    np.testing.assert_allclose(i1, Q @ i0 @ Q.T, atol=1e-11)


# ---------------------------------------------------------------- time stepping


def test_free_fall_error_is_first_order():
    """Symplectic Euler: c_n = c(t_n) + g t_n dt / 2 exactly, so the error halves with dt."""
    c0, v0, T = np.array([0.0, 5.0, 1.0]), np.array([1.0, 2.0, -0.5]), 1.0
    body = RigidBody(2.0, I_ASYM)
    errors = []
    for dt in (0.02, 0.01, 0.005):
        s = RigidState(c0, velocity=v0, angular_velocity=W_ASYM)
        for _ in range(round(T / dt)):
            s = body.step(s, dt)
        exact = c0 + v0 * T + 0.5 * body.gravity * T * T
        errors.append(float(np.linalg.norm(s.position - exact)))
        assert errors[-1] == pytest.approx(0.5 * G * T * dt, rel=1e-9)
        np.testing.assert_allclose(s.velocity, v0 + body.gravity * T, atol=1e-12)
    assert errors[0] / errors[1] == pytest.approx(2.0, rel=1e-6)
    assert errors[1] / errors[2] == pytest.approx(2.0, rel=1e-6)


def test_torque_free_spin_conserves_momentum_and_energy():
    body = RigidBody(1.0, I_ASYM, gravity=(0.0, 0.0, 0.0))
    s = RigidState(np.zeros(3), angular_velocity=W_ASYM)
    L0, E0 = body.angular_momentum(s), body.kinetic_energy(s)
    worst_l = worst_e = worst_r = 0.0
    lowest = 1.0
    for _ in range(1000):
        s = body.step(s, 0.01)
        lowest = min(lowest, float(s.rotation[1, 1]))
        worst_l = max(worst_l, float(np.abs(body.angular_momentum(s) - L0).max()))
        worst_e = max(worst_e, abs(body.kinetic_energy(s) - E0) / E0)
        worst_r = max(worst_r, float(np.abs(s.rotation.T @ s.rotation - np.eye(3)).max()))
    assert worst_l < 1e-12 * np.linalg.norm(L0)
    # Measured 3.7e-5 (dt |w| = 0.03, 10 s through the tumbling of the middle axis).
    assert worst_e < 1e-4
    assert worst_r < 1e-14
    assert np.linalg.det(s.rotation) == pytest.approx(1.0, abs=1e-14)
    # The body really tumbled: its middle axis flipped over (measured min R_yy = -0.99).
    assert lowest < -0.9


def euler_reference(I_body: np.ndarray, w0: np.ndarray, T: float) -> np.ndarray:
    """R(T) from Euler's equations and R' = R [W]_x, to tight tolerance."""

    def rhs(_t: float, y: np.ndarray) -> np.ndarray:
        R, W = y[:9].reshape(3, 3), y[9:]
        K = np.array([[0, -W[2], W[1]], [W[2], 0, -W[0]], [-W[1], W[0], 0]])
        dW = np.linalg.solve(I_body, -np.cross(W, I_body @ W))
        return np.r_[(R @ K).ravel(), dW]

    sol = solve_ivp(rhs, (0.0, T), np.r_[np.eye(3).ravel(), w0], rtol=1e-12, atol=1e-12)
    return sol.y[:9, -1].reshape(3, 3)


def test_rotation_converges_at_second_order():
    body = RigidBody(1.0, I_ASYM, gravity=(0.0, 0.0, 0.0))
    w0 = np.array([0.6, 1.0, -0.4])
    T = 0.5
    R_ref = euler_reference(I_ASYM, w0, T)
    errors = []
    for dt in (0.02, 0.01, 0.005):
        s = RigidState(np.zeros(3), angular_velocity=w0)
        for _ in range(round(T / dt)):
            s = body.step(s, dt)
        errors.append(float(np.abs(s.rotation - R_ref).max()))
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    np.testing.assert_allclose(rates, 2.0, atol=0.1)


def test_constant_torque_about_principal_axis():
    """From rest, tau along a principal axis: w = tau t / I_z, stored alpha = tau / I_z."""
    body = RigidBody(3.0, I_ASYM, gravity=(0.0, -G, 0.0))
    s = RigidState(np.array([1.0, 2.0, 3.0]))
    tau, F, dt = np.array([0.0, 0.0, 6.0]), np.array([3.0, 0.0, 0.0]), 0.01
    for _ in range(50):
        s = body.step(s, dt, force=F, torque=tau)
    np.testing.assert_allclose(s.angular_velocity, tau / 3.0 * 0.5, atol=1e-13)
    np.testing.assert_allclose(s.angular_acceleration, tau / 3.0, atol=1e-10)
    np.testing.assert_allclose(s.linear_acceleration, [1.0, -G, 0.0], atol=1e-14)
    # Rotation angle: sum of w_k dt = (tau/I) dt^2 n(n+1)/2, the symplectic-Euler value.
    angle = Rotation.from_matrix(s.rotation).as_rotvec()
    np.testing.assert_allclose(angle, [0.0, 0.0, 2.0 * dt * dt * 50 * 51 / 2], atol=1e-12)


def test_accelerations_include_gyroscopic_term():
    body = RigidBody(1.0, I_ASYM)
    R0 = Rotation.from_rotvec([0.4, 0.2, -0.3]).as_matrix()
    s = RigidState(np.zeros(3), rotation=R0, angular_velocity=np.array([1.0, -2.0, 0.5]))
    tau = np.array([0.3, 0.1, -0.2])
    a, alpha = body.accelerations(s, force=(2.0, 0.0, 0.0), torque=tau)
    np.testing.assert_allclose(a, [2.0, -G, 0.0], atol=1e-14)
    # Euler's equation in the body frame, mapped to the world.
    W = R0.T @ s.angular_velocity
    alpha_body = np.linalg.solve(I_ASYM, R0.T @ tau - np.cross(W, I_ASYM @ W))
    np.testing.assert_allclose(alpha, R0 @ alpha_body, atol=1e-13)
    assert np.linalg.norm(alpha - np.linalg.solve(body.inertia_world(s), tau)) > 0.5
    # The step's mean angular acceleration tends to it as dt -> 0.
    diffs = [
        np.linalg.norm(body.step(s, dt, torque=tau).angular_acceleration - alpha)
        for dt in (1e-3, 5e-4)
    ]
    assert diffs[1] < 0.6 * diffs[0] and diffs[1] < 1e-2


def test_point_kinematics():
    R0 = Rotation.from_rotvec([0.0, 0.0, np.pi / 2]).as_matrix()
    s = RigidState(
        np.array([1.0, 0.0, 0.0]),
        rotation=R0,
        velocity=np.array([0.0, 0.0, 2.0]),
        angular_velocity=np.array([0.0, 0.0, 3.0]),
    )
    p = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(s.world_points(p), [[1.0, 1.0, 0.0], [1.0, 0.0, 0.0]], atol=1e-15)
    np.testing.assert_allclose(
        s.point_velocities(p), [[-3.0, 0.0, 2.0], [0.0, 0.0, 2.0]], atol=1e-14
    )
    # Centripetal acceleration -w^2 r with zero stored accelerations.
    np.testing.assert_allclose(
        s.point_accelerations(p), [[0.0, -9.0, 0.0], [0.0, 0.0, 0.0]], atol=1e-14
    )
    # Against a finite difference of positions over a tiny torque-free step.
    body = RigidBody(1.0, np.eye(3), gravity=(0.0, 0.0, 0.0))
    dt = 1e-6
    fd = (body.step(s, dt).world_points(p) - s.world_points(p)) / dt
    np.testing.assert_allclose(fd, s.point_velocities(p), atol=1e-5)


def test_state_round_trips_through_arrays():
    body = RigidBody(1.0, I_ASYM)
    s = body.step(RigidState(np.ones(3), angular_velocity=W_ASYM), 0.01, torque=(1.0, 0, 0))
    back = RigidState.from_arrays(dict(s.as_arrays()))
    for k, v in s.as_arrays().items():
        np.testing.assert_array_equal(getattr(back, k), v)


# ---------------------------------------------------------------- ground contact


@pytest.mark.parametrize("e", [0.0, 0.5, 0.8, 1.0])
@pytest.mark.parametrize("mu", [0.3, 0.01])
def test_rebound_speed_is_restitution_times_impact_speed(e, mu):
    r, m = 0.2, 2.0
    body = RigidBody(m, 0.4 * m * r * r * np.eye(3))
    plane = GroundPlane(restitution=e, friction=mu)
    s = RigidState(np.array([0.0, r - 0.01, 0.0]), velocity=np.array([0.5, -3.0, 0.0]))
    out = plane.resolve(body, s, np.array([[0.0, -r, 0.0]]))
    assert out.velocity[1] == pytest.approx(3.0 * e, abs=1e-14)
    assert out.position[1] == pytest.approx(r, abs=1e-15)
    # Tangential: the impulse that stops the slip, m v_t / (1 + m r^2 / I) = m v_t / 3.5,
    # unless Coulomb's mu j_n = mu (1 + e) 3 m is smaller (it is for mu = 0.01).
    jt = min(m * 0.5 / 3.5, mu * (1.0 + e) * 3.0 * m)
    assert out.velocity[0] == pytest.approx(0.5 - jt / m, abs=1e-14)
    assert out.angular_velocity[2] == pytest.approx(-jt * r / (0.4 * m * r * r), abs=1e-12)


def test_no_impulse_when_separating_or_above():
    body = RigidBody(1.0, np.eye(3))
    plane = GroundPlane()
    pts = np.array([[0.0, -1.0, 0.0]])
    above = RigidState(np.array([0.0, 1.5, 0.0]), velocity=np.array([1.0, -2.0, 0.0]))
    assert plane.contact(body, above, pts) is None
    out = plane.resolve(body, above, pts)
    np.testing.assert_array_equal(out.velocity, above.velocity)
    np.testing.assert_array_equal(out.position, above.position)
    leaving = RigidState(np.array([0.0, 0.9, 0.0]), velocity=np.array([1.0, 2.0, 0.0]))
    out = plane.resolve(body, leaving, pts)
    np.testing.assert_array_equal(out.velocity, leaving.velocity)
    assert out.position[1] == pytest.approx(1.0)


def test_elastic_bounce_returns_to_drop_height():
    r, m, h0, dt = 0.1, 1.0, 1.0, 1e-3
    body = RigidBody(m, 0.4 * m * r * r * np.eye(3))
    plane = GroundPlane(restitution=1.0, friction=0.3)
    pts = np.array([[0.0, -r, 0.0]])
    s = RigidState(np.array([0.0, h0 + r, 0.0]))
    bounced, apex = False, 0.0
    for _ in range(1200):  # first impact near t = 0.45 s, apex back near 0.9 s
        s = plane.resolve(body, body.step(s, dt), pts)
        bounced = bounced or s.velocity[1] > 0.0
        if bounced:
            apex = max(apex, s.position[1] - r)
    assert bounced
    assert apex == pytest.approx(h0, rel=0.03)


def test_friction_stops_a_sliding_box():
    """Box on its face, e = 0: stops after v0^2 / (2 mu g) (measured 1.7% beyond).

    One impulse per step leaves the resting box rocking at O(g dt) velocities (no
    resting-contact solver), so "stopped" is judged on the centre's displacement.
    """
    mesh = box_beam(size=(1.0, 0.5, 1.0), resolution=(1, 1, 1))
    mass, centre, inertia = rigid_properties(mesh, 100.0)
    body = RigidBody(mass, inertia)
    pts = mesh.X - centre
    v0, mu, dt = 2.0, 0.5, 1e-3
    for friction in (mu, 0.0):
        plane = GroundPlane(restitution=0.0, friction=friction)
        s = RigidState(np.array([0.0, 0.25, 0.0]), velocity=np.array([v0, 0.0, 0.0]))
        for k in range(500):
            s = plane.resolve(body, body.step(s, dt), pts)
            if k == 449:
                x_late = s.position.copy()
        if friction > 0.0:
            assert np.linalg.norm(s.position - x_late) < 1e-4
            assert s.position[0] == pytest.approx(v0 * v0 / (2.0 * mu * G), rel=0.05)
            assert np.abs(s.rotation - np.eye(3)).max() < 0.01  # did not tip over
        else:
            assert s.velocity[0] == pytest.approx(v0, rel=1e-12)
            assert s.position[0] == pytest.approx(v0 * 500 * dt, rel=1e-12)
        assert s.position[1] == pytest.approx(0.25, abs=1e-3)


def test_friction_turns_sliding_sphere_into_rolling():
    """A solid sphere launched sliding ends up rolling at 5/7 of its speed."""
    r, m, v0, dt = 0.3, 2.0, 2.0, 1e-3
    body = RigidBody(m, 0.4 * m * r * r * np.eye(3))
    plane = GroundPlane(restitution=0.0, friction=0.5)
    pts = sphere_points(r, 2000)
    s = RigidState(np.array([0.0, r, 0.0]), velocity=np.array([v0, 0.0, 0.0]))
    for _ in range(200):  # slipping stops at 2 v0 / (7 mu g) = 0.117 s
        s = plane.resolve(body, body.step(s, dt), pts)
    assert s.velocity[0] == pytest.approx(5.0 / 7.0 * v0, rel=0.02)
    assert -s.angular_velocity[2] * r == pytest.approx(s.velocity[0], rel=0.01)


# ---------------------------------------------------------------- bad parameters


@pytest.mark.parametrize(
    ("make", "name"),
    [
        (lambda: RigidBody(0.0, np.eye(3)), "mass"),
        (lambda: RigidBody(-1.0, np.eye(3)), "mass"),
        (lambda: RigidBody(np.nan, np.eye(3)), "mass"),
        (lambda: RigidBody(1.0, np.diag([1.0, -1.0, 1.0])), "inertia_body"),
        (lambda: RigidBody(1.0, np.zeros((3, 3))), "inertia_body"),
        (lambda: RigidBody(1.0, np.array([[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]])), "inertia_body"),
        (lambda: RigidBody(1.0, np.eye(2)), "inertia_body"),
        (lambda: RigidBody(1.0, np.eye(3), gravity=(0.0, np.inf, 0.0)), "gravity"),
        (lambda: RigidState(np.array([0.0, np.nan, 0.0])), "position"),
        (lambda: RigidState(np.zeros(3), rotation=2.0 * np.eye(3)), "rotation"),
        (lambda: RigidState(np.zeros(3), rotation=-np.eye(3)), "rotation"),
        (lambda: RigidState(np.zeros(3), velocity=np.zeros(2)), "velocity"),
        (lambda: GroundPlane(normal=(0.0, 0.0, 0.0)), "normal"),
        (lambda: GroundPlane(restitution=1.5), "restitution"),
        (lambda: GroundPlane(friction=-0.1), "friction"),
        (lambda: GroundPlane(restitution="0.3x"), "restitution must be a number, got '0.3x'"),
        (lambda: GroundPlane(friction="a"), "friction must be a number, got 'a'"),
        (lambda: rigid_properties(box_beam(resolution=(1, 1, 1)), 0.0), "density"),
        (lambda: rigid_properties(np.zeros((4, 3)), 1.0), "mesh"),
    ],
)
def test_bad_parameters_raise_naming_them(make, name):
    with pytest.raises(ParameterError, match=name):
        make()


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        (dict(dt=0.0), "dt"),
        (dict(dt=-0.01), "dt"),
        (dict(dt=np.inf), "dt"),
        (dict(dt=0.01, force=(np.nan, 0.0, 0.0)), "force"),
        (dict(dt=0.01, torque=(0.0, 0.0)), "torque"),
    ],
)
def test_bad_step_arguments_raise(kwargs, name):
    body = RigidBody(1.0, np.eye(3))
    with pytest.raises(ParameterError, match=name):
        body.step(RigidState(np.zeros(3)), **kwargs)


def test_bad_contact_points_raise():
    body = RigidBody(1.0, np.eye(3))
    with pytest.raises(ParameterError, match="body_points"):
        GroundPlane().resolve(body, RigidState(np.zeros(3)), np.zeros((0, 3)))


def test_huge_step_reports_non_convergence():
    body = RigidBody(1.0, I_ASYM, gravity=(0.0, 0.0, 0.0))
    s = RigidState(np.zeros(3), angular_velocity=np.array([30.0, 40.0, 50.0]))
    with pytest.raises(ConvergenceError, match="reduce dt"):
        body.step(s, 1.0)
